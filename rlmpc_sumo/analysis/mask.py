"""Does the MPC's own feasibility check prevent the MPC agent's collisions? The infeasible mask.

`EnvConfig.infeasible_mask` (beyond the paper) also masks every action whose MPC problem is
infeasible at decision time (p_crash = 1), unless all are; it uses only what the agent sees
(the MPC's predictions, not the hidden intentions) and changes acting only, so trained
checkpoints are scored as they are. For every MPC run of a `reproduce` folder: its `which`
checkpoint on the folder's test episodes (its config.json: test_seed, eval_episodes) with the
mask, beside the same checkpoint without it (the folder's evals/) and the SM agent, with the
paired differences on the same episodes (`rlmpc_sumo.experiment.statistics.paired_difference`).

    rlmpc-sumo analyze mask --results results/protocol_v3 [--which final] [--workers 1]
        [--trained-with-mask results/confirm_mpc_mask] [--fallback least_violation]
        [--out FOLDER] [--force]

Also scores `BASELINES` (random over the allowed actions with and without the mask, take way
unless the mask forbids it) on the same episodes: what the mask alone achieves. With
`--trained-with-mask`, also the agents of a folder trained with the mask (`[train.env]
infeasible_mask = true`), paired against the agents masked at evaluation only: does training
with the mask add anything? With `--fallback least_violation` (EnvConfig.infeasible_fallback:
when every action is infeasible only the one of least violation stays allowed) the masked
evaluations and baselines go to infeasible_mask_least_violation/ instead.

Reads the results folder's config.json, runs/ (the checkpoints), evals/ (the agents without
the mask) and the study folder <results>/infeasible_mask/ (infeasible_mask_<fallback>/ with a
fallback): evals/<run>_<which>/ (one `rlmpc-sumo evaluate --infeasible-mask` each) and
baselines/. Prints the tables: table_<which> (per scenario: every agent and baseline, the
paired differences) and, for the double crossing, dcross_<which> (success per d_cross of every
agent and baseline).

Where it writes: without `--out`, nothing; the tables come from the evaluations on disk, and
a missing one is an error that says how to run it. With `--out FOLDER` the study folder is
FOLDER/infeasible_mask[_<fallback>]/: the masked evaluations and baselines the results folder
already has are copied there (none when FOLDER is the results folder), the missing ones run
there, and table_<which>.csv, table_<which>.md and dcross_<which>.csv are written there (a
table whose content would change needs `--force`; the evaluations are kept either way).
Resumable: an evaluation with a summary.json, a baseline with all its episodes, is read, not
re-run. A `--trained-with-mask` folder is only read.
"""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.config import from_dict, to_dict
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig, run_name
from rlmpc_sumo.experiment.statistics import (
    SAME_EPISODE_COLUMNS,
    episode_outcomes,
    load_evals,
    outcome_rates,
    paired_difference,
)
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.train.evaluate import evaluate

SUBFOLDER = "infeasible_mask"
# what the learned policy must beat once the mask is on (the same test episodes): random over
# the allowed actions, with and without the mask, and take way unless masked (then give way)
BASELINES = {
    "random, no mask": ("random", False),
    "random, masked": ("random", True),
    "take way (else give way), masked": ("take_way", True),
}
RULE = "take way (else give way), masked"  # the simplest policy that uses the mask
CHANCE = "random, masked"  # what a choice among the allowed actions is worth without learning


def reproduce_config(results: Path) -> ReproduceConfig:
    path = results / "config.json"
    if not path.is_file():
        raise ConfigError(f"{results} has no config.json: not a `rlmpc-sumo reproduce` folder")
    return from_dict(ReproduceConfig, json.loads(path.read_text()), str(path))


SEED_SETS = ("test", "validation")  # --seed-set: the reproduction's test_seed (what results
# are reported on) or its eval_seed (what choices are made on)


def seed_of(cfg: ReproduceConfig, seed_set: str) -> int:
    """The seed set `seed_set` names in a reproduction's config."""
    if seed_set not in SEED_SETS:
        raise ConfigError(f"unknown seed set {seed_set!r}; choose from {', '.join(SEED_SETS)}")
    return cfg.test_seed if seed_set == "test" else cfg.eval_seed


def seeds_on_disk(results: Path) -> list[int]:
    """The seeds of the folder's runs (config.json lists those of its last command only)."""
    return sorted({int(p.name.rsplit("_s", 1)[1]) for p in (results / "runs").glob("*_s*")})


def mask_root(results: Path, fallback: str = "all") -> Path:
    """Where the study with `fallback` (EnvConfig.infeasible_fallback) writes."""
    return results / (SUBFOLDER if fallback == "all" else f"{SUBFOLDER}_{fallback}")


