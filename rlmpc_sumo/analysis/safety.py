"""The safety study (beyond the paper, after Hoel, Tram and Sjöberg, ITSC 2020): a reproduction
folder's final checkpoints behind three safety layers, in and out of distribution.

Layers (`LAYERS`): "none" (the agent as trained), "mask" (the infeasible mask with the
least-violation fallback, docs/design.md) and "gate" (the mask and the uncertainty gate,
agent/uncertainty.py). The gate's threshold is chosen per scenario on validation episodes
(seed `VALIDATION_SEED`, never the test seed): the `THRESHOLDS` value with the highest pooled
success rate, ties to the larger one (fewer firings). The default layer of the MPC agent
(`default_layers`, thresholds.json) is the gate only where it beat the mask alone there.

Steps, each resumable (an evaluation with its summary.json, a rule batch with all its
episodes, is kept): `validation/` (the MPC agents at each threshold; its choice is written as
`thresholds.json` with the tables), then `test/<set>/` for the test sets
(scenario/ood_sets.py), and `rules/`: "take way unless masked" and a random allowed action on
the in-distribution test episodes. The tables:
`tradeoff.csv` (validation rates and firing per threshold), `safety.csv` / `.md` (rates with
two-level bootstrap intervals per agent, layer and test set, collisions per 1,000 episodes)
and `paired.csv` (the MPC agent with the mask, and with the gate, minus each rule, paired on the
same episodes) and `diagnostics.csv` (`failure_diagnostics`)."""

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.mask import reproduce_config
from rlmpc_sumo.config import to_dict
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import run_name
from rlmpc_sumo.experiment.statistics import bootstrap_rate, outcome_matrix, paired_difference
from rlmpc_sumo.experiment.summaries import markdown_table
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.scenario.ood_sets import TEST_SETS, sets_for
from rlmpc_sumo.train.evaluate import evaluate, load_policy

VALIDATION_SEED = 2019  # the training runs' evaluation episodes (not the test set, seed 7)
THRESHOLDS = (0.02, 0.03, 0.04, 0.06, 0.08)  # [Q units] members' std of the chosen action
MASK = {"infeasible_mask": True, "infeasible_fallback": "least_violation"}
LAYERS = ("none", "mask", "gate")
RULES = {"take way unless masked": "take_way", "random allowed action": "random"}
BOOTSTRAP = 2000  # resamples per interval


@dataclass(frozen=True)
class StudyConfig:
    """How many episodes each part of the study runs."""

    validation_episodes: int = 200  # per seed and threshold (seed VALIDATION_SEED)
    test_episodes: int = 300  # per seed, in distribution (the reproduction's test set)
    ood_episodes: int = 100  # per seed and out-of-distribution set (reduced: 300 pooled)
    workers: int = 2  # rollout processes per evaluation


@dataclass(frozen=True)
class Evaluation:
    """One evaluation the study runs: a checkpoint, a layer, a seed set, a test set."""

    folder: Path
    checkpoint: Path
    controller: str
    scenario: str
    seed: int  # the agent's training seed
    layer: str
    test_set: str
    episode_seed: int  # the evaluation's seed set
    episodes: int
    threshold: float = 0.0


def _checkpoint(results: Path, controller: str, scenario: str, seed: int) -> Path:
    return results / "runs" / run_name(controller, scenario, seed) / "checkpoints" / "final.pt"


def agents(results: Path) -> list[tuple[str, str, int]]:
    """(controller, scenario, seed) of every run in `results` with a final checkpoint."""
    cfg = reproduce_config(results)
    return [
        (c, s, seed)
        for s in cfg.scenarios
        for c in cfg.controllers
        for seed in cfg.seeds
        if _checkpoint(results, c, s, seed).is_file()
    ]


def validation_plan(results: Path, out: Path, study: StudyConfig) -> list[Evaluation]:
    """The MPC agents with the mask at each threshold (0: the gate off), validation seed."""
    plan = []
    for controller, scenario, seed in agents(results):
        if controller != "mpc":
            continue
        for t in (0.0, *THRESHOLDS):
            name = f"{run_name(controller, scenario, seed)}_t{t:g}"
            plan.append(
                Evaluation(
                    out / "validation" / name,
                    _checkpoint(results, controller, scenario, seed),
                    controller, scenario, seed, "gate" if t else "mask", "in_distribution",
                    VALIDATION_SEED, study.validation_episodes, t,
                )
            )  # fmt: skip
    return plan


