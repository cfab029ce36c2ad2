"""Trained agents among SUMO's own drivers, without retraining (issue 51, item 3).

A reproduction folder's final checkpoints (MPC with the default safety layer: the infeasible
mask, the least-violation fallback; SM as trained) and the two rules with the mask ("take way
unless masked", a random allowed action) on the test sets whose background cars SUMO drives
(`SETS`, scenario/ood_sets.py): the spawns of training, then SUMO's car following and junction
model. Each is paired with the same agent's in-distribution episodes of the safety study
(`analyze safety`, results/safety): the same episodes, the same spawns, scripted cars.

    rlmpc-sumo analyze sumo-drivers --results results/protocol_v3 --safety results/safety \
        --out results/sumo_drivers

Resumable: an evaluation with its summary.json, a rule batch with all its episodes, is kept.
Writes sumo_drivers.md and sumo_drivers.csv into --out.
"""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.mask import reproduce_config
from rlmpc_sumo.analysis.safety import (
    MASK,
    RULES,
    Evaluation,
    agents,
    rule_folder,
    run_rule_batch,
)
from rlmpc_sumo.analysis.safety import run_evaluation as run_agent
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import run_name
from rlmpc_sumo.experiment.statistics import bootstrap_rate, outcome_matrix, paired_difference
from rlmpc_sumo.scenario.ood_sets import TEST_SETS, apply_test_set

SETS = ("sumo_drivers", "sumo_impatient")
PAIR_ON = ["episode", "n_cars"]  # the spawns: the same in both (the intentions column differs)
OUTCOMES = ("success", "collision", "timeout")
BOOTSTRAP = 2000  # resamples per interval


@dataclass(frozen=True)
class Scored:
    """One agent (a checkpoint set or a rule) in one scenario on one test set."""

    agent: str  # "MPC + mask", "SM" or a RULES key
    scenario: str
    test_set: str  # a SETS name
    folders: tuple[Path, ...]  # one per training seed (a rule: one)
    baseline: tuple[Path, ...]  # the same agent's in-distribution folders (the safety study)


def agent_plan(results: Path, out: Path, episodes: int) -> list[Evaluation]:
    """Every final checkpoint on every set: MPC with the mask, SM as trained."""
    seed = reproduce_config(results).test_seed
    plan = []
    for controller, scenario, train_seed in agents(results):
        layer = "mask" if controller == "mpc" else "none"
        name = f"{run_name(controller, scenario, train_seed)}_{layer}"
        checkpoint = results / "runs" / run_name(controller, scenario, train_seed)
        for test_set in SETS:
            plan.append(
                Evaluation(
                    out / "test" / test_set / name, checkpoint / "checkpoints" / "final.pt",
                    controller, scenario, train_seed, layer, test_set, seed, episodes, 0.0,
                )
            )  # fmt: skip
    return plan


def scored(plan: list[Evaluation], out: Path, safety: Path) -> list[Scored]:
    """The agents pooled over seeds and the rules, each with its in-distribution folders."""
    rows = []
    for scenario in sorted({e.scenario for e in plan}):
        for test_set in SETS:
            for controller, agent in (("mpc", "MPC + mask"), ("sm", "SM")):
                mine = [e for e in plan if (e.controller, e.scenario, e.test_set)
                        == (controller, scenario, test_set)]  # fmt: skip
                if mine:
                    base = tuple(safety / "test" / "in_distribution" / e.folder.name for e in mine)
                    rows.append(
                        Scored(agent, scenario, test_set, tuple(e.folder for e in mine), base)
                    )
            for rule in RULES:
                folder = _rule_folder(out, scenario, test_set, rule)
                rows.append(
                    Scored(
                        rule, scenario, test_set, (folder,), (rule_folder(safety, scenario, rule),)
                    )
                )
    return rows


def _rule_folder(out: Path, scenario: str, test_set: str, rule: str) -> Path:
    return out / "rules" / test_set / f"mpc_{scenario}_{RULES[rule]}"


def run_rules(results: Path, out: Path, episodes: int, show_progress: bool) -> None:
    """The rules with the mask on each set's test episodes (resumable)."""
    cfg = reproduce_config(results)
    for scenario in sorted({s for c, s, _ in agents(results) if c == "mpc"}):
        for test_set in SETS:
            env = replace(cfg.train.env, scenario=scenario, controller="mpc", **MASK)
            env = apply_test_set(env, test_set)
            for rule, action in RULES.items():
                dest = _rule_folder(out, scenario, test_set, rule)
                run_rule_batch(
                    env, action, episodes, cfg.test_seed, dest, show_progress, test_set=test_set
                )


