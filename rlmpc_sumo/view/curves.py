"""Figures: the intention speed profiles (paper, Fig. 4b) and training curves (paper, Fig. 6)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never open a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from rlmpc_sumo.errors import ConfigError  # noqa: E402
from rlmpc_sumo.scenario.geometry import CrossingGeometry  # noqa: E402
from rlmpc_sumo.sim.traffic import (  # noqa: E402
    BackgroundCar,
    Intention,
    TrafficConfig,
    advance,
    traffic_accels,
)
from rlmpc_sumo.view.colours import INTENTION_COLOURS  # noqa: E402


def intention_profiles(
    cfg: TrafficConfig,
    dt_s: float = 0.033,
    duration_s: float = 15.0,
    spawn_speed_mps: float = 15.0,
    spawn_distance_m: float = 50.0,
    ego_passes_s: float = 9.0,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Speed over time of one car per intention approaching a crossing; the ego clears the
    crossing at `ego_passes_s`. Pure Python: the same law the co-simulation commands to SUMO."""
    crossing = CrossingGeometry(0, 100.0, 100.0, 1.6, 1.6, 150.0, ("x0_in", "x0_out"), 3.2)
    profiles = {}
    for intention in Intention:
        car = BackgroundCar(
            "car",
            crossing,
            intention,
            100.0 - spawn_distance_m,
            spawn_speed_mps,
            spawn_speed_mps,
            spawn_distance_m,
        )
        times, speeds = [], []
        for k in range(int(duration_s / dt_s)):
            t = k * dt_s
            (a,) = traffic_accels([car], {0: t >= ego_passes_s}, cfg)
            advance(car, a, dt_s)
            times.append(t)
            speeds.append(car.speed_mps)
        profiles[intention.value] = (np.array(times), np.array(speeds))
    return profiles


def png_path(out: Path) -> Path:
    """The file a figure is written to: OUT as given (without a suffix, a PNG image under that
    very name: `figure_format`); a suffix matplotlib cannot write (a typo: .jpgg) is a
    ConfigError naming the ones it can."""
    out = Path(out)
    if not out.suffix:
        return out
    formats = FigureCanvasBase.get_supported_filetypes()
    if out.suffix[1:].lower() not in formats:
        raise ConfigError(
            f"--out {out}: cannot write {out.suffix} figures; end the name in one of "
            f"{', '.join('.' + f for f in sorted(formats))} (no suffix: a PNG image)"
        )
    return out


def figure_format(out: Path) -> str:
    """The format of the figure file `out`: its suffix's, or PNG without one (savefig would
    write OUT.png instead, a name the user did not give)."""
    return Path(out).suffix[1:].lower() or "png"


def save_figure(fig, out: Path, dpi: int) -> None:
    """Write `fig` to `out` in `figure_format`, its folder made if missing (as `analyze --out`
    makes its folder)."""
    try:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"cannot make folder {Path(out).parent}: {exc.strerror}; choose another --out"
        ) from None
    fig.savefig(out, dpi=dpi, format=figure_format(out))


def plot_intentions(out: Path, cfg: TrafficConfig | None = None, ego_passes_s: float = 9.0) -> Path:
    out = png_path(out)
    profiles = intention_profiles(cfg or TrafficConfig(), ego_passes_s=ego_passes_s)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, (t, v) in profiles.items():
        ax.plot(t, v, color=INTENTION_COLOURS[name], label=name.replace("_", " "))
    ax.axvline(ego_passes_s, color="grey", ls="--", lw=1, label="ego has passed")
    ax.set(xlabel="time [s]", ylabel="speed [m/s]", title="Speed profiles of the intentions")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    plt.close(fig)
    return Path(out)