def _evaluations(results: Path, which: str, fallback: str, study_dir: Path) -> list:
    """(checkpoint, its masked evaluation's folder under `study_dir`) of every MPC run of
    `results` with a `which` checkpoint."""
    cfg = reproduce_config(results)
    out = []
    for scenario in cfg.scenarios:
        for seed in seeds_on_disk(results):
            run = run_name("mpc", scenario, seed)
            ckpt = results / "runs" / run / "checkpoints" / f"{which}.pt"
            if ckpt.is_file():  # not trained yet: the table shows the seeds that are
                out.append((ckpt, mask_root(study_dir, fallback) / "evals" / f"{run}_{which}"))
    return out


def masked_evaluations(
    results: Path, which: str, workers: int, fallback: str = "all", study_dir: Path | None = None
) -> list:
    """Evaluate every MPC run's `which` checkpoint with the mask (skipping finished ones) into
    the study folder under `study_dir` (default: `results`)."""
    cfg = reproduce_config(results)
    study_dir = results if study_dir is None else study_dir
    done = []
    for ckpt, folder in _evaluations(results, which, fallback, study_dir):
        if not (folder / "summary.json").is_file():
            evaluate(ckpt, folder, None, cfg.eval_episodes, cfg.test_seed, workers,
                     infeasible_mask=True, infeasible_fallback=fallback)  # fmt: skip
        done.append(folder)
    return done


def baseline_folder(results: Path, scenario: str, name: str, fallback: str = "all") -> Path:
    """A baseline's folder (one without the mask is the same for every `fallback`)."""
    action, masked = BASELINES[name]
    root = mask_root(results, fallback if masked else "all")
    return root / "baselines" / f"mpc_{scenario}_{action}{'' if masked else '_nomask'}"


def _baselines(results: Path, fallback: str, study_dir: Path) -> list:
    """(scenario, name, folder under `study_dir`) of `BASELINES` for every scenario with an
    MPC run in `results`."""
    cfg = reproduce_config(results)
    return [
        (scenario, name, baseline_folder(study_dir, scenario, name, fallback))
        for scenario in cfg.scenarios
        if any((results / "runs").glob(f"mpc_{scenario}_s*"))
        for name in BASELINES
    ]


def _complete(baseline: Path, episodes: int) -> bool:
    path = baseline / "episodes.csv"
    return path.is_file() and len(pd.read_csv(path)) == episodes


def masked_baselines(
    results: Path, show_progress: bool = True, fallback: str = "all", study_dir: Path | None = None
) -> None:
    """Run `BASELINES` on the test episodes of every scenario with an MPC run (resumable),
    into the study folders under `study_dir` (default: `results`)."""
    cfg = reproduce_config(results)
    study_dir = results if study_dir is None else study_dir
    for scenario, name, dest in _baselines(results, fallback, study_dir):
        action, masked = BASELINES[name]
        if not _complete(dest, cfg.eval_episodes):
            shutil.rmtree(dest, ignore_errors=True)  # an interrupted batch starts over
            env = replace(
                cfg.train.env,
                scenario=scenario,
                controller="mpc",
                infeasible_mask=masked,
                infeasible_fallback=fallback if masked else "all",
            )
            info = {"env": to_dict(env), "action": action, "episodes": cfg.eval_episodes}
            run_action_batch(
                env, action, cfg.eval_episodes, cfg.test_seed, dest, info, show_progress
            )


def _rng() -> np.random.Generator:
    """A fresh bootstrap stream per interval: adding a row leaves the others' intervals alone."""
    return np.random.default_rng(0)


def _agent_row(frames: list, agent: str, scenario: str) -> dict:
    row = {"agent": agent, "scenario": scenario, "seeds": len(frames)}
    row.update(outcome_rates(frames, 2000, _rng()))
    episodes = pd.concat(frames)
    for column, key in (("infeasible_masked", "masked"), ("infeasible_all", "all_infeasible")):
        if column in episodes:  # share of the decisions (infeasible_all: since 2026-12-16)
            row[f"{key}_decisions_share"] = float(
                (episodes[column] / episodes["n_decisions"]).mean()
            )
    return row


def _add_paired(row: dict, outcomes: pd.DataFrame, base: pd.DataFrame, name: str) -> None:
    """Paired differences (success, collision) of `outcomes` minus `base` (test episodes x
    seeds, the same episodes) into `row`, keyed `<outcome>_minus_<name>` with `_lo` / `_hi`."""
    if not base.index.equals(outcomes.index):
        raise ConfigError(f"{row['scenario']}: {row['agent']} and {name} differ in episodes")
    for outcome in ("success", "collision"):
        d = paired_difference(
            (outcomes == outcome).to_numpy(float), (base == outcome).to_numpy(float), 2000, _rng()
        )
        row[f"{outcome}_minus_{name}"] = d[0]
        row[f"{outcome}_minus_{name}_lo"], row[f"{outcome}_minus_{name}_hi"] = d[1:]


