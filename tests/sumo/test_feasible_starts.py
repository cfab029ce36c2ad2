"""Feasible starts in the default env: every ego can stop before its first conflict zone with the
MPC's braking, every background car before its stop line, no start is above its road's limit;
draws that were feasible already are unchanged; own networks take the network's speed limit."""

import math
from dataclasses import replace
from pathlib import Path

import pytest
from envs import env_before_issue_46

from rlmpc_sumo.config import with_overrides
from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.presets import env_config

ROOT = Path(__file__).resolve().parents[2]
TJUNCTION = str(ROOT / "sumo_scenarios/examples/tjunction_left.toml")
RESETS = 120


def _starts(cfg, seeds):
    """(ego state, [(car, speed)], geometry) after each reset of an env of `cfg`."""
    out = []
    with IntersectionEnv(cfg) as env:
        for seed in seeds:
            env.reset(seed=seed)
            cars = [(c, c.speed_mps) for c in env.sim.cars]
            out.append((env.sim.ego.state, cars, env.sim.geometry))
    return out


def _ego_room(state, geometry, margin_m):
    first = geometry.crossings[0]
    return first.p_cross_ego_m - first.ego_enter_m - margin_m - state.position_m


def _car_room(car, cfg):
    return car.stop_line_m - cfg.stop_margin_m - car.position_m


def _violations(starts, cfg):
    """Starts above the road's limit or from which no stop within the limits is possible:
    (ego, cars) counts."""
    ego = cars = 0
    for state, spawned, geometry in starts:
        need = shortest_stop(state.speed_mps, 0.0, 10.0, -5.0)[0]
        ego += need > _ego_room(state, geometry, cfg.episode.start_margin_m) + 1e-9 or (
            state.speed_mps > geometry.ego_speed_limit_mps(True) + 1e-12
        )
        for car, v in spawned:
            room = max(0.0, _car_room(car, cfg.traffic))
            stoppable = math.sqrt(2 * cfg.traffic.spawn_brake_mps2 * room)
            cars += v > stoppable + 1e-9 or v > car.crossing.speed_limit_mps + 1e-12
    return ego, cars


@pytest.mark.parametrize("scenario", ["single", "double", TJUNCTION])
def test_every_default_start_is_stoppable_and_the_paper_draws_are_not(scenario):
    cfg = replace(env_config(), scenario=scenario, controller="sm")
    off = with_overrides(
        cfg, {"episode": {"feasible_start": False}, "traffic": {"feasible_start": False}}
    )
    seeds = range(RESETS)
    on, paper = _starts(cfg, seeds), _starts(off, seeds)
    assert _violations(on, cfg) == (0, 0)
    ego_bad, car_bad = _violations(paper, cfg)
    assert ego_bad >= RESETS // 10 and car_bad >= RESETS // 10  # the rule matters here
    if on[0][2].ego_speed_limit_mps(True) < 30.0:
        return  # own networks: every speed is mapped under the limit (a lower quantile range)
    unchanged = 0
    for (s_on, c_on, geometry), (s_off, c_off, _) in zip(on, paper, strict=True):
        if _violations([(s_off, c_off, geometry)], cfg) == (0, 0):
            # the same random numbers: a draw that was feasible is the same start
            assert s_on == s_off
            assert [(c.veh_id, c.position_m, v) for c, v in c_on] == [
                (c.veh_id, c.position_m, v) for c, v in c_off
            ]
            unchanged += 1
    assert unchanged >= RESETS // 5