def test_plan(
    results: Path, out: Path, study: StudyConfig, thresholds: dict[str, float]
) -> list[Evaluation]:
    """Every agent on every test set that applies to it: SM as trained, MPC in each layer."""
    test_seed = reproduce_config(results).test_seed
    plan = []
    for controller, scenario, seed in agents(results):
        layers = LAYERS if controller == "mpc" else ("none",)
        for test_set in sets_for(scenario, sumo_drivers=False):  # theirs: analyze sumo-drivers
            n = study.test_episodes if test_set == "in_distribution" else study.ood_episodes
            for layer in layers:
                t = thresholds[scenario] if layer == "gate" else 0.0
                name = f"{run_name(controller, scenario, seed)}_{layer}"
                plan.append(
                    Evaluation(
                        out / "test" / test_set / name,
                        _checkpoint(results, controller, scenario, seed),
                        controller, scenario, seed, layer, test_set, test_seed, n, t,
                    )
                )  # fmt: skip
    return plan


def _done(e: Evaluation) -> bool:
    """`e` finished with the episodes and threshold it asks for (else: run again)."""
    path = e.folder / "summary.json"
    if not path.is_file():
        return False
    s = json.loads(path.read_text())
    return s["n_episodes"] == e.episodes and s["gate_threshold"] == e.threshold


def run_evaluation(e: Evaluation, workers: int, show_progress: bool) -> None:
    """Run `e` unless it is done (a folder without its summary, or with another number of
    episodes, starts over)."""
    if _done(e):
        return
    shutil.rmtree(e.folder, ignore_errors=True)
    trained = load_policy(e.checkpoint)[1]  # as trained: each layer says what it adds
    env = replace(trained.env, **MASK) if e.layer != "none" else trained.env
    dqn = replace(trained.dqn, gate_threshold=e.threshold)
    evaluate(
        e.checkpoint, e.folder, episodes=e.episodes, seed=e.episode_seed, workers=workers,
        show_progress=show_progress, env=env, dqn=dqn, test_set=e.test_set,
    )  # fmt: skip


def rule_folder(out: Path, scenario: str, rule: str) -> Path:
    return out / "rules" / f"mpc_{scenario}_{RULES[rule]}"


def run_rules(results: Path, out: Path, study: StudyConfig, show_progress: bool) -> None:
    """The rules with the mask on the in-distribution test episodes (resumable)."""
    cfg = reproduce_config(results)
    for scenario in sorted({s for c, s, _ in agents(results) if c == "mpc"}):
        env = replace(cfg.train.env, scenario=scenario, controller="mpc", **MASK)
        for rule, action in RULES.items():
            dest = rule_folder(out, scenario, rule)
            run_rule_batch(env, action, study.test_episodes, cfg.test_seed, dest, show_progress)


def run_rule_batch(
    env, action: str, episodes: int, seed: int, dest: Path, show_progress: bool, **info
) -> None:
    """One rule's episodes into `dest`, unless all of them are there (a batch with fewer starts
    over); config.json records the env, the action and `info`."""
    path = dest / "episodes.csv"
    if path.is_file() and len(pd.read_csv(path)) == episodes:
        return
    shutil.rmtree(dest, ignore_errors=True)
    record = {"env": to_dict(env), "action": action, "episodes": episodes} | info
    run_action_batch(env, action, episodes, seed, dest, record, show_progress)


def _episodes(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "episodes.csv")


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def _fire_rate(summaries: list[dict]) -> float:
    """The gate's firings per decision over several evaluations' summaries."""
    return sum(s["gate_fired_decisions"] for s in summaries) / sum(
        s["n_decisions"] for s in summaries
    )


def tradeoff(plan: list[Evaluation]) -> pd.DataFrame:
    """Validation rates and the gate's firing per scenario and threshold, pooled over seeds."""
    rows = []
    keys = sorted({(e.scenario, e.threshold) for e in plan})
    for scenario, t in keys:
        group = [e for e in plan if (e.scenario, e.threshold) == (scenario, t)]
        frames = [_episodes(e.folder) for e in group]
        summaries = [_summary(e.folder) for e in group]
        row = {"scenario": scenario, "threshold": t, "seeds": len(group)}
        row |= _rates(frames)
        row["gate_fire_rate"] = _fire_rate(summaries)
        row["gate_fired_episodes"] = float(np.mean([s["gate_fired_episodes"] for s in summaries]))
        rows.append(row)
    return pd.DataFrame(rows)


def choose_thresholds(tab: pd.DataFrame) -> dict[str, float]:
    """Per scenario, the gate layer's threshold: the positive one with the highest validation
    success, ties to the larger (fewer firings)."""
    chosen = {}
    for scenario, group in tab[tab["threshold"] > 0].groupby("scenario"):
        best = group[group["success_rate"] == group["success_rate"].max()]
        chosen[str(scenario)] = float(best["threshold"].max())
    return chosen


