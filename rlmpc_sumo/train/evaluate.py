"""Evaluate a checkpoint: greedy episodes on a fixed seed set -> episodes.csv, trips.csv and a
summary with 95% confidence intervals (Wilson) for success, collision, timeout rate and CTR."""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig, read_checkpoint
from rlmpc_sumo.config import changed_leaves, from_dict, to_dict
from rlmpc_sumo.env.intersection_env import EnvConfig, validate_config
from rlmpc_sumo.env.observation import n_features
from rlmpc_sumo.errors import CheckpointError, ConfigError, announce
from rlmpc_sumo.presets import dqn_config, env_config
from rlmpc_sumo.record.records import EPISODE_COLUMNS, TRIP_COLUMNS, CsvAppender
from rlmpc_sumo.record.scalars import ScalarLog, episode_scalars, require_tensorboard
from rlmpc_sumo.rollout.diagnostics import evaluation_diagnostics
from rlmpc_sumo.rollout.episodes import DECISION_COLUMNS, episode_seed
from rlmpc_sumo.rollout.simulate import with_output_dir
from rlmpc_sumo.rollout.uncertainty import DECISION_ROW_COLUMNS
from rlmpc_sumo.rollout.workers import Job, WorkerPool
from rlmpc_sumo.rundir import check_run_dir, prepare_run_dir, strict_json, write_run_info
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.scenario.ood_sets import TEST_SETS, apply_test_set
from rlmpc_sumo.train.metrics import CTR_MEANING, outcome_summary
from rlmpc_sumo.train.trainer import TrainConfig


@dataclass
class EvaluateConfig:
    """An evaluation (`rlmpc-sumo evaluate`): its greedy episodes, and the env and learner
    settings it acts with: the checkpoint's (`checkpoint_evaluation`) with the command's
    overrides (`--scenario`, `--set env.KEY=...`, `--set dqn.switch_margin=...`)."""

    episodes: int = 300  # greedy episodes
    seed: int = 2019  # evaluation seed set (2019: the training runs' evaluations)
    workers: int = 0  # rollout processes; 0: the checkpoint's run's (TrainConfig.n_workers)
    tensorboard: bool = False  # also write TensorBoard scalars into the output folder
    decisions: bool = False  # also write decisions.csv: per decision each action's Q and spread
    test_set: str = "in_distribution"  # a named change of the env (scenario/ood_sets.py)
    env: EnvConfig = field(default_factory=env_config)  # the checkpoint's, as a rule
    dqn: DQNConfig = field(default_factory=dqn_config)  # the checkpoint's (switch_margin)


def checkpoint_evaluation(checkpoint: Path) -> EvaluateConfig:
    """The EvaluateConfig of a checkpoint: its training env and learner with its safety layer."""
    env, dqn = deployed(load_policy(Path(checkpoint))[1])
    return EvaluateConfig(env=env, dqn=dqn)


def deployed(train_cfg: TrainConfig) -> tuple[EnvConfig, DQNConfig]:
    """The env and learner a trained agent is scored with: its training ones with its safety
    layer (TrainConfig.safety, env/safety.py) on top; the mask only for the MPC ego (the SM
    ego has no MPC problem to check), a mask it was trained with kept."""
    env, dqn, safety = train_cfg.env, train_cfg.dqn, train_cfg.safety
    if safety.infeasible_mask and env.controller == "mpc":
        env = replace(env, infeasible_mask=True, infeasible_fallback=safety.infeasible_fallback)
    if safety.gate_threshold > 0:
        dqn = replace(dqn, gate_threshold=safety.gate_threshold)
    return env, dqn


def load_policy(checkpoint: Path) -> tuple[DQNAgent, TrainConfig]:
    agent, extra = DQNAgent.from_checkpoint(checkpoint)
    if "train_config" not in extra:
        raise CheckpointError(
            f"checkpoint {checkpoint}: no training configuration inside; "
            "was it written by `rlmpc-sumo train`?"
        )
    return agent, from_dict(TrainConfig, extra["train_config"], f"{checkpoint} train_config")