def _baseline_outcomes(
    study_dir: Path, scenario: str, name: str, index: pd.Index, fallback: str
) -> pd.DataFrame:
    """Baseline `name`'s outcomes on `index` (one column; from the study folders under
    `study_dir`); no baseline yet: empty."""
    path = baseline_folder(study_dir, scenario, name, fallback) / "episodes.csv"
    if not path.is_file():
        return pd.DataFrame()
    frame = pd.read_csv(path).set_index(list(SAME_EPISODE_COLUMNS))[["outcome"]]
    frame = frame.reindex(index)
    if frame["outcome"].isna().any():
        raise ConfigError(f"{scenario}: the {name!r} baseline is not on the test episodes")
    return frame


def _masked_row(frames: list, agent: str, scenario: str, fallback: str) -> dict:
    """A masked agent's rates, and the collisions it leaves (how many in episodes where the
    mask changed no decision: it forbade nothing, and the fallback, if any, never acted)."""
    row = _agent_row(frames, agent, scenario)
    left = pd.concat(frames).query("outcome == 'collision'")
    untouched = left["infeasible_masked"] == 0
    if fallback != "all":
        untouched &= left["infeasible_all"] == 0
    row["collisions_left"] = len(left)
    row["collisions_unmasked"] = int(untouched.sum())
    return row


def _eval_fallback(folder: Path, scenario: str, which: str) -> str:
    """The infeasible fallback `folder`'s MPC evaluations ran with ("all" before it existed)."""
    for summary in sorted((folder / "evals").glob(f"mpc_{scenario}_s*_{which}/summary.json")):
        return json.loads(summary.read_text()).get("infeasible_fallback", "all")
    return "all"


def table(
    results: Path,
    which: str,
    trained_with_mask: Path | None = None,
    fallback: str = "all",
    study_dir: Path | None = None,
) -> pd.DataFrame:
    """Per scenario: SM, MPC and MPC with the mask (rates, 95% intervals), the paired
    differences of the masked agent against the unmasked one, SM, `RULE` and `CHANCE`, and
    how many (seed, episode) pairs the mask turns from a failure into a success and back.
    `trained_with_mask`: a `reproduce` folder of MPC agents trained with the mask on the same
    test episodes; adds their row, paired against the agent masked at evaluation only.
    `fallback`: the study of `mask_root(study_dir, fallback)`; `study_dir`: the folder that
    holds the study folders (default: `results`)."""
    cfg, seeds = reproduce_config(results), seeds_on_disk(results)
    study_dir = results if study_dir is None else study_dir
    masked_root = mask_root(study_dir, fallback)
    rows = []
    for scenario in cfg.scenarios:
        masked = load_evals(masked_root, "mpc", scenario, seeds, which)
        if not masked:
            continue
        for agent, root, controller in (("SM", results, "sm"), ("MPC", results, "mpc")):
            frames = load_evals(root, controller, scenario, seeds, which)
            if frames:
                rows.append(_agent_row(frames, agent, scenario))
        row = _masked_row(masked, "MPC + infeasible mask", scenario, fallback)
        with_mask = episode_outcomes(masked_root, "mpc", scenario, which)
        bases = {name: episode_outcomes(results, name, scenario, which) for name in ("mpc", "sm")}
        for key, name in (("rule", RULE), ("random", CHANCE)):
            bases[key] = _baseline_outcomes(study_dir, scenario, name, with_mask.index, fallback)
        if fallback != "all":  # what the fallback adds: the same checkpoints without it
            bases["no_fallback"] = episode_outcomes(mask_root(study_dir), "mpc", scenario, which)
        for name, base in bases.items():
            if not base.empty:
                _add_paired(row, with_mask, base, name)
        if not bases["mpc"].empty:  # the same checkpoint on the same episode, with and without
            before, after = bases["mpc"] != "success", with_mask == "success"
            row["failures_fixed"] = int((before & after).sum().sum())
            row["successes_lost"] = int((~before & ~after).sum().sum())
        rows.append(row)
        if trained_with_mask is not None:
            trained = _trained_with_mask_row(trained_with_mask, scenario, which, with_mask, bases)
            if trained:
                rows.append(trained)
        for name in BASELINES:
            episodes = baseline_folder(study_dir, scenario, name, fallback) / "episodes.csv"
            if episodes.is_file():
                rows.append(_agent_row([pd.read_csv(episodes)], name, scenario))
    return pd.DataFrame(rows)