def default_layers(tab: pd.DataFrame, thresholds: dict[str, float]) -> dict[str, str]:
    """Per scenario, the MPC agent's default layer: "gate" only where the gate at its
    threshold beat the mask alone on validation success (a tie keeps the simpler mask)."""
    layers = {}
    for scenario, group in tab.groupby("scenario"):
        success = group.set_index("threshold")["success_rate"]
        t = thresholds.get(str(scenario), 0.0)
        layers[str(scenario)] = "gate" if t > 0 and success[t] > success[0.0] else "mask"
    return layers


def _rates(frames: list[pd.DataFrame]) -> dict:
    """Outcome rates with two-level bootstrap intervals (seeds, then their episodes)."""
    row = {"episodes": int(sum(len(f) for f in frames))}
    for name in ("success", "collision", "timeout"):
        per_seed = [(f["outcome"] == name).to_numpy(float) for f in frames]
        rate, lo, hi = bootstrap_rate(per_seed, BOOTSTRAP, np.random.default_rng(0))
        row |= {f"{name}_rate": rate, f"{name}_lo": lo, f"{name}_hi": hi}
    return row


def safety_table(plan: list[Evaluation]) -> pd.DataFrame:
    """Per scenario, test set, agent and layer: rates with intervals and the gate's firing."""
    rows = []
    keys = sorted({(e.scenario, e.test_set, e.controller, e.layer) for e in plan})
    for key in keys:
        group = [e for e in plan if (e.scenario, e.test_set, e.controller, e.layer) == key]
        summaries = [_summary(e.folder) for e in group]
        row = dict(zip(("scenario", "test_set", "controller", "layer"), key, strict=True))
        row |= {"seeds": len(group), "threshold": group[0].threshold}
        row |= _rates([_episodes(e.folder) for e in group])
        row["gate_fire_rate"] = _fire_rate(summaries)
        rows.append(row)
    return pd.DataFrame(rows)


def paired_table(plan: list[Evaluation], out: Path, layer: str) -> pd.DataFrame:
    """The MPC agent in `layer` minus each rule, in distribution: success, paired."""
    rows = []
    for scenario in sorted({e.scenario for e in plan if e.controller == "mpc"}):
        agent = [
            e.folder
            for e in plan
            if (e.controller, e.scenario, e.layer, e.test_set)
            == ("mpc", scenario, layer, "in_distribution")
        ]
        a = outcome_matrix(agent).to_numpy()
        for rule in RULES:
            b = outcome_matrix([rule_folder(out, scenario, rule)]).to_numpy()
            if len(b) != len(a):
                raise ConfigError(f"{rule_folder(out, scenario, rule)}: not the agent's episodes")
            diff, lo, hi = paired_difference(a, b, BOOTSTRAP, np.random.default_rng(0))
            rows.append(
                {"scenario": scenario, "agent": f"MPC, {layer}", "rule": rule,
                 "agent_success": a.mean(), "rule_success": b.mean(),
                 "difference": diff, "difference_lo": lo, "difference_hi": hi}
            )  # fmt: skip
    return pd.DataFrame(rows)


