"""Figures: the intention speed profiles (paper, Fig. 4b) and training curves (paper, Fig. 6)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never open a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rlmpc_sumo.scenario.geometry import CrossingGeometry  # noqa: E402
from rlmpc_sumo.sim.traffic import (  # noqa: E402
    BackgroundCar,
    Intention,
    TrafficConfig,
    advance,
    traffic_accels,
)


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


def plot_intentions(out: Path, cfg: TrafficConfig | None = None, ego_passes_s: float = 9.0) -> Path:
    profiles = intention_profiles(cfg or TrafficConfig(), ego_passes_s=ego_passes_s)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, (t, v) in profiles.items():
        ax.plot(t, v, label=name.replace("_", " "))
    ax.axvline(ego_passes_s, color="grey", ls="--", lw=1, label="ego has passed")
    ax.set(xlabel="time [s]", ylabel="speed [m/s]", title="Speed profiles of the intentions")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def plot_training_curves(run_dirs: list[Path], out: Path) -> Path:
    """Success rate (with its 95% CI band) of each run's evaluations against episodes."""
    import json

    import pandas as pd

    from rlmpc_sumo.errors import ConfigError

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for run in map(Path, run_dirs):
        path = run / "evals.csv"
        if not path.is_file():
            raise ConfigError(f"{path} not found: is {run} a training run folder?")
        ev = pd.read_csv(path)
        cfg = (
            json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}
        )
        env = cfg.get("env", {})
        label = f"{run.name} ({env.get('controller', '?')}, {env.get('scenario', '?')})"
        ax.plot(ev["after_episodes"], ev["success_rate"], marker="o", label=label)
        ax.fill_between(
            ev["after_episodes"], ev["success_rate_lo"], ev["success_rate_hi"], alpha=0.2
        )
    ax.set(
        xlabel="training episodes",
        ylabel="success rate (greedy evaluation)",
        ylim=(0, 1.02),
        title="Training curves",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


__all__ = ["intention_profiles", "plot_intentions", "plot_training_curves"]