def _trained_with_mask_row(
    folder: Path, scenario: str, which: str, masked_at_eval: pd.DataFrame, bases: dict
) -> dict | None:
    """The row of `folder`'s MPC agents (trained and scored with the mask): rates, and paired
    differences against the agent masked at evaluation only (`..._minus_masked`), SM and
    `RULE` and `CHANCE`. None while `folder` has no scored seed of `scenario`."""
    frames = load_evals(folder, "mpc", scenario, seeds_on_disk(folder), which)
    if not frames:
        return None
    fallback = _eval_fallback(folder, scenario, which)
    row = _masked_row(frames, "MPC trained with the mask", scenario, fallback)
    outcomes = episode_outcomes(folder, "mpc", scenario, which)
    for name, base in {"masked": masked_at_eval, **bases}.items():
        if name not in ("mpc", "no_fallback") and not base.empty:
            _add_paired(row, outcomes, base, name)
    return row


def dcross_table(
    results: Path,
    which: str,
    trained_with_mask: Path | None = None,
    fallback: str = "all",
    study_dir: Path | None = None,
) -> pd.DataFrame:
    """Double crossing: success per d_cross [m] (rows) of every agent and baseline (columns),
    pooled over seeds, where the crossings' spacing decides most (the paper does not give it).
    `study_dir`: where the study folders are (default `results`)."""
    study_dir = results if study_dir is None else study_dir
    seeds, masked_root = seeds_on_disk(results), mask_root(study_dir, fallback)
    agents = {
        "SM": load_evals(results, "sm", "double", seeds, which),
        "MPC": load_evals(results, "mpc", "double", seeds, which),
        "MPC + infeasible mask": load_evals(masked_root, "mpc", "double", seeds, which),
    }
    if trained_with_mask is not None:
        agents["MPC trained with the mask"] = load_evals(
            trained_with_mask, "mpc", "double", seeds_on_disk(trained_with_mask), which
        )
    for name in BASELINES:
        episodes = baseline_folder(study_dir, "double", name, fallback) / "episodes.csv"
        agents[name] = [pd.read_csv(episodes)] if episodes.is_file() else []
    columns = {
        agent: pd.concat(frames)
        .groupby("d_cross_m")["outcome"]
        .apply(lambda o: float((o == "success").mean()))
        for agent, frames in agents.items()
        if frames
    }
    return pd.DataFrame(columns).rename_axis("d_cross_m").reset_index() if columns else None


def _ci(r, key: str, signed: bool = False) -> str:
    fmt = "{:+.3f}" if signed else "{:.3f}"
    value, lo, hi = (getattr(r, k, np.nan) for k in (key, f"{key}_lo", f"{key}_hi"))
    if pd.isna(value):
        return "-"
    return f"{fmt.format(value)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def _share(r, key: str) -> str:
    value = getattr(r, key, np.nan)
    return "-" if pd.isna(value) else f"{value:.3f}"


def _count(r, key: str) -> str:
    value = getattr(r, key, np.nan)
    return "-" if pd.isna(value) else f"{int(value)}"


