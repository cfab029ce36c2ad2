"""A reproduction's and a sweep's summaries, rebuilt from the files alone.

Reproduction (`summarise`): table.csv / table.md (success, collision, timeout rate and CTR per
controller, scenario and checkpoint with 95% intervals, the paper's figures beside them, the
hindsight ceiling), table1.md (the paper's Table I layout), convergence.csv (episodes to
convergence per run: the first evaluation within `convergence_tolerance` of the run's final
plateau, the mean of its last 3 evaluations), dcross.csv (success per d_cross on the double
crossing), curves.png (mean and min-max over seeds). Sweep (`summarise_sweep`): each variant's,
then table.csv / table.md / curves.png across the variants with the last training evaluation's
learning diagnostics; the fixed actions come once, from the first variant.
"""

import json
import zlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from rlmpc_sumo.experiment.protocol import (  # noqa: E402
    PAPER,
    PAPER_CONVERGENCE,
    ReproduceConfig,
    baseline_name,
    finished_seeds,
    run_name,
)
from rlmpc_sumo.experiment.statistics import (  # noqa: E402
    hindsight_ceiling,
    load_evals,
    outcome_rates,
    switches_median,
)


def table(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    """One row per controller, scenario and checkpoint (final, best), then the fixed-action
    baselines (checkpoint 'always <action>', seeds = 0: no training behind them; no paper
    figures either). Every row carries the hindsight ceiling of its cell (the share of test
    episodes some fixed action solves) and its success as a fraction of it."""
    rows = []
    for controller in cfg.controllers:
        for scenario in cfg.scenarios:
            cells = [
                (which, len(frames), frames)
                for which in ("final", "best")
                if (frames := load_evals(out, controller, scenario, cfg.seeds, which))
            ]
            for action in cfg.baseline_actions:
                folder = out / "baselines" / baseline_name(controller, scenario, action)
                path = folder / "episodes.csv"
                if path.is_file() and len(frame := pd.read_csv(path)) == cfg.eval_episodes:
                    cells.append((f"always {action}", 0, [frame]))  # unfinished ones wait
            paper = PAPER.get((controller, scenario), {})
            ceiling = hindsight_ceiling(cfg, out, controller, scenario)
            for which, seeds, frames in cells:
                # one stream per row: a row's interval does not move when other rows appear
                rng = np.random.default_rng(zlib.crc32(f"{controller}/{scenario}/{which}".encode()))
                rates = outcome_rates(frames, cfg.bootstrap_samples, rng)
                rows.append(
                    {
                        "controller": controller,
                        "scenario": scenario,
                        "checkpoint": which,
                        "seeds": seeds,
                        "episodes": sum(len(f) for f in frames),
                        **rates,
                        "ceiling": ceiling,
                        # no test episode solvable by a fixed action: the ratio is undefined
                        "success_of_ceiling": rates["success_rate"] / ceiling
                        if ceiling > 0
                        else np.nan,
                        "switches_median": switches_median(frames),
                        # the paper scored its agents, not the fixed-action baselines
                        "paper_success_rate": paper.get("success_rate", np.nan)
                        if seeds
                        else np.nan,
                        "paper_ctr": paper.get("ctr", np.nan) if seeds else np.nan,
                    }
                )
    return pd.DataFrame(rows)


CONVERGENCE_COLUMNS = [
    "controller",
    "scenario",
    "seed",
    "plateau_success_rate",
    "episodes_to_convergence",
    "paper_episodes_to_convergence",
]


def convergence(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    rows = []
    for controller in cfg.controllers:
        for scenario in cfg.scenarios:
            for seed in finished_seeds(cfg, out, controller, scenario):
                ev = pd.read_csv(out / "runs" / run_name(controller, scenario, seed) / "evals.csv")
                plateau = float(ev["success_rate"].tail(3).mean())
                hit = ev[ev["success_rate"] >= plateau - cfg.convergence_tolerance]
                rows.append(
                    {
                        "controller": controller,
                        "scenario": scenario,
                        "seed": seed,
                        "plateau_success_rate": plateau,
                        "episodes_to_convergence": int(hit["after_episodes"].iloc[0]),
                        "paper_episodes_to_convergence": PAPER_CONVERGENCE[controller]
                        if scenario == "single"
                        else np.nan,
                    }
                )
    return pd.DataFrame(rows, columns=CONVERGENCE_COLUMNS)


def dcross(cfg: ReproduceConfig, out: Path) -> pd.DataFrame:
    rows = []
    for controller in cfg.controllers:
        frames = load_evals(out, controller, "double", cfg.seeds, "final")
        if not frames:
            continue
        allf = pd.concat(frames)
        for d, grp in allf.groupby("d_cross_m"):
            rows.append(
                {
                    "controller": controller,
                    "d_cross_m": d,
                    "episodes": len(grp),
                    "success_rate": float((grp.outcome == "success").mean()),
                    "collision_rate": float((grp.outcome == "collision").mean()),
                    "timeout_rate": float((grp.outcome == "timeout").mean()),
                }
            )
    return pd.DataFrame(rows)


def _evaluation_sizes(evs: list[pd.DataFrame]) -> set[int]:
    """The episodes per evaluation of some evals.csv frames (their n_episodes column)."""
    return {int(n) for ev in evs if "n_episodes" in ev for n in ev["n_episodes"].dropna()}


def curves(cfg: ReproduceConfig, out: Path) -> Path:
    """Success rate of the training evaluations (the eval_seed set, not the test episodes)
    against training episodes: mean and min-max over the finished seeds."""
    fig, axes = plt.subplots(
        1, len(cfg.scenarios), figsize=(5 * len(cfg.scenarios), 3.5), squeeze=False
    )
    for ax, scenario in zip(axes[0], cfg.scenarios, strict=True):
        sizes = set()
        for controller in cfg.controllers:
            seeds = finished_seeds(cfg, out, controller, scenario)
            if not seeds:
                continue
            runs = [out / "runs" / run_name(controller, scenario, s) for s in seeds]
            evs = [pd.read_csv(r / "evals.csv").set_index("after_episodes") for r in runs]
            sizes |= _evaluation_sizes(evs)
            frame = pd.concat([ev["success_rate"] for ev in evs], axis=1)
            x = frame.index.to_numpy()
            label = f"{controller.upper()} agent ({len(seeds)} seed{'s' * (len(seeds) > 1)})"
            ax.plot(x, frame.mean(axis=1), marker="o", label=label)
            ax.fill_between(x, frame.min(axis=1), frame.max(axis=1), alpha=0.2)
        ax.set(
            title=f"{scenario} crossing",
            xlabel="training episodes",
            ylabel=f"success rate ({'/'.join(f'{n:,}' for n in sorted(sizes)) or 'the'} "
            "evaluation episodes)",
            ylim=(0, 1.02),
        )
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
        else:
            ax.text(0.5, 0.5, "no finished runs yet", ha="center", transform=ax.transAxes)
    fig.suptitle(
        f"Greedy evaluations during training (seed {cfg.eval_seed}; mean, min-max over seeds), "
        f"not the test episodes (seed {cfg.test_seed}) of table.md",
        fontsize=9,
    )
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def table_markdown(tab: pd.DataFrame) -> str:
    lead = ["variant"] if "variant" in tab else []
    lines = [
        "| "
        + " | ".join(lead)
        + " | " * bool(lead)
        + "controller | scenario | checkpoint | success [95% CI] | paper | collision | "
        "timeout | CTR [95% CI] | paper CTR | ceiling | success / ceiling | median switches | "
        "seeds x episodes |",
        "|---" * (13 + len(lead)) + "|",
    ]
    for _, r in tab.iterrows():
        lines.append(
            "| "
            + "".join(f"{r[k]} | " for k in lead)
            + f"{r.controller} | {r.scenario} | {r.checkpoint} | {format_ci(r, 'success_rate')} | "
            f"{format_number(r.paper_success_rate)} | {r.collision_rate:.3f} | "
            f"{r.timeout_rate:.3f} | {format_ci(r, 'ctr')} | {format_number(r.paper_ctr, 2)} | "
            f"{format_number(r.ceiling)} | {format_number(r.success_of_ceiling)} | "
            f"{format_number(r.switches_median, 1)} | "
            f"{r.seeds if r.seeds else 'fixed'} x {r.episodes // max(r.seeds, 1)} |"
        )
    return "\n".join(lines) + "\n"


def table1_markdown(tab: pd.DataFrame, conv: pd.DataFrame) -> str:
    """The paper's Table I (success rate and CTR per agent and scenario) beside ours: final
    checkpoints pooled over the seeds, every rate with its 95% interval, the hindsight
    ceiling, and the episodes to convergence (median of the seeds, their range; the paper
    reports them for the single crossing)."""
    head = (
        "| agent | scenario | success [95% CI] | paper | collision [95% CI] | "
        "timeout [95% CI] | CTR [95% CI] | paper CTR | ceiling | episodes to convergence "
        "(median [range]) | paper | seeds x test episodes |\n" + "|---" * 12 + "|\n"
    )
    rows = []
    for r in tab[tab["checkpoint"] == "final"].itertuples(index=False):
        mine = conv[(conv["controller"] == r.controller) & (conv["scenario"] == r.scenario)]
        steps = mine["episodes_to_convergence"]
        conv_text = (
            f"{steps.median():,.0f} [{steps.min():,}-{steps.max():,}]" if len(steps) else "-"
        )
        paper_conv = PAPER_CONVERGENCE[r.controller] if r.scenario == "single" else np.nan
        rows.append(
            f"| {r.controller.upper()} | {r.scenario} | {format_ci(r, 'success_rate')} | "
            f"{format_number(r.paper_success_rate)} | {format_ci(r, 'collision_rate')} | "
            f"{format_ci(r, 'timeout_rate')} | {format_ci(r, 'ctr')} | "
            f"{format_number(r.paper_ctr, 2)} | "
            f"{format_number(r.ceiling)} | {conv_text} | "
            f"{'-' if pd.isna(paper_conv) else f'{paper_conv:,.0f}'} | "
            f"{r.seeds} x {r.episodes // max(r.seeds, 1)} |"
        )
    return head + "\n".join(rows) + "\n" if rows else "no final evaluations yet\n"


def markdown_table(rows: list[dict], fmt=str) -> str:
    """A markdown table of same-keyed dicts, the keys as its header; `fmt` writes a cell."""
    frame = pd.DataFrame(rows)
    head = "| " + " | ".join(frame.columns) + " |\n|" + "---|" * len(frame.columns) + "\n"
    return head + "".join("| " + " | ".join(map(fmt, r)) + " |\n" for r in frame.to_numpy())


def format_ci(row, name: str) -> str:
    """``value [lo, hi]`` of a table row's rate (a named tuple or a Series); "-" if absent."""
    value = getattr(row, name, np.nan)
    if pd.isna(value):
        return "-"
    return f"{value:.3f} [{getattr(row, name + '_lo'):.3f}, {getattr(row, name + '_hi'):.3f}]"


def format_number(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; "-" if absent."""
    return "-" if pd.isna(value) else f"{value:.{digits}f}"


def safety_note(cfg: ReproduceConfig) -> str:
    """A line under the tables when the checkpoints were scored with a safety layer
    (TrainConfig.safety); none for runs scored as trained."""
    layer = cfg.train.safety
    if not layer.applies():
        return ""
    parts = ["the infeasible mask (MPC only)"] if layer.infeasible_mask else []
    if layer.infeasible_fallback != "all":
        parts.append(f"the {layer.infeasible_fallback.replace('_', '-')} fallback")
    if layer.gate_threshold > 0:
        parts.append(f"the uncertainty gate at {layer.gate_threshold:g}")
    return f"\nThe checkpoints were scored with {' and '.join(parts)} (train.safety).\n"


def summarise(cfg: ReproduceConfig, out: Path) -> dict:
    out = Path(out)
    tab = table(cfg, out)
    tab.to_csv(out / "table.csv", index=False, float_format="%.4f")
    note = safety_note(cfg)
    (out / "table.md").write_text(
        table_markdown(tab) + note if len(tab) else "no evaluations yet\n"
    )
    conv = convergence(cfg, out)
    conv.to_csv(out / "convergence.csv", index=False)
    (out / "table1.md").write_text(
        table1_markdown(tab, conv) + note if len(tab) else "no evaluations yet\n"
    )
    dcross(cfg, out).to_csv(out / "dcross.csv", index=False, float_format="%.4f")
    curves(cfg, out)
    result = {"rows": len(tab)}
    (out / "reproduce_summary.json").write_text(json.dumps(result) + "\n")
    return result


LAST_EVAL_COLUMNS = ["q_last_success", "q_last_collision", "action_gap_median", "lost_to_fixed"]


def variant_evals(cfg: ReproduceConfig, folder: Path) -> list[pd.DataFrame]:
    """evals.csv of every finished run of one (single-cell) variant."""
    controller, scenario = cfg.controllers[0], cfg.scenarios[0]
    seeds = finished_seeds(cfg, folder, controller, scenario)
    return [
        pd.read_csv(folder / "runs" / run_name(controller, scenario, s) / "evals.csv")
        for s in seeds
    ]


def sweep_table(configs: dict[str, ReproduceConfig], out: Path) -> pd.DataFrame:
    """Rows: each variant's final and best checkpoints, then the first variant's fixed
    actions; columns: `table`'s plus the last training evaluation's diagnostics."""
    rows, fixed = [], None
    for name, cfg in configs.items():
        folder = out / name
        if not folder.is_dir():
            continue
        tab = table(cfg, folder).assign(variant=name)
        learned = tab[tab["seeds"] > 0].copy()
        last = [ev.iloc[-1] for ev in variant_evals(cfg, folder)]
        for column in LAST_EVAL_COLUMNS:
            values = [row[column] for row in last if column in row]
            learned[f"last_eval_{column}"] = sum(values) / len(values) if values else float("nan")
        rows.append(learned)
        if fixed is None and (tab["seeds"] == 0).any():
            fixed = tab[tab["seeds"] == 0].assign(variant="fixed actions")
    frames = rows + ([fixed] if fixed is not None else [])
    if not frames:
        return pd.DataFrame()
    tab = pd.concat(frames, ignore_index=True)
    return tab[["variant", *[c for c in tab.columns if c != "variant"]]]


def sweep_curves(configs: dict[str, ReproduceConfig], out: Path) -> Path:
    """Success rate and Q before collisions of the training evaluations, mean over seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    lowest, sizes, seeds = 1.0, set(), set()
    for name, cfg in configs.items():
        evs = variant_evals(cfg, out / name) if (out / name).is_dir() else []
        if not evs:
            continue
        sizes |= _evaluation_sizes(evs)
        seeds.add(cfg.eval_seed)
        label = f"{name} ({len(evs)} seed{'s' * (len(evs) > 1)})"
        for ax, column in zip(axes, ("success_rate", "q_last_collision"), strict=True):
            frame = pd.concat([ev.set_index("after_episodes")[column] for ev in evs], axis=1)
            ax.plot(frame.index, frame.mean(axis=1), marker=".", label=label)
            if column == "success_rate" and frame.notna().any().any():
                lowest = min(lowest, float(frame.mean(axis=1).min()))
    episodes = "/".join(f"{n:,}" for n in sorted(sizes)) or "the"
    seed_text = f", seed {'/'.join(map(str, sorted(seeds)))}" if seeds else ""
    axes[0].set(
        ylabel=f"success rate ({episodes} evaluation episodes{seed_text})",
        # from 0.4 unless a curve goes lower: then from the tenth below it
        ylim=(max(0.0, min(0.4, np.floor((lowest - 0.02) * 10) / 10)), 1.0),
    )
    axes[1].set(ylabel="mean Q at the last decision before a collision")
    axes[1].axhline(-1.0, color="grey", lw=0.8)
    axes[1].annotate("collision reward", (0.01, -1.0), xycoords=("axes fraction", "data"))
    for ax in axes:
        ax.set(xlabel="training episodes")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_sweep_summary(configs: dict[str, ReproduceConfig], out: Path) -> pd.DataFrame:
    """table.csv, table.md and curves.png in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    tab = sweep_table(configs, out)
    tab.to_csv(out / "table.csv", index=False, float_format="%.4f")
    (out / "table.md").write_text(sweep_table_markdown(tab) if len(tab) else "no runs\n")
    sweep_curves(configs, out)
    return tab


def sweep_table_markdown(tab: pd.DataFrame) -> str:
    lines = table_markdown(tab).splitlines()
    columns = [f"last_eval_{c}" for c in LAST_EVAL_COLUMNS]
    lines[0] += " " + " | ".join(columns) + " |"
    lines[1] += "---|" * len(columns)
    for i, (_, row) in enumerate(tab.iterrows()):
        cells = ["-" if pd.isna(row.get(c)) else f"{row[c]:.3f}" for c in columns]
        lines[i + 2] += " " + " | ".join(cells) + " |"
    return "\n".join(lines) + "\n"


def summarise_sweep(configs: dict, out: Path):
    """Each started variant's tables and curves, then table.md / table.csv / curves.png across
    the variants (rebuilt from the files alone: `--summary-only`)."""
    out = Path(out)
    for name, cfg in configs.items():
        if (out / name).is_dir():
            summarise(cfg, out / name)
    return write_sweep_summary(configs, out)
