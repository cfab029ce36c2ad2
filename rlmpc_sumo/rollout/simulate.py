"""Headless batch simulation with a scripted (or fixed-policy) ego -> episodes.csv, trips.csv.

Episode k of a batch with seed S draws everything from np.random.default_rng([S, k]), so any
episode can be replayed alone and the same seed gives byte-identical CSVs.
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rlmpc_sumo.control.constraints import ConstraintConfig
from rlmpc_sumo.control.mpc import MPCConfig
from rlmpc_sumo.control.scripted import SCRIPTED_PROFILES, ScriptedConfig, ScriptedEgo
from rlmpc_sumo.env.chosen import (
    chosen_constraints,
    chosen_episode,
    chosen_mpc,
    chosen_prediction,
    chosen_traffic,
)
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import ConfigError, announce
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.record.records import (
    EPISODE_COLUMNS,
    TRIP_COLUMNS,
    CsvAppender,
    episode_row,
    trip_rows,
)
from rlmpc_sumo.rollout.episodes import (
    DECISION_COLUMNS,
    FixedPolicy,
    episode_rng,
    episode_seed,
    run_episode,
)
from rlmpc_sumo.rundir import prepare_run_dir, write_run_info
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.sim.cosim import CoSimulation, EpisodeConfig, Outcome
from rlmpc_sumo.sim.sumo_session import SumoConfig, check_outputs, episode_output_name
from rlmpc_sumo.sim.traffic import TrafficConfig


@dataclass
class SimulateConfig:
    """A batch of scripted-ego episodes, or of the MPC or SM ego under a fixed action."""

    scenario: str = "single"  # scenario name, family ("double") or path to a .toml spec
    episodes: int = 100  # number of episodes
    seed: int = 1  # batch seed; episode k uses default_rng([seed, k])
    ego_policy: str = "constant_speed"  # constant_speed|constant_accel|stop (scripted), mpc|sm
    action: str = "random"  # for mpc|sm: an action name (take_way, give_way, follow_1..4) or
    # "random" (uniform over the allowed actions at every decision)
    decision_steps: int = 6  # for mpc|sm: SUMO steps per decision
    sumo: SumoConfig = field(default_factory=SumoConfig)  # SUMO options
    # background cars, spawning and ending: the default preset's env, as `train` runs it
    traffic: TrafficConfig = field(default_factory=chosen_traffic)
    episode: EpisodeConfig = field(default_factory=chosen_episode)
    scripted: ScriptedConfig = field(default_factory=ScriptedConfig)  # scripted profiles
    # for mpc: the MPC and its position bounds, as `train` runs them by default
    mpc: MPCConfig = field(default_factory=chosen_mpc)
    constraints: ConstraintConfig = field(default_factory=chosen_constraints)
    # for mpc: the crossing cars' prediction its bounds come from (default: the preset's)
    prediction: PredictionConfig = field(default_factory=chosen_prediction)


def run_scripted_episode(sim: CoSimulation, scenarios, cfg: SimulateConfig, episode: int):
    """Run one scripted episode; returns (episodes row, trips rows)."""
    rng = episode_rng(cfg.seed, episode)
    spec, geometry = scenarios[int(rng.integers(len(scenarios)))]
    sim.reset(rng, geometry=geometry, output_name=episode_output_name(episode))
    c0 = geometry.crossings[0]
    ego = ScriptedEgo(
        cfg.ego_policy,
        cfg.scripted,
        sim.dt_s,
        geometry.ego_speed_limit_mps(cfg.episode.network_speed_limit),
        c0.p_cross_ego_m - c0.delta_ego_m,
    )
    while sim.step(ego.jerk(sim.ego.state)) is Outcome.RUNNING:
        pass
    row = episode_row(sim, episode, spec.name, cfg.seed, cfg.ego_policy, spec.d_cross_m)
    return row, trip_rows(sim, episode)


def simulation_env(cfg: SimulateConfig) -> EnvConfig:
    """The env the MPC or SM ego of a batch drives in."""
    return EnvConfig(
        scenario=cfg.scenario,
        controller=cfg.ego_policy,
        decision_steps=cfg.decision_steps,
        sumo=cfg.sumo,
        traffic=cfg.traffic,
        episode=cfg.episode,
        mpc=cfg.mpc,
        constraints=cfg.constraints,
        prediction=cfg.prediction,
    )


def simulate_controller(cfg: SimulateConfig, out: Path, show_progress: bool) -> dict[str, int]:
    """The batch with the MPC or SM ego under a fixed or random action policy."""
    env_cfg = simulation_env(cfg)
    return run_action_batch(env_cfg, cfg.action, cfg.episodes, cfg.seed, out, cfg, show_progress)


def run_action_batch(
    env_cfg, action: str, episodes: int, seed: int, out: Path, info, show_progress: bool = True
) -> dict[str, int]:
    """`episodes` episodes of the env under one fixed action (or random) into `out`; episode k
    has seed episode_seed(seed, k), as in a DQN evaluation. `info` is written as config.json."""
    FixedPolicy(action, np.random.default_rng(0))  # validate before starting anything
    env = IntersectionEnv(env_cfg)
    counts = {o.value: 0 for o in Outcome if o is not Outcome.RUNNING}
    decisions = substituted = 0
    try:
        out = prepare_run_dir(out)
        write_run_info(out, info, seed)
        episodes_csv = CsvAppender(out / "episodes.csv", EPISODE_COLUMNS + DECISION_COLUMNS)
        trips_csv = CsvAppender(out / "trips.csv", TRIP_COLUMNS)
        name = f"{env_cfg.controller}:{action}"
        bar = tqdm(range(episodes), desc="episodes", unit="ep", disable=not show_progress)
        for k in bar:
            policy = FixedPolicy(action, episode_rng(seed, k))
            r = run_episode(env, policy, k, episode_seed(seed, k), name, seed)
            episodes_csv.append([r.episode_row])
            trips_csv.append(r.trip_rows)
            counts[r.outcome] += 1
            decisions += r.episode_row["n_decisions"]
            substituted += policy.gave_way_when_masked
            bar.set_postfix(counts, refresh=False)
    finally:
        env.close()
    if substituted:
        announce(
            f"{action}: masked at {substituted} of {decisions} decisions (the followed car was "
            f"absent{', or the problem infeasible' if env_cfg.infeasible_mask else ''}); "
            "the ego gave way there (action_sequence in episodes.csv shows it)"
        )
    return counts


def with_output_dir(sumo: SumoConfig, out: Path) -> SumoConfig:
    """`sumo` with its output files (if any) in OUT/sumo, one set per episode."""
    return replace(sumo, output_dir=str(Path(out) / "sumo")) if sumo.outputs else sumo


def simulate(cfg: SimulateConfig, out: Path, show_progress: bool = True) -> dict[str, int]:
    """Run the batch into `out`; returns outcome counts. Rows are on disk after each episode."""
    if cfg.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {cfg.episodes}")
    check_outputs(cfg.sumo.outputs)
    cfg = replace(cfg, sumo=with_output_dir(cfg.sumo, out))
    if cfg.ego_policy in ("mpc", "sm"):
        return simulate_controller(cfg, out, show_progress)
    if cfg.action != "random":
        raise ConfigError(
            f"--action {cfg.action} needs --ego mpc or --ego sm; the scripted profile "
            f"{cfg.ego_policy!r} drives without decisions (drop --action, or pick a controller)"
        )
    if cfg.ego_policy not in SCRIPTED_PROFILES:
        raise ConfigError(
            f"unknown ego policy {cfg.ego_policy!r}; choose from "
            f"{', '.join(SCRIPTED_PROFILES)}, mpc, sm"
        )
    scenarios = load_scenarios(cfg.scenario)
    out = prepare_run_dir(out)
    write_run_info(out, cfg, cfg.seed)
    episodes_csv = CsvAppender(out / "episodes.csv", EPISODE_COLUMNS)
    trips_csv = CsvAppender(out / "trips.csv", TRIP_COLUMNS)
    counts = {o.value: 0 for o in Outcome if o is not Outcome.RUNNING}
    sim = CoSimulation(scenarios[0][1], cfg.sumo, cfg.traffic, cfg.episode)
    try:
        bar = tqdm(range(cfg.episodes), desc="episodes", unit="ep", disable=not show_progress)
        for k in bar:
            row, trips = run_scripted_episode(sim, scenarios, cfg, k)
            episodes_csv.append([row])
            trips_csv.append(trips)
            counts[row["outcome"]] += 1
            bar.set_postfix(counts, refresh=False)
    finally:
        sim.close()
    return counts
