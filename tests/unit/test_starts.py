"""Feasible starts (sim/starts.py): the speed caps are the exact stopping limits, and a drawn
speed is mapped under a road's limit by its quantile; committed configs keep their env."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from rlmpc_sumo.config import from_dict, load_toml, to_dict, with_overrides
from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.env.intersection_env import EnvConfig, validate_config
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.sim.starts import car_stoppable_speed, ego_stoppable_speed, within_limit
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig, sm_command

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("distance_m", [0.5, 5.0, 20.0, 44.0, 89.0, 150.0])
def test_the_ego_cap_is_the_speed_whose_shortest_stop_is_the_distance(distance_m):
    v = ego_stoppable_speed(distance_m, -5.0, 10.0)
    assert shortest_stop(v, 0.0, 10.0, -5.0)[0] == pytest.approx(distance_m, abs=1e-9)
    assert shortest_stop(v + 1e-6, 0.0, 10.0, -5.0)[0] > distance_m
    assert ego_stoppable_speed(-1.0, -5.0, 10.0) == 0.0


def test_the_ego_cap_at_the_protocol_distances():
    """44 m (the nearest protocol start: 45 m before the crossing point, 1 m before the zone)
    is stoppable from 19.63 m/s only, by hand: a 0.5 s jerk ramp covers 0.5 v - 0.21 m, then
    ((v - 1.25)^2 - 2.5^2) / 10 m at 5 m/s^2 and 1.25 m on the viability line; the paper's
    draws reach 30 m/s there."""
    assert ego_stoppable_speed(44.0, -5.0, 10.0) == pytest.approx(19.6266, abs=1e-4)
    assert ego_stoppable_speed(89.0, -5.0, 10.0) == pytest.approx(28.5130, abs=1e-4)


def _sm_stops(v0: float, distance_m: float, cfg: SlidingModeConfig, dt_s=0.033) -> bool:
    """Does a give-way car's SM law (stop target at distance_m) stop within 0.5 m past it?"""
    p, v = 0.0, v0
    while v > 0.0:
        v = max(0.0, v + sm_command(cfg, p, v, v0, distance_m, 0.0) * dt_s)
        p += v * dt_s
        if p > distance_m + 0.5:
            return False
    return True


@pytest.mark.parametrize("distance_m", [5.0, 20.0, 45.0, 80.0, 120.0])
def test_a_capped_car_stops_with_the_braking_envelope_and_not_always_without(distance_m):
    v = car_stoppable_speed(distance_m, 5.0)
    assert v == pytest.approx(np.sqrt(10.0 * distance_m))
    assert _sm_stops(v, distance_m, SlidingModeConfig(brake_envelope_mps2=2.5))
    if v > 23.0:  # the paper's law overshoots from above about 22 m/s at any distance
        assert not _sm_stops(v, distance_m, SlidingModeConfig())


def test_within_limit_maps_the_quantile_and_keeps_speeds_under_a_high_limit():
    assert within_limit(17.0, (10.0, 30.0), 30.0) == 17.0  # generated roads: no change
    assert within_limit(20.0, (10.0, 30.0), 13.89) == pytest.approx(10.0 + 0.5 * 3.89)
    assert within_limit(30.0, (10.0, 30.0), 13.89) == pytest.approx(13.89)
    assert within_limit(10.0, (10.0, 30.0), 8.0) == 8.0  # the whole range above the limit


def test_feasible_starts_must_stop_as_the_mpc_and_the_sm_law_can():
    cfg = env_config()
    validate_config(cfg)
    bad = with_overrides(cfg, {"episode": {"start_a_min_mps2": -8.0}})
    with pytest.raises(ConfigError, match="must equal the MPC's a_min_mps2"):
        validate_config(bad)
    no_envelope = with_overrides(cfg, {"traffic": {"sm": {"brake_envelope_mps2": 0.0}}})
    with pytest.raises(ConfigError, match="needs traffic.sm.brake_envelope_mps2 > 0"):
        validate_config(no_envelope)
    validate_config(with_overrides(cfg, {"controller": "sm", "episode": {"start_j_max_mps3": 5}}))


def test_the_default_env_is_protocol_v3s_distances_with_feasible_starts_and_paper_is_literal():
    ep, tr = env_config().episode, env_config().traffic
    assert (ep.spawn_measured_from, tr.spawn_measured_from) == ("crossing", "crossing")
    assert ep.ego_spawn_distance_m == tr.spawn_distance_m == (45.0, 90.0)  # v3's, from the point
    assert ep.feasible_start and tr.feasible_start and ep.network_speed_limit
    paper = env_config("paper")
    assert paper.episode == EnvConfig().episode and paper.traffic == EnvConfig().traffic
    assert not paper.episode.feasible_start and paper.traffic.sm.brake_envelope_mps2 == 0.0


def _committed_runs():
    """(results folder, its config TOML) for every committed run whose COMMAND.md names one."""
    for command in sorted((ROOT / "results").glob("*/COMMAND.md")):
        named = re.search(r"--config (results/configs/\w+\.toml)", command.read_text())
        if named and (command.parent / "config.json").is_file():
            yield command.parent, ROOT / named[1]


def test_every_committed_config_still_resolves_to_the_env_and_learner_its_results_ran():
    """A default-preset change must not leak into a committed run's config (its results would
    no longer regenerate from it): each TOML on today's default preset gives the env, learner,
    network and safety layer its results' config.json recorded."""
    from rlmpc_sumo.experiment.protocol import ReproduceConfig
    from rlmpc_sumo.train.trainer import train_config

    runs = list(_committed_runs())
    assert len(runs) >= 8
    for folder, toml in runs:
        saved = from_dict(ReproduceConfig, json.loads((folder / "config.json").read_text()))
        now = with_overrides(ReproduceConfig(train=train_config()), load_toml(toml), str(toml))
        for part in ("env", "dqn", "net", "safety"):
            assert to_dict(getattr(now.train, part)) == to_dict(getattr(saved.train, part)), (
                f"{toml.name} no longer gives {folder.name}'s {part}"
            )
