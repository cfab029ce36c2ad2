"""The gymnasium environment: API conformance, reproducibility, masking, reward bounds."""

import gymnasium as gym
import numpy as np
import pytest
from envs import env_before_issue_46
from gymnasium.utils.env_checker import check_env

from rlmpc_sumo.env import ENV_ID, EnvConfig, IntersectionEnv
from rlmpc_sumo.env.observation import INTENTIONS, ObservationConfig, conflict_gaps
from rlmpc_sumo.env.reward import RewardConfig
from rlmpc_sumo.errors import ConfigError, ControllerError, SimulationError
from rlmpc_sumo.sim.cosim import EpisodeConfig
from rlmpc_sumo.sim.traffic import TrafficConfig


@pytest.fixture
def env_factory():
    envs = []

    def make(**kw):
        env = IntersectionEnv(EnvConfig(**kw))
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def rollout(env, seed, actions_rng_seed=0, max_decisions=400):
    rng = np.random.default_rng(actions_rng_seed)
    obs, info = env.reset(seed=seed)
    traj, total = [obs.copy()], 0.0
    for _ in range(max_decisions):
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(action)
        traj.append(obs.copy())
        total += reward
        if terminated or truncated:
            break
    return np.stack(traj), total, info, terminated, truncated


@pytest.mark.parametrize("controller", ["sm", "mpc"])
def test_passes_gymnasium_check_env(env_factory, controller):
    check_env(env_factory(scenario="single", controller=controller), skip_render_check=True)


def test_registered_id():
    env = gym.make(ENV_ID, scenario="single", controller="sm")
    try:
        obs, _ = env.reset(seed=1)
        assert obs.shape == (4, 12)  # the default preset's features, as train trains on
    finally:
        env.close()


@pytest.mark.parametrize("controller", ["sm", "mpc"])
def test_same_seed_same_actions_same_trajectory(env_factory, controller):
    env = env_factory(scenario="double", controller=controller)
    a, ra, ia, *_ = rollout(env, seed=5)
    b, rb, ib, *_ = rollout(env, seed=5)
    c, *_ = rollout(env, seed=6)
    assert np.array_equal(a, b) and ra == rb and ia["outcome"] == ib["outcome"]
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_observation_bounds_and_absent_slots(env_factory):
    env = env_factory(scenario="double", controller="sm")
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        assert obs.dtype == np.float32 and obs.min() >= -1 and obs.max() <= 1
        n = len(env.sim.cars)
        assert np.all(obs[n:, 4:] == -1.0)  # absent slots: the car part is -1 (paper)
        ego, first = env.sim.ego.state, env.sim.geometry.crossings[0]  # none passed at reset
        expected = [(first.p_cross_ego_m - ego.position_m) / 100.0, ego.speed_mps / 30.0]
        expected += [ego.accel_mps2 / 5.0, first.delta_ego_m / 100.0]
        assert np.allclose(obs[n:, :4], np.clip(expected, -1, 1), atol=1e-6)  # the ego part
        assert np.all(obs[:, 1] == obs[0, 1])  # the ego's speed in every slot
        assert list(info["action_mask"]) == [True, True] + [j < n for j in range(4)]


def test_time_to_cross_features_are_d_over_v(env_factory):
    env = env_factory(
        scenario="single", controller="sm", observation=ObservationConfig(time_to_cross=True)
    )
    assert env.observation_space.shape == (4, 10)
    obs, _ = env.reset(seed=3)
    ego, car = env.sim.ego.state, env.sim.cars[0]
    c = car.crossing
    assert obs[0, 8] == pytest.approx((c.p_cross_ego_m - ego.position_m) / ego.speed_mps / 10.0)
    assert obs[0, 9] == pytest.approx(min(car.dist_to_cross_m / car.speed_mps / 10.0, 1.0))
    assert np.all(obs[len(env.sim.cars) :, 9] == -1.0)  # empty slots: car part -1


