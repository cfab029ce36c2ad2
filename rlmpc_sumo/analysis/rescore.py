"""The committed agents re-scored with each prediction (no retraining; issue 48, item 4).

A reproduction folder's final MPC checkpoints behind the default safety layer (the infeasible
mask with the least-violation fallback) on its test episodes, once per prediction
(`PREDICTIONS`: constant velocity, today's; the intention model, raw and calibrated windows,
EnvConfig.prediction), beside the two rules with the same mask under each prediction: "take
way unless masked" and a random allowed action. Per scenario, agent and prediction: outcome
rates with two-level bootstrap intervals (seeds, then episodes), the share of decisions at
which every allowed action was infeasible, and the paired differences against constant
velocity (the same checkpoints, the same episodes).

    rlmpc-sumo analyze rescore --results results/protocol_v3 --out results/prediction_rescore

Resumable: an evaluation with its summary.json, a rule batch with all its episodes, is kept.
Writes rescore.md, rescore.csv and paired.csv into --out.
"""

import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.mask import reproduce_config, seed_of
from rlmpc_sumo.analysis.safety import MASK, RULES, agents
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.env.start_check import unstoppable_start
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import run_name
from rlmpc_sumo.experiment.statistics import (
    SAME_EPISODE_COLUMNS,
    bootstrap_rate,
    paired_difference,
)
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.rollout.episodes import episode_seed
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.train.evaluate import deployed, evaluate, load_policy

PREDICTIONS = {
    "constant_velocity": PredictionConfig(),
    "intention": PredictionConfig(model="intention"),
    "intention_calibrated": PredictionConfig(model="intention", calibrated=True),
}
BASE = "constant_velocity"  # what every prediction is paired against
AGENT = "MPC agent + mask"
BOOTSTRAP = 2000  # resamples per interval
HEADER = (
    "| agent | prediction | seeds | success % | collision % | timeout % | all-infeasible "
    "decisions | collision vs cv (pp) | success vs cv (pp) |"
)


@dataclass(frozen=True)
class Scored:
    """One agent (a checkpoint set or a rule) in one scenario under one prediction."""

    agent: str  # AGENT or a RULES key
    scenario: str
    prediction: str  # a PREDICTIONS key
    folders: tuple[Path, ...]  # one per training seed (a rule: one)


def plan(results: Path, out: Path, predictions: tuple[str, ...]) -> list[Scored]:
    """Every MPC agent set and rule, per scenario and prediction, with its folders in `out`."""
    mpc = [(s, seed) for c, s, seed in agents(results) if c == "mpc"]
    if not mpc:
        raise ConfigError(f"{results}: no MPC run with a final checkpoint to re-score")
    scored = []
    for scenario in sorted({s for s, _ in mpc}):
        for p in predictions:
            runs = [run_name("mpc", scenario, seed) for s, seed in mpc if s == scenario]
            folders = tuple(out / p / "agents" / r for r in runs)
            scored.append(Scored(AGENT, scenario, p, folders))
            for rule, action in RULES.items():
                folder = out / p / "rules" / f"mpc_{scenario}_{action}"
                scored.append(Scored(rule, scenario, p, (folder,)))
    return scored


def run(
    results: Path, s: Scored, episodes: int, workers: int, show_progress: bool, seed: int
) -> None:
    """Run what `s` is missing on seed set `seed` (an unfinished folder starts over)."""
    prediction = PREDICTIONS[s.prediction]
    for folder in s.folders:
        if s.agent == AGENT:
            if (folder / "summary.json").is_file():
                continue
            shutil.rmtree(folder, ignore_errors=True)
            checkpoint = results / "runs" / folder.name / "checkpoints" / "final.pt"
            env, dqn = deployed(load_policy(checkpoint)[1])  # its own safety layer, then
            env = replace(env, **MASK, prediction=prediction)  # the default one on top
            evaluate(
                checkpoint, folder, episodes=episodes, seed=seed, workers=workers,
                show_progress=show_progress, env=env, dqn=dqn,
            )  # fmt: skip
            continue
        path = folder / "episodes.csv"
        if path.is_file() and len(pd.read_csv(path)) == episodes:
            continue
        shutil.rmtree(folder, ignore_errors=True)
        env = replace(
            reproduce_config(results).train.env, scenario=s.scenario, controller="mpc", **MASK,
            prediction=prediction,
        )  # fmt: skip
        action = RULES[s.agent]
        info = {"env": to_dict(env), "action": action, "episodes": episodes}
        run_action_batch(env, action, episodes, seed, folder, info, show_progress)