def evaluate(
    checkpoint: Path,
    out: Path,
    scenario: str | None = None,
    episodes: int = 300,
    seed: int = 2019,
    workers: int = 0,
    controller: str | None = None,
    show_progress: bool = True,
    chunk: int = 20,
    switch_margin: float | None = None,
    infeasible_mask: bool | None = None,
    infeasible_fallback: str | None = None,
    env: EnvConfig | None = None,
    dqn: DQNConfig | None = None,
    tensorboard: bool = False,
    decisions: bool = False,
    test_set: str = "in_distribution",
) -> dict:
    """Run `episodes` greedy episodes (episode i has seed episode_seed(seed, i)); `env` and
    `dqn` replace the checkpoint's configs (default: `deployed`, its training ones with its
    safety layer), and over them a
    `switch_margin` replaces the acting hysteresis (DQNConfig.switch_margin), an
    `infeasible_mask` / `infeasible_fallback` the env's (EnvConfig); turning the mask off also
    turns the checkpoint's fallback back to "all". `tensorboard`: also TensorBoard scalars in
    `out` (`evaluation_scalars`); `decisions`: also decisions.csv (rollout/uncertainty.py);
    `test_set`: the env changed as that named test set says (scenario/ood_sets.py)."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    if workers < 0:
        raise ConfigError(f"--workers must be >= 0, got {workers}")
    check_run_dir(out)  # before the notes below: an --out refused is the one message
    if Path(checkpoint).is_absolute() and Path(checkpoint).is_relative_to(Path.cwd()):
        checkpoint = Path(checkpoint).relative_to(Path.cwd())  # the records name no machine folder
    agent, train_cfg = load_policy(Path(checkpoint))
    if agent.n_updates == 0:  # what `train` said of its run: the scores are not a policy's
        announce(
            f"{checkpoint} holds an untrained network: its run made no learner update in its "
            f"{trained_episodes(checkpoint) or 0:,} training episodes (learning starts once the "
            f"replay holds {train_cfg.dqn.learning_starts:,} transitions, dqn.learning_starts); "
            "these are the scores of its initial random weights"
        )
    scored_env, scored_dqn = deployed(train_cfg)
    env_cfg, dqn_cfg = evaluation_configs(
        train_cfg,
        scenario,
        controller,
        switch_margin,
        infeasible_mask,
        infeasible_fallback,
        apply_test_set(env or scored_env, test_set),
        dqn or scored_dqn,
    )
    validate_config(env_cfg)
    load_scenarios(env_cfg.scenario)
    env_cfg = replace(env_cfg, sumo=with_output_dir(env_cfg.sumo, out))
    if tensorboard:
        require_tensorboard()
    out = prepare_run_dir(out)
    write_run_info(
        out,
        {
            "checkpoint": str(checkpoint),
            "episodes": episodes,
            "switch_margin": dqn_cfg.switch_margin,
            "test_set": test_set,
            "dqn": to_dict(dqn_cfg),
            "env": to_dict(env_cfg),
        },
        seed,
    )
    ep_csv = CsvAppender(out / "episodes.csv", EPISODE_COLUMNS + DECISION_COLUMNS)
    trip_csv = CsvAppender(out / "trips.csv", TRIP_COLUMNS)
    decision_csv = CsvAppender(out / "decisions.csv", DECISION_ROW_COLUMNS) if decisions else None
    n_workers = workers if workers > 0 else train_cfg.n_workers()
    rows, results = [], []
    with (
        ScalarLog(out if tensorboard else None) as scalars,
        WorkerPool(n_workers, env_cfg, dqn_cfg, train_cfg.net) as pool,
        tqdm(total=episodes, unit="ep", desc="evaluating", disable=not show_progress) as bar,
    ):
        weights = agent.get_weights()
        for start in range(0, episodes, chunk):
            jobs = [  # the Q-values for the diagnostics only where they are logged
                Job(
                    i,
                    episode_seed(seed, i),
                    0.0,
                    "dqn_greedy",
                    seed,
                    diagnose=tensorboard,
                    record_decisions=decisions,
                )
                for i in range(start, min(start + chunk, episodes))
            ]
            for r in pool.run(weights, jobs):
                ep_csv.append([r.episode_row])
                trip_csv.append(r.trip_rows)
                if decision_csv is not None:
                    decision_csv.append(r.decision_rows)
                row = r.episode_row
                rows.append(row)
                scalars.add(r.index, episode_scalars(row["reward"], row["n_decisions"], r.outcome))
                if tensorboard:
                    results.append(r)
            bar.update(len(jobs))
        summary = evaluation_summary(rows, checkpoint, env_cfg, dqn_cfg, seed, test_set)
        if scalars.enabled:
            scalars.add(summary["trained_episodes"] or 0, evaluation_scalars(summary, results))
    (out / "summary.json").write_text(strict_json(summary, indent=2) + "\n")  # NaN: null
    return summary


def evaluation_summary(
    rows: list[dict], checkpoint, env_cfg, dqn_cfg, seed: int, test_set: str
) -> dict:
    """summary.json: the outcome rates with their intervals, how often the uncertainty gate
    fired (per decision, and episodes with a firing), and what was evaluated."""
    frame = pd.DataFrame(rows)
    summary = outcome_summary(frame["outcome"])
    switches = frame["switches"]
    n_decisions = int(frame["n_decisions"].sum())
    summary.update(
        {
            "checkpoint": str(checkpoint),
            "trained_episodes": trained_episodes(checkpoint),
            "scenario": env_cfg.scenario,
            "controller": env_cfg.controller,
            "seed": seed,
            "test_set": test_set,
            "switch_margin": dqn_cfg.switch_margin,
            "infeasible_mask": env_cfg.infeasible_mask,
            "infeasible_fallback": env_cfg.infeasible_fallback,
            "switches_median": float(np.median(switches)),
            "switches_mean": float(np.mean(switches)),
            "gate_threshold": dqn_cfg.gate_threshold,
            "gate_measure": dqn_cfg.gate_measure,
            "n_decisions": n_decisions,
            "gate_fired_decisions": int(frame["gate_fired"].sum()),
            "gate_fire_rate": float(frame["gate_fired"].sum() / max(n_decisions, 1)),
            "gate_fired_episodes": float((frame["gate_fired"] > 0).mean()),
            "q_std_mean": float(frame["q_std_mean"].mean()),
        }
    )
    return summary


def evaluation_scalars(summary: dict, results: list) -> dict[str, float]:
    """The evaluation's rates and learning diagnostics (rollout/diagnostics.py; the hindsight
    ones need the fixed-action episodes only a training run has), tagged as a training run's
    evaluations are, logged at the checkpoint's training episodes."""
    rates = ("success_rate", "collision_rate", "timeout_rate", "ctr")
    values = {f"eval/{k}": summary[k] for k in rates}
    values["eval/mean_reward"] = float(np.mean([r.episode_row["reward"] for r in results]))
    diagnostics = evaluation_diagnostics(results, None)
    return values | {f"eval/{k}": v for k, v in diagnostics.items()}


