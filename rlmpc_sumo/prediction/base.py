"""The prediction interface: a car's history -> its zone occupancy over the horizon, as modes.

A `Predictor` turns a `CarHistory` into a `ZonePrediction`: one or more modes (an intention the
car may have), each with its probability, its predicted distance to the crossing point at
k = 0..N, the steps' zone entry and exit times, and, once calibrated (calibration.py), a padded
window [lower_s, upper_s] that holds the car's true occupancy with probability >= 1 - delta.
The MPC binds the modes whose probability reaches `PredictionConfig.mode_threshold`
(`ZonePrediction.occupancy`).
"""

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.history import CarHistory

MODELS = ("constant_velocity", "intention")


@dataclass
class PredictionConfig:
    """Which predictor builds the MPC's occupancy windows, and how it is calibrated."""

    model: str = "constant_velocity"  # "constant_velocity" (the paper's, today's) or
    # "intention" (belief over take way / give way / cautious, fitted mode motions)
    delta: float = 0.05  # [-] miscoverage of the calibrated windows: each holds the true
    # occupancy with probability >= 1 - delta on the calibration episodes
    mode_threshold: float = 0.1  # [-] a mode binds the MPC once its probability reaches this
    fit_file: str | None = None  # fitted parameters and calibration (JSON); None: the
    # packaged rlmpc_sumo/prediction/data/default_fit.json
    history_s: float = 2.0  # [s] how far back a car's history reaches (the belief's window)
    calibrated: bool = False  # use the calibrated windows (True) or the raw predicted ones

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(
                f"unknown prediction model {self.model!r}; choose from {', '.join(MODELS)}"
            )
        if not 0.0 < self.delta < 1.0:
            raise ConfigError(f"prediction.delta must be in (0, 1), got {self.delta}")
        if not 0.0 <= self.mode_threshold <= 1.0:
            raise ConfigError(
                f"prediction.mode_threshold must be in [0, 1], got {self.mode_threshold}"
            )
        if self.history_s <= 0.0:
            raise ConfigError(f"prediction.history_s must be > 0, got {self.history_s}")

    @property
    def is_constant_velocity(self) -> bool:
        """Today's prediction (the paper's): the bounds read each car's distance and speed, no
        history is kept and no predictor runs."""
        return self.model == "constant_velocity" and not self.calibrated


@dataclass(frozen=True)
class Mode:
    """One thing the car may do over the horizon."""

    name: str  # "constant_velocity", "take_way", "give_way" or "cautious"
    probability: float  # [-] the belief in it (the modes' probabilities sum to 1)
    dist_m: np.ndarray  # [m] predicted front distance to the crossing point at k = 0..N
    entry_s: float  # [s] first step time in its zone (0: in it now; inf: not within N)
    exit_s: float  # [s] first step time out of it after the entry (inf: not within N)
    lower_s: float  # [s] calibrated window start (= entry_s uncalibrated)
    upper_s: float  # [s] calibrated window end, exclusive (= exit_s uncalibrated; inf: to N)

    def occupancy(self, t_s: np.ndarray) -> np.ndarray:
        """Boolean mask over the step times `t_s`: inside this mode's window."""
        return (t_s >= self.lower_s) & (t_s < self.upper_s)


@dataclass(frozen=True, eq=False)
class ZonePrediction:
    """A car's predicted occupancy of its conflict zone, as modes. Equal only to itself (its
    modes hold arrays): an MPC input that carries it compares by identity."""

    modes: tuple[Mode, ...]

    @property
    def most_likely(self) -> Mode:
        return max(self.modes, key=lambda m: m.probability)

    def bound_modes(self, threshold: float) -> tuple[Mode, ...]:
        """The modes the MPC must respect: probability >= threshold (the most likely always)."""
        top = self.most_likely
        return tuple(m for m in self.modes if m.probability >= threshold or m is top)

    def occupancy(self, t_s: np.ndarray, threshold: float) -> np.ndarray:
        """Union of the bound modes' windows over the step times `t_s`."""
        masks = [m.occupancy(t_s) for m in self.bound_modes(threshold)]
        return np.logical_or.reduce(masks)

    def probabilities(self) -> dict[str, float]:
        return {m.name: m.probability for m in self.modes}


class Predictor(Protocol):
    """What every predictor offers; its only input about the car is the `CarHistory`."""

    name: str

    def predict(
        self,
        history: CarHistory,
        horizon_steps: int,
        dt_s: float,
        ego_pass_s: float | None = None,
    ) -> ZonePrediction:
        """Modes over k = 0..horizon_steps; `ego_pass_s` [s] from now: when the ego will have
        passed this car's crossing (e.g. from the MPC's plan); None: the ego at constant speed."""
        ...


def zone_times(dist_m: np.ndarray, dt_s: float, enter_m: float, clear_m: float):
    """([s], [s]) first step time in the zone (-clear_m <= d <= enter_m) and the first step
    time out of it after that; inf where that does not happen within the steps given.
    `dist_m` may be (N+1,) or (batch, N+1)."""
    d = np.atleast_2d(dist_m)
    inside = (d >= -clear_m) & (d <= enter_m)
    k_in = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    after = (d < -clear_m) & (np.arange(d.shape[1]) >= np.maximum(k_in, 0)[:, None])
    k_out = np.where(after.any(axis=1), after.argmax(axis=1), -1)
    entry = np.where(k_in >= 0, k_in * dt_s, math.inf)
    exit_ = np.where((k_out >= 0) & (k_in >= 0), k_out * dt_s, math.inf)
    if np.ndim(dist_m) == 1:
        return float(entry[0]), float(exit_[0])
    return entry, exit_


def check_horizon(horizon_steps: int, dt_s: float) -> None:
    if horizon_steps < 1 or dt_s <= 0:
        raise ConfigError(
            f"prediction horizon must be >= 1 step and dt_s > 0, got {horizon_steps}, {dt_s}"
        )