def test_conflict_gaps_are_the_two_order_margins():
    # ego 20 m before the point at 10 m/s: in the area (front within [-1, 5] m) from 1.9 s to
    # 2.5 s; car 30 m before at 10 m/s: from 2.9 s to 3.5 s
    ego_first, car_first = conflict_gaps(20.0, 10.0, 30.0, 10.0)
    assert ego_first == pytest.approx(2.9 - 2.5) and car_first == pytest.approx(1.9 - 3.5)
    a, b = conflict_gaps(20.0, 10.0, 20.0, 10.0)  # the same arrival: they meet
    assert a < 0 and b < 0
    assert conflict_gaps(-6.0, 10.0, 2.0, 5.0) == (np.inf, np.inf)  # the ego has cleared it


def test_optional_features_sit_in_their_columns(env_factory):
    obs_cfg = ObservationConfig(time_to_cross=True, conflict_gaps=True)
    env = env_factory(scenario="single", controller="sm", observation=obs_cfg)
    assert env.observation_space.shape == (4, 12)
    obs, _ = env.reset(seed=3)
    ego, car = env.sim.ego.state, env.sim.cars[0]
    p_e = car.crossing.p_cross_ego_m - ego.position_m
    gaps = conflict_gaps(p_e, ego.speed_mps, car.dist_to_cross_m, car.speed_mps)
    assert obs[0, 10:12] == pytest.approx(np.clip(np.divide(gaps, 10.0), -1, 1))
    assert np.all(obs[len(env.sim.cars) :, 10:12] == 1.0)  # no car, no conflict


def test_revealed_intentions_are_one_hot_after_the_other_features(env_factory):
    obs_cfg = ObservationConfig(time_to_cross=True, reveal_intentions=True)
    env = env_factory(scenario="single", controller="sm", observation=obs_cfg)
    assert env.observation_space.shape == (4, 13)
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        for j, car in enumerate(env.sim.cars[:4]):
            hot = [i is car.intention for i in INTENTIONS]
            assert obs[j, 10:13].tolist() == [float(h) for h in hot], (seed, j)
        assert np.all(obs[len(env.sim.cars) :, 10:13] == -1.0)  # empty slots


def test_previous_action_is_one_hot_and_a_switch_costs_exactly_the_switch_cost(env_factory):
    obs_cfg = ObservationConfig(previous_action=True)
    plain = env_factory(scenario="single", controller="sm", observation=obs_cfg)
    costly = env_factory(
        scenario="single",
        controller="sm",
        observation=obs_cfg,
        reward=RewardConfig(switch_cost=0.05),
    )
    assert plain.observation_space.shape == (4, 14)
    actions = [1, 1, 0, 0, 1, 0]  # give way, give way, take way, ...: 3 switches
    for env in (plain, costly):
        obs, _ = env.reset(seed=4)
        assert np.all(obs[:, 8:14] == 0.0)  # nothing executed yet
    rewards = {id(plain): [], id(costly): []}
    for a in actions:
        for env in (plain, costly):
            obs, r, terminated, truncated, _ = env.step(a)
            assert not (terminated or truncated)
            rewards[id(env)].append(r)
            assert np.all(obs[:, 8 + a] == 1.0) and obs[:, 8:14].sum() == 4.0  # one-hot per slot
    diff = np.subtract(rewards[id(plain)], rewards[id(costly)])
    assert diff == pytest.approx([0.0, 0.0, 0.05, 0.0, 0.05, 0.05])
    with pytest.raises(ConfigError, match="switch_cost"):
        RewardConfig(switch_cost=-0.1)


def test_reward_total_stays_in_bounds_and_terminal_flags(env_factory):
    env = env_factory(scenario="double", controller="mpc")
    seen = set()
    for seed in range(25):
        _, total, info, terminated, truncated = rollout(env, seed, actions_rng_seed=seed)
        assert -2.0 <= total <= 1.0
        seen.add(info["outcome"])
        assert terminated and not truncated  # every outcome terminates (paper)
    assert {"success", "collision"} <= seen