def test_an_own_network_takes_the_networks_speed_limit_unless_the_spec_sets_one(
    tmp_path, rlmpc_main
):
    cfg = replace(env_config(), scenario=TJUNCTION)
    with IntersectionEnv(cfg) as env:
        env.reset(seed=0)
        assert env.controller.mpc.v_ref_mps == pytest.approx(13.89)
        speeds = []
        for seed in range(20):
            env.reset(seed=seed)
            speeds.append(env.sim.ego.state.speed_mps)
        assert max(speeds) <= 13.89 and min(speeds) >= 0.0
    legacy = with_overrides(cfg, {"episode": {"network_speed_limit": False}})
    with IntersectionEnv(legacy) as env:
        env.reset(seed=0)
        assert env.controller.mpc.v_ref_mps == 30.0  # as the committed T-junction runs drove
    spec = (
        Path(TJUNCTION)
        .read_text()
        .replace('route = ["S_J", "J_W"]', 'route = ["S_J", "J_W"]\nspeed_limit_mps = 11.0')
    )
    (tmp_path / "tj.toml").write_text(spec.replace('name = "tjunction_left"', 'name = "tj"'))
    net = Path(TJUNCTION).parent / "tjunction_left.net.xml"
    (tmp_path / "tjunction_left.net.xml").write_bytes(net.read_bytes())
    made = rlmpc_main("scenarios", "generate", tmp_path / "tj.toml")
    assert made.returncode == 0, made.stderr
    with IntersectionEnv(replace(cfg, scenario=str(tmp_path / "tj.toml"))) as env:
        env.reset(seed=0)
        assert env.controller.mpc.v_ref_mps == 11.0
        assert env.sim.ego.state.speed_mps <= 11.0


def _early_give_way_collisions(cfg, seeds) -> int:
    """Episodes in which the MPC holding give way from the first step collides within 2 s."""
    early = 0
    with IntersectionEnv(cfg) as env:
        for seed in seeds:
            env.reset(seed=seed)
            done = False
            while not done:
                _, _, term, trunc, info = env.step(1)  # give way
                done = term or trunc
            early += info["outcome"] == "collision" and env.sim.time_s <= 2.0
    return early


def test_give_way_always_never_collides_early_with_feasible_starts():
    """Also with the spawn range read from the crossing (the default env before issue 46, where
    'give way' collided within 2 s in about a quarter of the episodes)."""
    old_env = env_before_issue_46(scenario="single")
    seeds = range(2000, 2010)
    assert _early_give_way_collisions(old_env, seeds) >= 1
    feasible = {"feasible_start": True}
    only_the_rule = with_overrides(  # the old env's distances and cars, with feasible starts
        old_env,
        {"episode": feasible, "traffic": feasible | {"sm": {"brake_envelope_mps2": 2.5}}},
    )
    assert _early_give_way_collisions(only_the_rule, seeds) == 0
    assert _early_give_way_collisions(replace(env_config(), scenario="single"), seeds) == 0


def test_an_own_networks_episode_succeeds_30_m_past_the_last_junction():
    cfg = replace(env_config(), scenario=TJUNCTION, controller="sm")
    with IntersectionEnv(cfg) as env:
        env.reset(seed=3)
        sim = env.sim
        junction_end = max(c.junction_end_ego_m for c in sim.geometry.crossings)
        assert sim.goal_m == pytest.approx(junction_end + 30.0)
        assert sim.goal_m < sim.geometry.ego_route_length_m - 100.0  # the exit edge is 143 m
        for seed in range(3, 40):  # the first episode "take way" gets through
            env.reset(seed=seed)
            done = False
            while not done:
                _, _, term, trunc, info = env.step(0)
                done = term or trunc
            if info["outcome"] == "success":
                break
        front = sim.ego.state.position_m
        assert sim.goal_m <= front < sim.goal_m + sim.ego.state.speed_mps * sim.dt_s + 1e-9
    legacy = with_overrides(cfg, {"episode": {"goal_after_junction_m": math.inf}})
    with IntersectionEnv(legacy) as env:
        env.reset(seed=3)
        assert env.sim.goal_m == env.sim.geometry.ego_route_length_m - 0.1
    with IntersectionEnv(replace(env_config(), scenario="single", controller="sm")) as env:
        env.reset(seed=3)  # generated roads: the route's end, 30 m past the crossing point
        assert env.sim.goal_m == env.sim.geometry.ego_route_length_m - 0.1
