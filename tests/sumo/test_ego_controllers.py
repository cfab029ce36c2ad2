"""Ego controllers inside the co-simulation: the SM baseline's actions, and the MPC and SM
egos driven by the batch simulator with fixed actions."""

from itertools import pairwise

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.control.ego_controllers import SMEgo, SMEgoConfig
from rlmpc_sumo.env.intersection_env import ACTION_NAMES, control_input
from rlmpc_sumo.env.observation import car_slots
from rlmpc_sumo.rollout.simulate import SimulateConfig, simulate
from rlmpc_sumo.sim.collision import crossing_gap_m
from rlmpc_sumo.sim.cosim import Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.vehicle.kinematics import EgoState


def test_sm_follow_crosses_behind_the_followed_car_with_a_gap(make_sim):
    sim = make_sim("single")
    c = sim.geometry.crossings[0]
    car = BackgroundCar("car0", c, Intention.TAKE_WAY, c.p_cross_own_m - 30.0, 10.0, 10.0, 30.0)
    sim.reset(np.random.default_rng(0), EgoState(c.p_cross_ego_m - 50.0, 15.0, 0.0), [car])
    ego = SMEgo(SMEgoConfig(), 30.0, sim.dt_s)
    slots = car_slots(sim)
    min_gap_to_virtual, min_gap = np.inf, np.inf
    while sim.outcome is Outcome.RUNNING:
        sim.step(ego.control(control_input(sim, slots), 2).jerk_mps3)  # follow car 1 (slot 0)
        virtual_rear = c.p_cross_ego_m - car.dist_to_cross_m - CAR_LENGTH_M
        if car.in_network:
            min_gap_to_virtual = min(min_gap_to_virtual, virtual_rear - sim.ego.state.position_m)
            ego_d = c.p_cross_ego_m - sim.ego.state.position_m
            min_gap = min(min_gap, crossing_gap_m(ego_d, car.dist_to_cross_m))
    assert sim.outcome is Outcome.SUCCESS
    assert min_gap_to_virtual > 1.0  # kept its distance to the mapped car
    assert min_gap > 1.0  # and so never came close to it at the crossing
    assert sim.track.entered_s[0] > car.left_s  # entered only after car 1 had left


@pytest.mark.parametrize(
    "ego, action", [("mpc", "take_way"), ("sm", "give_way"), ("mpc", "random")]
)
def test_batch_simulator_drives_controllers(tmp_path, ego, action):
    cfg = SimulateConfig(scenario="double", episodes=4, seed=2, ego_policy=ego, action=action)
    counts = simulate(cfg, tmp_path / "o", show_progress=False)
    ep = pd.read_csv(tmp_path / "o" / "episodes.csv")
    assert counts == {o: int((ep["outcome"] == o).sum()) for o in counts} and len(ep) == 4
    assert (ep["controller"] == ego).all() and (ep["n_decisions"] > 0).all()
    seqs = ep["action_sequence"].astype(str)  # one letter per decision ("1111" reads as a number)
    assert (seqs.str.len() == ep["n_decisions"]).all()
    # actions: each action's count over the decisions, in ACTION_NAMES order, zeros left out
    for seq, actions in zip(seqs, ep["actions"], strict=True):
        n = {name: seq.count(letter) for name, letter in zip(ACTION_NAMES, "TG1234", strict=True)}
        assert actions == ";".join(f"{name}:{c}" for name, c in n.items() if c)
    assert ep["switches"].tolist() == [sum(a != b for a, b in pairwise(s)) for s in seqs]
    if action == "random":  # uniform over the allowed actions: follows too, and switches
        assert set("".join(seqs)) > {"T", "G"} and (ep["switches"] > 0).all()
    else:  # take way and give way are never masked: every decision is the fixed action
        assert (ep["actions"] == action + ":" + ep["n_decisions"].astype(str)).all()
        assert (ep["switches"] == 0).all()
    if ego == "mpc":
        assert (ep["solve_ms_median"] > 0).all() and (ep["mpc_fallbacks"] == 0).all()
    else:
        assert ep["solve_ms_median"].isna().all()