@pytest.mark.parametrize("timeout_terminal", [True, False])
def test_sm_give_way_forever_stops_before_the_crossing_and_times_out(env_factory, timeout_terminal):
    env = env_factory(scenario="single", controller="sm", timeout_terminal=timeout_terminal)
    crossing = env.sim.geometry.crossings[0] if env.sim.geometry.crossings else None
    for seed in range(60):  # an episode in which the ego can still stop before the crossing
        env.reset(seed=seed)
        ego = env.sim.ego.state
        crossing = env.sim.geometry.crossings[0]
        room = crossing.p_cross_ego_m - crossing.delta_ego_m - ego.position_m
        if ego.speed_mps**2 / (2 * 4.0) < room - 5 and all(
            c.crossing.index == 0 for c in env.sim.cars
        ):
            break
    total, max_front = 0.0, -np.inf
    while True:
        _, r, term, trunc, info = env.step(1)
        total += r
        max_front = max(max_front, env.sim.ego.state.position_m)
        if term or trunc:
            break
    if info["outcome"] == "collision":  # a take-way car may still hit the waiting ego? never:
        pytest.fail("a stopped ego before the crossing cannot be hit")
    assert info["outcome"] == "timeout"
    assert (term, trunc) == (timeout_terminal, not timeout_terminal)  # terminal: the paper
    assert total == pytest.approx(0.5)  # the SM agent gets no shaping
    assert max_front <= crossing.p_cross_ego_m - crossing.delta_ego_m
    assert env.sim.ego.state.speed_mps == 0.0


def test_bad_actions_are_clear_errors(env_factory):
    env = env_factory(scenario="single", controller="sm", invalid_action="raise")
    env.reset(seed=3)
    n = len(env.sim.cars)
    with pytest.raises(ControllerError, match="out of range"):
        env.step(6)
    with pytest.raises(ControllerError, match="integer"):
        env.step(1.5)
    if n < 4:
        with pytest.raises(ControllerError, match="empty"):
            env.step(2 + n)


