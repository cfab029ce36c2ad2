"""Background cars that see each other (issue 46): route-route conflict zones measured from the
lane geometry, the yield rule at them (sim/yielding.py, TrafficConfig.see_each_other) and the
count of background-background overlaps per episode (episodes.csv bg_overlaps)."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.presets import chosen_env
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.scenario.conflicts import measure_own_geometry
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, resolve_spec
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention, TrafficConfig
from rlmpc_sumo.vehicle.kinematics import EgoState

EXAMPLES = SCENARIO_DIR / "examples"


def own_geometry(name: str):
    spec = resolve_spec(str(EXAMPLES / f"{name}.toml"))
    folder = EXAMPLES / name
    return measure_own_geometry(spec, folder / f"{name}.net.xml", folder / f"{name}.sumocfg")


def test_the_t_junctions_route_conflict_is_measured_and_parallel_roads_have_none():
    (c,) = own_geometry("tjunction_left").route_conflicts
    # the main road's straight route 0 and the left turn from the east, route 1, cross once
    assert c.routes == (0, 1)
    assert c.points_m == pytest.approx((150.0, 151.069), abs=1e-3)
    assert c.zones_m[0] + c.zones_m[1] == pytest.approx(
        (148.242, 156.945, 148.031, 156.472), abs=1e-3
    )
    assert c.junction_starts_m == pytest.approx((142.8, 142.8), abs=1e-6)
    (f,) = own_geometry("fourway_2lane").route_conflicts  # the left turn against S->N only
    assert f.routes == (1, 2)
    assert own_geometry("skewed_60").route_conflicts == ()
    for name in ("single", "double_d8"):
        assert load_scenario(name)[1].route_conflicts == ()


def run_pair(cars, see: bool) -> tuple[CoSimulation, list[float]]:
    """The T-junction with the ego standing far back; returns the sim and car 0's speeds."""
    geo = own_geometry("tjunction_left")
    sim = CoSimulation(geo, traffic_cfg=TrafficConfig(see_each_other=see))
    speeds = []
    try:
        sim.reset(np.random.default_rng(0), ego_state=EgoState(20.0, 0.0, 0.0), cars=cars(geo))
        for _ in range(300):  # 10 s: both cars are through
            assert sim.step(0.0) is Outcome.RUNNING
            speeds.append(sim.cars[0].speed_mps)
        assert not any(c.in_network and c.position_m < 160 for c in sim.cars)  # both cleared
    finally:
        sim.close()
    return sim, speeds


def _car(geo, k, intention, before_zone_m, speed):
    """Car k on route k, `before_zone_m` before its zone of the route-route conflict."""
    (conflict,) = geo.route_conflicts
    crossing = geo.crossings[k]
    p = conflict.zones_m[conflict.side(k)][0] - before_zone_m
    return BackgroundCar(
        f"car{k}", crossing, intention, p, speed, speed, crossing.p_cross_own_m - p
    )


def meeting(geo):
    """Two take-way cars that reach the zone together: car 1 is 0.1 s earlier."""
    return [_car(geo, 0, Intention.TAKE_WAY, 20.0, 10.0), _car(geo, 1, Intention.TAKE_WAY, 19, 10)]


def committed(geo):
    """Car 1 gives way but can no longer stop before the zone; car 0 takes way and can."""
    return [_car(geo, 0, Intention.TAKE_WAY, 7.5, 8.0), _car(geo, 1, Intention.GIVE_WAY, 4, 10)]


@pytest.mark.parametrize("cars", [meeting, committed])
def test_two_cars_that_collide_at_a_route_conflict_do_not_when_they_see_each_other(cars):
    blind, _ = run_pair(cars, see=False)
    assert blind.bg_overlaps == 1 and blind.bg_overlap_episodes == 1  # the feature matters
    seeing, speeds = run_pair(cars, see=True)
    assert seeing.bg_overlaps == 0 and seeing.bg_overlap_episodes == 0
    assert min(speeds) < 0.5 * speeds[0]  # car 0 waited (first come; the committed car first)


def first_overlap(env_cfg, episodes: int) -> int | None:
    """The first of `episodes` episodes (fixed action ep % 6) with a bg-bg overlap, or None."""
    env = IntersectionEnv(env_cfg)
    try:
        for ep in range(episodes):
            _, info = env.reset(seed=ep)
            done = False
            while not done:
                _, _, term, trunc, info = env.step(ep % 6 if info["action_mask"][ep % 6] else 1)
                done = term or trunc
            if info["bg_overlaps"]:
                return ep
    finally:
        env.close()
    return None


@pytest.mark.parametrize("name", ["tjunction_left", "fourway_2lane"])
def test_sm_ego_episodes_have_no_bg_overlap_with_the_rule_and_some_without(tmp_path, name):
    env = replace(chosen_env(), scenario=str(EXAMPLES / f"{name}.toml"), controller="sm")
    blind = replace(env, traffic=replace(env.traffic, see_each_other=False))
    assert first_overlap(blind, 40) is not None  # cars of crossing routes meet in these
    seeing = replace(env, traffic=replace(env.traffic, see_each_other=True))
    run_action_batch(seeing, "random", 40, 1, tmp_path, seeing, show_progress=False)
    overlaps = pd.read_csv(tmp_path / "episodes.csv")["bg_overlaps"]
    assert len(overlaps) == 40 and overlaps.sum() == 0


def _trace(name: str, see: bool) -> list:
    """Every car's position and speed at every step of 6 SM-ego episodes."""
    env_cfg = replace(chosen_env(), scenario=name, controller="sm")
    env = IntersectionEnv(replace(env_cfg, traffic=replace(env_cfg.traffic, see_each_other=see)))
    trace = []
    try:
        for ep in range(6):
            _, info = env.reset(seed=ep)
            done = False
            while not done:
                _, _, term, trunc, info = env.step(ep % 6 if info["action_mask"][ep % 6] else 1)
                done = term or trunc
                trace.append(
                    [env.sim.ego.state.position_m]
                    + [x for c in env.sim.cars for x in (c.position_m, c.speed_mps)]
                )
            trace.append(info["outcome"])
    finally:
        env.close()
    return trace


@pytest.mark.parametrize("name", ["single", "double_d8"])
def test_generated_scenarios_run_the_same_episodes_with_the_field_on(name):
    assert _trace(name, True) == _trace(name, False)