def _episodes(s: Scored) -> list[pd.DataFrame]:
    return [
        pd.read_csv(f / "episodes.csv").set_index(list(SAME_EPISODE_COLUMNS)).sort_index()
        for f in s.folders
    ]


def _matrix(frames: list[pd.DataFrame], outcome: str, where: str) -> np.ndarray:
    """(episodes x seeds) 1 where an episode ended in `outcome`; the seeds' episodes must match."""
    table = pd.concat([f["outcome"].eq(outcome) for f in frames], axis=1)
    if table.isna().any().any() or any(not f.index.equals(frames[0].index) for f in frames):
        raise ConfigError(f"{where}: the evaluations are not the same episodes")
    return table.to_numpy(float)


def unstoppable_starts(results: Path, scenario: str, episodes: int, seed: int) -> dict[int, bool]:
    """{episode of seed set `seed`: its ego starts where it cannot stop} in the reproduction's
    env."""
    cfg = reproduce_config(results)
    env = IntersectionEnv(replace(cfg.train.env, scenario=scenario, controller="sm"))
    flags = {}
    try:
        for i in range(episodes):
            env.reset(seed=episode_seed(seed, i))
            flags[i] = unstoppable_start(env)[0]
    finally:
        env.close()
    return flags


def _row(s: Scored, frames: list[pd.DataFrame], unstoppable: dict[int, bool] | None) -> dict:
    row = {"scenario": s.scenario, "agent": s.agent, "prediction": s.prediction}
    row |= {"seeds": len(frames), "episodes": int(sum(len(f) for f in frames))}
    for outcome in ("success", "collision", "timeout"):
        m = _matrix(frames, outcome, str(s.folders[0]))
        rate, lo, hi = bootstrap_rate(list(m.T), BOOTSTRAP, np.random.default_rng(0))
        row |= {f"{outcome}_rate": rate, f"{outcome}_rate_lo": lo, f"{outcome}_rate_hi": hi}
        row[f"{outcome}s"] = int(m.sum())
    if unstoppable is not None:  # collisions no prediction could have saved
        lost = np.array([unstoppable[e] for e in frames[0].index.get_level_values("episode")])
        hit = _matrix(frames, "collision", str(s.folders[0]))
        row["collisions_unstoppable_start"] = int((hit * lost[:, None]).sum())
        row["all_infeasible_unstoppable_start"] = sum(
            int(f["infeasible_all"].to_numpy()[lost].sum()) for f in frames
        )
    decisions = sum(int(f["n_decisions"].sum()) for f in frames)
    all_infeasible = sum(int(f["infeasible_all"].sum()) for f in frames)
    row |= {"decisions": decisions, "all_infeasible": all_infeasible,
            "all_infeasible_share": all_infeasible / decisions}  # fmt: skip
    return row