def evaluation_configs(
    train_cfg: TrainConfig,
    scenario: str | None,
    controller: str | None,
    switch_margin: float | None,
    infeasible_mask: bool | None,
    infeasible_fallback: str | None,
    env: EnvConfig,
    dqn: DQNConfig,
    doing: str = "evaluating",
) -> tuple[EnvConfig, DQNConfig]:
    """`env` and `dqn` (the checkpoint's, or given) with evaluate's keyword overrides; says
    each setting that differs from training ("note: `doing` with ..."; replay's too)."""
    dqn_cfg = dqn
    if switch_margin is not None:
        dqn_cfg = replace(dqn_cfg, switch_margin=switch_margin)
    env_cfg = replace(
        env,
        scenario=scenario or env.scenario,
        controller=controller or env.controller,
    )
    if infeasible_mask is not None:
        env_cfg = replace(env_cfg, infeasible_mask=infeasible_mask)
    if infeasible_fallback is not None or infeasible_mask is False:
        env_cfg = replace(env_cfg, infeasible_fallback=infeasible_fallback or "all")
    elif not env_cfg.infeasible_mask and env_cfg.infeasible_fallback != "all":
        # the mask turned off: the fallback it came with (trained with, or its safety layer's)
        if env_cfg.infeasible_fallback in (
            train_cfg.env.infeasible_fallback,
            train_cfg.safety.infeasible_fallback,
        ):
            env_cfg = replace(env_cfg, infeasible_fallback="all")
    width = n_features(env_cfg.observation)
    if width != train_cfg.net.n_features:
        raise ConfigError(
            f"the checkpoint's network reads {train_cfg.net.n_features} features per car and "
            f"env.observation gives {width}: run it with the observation it was trained on"
        )
    then = {"env": to_dict(train_cfg.env), "dqn": to_dict(train_cfg.dqn)}
    now = {"env": to_dict(env_cfg), "dqn": to_dict(dqn_cfg)}
    for key, old, new in changed_leaves(then, now):
        if key.startswith("env.sumo.output"):  # what SUMO writes, not how the episodes run
            continue
        what = _ANNOUNCED.get(key, key)
        announce(f"{doing} with {what} {new}; the checkpoint was trained with {old}")
    return env_cfg, dqn_cfg


