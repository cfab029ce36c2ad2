"""Merges (issue 46 item 4, docs/design.md "Merges"): a traffic route that joins the ego's is
measured (merge point, zone entry, offset), the MPC gives way behind or takes way ahead of a
merge car with the gap, background cars follow the merged ego and cars of other routes on
shared lanes, and the example networks run through simulate, train and evaluate."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from test_own_network import T_NET, write_spec

from rlmpc_sumo.control.constraints import GIVE_WAY, TAKE_WAY
from rlmpc_sumo.control.ego_controllers import MPCEgo
from rlmpc_sumo.env.chosen import chosen_constraints, chosen_episode, chosen_mpc
from rlmpc_sumo.env.intersection_env import control_input
from rlmpc_sumo.env.observation import car_slots
from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.scenario.own_network import prepare_own_network
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, resolve_spec
from rlmpc_sumo.sim.collision import box_gap_m
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.vehicle.kinematics import EgoState

EXAMPLES = SCENARIO_DIR / "examples"
MERGES = ("tjunction_right", "ramp_merge")
# the default preset's constraints with the car's constant-velocity prediction: the car drives
# at constant speed, so the ego's bound is its true rear minus the gap and the gap is exact
EXACT = replace(chosen_constraints(), creep_speed_mps=0.0)


def _geometry(name):
    return load_scenario(str(EXAMPLES / f"{name}.toml"))[1]


@pytest.mark.parametrize(
    ("name", "points", "entries"),
    [
        ("tjunction_right", (142.8 + 9.03, 142.8 + 14.4), (4.4289, 5.0549)),
        ("ramp_merge", (146.49 + 13.12, 288.90 + 13.12), (8.4866, 8.5945)),
    ],
)
def test_merge_point_zone_entry_and_offset_are_measured(name, points, entries):
    geo = _geometry(name)
    (c,) = geo.crossings
    assert c.kind == "merge"
    # the merge point: the first shared lane's start (the lanes before it, plus the internal one)
    assert (c.p_cross_ego_m, c.p_cross_own_m) == pytest.approx(points, abs=1e-6)
    assert c.offset_m == pytest.approx(points[1] - points[0], abs=1e-6)
    assert (c.ego_enter_m, c.own_enter_m) == pytest.approx(entries, abs=1e-4)
    assert (c.ego_clear_m, c.own_clear_m) == (CAR_LENGTH_M, CAR_LENGTH_M)
    # the entry is where the bodies first touch: 1 cm before it the ego's body is clear of
    # every pose of the other route, 1 cm after it it overlaps one
    poses = c.path.box(np.arange(c.p_cross_own_m - 40, c.p_cross_own_m + 10, 0.02))
    for at, touches in ((-c.ego_enter_m - 0.01, False), (-c.ego_enter_m + 0.01, True)):
        ego_box = geo.ego_path.box(c.p_cross_ego_m + at)
        assert bool(min(box_gap_m(ego_box, p) for p in poses) < 0) is touches
    # on the shared lanes one position maps onto the other route's, to the same point
    s = c.p_cross_ego_m + 25.0
    assert np.allclose(geo.ego_path.xy(s), c.path.xy(s + c.offset_m), atol=1e-6)


def _mpc_merge(geo, action, car, ego_state):
    """Drive the MPC ego under `action` against one car; (outcome, [(bumper gap [m], car speed
    [m/s])] on every step with the ego on the shared lane behind the car, the same ahead of
    it, min box gap [m]). Gaps along the route: the car's front mapped by the offset."""
    episode = replace(chosen_episode(), goal_after_junction_m=100.0)  # time to close up
    sim = CoSimulation(geo, episode_cfg=episode)
    ego = MPCEgo(chosen_mpc(), EXACT, geo.ego_speed_limit_mps(True))
    c = geo.crossings[0]
    behind, ahead = [], []
    try:
        sim.reset(np.random.default_rng(0), ego_state=ego_state, cars=[car])
        while True:
            out = ego.control(control_input(sim, car_slots(sim)), action)
            if sim.step(out.jerk_mps3) is not Outcome.RUNNING:
                break
            e, k = sim.ego.state.position_m, sim.cars[0]
            if e >= c.p_cross_ego_m:  # the ego on the shared lane
                car_front = k.position_m - c.offset_m
                if car_front > e:
                    behind.append((car_front - CAR_LENGTH_M - e, k.speed_mps))
                else:
                    ahead.append((e - CAR_LENGTH_M - car_front, k.speed_mps))
        return sim.outcome, behind, ahead, sim.track.min_gap_m
    finally:
        sim.close()


@pytest.mark.parametrize("name", MERGES)
def test_forced_merge_give_way_ends_behind_the_car_with_the_gap_take_way_ahead(name):
    geo = _geometry(name)
    c = geo.crossings[0]
    cfg = EXACT
    start = EgoState(c.p_cross_ego_m - 30.0, 10.0, 0.0)

    def car():  # a take-way car: constant speed, it never yields
        return BackgroundCar("car0", c, Intention.TAKE_WAY, c.p_cross_own_m - 70, 10, 10, 70)

    outcome, behind, ahead, min_gap = _mpc_merge(geo, GIVE_WAY, car(), start)
    assert outcome is Outcome.SUCCESS and min_gap > 0 and behind and not ahead
    need = [cfg.merge_standstill_gap_m + cfg.merge_time_gap_s * v for _, v in behind]
    assert min(g - n for (g, _), n in zip(behind, need, strict=True)) > -0.05
    assert min(g - n for (g, _), n in zip(behind, need, strict=True)) < 4.0  # it closes up
    outcome, behind, ahead, min_gap = _mpc_merge(geo, TAKE_WAY, car(), start)
    assert outcome is Outcome.SUCCESS and min_gap > 0 and ahead and not behind
    assert min(g for g, _ in ahead) > cfg.merge_standstill_gap_m