def score(s: Scored, episodes: int) -> dict:
    """Rates with two-level bootstrap intervals, and the paired differences (SUMO's drivers
    minus the scripted cars: the same agents, the same episodes)."""
    row = {"scenario": s.scenario, "test_set": s.test_set, "agent": s.agent,
           "seeds": len(s.folders)}  # fmt: skip
    for outcome in OUTCOMES:
        a = outcome_matrix(s.folders, outcome, PAIR_ON, episodes)
        b = outcome_matrix(s.baseline, outcome, PAIR_ON, episodes)
        if not a.index.equals(b.index):
            raise ConfigError(f"{s.folders[0]}: not the episodes of {s.baseline[0].parent}")
        per_seed = [a[c].to_numpy() for c in a.columns]
        rate, lo, hi = bootstrap_rate(per_seed, BOOTSTRAP, np.random.default_rng(0))
        diff = paired_difference(
            a.to_numpy(), b.to_numpy(), BOOTSTRAP, np.random.default_rng(0), same_seeds=True
        )
        row |= {f"{outcome}_rate": rate, f"{outcome}_lo": lo, f"{outcome}_hi": hi}
        row |= dict(zip((f"{outcome}_vs_scripted", f"{outcome}_vs_lo", f"{outcome}_vs_hi"),
                        diff, strict=True))  # fmt: skip
    return row


def markdown(table: pd.DataFrame, episodes: int) -> str:
    """sumo_drivers.md: per scenario and set, rates and the paired change from scripted."""
    lines = [
        "# Trained agents among SUMO's own drivers (no retraining)",
        "",
        f"{episodes} test episodes per seed (seed set 7: the first {episodes} of the safety "
        "study's in-distribution episodes, the same spawns); rates with two-level bootstrap "
        "95 % intervals; 'vs scripted': SUMO's drivers minus the scripted cars of the same "
        "episodes, in percentage points, paired.",
        "",
    ]
    for test_set in SETS:
        lines += [f"## {test_set}: {TEST_SETS[test_set].description}", ""]
        lines.append(
            "| scenario | agent | seeds | success % | collision % | timeout % | success vs "
            "scripted (pp) | collision vs scripted (pp) |"
        )
        lines.append("|---" * 8 + "|")
        for _, r in table[table["test_set"] == test_set].iterrows():
            lines.append(
                f"| {r.scenario} | {r.agent} | {r.seeds} | {_pct(r, 'success')} | "
                f"{_pct(r, 'collision')} | {_pct(r, 'timeout')} | {_pp(r, 'success')} | "
                f"{_pp(r, 'collision')} |"
            )
        lines.append("")
    return "\n".join(lines)


def _pct(r, name: str) -> str:
    return (
        f"{100 * r[f'{name}_rate']:.1f} [{100 * r[f'{name}_lo']:.1f}, {100 * r[f'{name}_hi']:.1f}]"
    )


def _pp(r, name: str) -> str:
    return (
        f"{100 * r[f'{name}_vs_scripted']:+.1f} [{100 * r[f'{name}_vs_lo']:+.1f}, "
        f"{100 * r[f'{name}_vs_hi']:+.1f}]"
    )


def study(
    results: Path, safety: Path, out: Path, episodes: int = 100, workers: int = 1,
    show_progress: bool = True,
) -> tuple[str, dict[str, str]]:  # fmt: skip
    """Run what is missing into `out`, then the tables ({name: text})."""
    if not agents(results):
        raise ConfigError(f"{results}: no run with a final checkpoint to study")
    if not (safety / "test" / "in_distribution").is_dir():
        raise ConfigError(
            f"{safety}: not a safety study folder (no test/in_distribution/); make it with "
            "`rlmpc-sumo analyze safety`"
        )
    plan = agent_plan(results, out, episodes)
    for e in plan:
        run_agent(e, workers, show_progress)
    run_rules(results, out, episodes, show_progress)
    table = pd.DataFrame([score(s, episodes) for s in scored(plan, out, safety)])
    text = markdown(table, episodes)
    return text, {
        "sumo_drivers.csv": table.to_csv(index=False, float_format="%.5f"),
        "sumo_drivers.md": text,
    }