def _interval(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """mean(a - b) with a 95 % interval; the episodes and the seeds resampled once for both
    (the same checkpoints on the same episodes)."""
    return paired_difference(a, b, BOOTSTRAP, np.random.default_rng(0), same_seeds=True)


def _paired(s: Scored, frames, base: Scored, base_frames) -> dict:
    row = {"scenario": s.scenario, "agent": s.agent, "prediction": s.prediction, "against": BASE}
    for outcome in ("collision", "success", "timeout"):
        a = _matrix(frames, outcome, str(s.folders[0]))
        b = _matrix(base_frames, outcome, str(base.folders[0]))
        if a.shape != b.shape or not frames[0].index.equals(base_frames[0].index):
            raise ConfigError(f"{s.folders[0]} and {base.folders[0]}: not the same episodes")
        d, lo, hi = _interval(a, b)
        row |= {f"{outcome}_diff": d, f"{outcome}_diff_lo": lo, f"{outcome}_diff_hi": hi}
    infeasible = sum(int(f["infeasible_all"].sum()) for f in frames)
    base_infeasible = sum(int(f["infeasible_all"].sum()) for f in base_frames)
    row["all_infeasible_ratio"] = infeasible / base_infeasible if base_infeasible else np.nan
    return row


def tables(
    scored: list[Scored], unstoppable: dict[str, dict[int, bool]] | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(rates per scenario, agent and prediction; paired differences against BASE);
    `unstoppable`: per scenario, `unstoppable_starts`."""
    frames = {s: _episodes(s) for s in scored}
    flags = unstoppable or {}
    rates = pd.DataFrame([_row(s, frames[s], flags.get(s.scenario)) for s in scored])
    bases = {(s.scenario, s.agent): s for s in scored if s.prediction == BASE}
    paired = []
    for s in scored:
        base = bases.get((s.scenario, s.agent))
        if s.prediction != BASE and base is not None:
            paired.append(_paired(s, frames[s], base, frames[base]))
    return rates, pd.DataFrame(paired)


def _pct(r, name: str) -> str:
    v, lo, hi = (100 * r[f"{name}{k}"] for k in ("", "_lo", "_hi"))
    return f"{v:+.1f} [{lo:+.1f}, {hi:+.1f}]" if "diff" in name else f"{v:.1f} [{lo:.1f}, {hi:.1f}]"


def markdown(
    rates: pd.DataFrame, paired: pd.DataFrame, episodes: int, seed_set: str = "test"
) -> str:
    """rescore.md: per scenario, each agent under each prediction, and what it changes."""
    lines = [
        "# The committed agents re-scored with each prediction (no retraining)", "",
        f"Final checkpoints with the infeasible mask and least-violation fallback, {episodes} "
        f"{seed_set} episodes per seed; % with two-level bootstrap 95 % intervals; paired: the "
        "same checkpoints on the same episodes, minus constant velocity. Collisions and decisions "
        "with every allowed action infeasible (count; of them in episodes that start where the "
        "ego cannot stop: no prediction saves those).", "",
    ]  # fmt: skip
    pairs = paired.set_index(["scenario", "agent", "prediction"]) if len(paired) else None
    for scenario, group in rates.groupby("scenario", sort=False):
        lines += [f"## {scenario}", ""]
        lines.append(HEADER)
        lines.append("|---" * 9 + "|")
        for _, r in group.iterrows():
            key = (scenario, r["agent"], r["prediction"])
            p = pairs.loc[key] if pairs is not None and key in pairs.index else None
            infeasible = f"{100 * r['all_infeasible_share']:.2f} % ({r['all_infeasible']}"
            if pd.notna(r.get("all_infeasible_unstoppable_start")):
                infeasible += f"; {int(r['all_infeasible_unstoppable_start'])} unstoppable"
            infeasible += ")"
            if p is not None and np.isfinite(p["all_infeasible_ratio"]):
                infeasible += f", {p['all_infeasible_ratio']:.2f}x"
            collisions = f"{_pct(r, 'collision_rate')} ({r['collisions']}"
            if "collisions_unstoppable_start" in r and pd.notna(r["collisions_unstoppable_start"]):
                collisions += f"; {int(r['collisions_unstoppable_start'])} unstoppable"
            lines.append(
                f"| {r['agent']} | {r['prediction']} | {r['seeds']} | {_pct(r, 'success_rate')} "
                f"| {collisions}) | {_pct(r, 'timeout_rate')} | {infeasible} | "
                + (f"{_pct(p, 'collision_diff')} | {_pct(p, 'success_diff')} |" if p is not None
                   else "- | - |")
            )  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def study(
    results: Path,
    out: Path,
    predictions: tuple[str, ...] = tuple(PREDICTIONS),
    episodes: int | None = None,
    workers: int = 1,
    show_progress: bool = True,
    seed_set: str = "test",
) -> tuple[str, dict[str, str]]:
    """Run what is missing into `out` on the reproduction's test (or validation) seed set,
    then the tables ({name: text} under `out`)."""
    unknown = [p for p in predictions if p not in PREDICTIONS]
    if unknown or BASE not in predictions:
        raise ConfigError(
            f"--predictions must include {BASE} and name only {', '.join(PREDICTIONS)}; "
            f"got {', '.join(predictions)}"
        )
    cfg = reproduce_config(results)
    n, seed = episodes or cfg.eval_episodes, seed_of(cfg, seed_set)
    scored = plan(results, out, predictions)
    for s in scored:
        run(results, s, n, workers, show_progress, seed)
    scenarios = {s.scenario for s in scored}
    unstoppable = {sc: unstoppable_starts(results, sc, n, seed) for sc in scenarios}
    rates, paired = tables(scored, unstoppable)
    text = markdown(rates, paired, n, seed_set)
    files = {
        "rescore.csv": rates.to_csv(index=False, float_format="%.5f"),
        "paired.csv": paired.to_csv(index=False, float_format="%.5f"),
        "rescore.md": text,
    }
    return text, files