# the settings announced by name (the others by their dotted key)
_ANNOUNCED = {
    "env.scenario": "scenario",
    "env.controller": "controller",
    "dqn.switch_margin": "switch margin",
    "env.infeasible_mask": "infeasible mask",
    "env.infeasible_fallback": "fallback",
}


def trained_episodes(checkpoint: Path) -> int | None:
    """Training episodes behind a checkpoint (None if it does not say)."""
    return read_checkpoint(Path(checkpoint))["extra"].get("next_episode")


def format_summary(s: dict) -> str:
    lines = [
        f"{s['n_episodes']} greedy episode{'s' * (s['n_episodes'] != 1)}, scenario "
        f"{s['scenario']}, controller "
        f"{s['controller']}",
        f"{'metric':16s} {'value':>7s}   95% CI",
    ]
    for key, label in [
        ("success_rate", "success rate"),
        ("collision_rate", "collision rate"),
        ("timeout_rate", "timeout rate"),
        ("ctr", "CTR"),
    ]:
        if s[key] is None or s[key] != s[key]:  # nan (null in summary.json): CTR needs at
            # least one episode that failed
            lines.append(f"{label:16s} {'n/a':>7s}   (no episode collided or timed out)")
            continue
        lines.append(f"{label:16s} {s[key]:7.3f}   [{s[key + '_lo']:.3f}, {s[key + '_hi']:.3f}]")
    lines.append(f"  ({CTR_MEANING})")
    lines.append(f"{'switches':16s} median {s['switches_median']:g}, mean {s['switches_mean']:.2f}")
    if s.get("test_set", "in_distribution") != "in_distribution":  # older summaries lack it
        lines.insert(1, f"test set {s['test_set']}: {TEST_SETS[s['test_set']].description}")
    if s.get("gate_threshold", 0) > 0:
        lines.append(
            f"{'uncertainty gate':16s} {s['gate_measure']} > {s['gate_threshold']:g}: fired on "
            f"{s['gate_fired_decisions']} of {s['n_decisions']} decisions "
            f"({100 * s['gate_fire_rate']:.2f} %), in {100 * s['gate_fired_episodes']:.1f} % "
            "of the episodes"
        )
    return "\n".join(lines)