DIAGNOSTIC_PANELS = [  # (title, y label, [(evals.csv column, line style, marker)])
    (
        "Q calibration (last decision)",
        "mean Q of the chosen action",
        [
            ("q_last_success", "-", "o"),
            ("q_last_collision", "--", "x"),
            ("q_last_timeout", ":", "^"),
        ],
    ),
    ("Action gap", "median best - second Q", [("action_gap_median", "-", ".")]),
    (
        "Action switches",
        "per episode (mean; median dashed)",
        [
            ("switches_mean", "-", "."),
            ("switches_median", "--", "."),
        ],
    ),
    (
        "Hindsight",
        "share of evaluation episodes",
        [("lost_to_fixed", "-", "."), ("fixed_ceiling", ":", "s")],
    ),
]
# the legend's words for the evals.csv columns
COLUMN_LABELS = {
    "q_last_success": "ending in success",
    "q_last_collision": "ending in collision",
    "q_last_timeout": "ending in timeout",
    "action_gap_median": "median gap",
    "switches_mean": "mean",
    "switches_median": "median",
    "lost_to_fixed": "lost, a fixed action wins",
    "fixed_ceiling": "some fixed action wins (ceiling)",
}
TERMINAL_REWARDS = {"success": 1.0, "collision": -1.0, "timeout": 0.5}  # drawn as grey lines


def plot_training_curves(run_dirs: list[Path], out: Path) -> Path:
    """Per run: success rate (95% CI band) and the learning diagnostics of its evaluations
    (Q calibration beside the terminal rewards, action gap, switches, episodes lost that a
    fixed action wins) against training episodes. Panels without data say so."""
    out = png_path(out)
    runs = list(map(Path, run_dirs))
    fig, axes = plt.subplots(1, 1 + len(DIAGNOSTIC_PANELS), figsize=(22, 3.8), sharex=True)
    for run in runs:
        ev, label = _run_evals(run)
        x = ev["after_episodes"]
        line = axes[0].plot(x, ev["success_rate"], marker="o", label=label)[0]
        axes[0].fill_between(x, ev["success_rate_lo"], ev["success_rate_hi"], alpha=0.2)
        for ax, (_, _, columns) in zip(axes[1:], DIAGNOSTIC_PANELS, strict=True):
            for column, style, marker in columns:
                if column in ev and ev[column].notna().any():
                    words = COLUMN_LABELS.get(column, column)
                    ax.plot(
                        x,
                        ev[column],
                        style,
                        marker=marker,
                        color=line.get_color(),
                        label=words if len(runs) == 1 else f"{words} ({run.name})",
                    )
    _label_panels(axes)
    fig.tight_layout()
    out = png_path(out)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return Path(out)


def _run_evals(run: Path):
    """A run's evals.csv and its legend label; a ConfigError when it has no evaluations."""
    import json

    import pandas as pd

    path = run / "evals.csv"
    if not path.is_file():
        raise ConfigError(f"{path} not found: is {run} a training run folder?")
    try:
        ev = pd.read_csv(path)
    except pd.errors.EmptyDataError:  # a zero-byte file: not even the header
        ev = pd.DataFrame()
    if ev.empty:
        raise ConfigError(f"{path} has no evaluations yet: nothing to plot for {run}")
    cfg = json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}
    env = cfg.get("env", {})
    return ev, f"{run.name} ({env.get('controller', '?')}, {env.get('scenario', '?')})"


def _label_panels(axes) -> None:
    """Axis labels, titles, the terminal rewards on the Q panel, legends, grids."""
    axes[0].set(
        xlabel="training episodes",
        ylabel="success rate (greedy evaluation)",
        ylim=(0, 1.02),
        title="Success rate",
    )
    axes[0].legend(fontsize=7)
    for ax, (title, ylabel, _) in zip(axes[1:], DIAGNOSTIC_PANELS, strict=True):
        ax.set(xlabel="training episodes", ylabel=ylabel, title=title)
        if title.startswith("Q calibration"):
            for name, value in TERMINAL_REWARDS.items():
                ax.axhline(value, color="grey", lw=0.8)
                ax.annotate(
                    f"{name} reward",
                    (0.01, value),
                    xycoords=("axes fraction", "data"),
                    fontsize=7,
                    color="grey",
                    va="bottom",
                )
        if ax.lines:
            ax.legend(fontsize=6)
        else:
            ax.text(0.5, 0.5, "not in evals.csv\n(older run)", ha="center", transform=ax.transAxes)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # episodes are whole


__all__ = ["intention_profiles", "plot_intentions", "plot_training_curves"]
