"""Recorded car tracks (rlmpc_sumo/rollout/car_tracks.py's columns) -> prediction samples.

A sample is one car at one control step (every `stride` steps, before it has left its zone):
its history window as the predictors see it (`windows`, the arrays `CarHistory` holds) and,
for scoring only, its intention label and its true zone entry and exit times from then on.
Offline only (pandas): the predictors themselves read `CarHistory`.
"""

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.history import CarHistory

WINDOW_COLUMNS = (
    "dist_m",
    "speed_mps",
    "accel_mps2",
    "ego_passed",
    "ego_to_pass_m",
    "ego_speed_mps",
    "lead_gap_m",
    "lead_speed_mps",
)


@dataclass
class Samples:
    """Aligned (samples,) arrays, (samples, W) for the windows."""

    dt_s: float  # [s] control step
    meta: pd.DataFrame  # episode, scenario, car, intention, time_s, end_s (one row a sample)
    windows: dict  # WINDOW_COLUMNS and "valid": (samples, W) arrays, oldest first
    v_wish_mps: np.ndarray  # [m/s] highest speed seen up to the sample
    junction_start_m: np.ndarray  # [m]
    zone_enter_m: np.ndarray  # [m]
    zone_clear_m: np.ndarray  # [m]
    true_entry_s: np.ndarray  # [s] from the sample's time (0: in the zone now; inf: never
    # before the episode ended; NaN-free)
    true_exit_s: np.ndarray  # [s] from the sample's time (inf: not before the episode ended)

    def __len__(self) -> int:
        return len(self.meta)

    @property
    def now(self) -> tuple[np.ndarray, np.ndarray]:
        return self.windows["dist_m"][:, -1], self.windows["speed_mps"][:, -1]

    @property
    def remaining_s(self) -> np.ndarray:
        """[s] from the sample to the episode's end: the truth is known that far."""
        return self.meta["end_s"].to_numpy() - self.meta["time_s"].to_numpy()

    def known_within(self, horizon_s: float) -> np.ndarray:
        """The true occupancy within `horizon_s` is known (exit seen, or the episode ran on)."""
        return np.isfinite(self.true_exit_s) | (self.remaining_s >= horizon_s)

    def history(self, i: int) -> CarHistory:
        """Sample i as the `CarHistory` a predictor is given."""
        ok = self.windows["valid"][i]
        cols = {k: self.windows[k][i][ok] for k in WINDOW_COLUMNS}
        cols["ego_passed"] = cols["ego_passed"].astype(bool)
        return CarHistory(
            self.dt_s,
            **cols,
            max_speed_mps=float(self.v_wish_mps[i]),
            junction_start_m=float(self.junction_start_m[i]),
            zone_enter_m=float(self.zone_enter_m[i]),
            zone_clear_m=float(self.zone_clear_m[i]),
        )

    def subset(self, keep: np.ndarray) -> "Samples":
        return Samples(
            self.dt_s,
            self.meta[keep].reset_index(drop=True),
            {k: v[keep] for k, v in self.windows.items()},
            *(getattr(self, f)[keep] for f in _ARRAYS),
        )


_ARRAYS = (
    "v_wish_mps", "junction_start_m", "zone_enter_m", "zone_clear_m", "true_entry_s",
    "true_exit_s",
)  # fmt: skip


def control_step(tracks: pd.DataFrame) -> float:
    steps = tracks[tracks["step"] > 0]
    if steps.empty:
        raise ConfigError("the tracks hold no step after the reset: record longer episodes")
    return float((steps["time_s"] / steps["step"]).median())


def build_samples(tracks: pd.DataFrame, window_s: float = 2.0, stride: int = 6) -> Samples:
    """Samples every `stride` control steps of every car not yet out of its zone, each with
    its last `window_s` of history (fewer samples where the car was seen for less)."""
    if tracks.empty:
        raise ConfigError("no car tracks to build prediction samples from")
    tracks = tracks.sort_values(["episode", "car", "step"], kind="stable").reset_index(drop=True)
    dt = control_step(tracks)
    width = max(1, int(round(window_s / dt)) + 1)
    track_id = tracks.groupby(["episode", "car"], sort=False).ngroup().to_numpy()
    start = np.r_[0, np.flatnonzero(np.diff(track_id)) + 1]
    first = np.repeat(start, np.diff(np.r_[start, len(tracks)]))
    d = tracks["dist_m"].to_numpy()
    v_max = tracks.groupby(track_id)["speed_mps"].cummax().to_numpy()
    pick = (tracks["step"].to_numpy() % stride == 0) & (d >= -tracks["zone_clear_m"].to_numpy())
    rows = np.flatnonzero(pick)
    idx = rows[:, None] - (width - 1) + np.arange(width)[None, :]
    valid = idx >= first[rows][:, None]
    idx = np.where(valid, idx, first[rows][:, None])
    windows = {k: tracks[k].to_numpy()[idx] for k in WINDOW_COLUMNS}
    windows["ego_passed"] = windows["ego_passed"].astype(bool)
    windows["valid"] = valid
    t = tracks["time_s"].to_numpy()[rows]
    entry = tracks["entry_s"].to_numpy()[rows]
    exit_ = tracks["exit_s"].to_numpy()[rows]
    meta = tracks.loc[rows, ["episode", "scenario", "car", "intention", "time_s", "end_s"]]
    return Samples(
        dt,
        meta.reset_index(drop=True),
        windows,
        v_max[rows],
        tracks["junction_start_m"].to_numpy()[rows],
        tracks["zone_enter_m"].to_numpy()[rows],
        tracks["zone_clear_m"].to_numpy()[rows],
        np.where(np.isnan(entry), math.inf, np.maximum(entry - t, 0.0)),
        np.where(np.isnan(exit_), math.inf, exit_ - t),
    )