def test_step_outside_an_episode_is_a_clear_error(env_factory):
    env = env_factory(scenario="single", controller="sm")
    with pytest.raises(SimulationError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    while True:
        _, _, term, trunc, _ = env.step(0)
        if term or trunc:
            break
    with pytest.raises(SimulationError, match="has ended"):
        env.step(0)


def test_bad_config_is_a_clear_error():
    with pytest.raises(ConfigError, match="unknown controller"):
        IntersectionEnv(EnvConfig(controller="pid"))
    with pytest.raises(ConfigError, match="decision_steps"):
        IntersectionEnv(EnvConfig(decision_steps=0))


def test_info_carries_mpc_feedback(env_factory):
    env = env_factory(scenario="single", controller="mpc")
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert set(info) >= {"outcome", "p_crash", "p_comf", "solve_time_s", "action_mask"}
    assert 0.0 <= info["p_comf"] <= 1.0 and info["p_crash"] in (0.0, 1.0)
    assert info["solve_time_s"] > 0.0


def test_spawn_measured_from_the_route_start_reads_p0_as_a_frenet_position(env_factory):
    # paper: p0 in [10, 55] m as a position along the route; the approach roads are 100 m
    env = env_factory(
        scenario="double",
        controller="sm",
        episode=EpisodeConfig(spawn_measured_from="route_start"),
        traffic=TrafficConfig(spawn_measured_from="route_start"),
    )
    ego_d, car_d = [], []
    for seed in range(40):
        env.reset(seed=seed)
        ego_d.append(env.sim.ego_spawn[1])
        car_d += [c.spawn_distance_m for c in env.sim.cars]
        for c in env.sim.cars:  # the car's front sits p0 along its own route
            assert c.position_m == pytest.approx(c.crossing.p_cross_own_m - c.spawn_distance_m)
    for d in (ego_d, car_d):
        assert 45.0 <= min(d) and max(d) <= 90.0 and max(d) - min(d) > 25.0


@pytest.mark.parametrize(
    "episode, traffic, message",
    [
        ({"spawn_measured_from": "origin"}, {}, "must be one of crossing, route_start"),
        ({"ego_spawn_distance_m": (10.0, 99.0)}, {}, "ego spawn range 10.0-99.0 m"),
        ({}, {"spawn_distance_m": (0.0, 30.0)}, "background car spawn range 0.0-30.0 m"),
        ({"spawn_measured_from": "route_start", "ego_spawn_distance_m": (2.0, 55.0)}, {}, "98"),
    ],
)
def test_spawn_ranges_off_the_road_are_clear_errors(episode, traffic, message):
    with pytest.raises(ConfigError, match=message):
        IntersectionEnv(
            EnvConfig(episode=EpisodeConfig(**episode), traffic=TrafficConfig(**traffic))
        )


def _masked_episode(env, seed, prefer):
    """One episode acting on the first allowed action of `prefer` (else on `prefer[0]`, which the
    env executes all the same); (observations, rewards, masks, last info)."""
    obs, info = env.reset(seed=seed)
    trajectory, rewards, masks = [obs], [], [info["action_mask"].astype(bool)]
    while True:
        action = next((a for a in prefer if masks[-1][a]), prefer[0])
        obs, reward, terminated, truncated, info = env.step(action)
        trajectory.append(obs)
        rewards.append(reward)
        masks.append(info["action_mask"].astype(bool))
        if terminated or truncated:
            return np.stack(trajectory), rewards, np.stack(masks), info


def test_infeasible_mask_forbids_only_infeasible_actions_and_leaves_the_drive_alone():
    from dataclasses import replace

    from rlmpc_sumo.control.mpc import MPCController
    from rlmpc_sumo.env.intersection_env import control_input
    from rlmpc_sumo.env.observation import action_mask
    from rlmpc_sumo.train.trainer import chosen_env

    base = replace(chosen_env(), scenario="double", controller="mpc")
    with pytest.raises(ConfigError, match="MPC ego"):
        IntersectionEnv(replace(base, controller="sm", infeasible_mask=True))
    runs, forbidden = {}, 0
    for masked in (False, True):
        env = IntersectionEnv(replace(base, infeasible_mask=masked))
        try:  # always take way: the mask changes what is allowed, not what is driven
            runs[masked] = [_masked_episode(env, s, [0]) for s in range(3)]
            env.reset(seed=2)  # measured: 5 decisions with every action infeasible, 8 masked
            ego = env.controller
            probe = MPCController(ego.mpc.cfg, ego.mpc.v_ref_mps)
            all_before = 0
            for _ in range(60 if masked else 0):  # a forbidden action's problem has no plan
                state, allowed = env.sim.ego.state, action_mask(env.slots)
                forbid = allowed & ~env.action_masks().astype(bool)
                if env.stats.infeasible_all > all_before:  # all infeasible: all allowed again
                    assert not forbid.any()
                    forbid, all_before = allowed, env.stats.infeasible_all
                for a in np.flatnonzero(forbid):
                    lower, upper = ego.builder.bounds(
                        a, state.position_m, control_input(env.sim, env.slots).cars
                    )
                    probe.reset()
                    assert probe.solve(state.as_array(), lower, upper).p_crash == 1.0
                    forbidden += 1
                if any(env.step(0)[2:4]):
                    break
        finally:
            env.close()
    assert forbidden > 0 and all_before > 0
    changed = 0
    for (obs, rewards, plain_masks, _), (obs_m, rewards_m, masks, _) in zip(
        runs[False], runs[True], strict=True
    ):
        np.testing.assert_array_equal(obs, obs_m)
        assert rewards == rewards_m
        assert not (masks & ~plain_masks).any() and masks.any(axis=1).all()
        changed += int((masks != plain_masks).any(axis=1).sum())
    assert changed > 0  # the mask acted in these episodes


def test_infeasible_fallback_keeps_only_the_least_violation_action_when_all_are_infeasible():
    from dataclasses import replace

    from rlmpc_sumo.control.mpc import MPCController
    from rlmpc_sumo.env.intersection_env import control_input, validate_config
    from rlmpc_sumo.env.observation import action_mask
    from rlmpc_sumo.prediction import PredictionConfig
    from rlmpc_sumo.train.trainer import chosen_env

    # at constant velocity: the episode below was found so
    cv = PredictionConfig()
    base = replace(chosen_env(), scenario="double", infeasible_mask=True, prediction=cv)
    with pytest.raises(ConfigError, match="unknown infeasible_fallback 'least'"):
        validate_config(replace(base, infeasible_fallback="least"))
    with pytest.raises(ConfigError, match="needs infeasible_mask = true"):
        validate_config(replace(base, infeasible_mask=False, infeasible_fallback="least_violation"))
    env = IntersectionEnv(replace(base, infeasible_fallback="least_violation"))
    try:
        env.reset(seed=2)  # the episode of the test above: 5 decisions all infeasible
        probe = MPCController(env.controller.mpc.cfg, env.controller.mpc.v_ref_mps)
        fallbacks = 0
        for _ in range(60):
            state, allowed = env.sim.ego.state, action_mask(env.slots)
            mask = env.action_masks().astype(bool)
            violations = {}
            for a in np.flatnonzero(allowed):
                bounds = env.controller.builder.bounds(
                    a, state.position_m, control_input(env.sim, env.slots).cars
                )
                probe.reset()
                res = probe.solve(state.as_array(), *bounds)
                violations[a] = (res.p_crash, res.violation_m)
            if all(p_crash == 1.0 for p_crash, _ in violations.values()):
                least = min(violations, key=lambda a: violations[a][1])
                assert np.flatnonzero(mask).tolist() == [least]
                assert violations[least][1] > 0.0
                fallbacks += 1
            else:  # some action feasible: the mask is the plain infeasible mask
                assert all(violations[a][0] == 0.0 for a in np.flatnonzero(mask))
            if any(env.step(0)[2:4]):  # always take way (a masked action still drives)
                break
        assert fallbacks == env.stats.infeasible_all > 0
    finally:
        env.close()


def test_acting_on_the_infeasible_mask_avoids_collisions_of_always_take_way():

    outcomes = {}
    for masked in (False, True):
        env = IntersectionEnv(env_before_issue_46(scenario="single", infeasible_mask=masked))
        try:  # take way unless the mask forbids it, then give way
            runs = [_masked_episode(env, s, [0, 1]) for s in range(40)]
        finally:
            env.close()
        outcomes[masked] = [info["outcome"] for *_, info in runs]
    plain, masked = (np.array(outcomes[m]) == "collision" for m in (False, True))
    print(f"collisions: always take way {plain.sum()}, with the mask {masked.sum()} of 40")
    # measured: 13 and 8 of 40. Many take-way collisions are not foreseeable at decision time
    # (the car speeds up later), or give way is no longer feasible either by then
    assert plain.sum() >= 8 and masked.sum() <= plain.sum() - 3


def test_is_success_is_on_the_last_step_only_and_matches_the_outcome(env_factory):
    env = env_factory(scenario="double", controller="sm")
    ends = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        assert "is_success" not in info
        while True:
            action = int(rng.choice(np.flatnonzero(info["action_mask"])))
            obs, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
            assert "is_success" not in info  # SB3 reads it when an episode ends
        assert type(info["is_success"]) is bool
        ends.append((info["is_success"], info["outcome"]))
    assert all(ok == (outcome == "success") for ok, outcome in ends)
    assert {ok for ok, _ in ends} == {True, False}