def _auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties half (nan without both classes)."""
    pos, neg = scores[positive], scores[~positive]
    if not len(pos) or not len(neg):
        return np.nan
    greater = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    return float(greater)


def failure_diagnostics(plan: list[Evaluation]) -> pd.DataFrame:
    """Per scenario, test set and MPC layer: what the collisions have in common. The share
    with a decision where every allowed action was infeasible (the mask could not help), and
    whether the ensemble's spread saw them coming: the AUROC of an episode's largest
    chosen-action spread (q_std_max) for collision against success episodes (0.5: no signal)."""
    rows = []
    mpc = [e for e in plan if e.controller == "mpc"]
    for key in sorted({(e.scenario, e.test_set, e.layer) for e in mpc}):
        group = [e for e in mpc if (e.scenario, e.test_set, e.layer) == key]
        frame = pd.concat([_episodes(e.folder) for e in group], ignore_index=True)
        hit = frame["outcome"].eq("collision").to_numpy()
        ok = frame["outcome"].eq("success").to_numpy()
        both = hit | ok
        spread = frame["q_std_max"].to_numpy(float)
        rows.append(
            {"scenario": key[0], "test_set": key[1], "layer": key[2],
             "collisions": int(hit.sum()),
             "collisions_all_infeasible": int((hit & (frame["infeasible_all"] > 0)).sum()),
             "q_std_max_collisions": float(spread[hit].mean()) if hit.any() else np.nan,
             "q_std_max_successes": float(spread[ok].mean()) if ok.any() else np.nan,
             "auroc_q_std_max": _auroc(spread[both], hit[both])}
        )  # fmt: skip
    return pd.DataFrame(rows)


# the paper's Table I: collision share of all test episodes = (1 - success) x CTR
PAPER_COLLISIONS = {("sm", "single"): 0.039 * 0.72, ("mpc", "single"): 0.027 * 0.45,
                    ("sm", "double"): 0.091 * 0.93, ("mpc", "double"): 0.048 * 0.76}  # fmt: skip
LAYER_NAMES = {"none": "", "mask": " + mask", "gate": " + mask + gate"}


def _cell(r, name: str, scale: float = 1.0, digits: int = 3) -> str:
    v, lo, hi = (scale * r[f"{name}_{k}"] for k in ("rate", "lo", "hi"))
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _md_table(frame: pd.DataFrame) -> str:
    """A frame as a markdown table, floats to 4 decimals."""
    return markdown_table(frame.to_dict("records"), _four_decimals).rstrip("\n")


def _four_decimals(v) -> str:
    return f"{v:.4f}" if isinstance(v, float) else str(v)


def markdown(
    tab: pd.DataFrame,
    trade: pd.DataFrame,
    paired: pd.DataFrame,
    chosen,
    layers=None,
    diagnostics: pd.DataFrame | None = None,
) -> str:
    """safety.md: the tables a reader needs, per scenario."""
    lines = ["# Safety layers in and out of distribution", ""]
    for scenario, group in tab.groupby("scenario", sort=False):
        sets = [s for s in TEST_SETS if s in set(group["test_set"])]  # in_distribution first
        default = (layers or {}).get(scenario, "mask")
        lines += [
            f"## {scenario}: gate threshold {chosen.get(scenario, 0.0):g}, default layer "
            f"MPC{LAYER_NAMES[default]} (chosen on validation episodes)",
            "",
        ]
        for what, name, scale, digits in (
            ("collisions per 1,000 test episodes", "collision", 1000, 0),
            ("success rate", "success", 1, 3),
            ("timeout rate", "timeout", 1, 3),
        ):
            lines += [f"{what} [95 % CI]:", "", "| agent | " + " | ".join(sets) + " |"]
            lines.append("|---" * (len(sets) + 1) + "|")
            for (c, layer), rows in group.groupby(["controller", "layer"], sort=False):
                cells = [_cell(rows.set_index("test_set").loc[s], name, scale, digits)
                         for s in sets]  # fmt: skip
                lines.append(f"| {c.upper()}{LAYER_NAMES[layer]} | " + " | ".join(cells) + " |")
            lines.append("")
        gate = group[group["layer"] == "gate"].set_index("test_set")["gate_fire_rate"]
        if len(gate):
            lines.append(
                "gate firing per decision: "
                + ", ".join(f"{s} {100 * gate[s]:.2f} %" for s in sets if s in gate)
            )
            lines.append("")
        paper = ", ".join(
            f"{c.upper()} {1000 * PAPER_COLLISIONS[(c, scenario)]:.0f}"
            for c in ("sm", "mpc")
            if (c, scenario) in PAPER_COLLISIONS
        )
        lines += [f"The paper (Table I, in distribution), collisions per 1,000: {paper}.", ""]
    lines += ["## The gate's threshold on validation episodes", ""]
    lines.append(_md_table(trade))
    lines += ["", "## The learned agent against the rules (success, paired)", ""]
    lines.append(_md_table(paired))
    if diagnostics is not None and len(diagnostics):
        lines += ["", "## What the MPC agent's collisions have in common", ""]
        lines.append(_md_table(diagnostics))
    return "\n".join(lines) + "\n"


def study(
    results: Path, out: Path, study_cfg: StudyConfig | None = None, show_progress: bool = True
) -> tuple[str, dict[str, str]]:
    """Run what is missing into `out`, then the tables ({name: text} under `out`)."""
    cfg = study_cfg or StudyConfig()
    if not agents(results):
        raise ConfigError(f"{results}: no run with a final checkpoint to study")
    validation = validation_plan(results, out, cfg)
    for e in validation:
        run_evaluation(e, cfg.workers, show_progress)
    trade = tradeoff(validation)
    chosen = choose_thresholds(trade)
    layers = default_layers(trade, chosen)
    decision = {"gate_threshold": chosen, "default_layer": layers}
    plan = test_plan(results, out, cfg, chosen)
    for e in plan:
        run_evaluation(e, cfg.workers, show_progress)
    run_rules(results, out, cfg, show_progress)
    tab = safety_table(plan)
    paired = pd.concat(
        [paired_table(plan, out, layer) for layer in ("mask", "gate")], ignore_index=True
    )
    diagnostics = failure_diagnostics(plan)
    text = markdown(tab, trade, paired, chosen, layers, diagnostics)
    files = {
        "thresholds.json": json.dumps(decision, indent=2) + "\n",
        "diagnostics.csv": diagnostics.to_csv(index=False, float_format="%.5f"),
        "tradeoff.csv": trade.to_csv(index=False, float_format="%.5f"),
        "safety.csv": tab.to_csv(index=False, float_format="%.5f"),
        "paired.csv": paired.to_csv(index=False, float_format="%.5f"),
        "safety.md": text,
    }
    return text, files