@pytest.mark.parametrize("name", MERGES)
def test_a_car_behind_the_merged_ego_follows_it_without_a_rear_end(name):
    geo = _geometry(name)
    c = geo.crossings[0]
    sim = CoSimulation(geo, episode_cfg=chosen_episode())
    cars = [  # faster than the ego, of each intention: all follow it once it is ahead
        BackgroundCar(f"car{k}", c, i, c.p_cross_own_m - 40 - 25 * k, 14, 14, 40 + 25 * k)
        for k, i in enumerate(Intention)
    ]
    gaps = []
    try:
        sim.reset(np.random.default_rng(0), EgoState(c.p_cross_ego_m + 2, 6.0, 0.0), cars)
        while sim.step(0.0) is Outcome.RUNNING:
            first = sim.cars[0]
            gaps.append(sim.ego.state.position_m + c.offset_m - CAR_LENGTH_M - first.position_m)
        assert sim.outcome is Outcome.SUCCESS and sim.track.min_gap_m > 2.0
        assert min(gaps) > 2.0 and sim.cars[0].speed_mps < 9.0  # slowed from 14 m/s behind it
    finally:
        sim.close()


def test_two_traffic_routes_sharing_a_lane_follow_each_other(tmp_path):
    """Ego up the minor road turning left; from the east one route turns left into the minor
    road (crossing the ego), one drives straight on (merging with it): both share lane E_J_0."""
    path = write_spec(tmp_path, T_NET, ["S_J", "J_W"], [["E_J", "J_S"], ["E_J", "J_W"]])
    geo = prepare_own_network(resolve_spec(str(path)), tmp_path / "own")
    kinds = {c.route_edges: c.kind for c in geo.crossings}
    assert kinds == {("E_J", "J_S"): "crossing", ("E_J", "J_W"): "merge"}
    (share,) = geo.lane_shares
    assert share.starts_m == (0.0, 0.0) and share.length_m == pytest.approx(142.8)
    slow, fast = sorted(geo.crossings, key=lambda c: c.kind)  # crossing, merge
    sim = CoSimulation(geo, episode_cfg=chosen_episode())
    cars = [  # a slow car ahead on one route, a fast one behind it on the other
        BackgroundCar("car0", slow, Intention.TAKE_WAY, 60.0, 5.0, 5.0, 0.0),
        BackgroundCar("car1", fast, Intention.TAKE_WAY, 20.0, 15.0, 15.0, 0.0),
    ]
    gaps = []
    try:
        sim.reset(np.random.default_rng(0), EgoState(5.0, 0.0, 0.0), cars)
        for _ in range(200):
            sim.step(0.0)
            gaps.append(cars[0].position_m - CAR_LENGTH_M - cars[1].position_m)
    finally:
        sim.close()
    assert min(gaps) > 5.0 and cars[1].speed_mps < 7.0  # from 15 m/s down to about the 5 ahead


def test_spawns_keep_their_gap_across_routes_sharing_a_lane(tmp_path):
    path = write_spec(tmp_path, T_NET, ["S_J", "J_W"], [["E_J", "J_S"], ["E_J", "J_W"]])
    geo = prepare_own_network(resolve_spec(str(path)), tmp_path / "own")
    from rlmpc_sumo.env.chosen import chosen_traffic
    from rlmpc_sumo.sim.traffic import spawn_traffic

    cfg = chosen_traffic()
    closest = np.inf
    for seed in range(200):
        cars = spawn_traffic(np.random.default_rng(seed), geo.crossings, cfg, 200, geo.lane_shares)
        pos = sorted(c.position_m for c in cars)  # both routes start on E_J: one coordinate
        closest = min([closest, *np.diff(pos)])
    assert closest >= CAR_LENGTH_M + cfg.spawn_extra_gap_m - 1e-9


@pytest.mark.parametrize("name", MERGES)
def test_each_merge_example_simulates_trains_and_evaluates(tmp_path, name, rlmpc_main):
    spec = EXAMPLES / f"{name}.toml"
    sim = rlmpc_main(
        "simulate", "--scenario", spec, "--ego", "mpc", "--action", "random",
        "--episodes", 6, "--out", tmp_path / "sim",
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    ep = pd.read_csv(tmp_path / "sim" / "episodes.csv")
    assert len(ep) == 6 and set(ep["outcome"]) <= {"success", "collision", "timeout"}
    assert (ep.loc[ep.outcome != "collision", "min_gap_m"] > 0).all()
    train = rlmpc_main(
        "train", "--scenario", spec, "--episodes", 4, "--eval-every", 4, "--eval-episodes", 2,
        "--workers", 1, "--out", tmp_path / "run",
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    done = rlmpc_main("evaluate", "--checkpoint", tmp_path / "run" / "checkpoints" / "final.pt",
                      "--episodes", 3, "--out", tmp_path / "eval")  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert len(pd.read_csv(tmp_path / "eval" / "episodes.csv")) == 3


def test_the_merge_examples_regenerate_unchanged(tmp_path, rlmpc_main):
    for name in MERGES:
        done = rlmpc_main("scenarios", "generate", EXAMPLES / f"{name}.toml", "--out", tmp_path)
        assert done.returncode == 0, done.stderr
        assert "a merge (zone from" in done.stdout
        for committed in sorted((EXAMPLES / name).iterdir()):
            assert (tmp_path / name / committed.name).read_bytes() == committed.read_bytes()
