"""A sweep (or learner ablation): one `reproduce` folder per variant (shared settings + the
variant's overrides), and one table and figure across the variants (`rlmpc-sumo sweep`,
sweep.py, runs it).

The spec is a TOML file with a `[common]` reproduce config and `[variants.NAME]` tables merged
over it (results/configs/ablation_sm_single.toml). Per variant, the table gives the final (and
best) checkpoints on the held-out test episodes, with the hindsight ceiling and median
switches of `reproduce.table`, and the learning diagnostics of the runs' last training
evaluation (mean over the finished seeds); the fixed actions come once, from the first
variant (they do not depend on the learner).
"""

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from rlmpc_sumo.config import load_toml, with_overrides  # noqa: E402
from rlmpc_sumo.errors import ConfigError  # noqa: E402
from rlmpc_sumo.experiment.reproduce import (
    ReproduceConfig,
    _finished_seeds,
    _markdown,
    run_name,
    table,
)

LAST_EVAL_COLUMNS = ["q_last_success", "q_last_collision", "action_gap_median", "lost_to_fixed"]


def _nested(dotted: str, value) -> dict:
    """{"a.b.c": v} -> {"a": {"b": {"c": v}}}."""
    node: dict = {}
    keys = dotted.split(".")
    cur = node
    for key in keys[:-1]:
        cur = cur.setdefault(key, {})
    cur[keys[-1]] = value
    return node


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for key, value in b.items():
        out[key] = (
            _merge(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else value
        )
    return out


def grid_variants(grid: dict, path: Path) -> dict[str, dict]:
    """[grid] "a.b.c" = [v1, v2], ... -> one variant per combination, named "c=v1,..."."""
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{path} [grid] {key!r}: expected a non-empty list of values")
    variants: dict[str, dict] = {}
    if not grid:
        return variants
    for combo in itertools.product(*grid.values()):
        name = ",".join(f"{k.split('.')[-1]}={v}" for k, v in zip(grid, combo, strict=True))
        overrides: dict = {}
        for key, value in zip(grid, combo, strict=True):
            overrides = _merge(overrides, _nested(key, value))
        variants[name] = overrides
    return variants


def variant_configs(path: Path, base: ReproduceConfig | None = None) -> dict[str, ReproduceConfig]:
    """The variants of a sweep / ablation spec, each a complete ReproduceConfig: `base`
    (default `ReproduceConfig()`) with `[common]` plus each `[variants.NAME]` table over it, and
    one variant per combination of `[grid]`."""
    spec = load_toml(path)
    unknown = sorted(set(spec) - {"common", "variants", "grid"})
    if unknown or not (spec.get("variants") or spec.get("grid")):
        raise ConfigError(
            f"{path}: needs [common] and [variants.NAME] or [grid] tables (unknown: {unknown})"
        )
    base = base if base is not None else ReproduceConfig()
    common = with_overrides(base, spec.get("common", {}), f"{path} [common]")
    variants = dict(spec.get("variants", {}))
    for name, overrides in grid_variants(spec.get("grid", {}), path).items():
        if name in variants:
            raise ConfigError(f"{path}: grid point {name!r} is also a [variants] table")
        variants[name] = overrides
    return {
        name: with_overrides(common, overrides, f"{path} [variants.{name}]")
        for name, overrides in variants.items()
    }


def _evals(cfg: ReproduceConfig, folder: Path) -> list[pd.DataFrame]:
    """evals.csv of every finished run of one (single-cell) variant."""
    controller, scenario = cfg.controllers[0], cfg.scenarios[0]
    seeds = _finished_seeds(cfg, folder, controller, scenario)
    return [
        pd.read_csv(folder / "runs" / run_name(controller, scenario, s) / "evals.csv")
        for s in seeds
    ]


def ablation_table(configs: dict[str, ReproduceConfig], out: Path) -> pd.DataFrame:
    """Rows: each variant's final and best checkpoints, then the first variant's fixed
    actions; columns: reproduce.table's plus the last training evaluation's diagnostics."""
    rows, fixed = [], None
    for name, cfg in configs.items():
        folder = out / name
        if not folder.is_dir():
            continue
        tab = table(cfg, folder).assign(variant=name)
        learned = tab[tab["seeds"] > 0].copy()
        last = [ev.iloc[-1] for ev in _evals(cfg, folder)]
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


def ablation_curves(configs: dict[str, ReproduceConfig], out: Path) -> Path:
    """Success rate and Q before collisions of the training evaluations, mean over seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for name, cfg in configs.items():
        evs = _evals(cfg, out / name) if (out / name).is_dir() else []
        if not evs:
            continue
        label = f"{name} ({len(evs)} seed{'s' * (len(evs) > 1)})"
        for ax, column in zip(axes, ("success_rate", "q_last_collision"), strict=True):
            frame = pd.concat([ev.set_index("after_episodes")[column] for ev in evs], axis=1)
            ax.plot(frame.index, frame.mean(axis=1), marker=".", label=label)
    axes[0].set(ylabel="success rate (100 evaluation episodes)", ylim=(0.4, 1.0))
    axes[1].set(ylabel="mean Q at the last decision before a collision")
    axes[1].axhline(-1.0, color="grey", lw=0.8)
    axes[1].annotate("collision reward", (0.01, -1.0), xycoords=("axes fraction", "data"))
    for ax in axes:
        ax.set(xlabel="training episodes")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(configs: dict[str, ReproduceConfig], out: Path) -> pd.DataFrame:
    """table.csv, table.md and curves.png in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    tab = ablation_table(configs, out)
    tab.to_csv(out / "table.csv", index=False, float_format="%.4f")
    (out / "table.md").write_text(_markdown_with_diagnostics(tab) if len(tab) else "no runs\n")
    ablation_curves(configs, out)
    return tab


def _markdown_with_diagnostics(tab: pd.DataFrame) -> str:
    lines = _markdown(tab).splitlines()
    columns = [f"last_eval_{c}" for c in LAST_EVAL_COLUMNS]
    lines[0] += " " + " | ".join(columns) + " |"
    lines[1] += "---|" * len(columns)
    for i, (_, row) in enumerate(tab.iterrows()):
        cells = ["-" if pd.isna(row.get(c)) else f"{row[c]:.3f}" for c in columns]
        lines[i + 2] += " " + " | ".join(cells) + " |"
    return "\n".join(lines) + "\n"