def markdown(tab: pd.DataFrame) -> str:
    lines = [
        "| agent | scenario | seeds | success [95% CI] | collision [95% CI] | timeout [95% CI] "
        "| CTR | decisions masked | decisions all infeasible | success vs MPC | collision vs MPC "
        "| failures fixed | successes lost | success vs SM | collision vs SM "
        "| success vs the rule | success vs random masked | success vs MPC + mask "
        "| success vs fallback all |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in tab.itertuples(index=False):
        lines.append(
            f"| {r.agent} | {r.scenario} | {r.seeds} | {_ci(r, 'success_rate')} "
            f"| {_ci(r, 'collision_rate')} | {_ci(r, 'timeout_rate')} "
            f"| {'-' if pd.isna(getattr(r, 'ctr', np.nan)) else f'{r.ctr:.2f}'} "
            f"| {_share(r, 'masked_decisions_share')} "
            f"| {_share(r, 'all_infeasible_decisions_share')} "
            f"| {_ci(r, 'success_minus_mpc', True)} | {_ci(r, 'collision_minus_mpc', True)} "
            f"| {_count(r, 'failures_fixed')} | {_count(r, 'successes_lost')} "
            f"| {_ci(r, 'success_minus_sm', True)} | {_ci(r, 'collision_minus_sm', True)} "
            f"| {_ci(r, 'success_minus_rule', True)} | {_ci(r, 'success_minus_random', True)} "
            f"| {_ci(r, 'success_minus_masked', True)} "
            f"| {_ci(r, 'success_minus_no_fallback', True)} |"
        )
    for r in tab.itertuples(index=False):
        if not pd.isna(getattr(r, "collisions_left", np.nan)):
            lines.append(
                f"\n{r.agent}, {r.scenario}: {int(r.collisions_left)} collisions left, "
                f"{int(r.collisions_unmasked)} of them in episodes where the mask changed no "
                "decision (every decision's actions all feasible, or all infeasible without "
                "the least-violation fallback)."
            )
    return "\n".join(lines) + "\n"


def copy_inputs(results: Path, out: Path, which: str, fallback: str = "all") -> list[Path]:
    """Copy into the study folders under `out` the masked evaluations (`which`) and baselines
    that the study with `fallback` reads and `results` already has (the evaluations without
    the fallback and the unmasked baselines too, with a fallback); those `out` has stay."""
    sources = [(mask_root(results, fallback), mask_root(out, fallback), "*")]
    if fallback != "all":
        sources.append((mask_root(results), mask_root(out), "*_nomask"))
    copied = []
    for src_root, dst_root, baselines in sources:
        for kind, pattern in (("evals", f"*_{which}"), ("baselines", baselines)):
            for src in sorted((src_root / kind).glob(pattern)):
                dst = dst_root / kind / src.name
                if src.is_dir() and not dst.exists():
                    shutil.copytree(src, dst)
                    copied.append(dst)
    return copied


def pending(
    results: Path,
    which: str,
    fallback: str = "all",
    baselines: bool = True,
    study_dir: Path | None = None,
) -> list[str]:
    """The masked evaluations (and with `baselines`, the baselines) that the study still has
    to run into the study folders under `study_dir` (default: `results`), as paths relative
    to `study_dir`."""
    study_dir = results if study_dir is None else study_dir
    cfg = reproduce_config(results)
    todo = [f for _, f in _evaluations(results, which, fallback, study_dir)]
    todo = [f for f in todo if not (f / "summary.json").is_file()]
    if baselines:
        done = (d for _, _, d in _baselines(results, fallback, study_dir))
        todo += [d for d in done if not _complete(d, cfg.eval_episodes)]
    return [str(f.relative_to(study_dir)) for f in todo]


def study(
    results: Path,
    which: str = "final",
    workers: int = 1,
    fallback: str = "all",
    trained_with_mask: Path | None = None,
    baselines: bool = True,
    out: Path | None = None,
) -> tuple[str, dict[str, str]]:
    """The whole study: run what is missing into the study folders under `out` (without
    `out`: nothing may be missing), then the tables. Returns the text to print and the table
    files to write under `out` ({path relative to it: text}; `write_files`)."""
    reproduce_config(results)  # a clear error for a wrong folder
    if trained_with_mask is not None:
        reproduce_config(trained_with_mask)
    study_dir = results if out is None else Path(out)
    if out is not None and study_dir.resolve() != Path(results).resolve():
        copy_inputs(results, study_dir, which, fallback)
    todo = pending(results, which, fallback, baselines, study_dir)
    if todo and out is None:
        baselines_left = any(t.split("/")[1] == "baselines" for t in todo)
        skip = ", or --no-baselines to go without the baselines" if baselines_left else ""
        raise ConfigError(
            f"{len(todo)} masked evaluations or baselines are not in {results} yet "
            f"({', '.join(todo[:3])}{', ...' if len(todo) > 3 else ''}): give --out FOLDER to "
            f"run them there (--out {results} adds them to the results folder){skip}"
        )
    if todo:
        masked_evaluations(results, which, workers, fallback, study_dir)
        if baselines:
            masked_baselines(results, fallback=fallback, study_dir=study_dir)
    tab = table(results, which, trained_with_mask, fallback, study_dir)
    if tab.empty:
        raise ConfigError(f"{results}: no MPC run with a {which}.pt checkpoint to score")
    sub = mask_root(Path(), fallback)
    files = {
        str(sub / f"table_{which}.csv"): tab.to_csv(index=False, float_format="%.4f"),
        str(sub / f"table_{which}.md"): markdown(tab),
    }
    text = files[str(sub / f"table_{which}.md")]
    per_dcross = dcross_table(results, which, trained_with_mask, fallback, study_dir)
    if per_dcross is not None:
        files[str(sub / f"dcross_{which}.csv")] = per_dcross.to_csv(
            index=False, float_format="%.4f"
        )
        text = per_dcross.to_string(index=False, float_format="%.3f") + "\n\n" + text
    return text, files
