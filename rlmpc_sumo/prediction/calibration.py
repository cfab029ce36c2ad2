"""Split-conformal padding of predicted zone windows (Lindemann et al., RA-L 2023, the split form).

A window is the predicted occupancy [entry, exit) of a car's conflict zone within the MPC
horizon H (times measured from now, clipped at H: "at or after H"). Its score against the true
occupancy [e, x) (clipped the same way) is how far the truth sticks out of it, in units that
grow with how far ahead the entry is predicted:

    s = max(entry - e, x - exit) / (s0 + entry)

On calibration samples whose true occupancy is not empty within H, the ceil((n+1)(1-delta))-th
smallest score q pads every new window to [entry - q (s0 + entry), exit + q (s0 + entry)),
which then holds a new sample's true occupancy with probability >= 1 - delta (split conformal;
the samples exchangeable). Calibrated per mode: a mode's scores come from the samples of cars
whose true intention is that mode (labels are used offline only), so each mode's window covers
the cars of its own kind.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from rlmpc_sumo.errors import ConfigError

N_LEVELS = 401  # stored order statistics of the scores per mode (quantile levels 0..1)


def clipped(t_s, horizon_s: float) -> np.ndarray:
    """[s] times clipped to the horizon (inf and NaN-free inputs: anything >= H is H)."""
    return np.minimum(np.asarray(t_s, dtype=float), horizon_s)


def scores(entry_s, exit_s, true_entry_s, true_exit_s, horizon_s: float, s0_s: float):
    """Nonconformity of each predicted window against the truth (module docstring)."""
    e_hat, x_hat = clipped(entry_s, horizon_s), clipped(exit_s, horizon_s)
    e, x = clipped(true_entry_s, horizon_s), clipped(true_exit_s, horizon_s)
    return np.maximum(e_hat - e, x - x_hat) / (s0_s + e_hat)


def conformal_quantile(sorted_scores: np.ndarray, delta: float) -> float:
    """The ceil((n+1)(1-delta))-th smallest score; inf where n is too small for delta."""
    n = len(sorted_scores)
    k = math.ceil((n + 1) * (1.0 - delta))
    return math.inf if k > n or n == 0 else float(sorted_scores[k - 1])


def padded(entry_s, exit_s, q: float, horizon_s: float, s0_s: float):
    """([s], [s]) the window padded by q; an upper end at or past H is inf (to the end)."""
    e_hat, x_hat = clipped(entry_s, horizon_s), clipped(exit_s, horizon_s)
    lower = np.maximum(e_hat - q * (s0_s + e_hat), 0.0)
    upper = x_hat + q * (s0_s + e_hat)
    upper = np.where(upper >= horizon_s, math.inf, upper)
    return lower, upper


def covered(lower_s, upper_s, true_entry_s, true_exit_s, horizon_s: float) -> np.ndarray:
    """True where the window holds the true occupancy within H (trivially where it is empty)."""
    e, x = clipped(true_entry_s, horizon_s), clipped(true_exit_s, horizon_s)
    empty = e >= x
    return empty | ((np.asarray(lower_s) <= e) & (x <= np.minimum(upper_s, horizon_s)))


@dataclass(frozen=True)
class ModeCalibration:
    """One mode's calibration scores, kept as order statistics."""

    n: int  # calibration samples (true occupancy not empty within the horizon)
    levels: tuple[float, ...]  # the scores at quantile levels 0, 1/(N_LEVELS-1), ..., 1

    @classmethod
    def from_scores(cls, s: np.ndarray) -> "ModeCalibration":
        s = np.sort(np.asarray(s, dtype=float))
        if len(s) == 0:
            return cls(0, ())
        return cls(len(s), tuple(float(v) for v in np.quantile(s, np.linspace(0, 1, N_LEVELS))))

    def padding(self, delta: float) -> float:
        """q for this delta: the conformal order statistic, read from the stored levels."""
        n = self.n
        k = math.ceil((n + 1) * (1.0 - delta))
        if n == 0 or k > n:
            return math.inf
        level = (k - 1) / (n - 1) if n > 1 else 0.0
        return float(np.interp(level, np.linspace(0, 1, len(self.levels)), self.levels))


@dataclass(frozen=True)
class Calibration:
    """Per-mode calibrations of one predictor, for windows within `horizon_s`."""

    horizon_s: float  # [s] the horizon the windows were clipped to (the MPC's N dt)
    scale_offset_s: float  # [s] s0 of the score's scale s0 + entry
    modes: dict  # mode name -> ModeCalibration
    _paddings: dict = field(default_factory=dict, compare=False, repr=False)  # (mode, delta)
    # -> q, read once (the MPC pads every car's windows every control step)

    def padding(self, mode: str, delta: float) -> float:
        """q of `mode` at `delta`."""
        key = (mode, delta)
        if key not in self._paddings:
            if mode not in self.modes:
                raise ConfigError(
                    f"no calibration for mode {mode!r}; calibrated: {list(self.modes)}"
                )
            self._paddings[key] = self.modes[mode].padding(delta)
        return self._paddings[key]

    def window(self, mode: str, entry_s: float, exit_s: float, delta: float):
        """([s], [s]) the calibrated window of `mode` for a raw one."""
        q = self.padding(mode, delta)
        lower, upper = padded(entry_s, exit_s, q, self.horizon_s, self.scale_offset_s)
        return float(lower), float(upper)

    def to_dict(self) -> dict:
        return {
            "horizon_s": self.horizon_s,
            "scale_offset_s": self.scale_offset_s,
            "modes": {
                k: {"n": m.n, "levels": [round(v, 5) for v in m.levels]}
                for k, m in self.modes.items()
            },
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        modes = {k: ModeCalibration(int(m["n"]), tuple(m["levels"])) for k, m in d["modes"].items()}
        return cls(float(d["horizon_s"]), float(d["scale_offset_s"]), modes)


def calibrate(per_mode: dict, horizon_s: float, scale_offset_s: float = 0.5) -> Calibration:
    """`per_mode`: mode -> (entry, exit, true_entry, true_exit) arrays [s] of its calibration
    samples; the samples whose true occupancy is empty within H are left out."""
    modes = {}
    for name, (entry, exit_, t_entry, t_exit) in per_mode.items():
        e, x = clipped(t_entry, horizon_s), clipped(t_exit, horizon_s)
        keep = e < x
        s = scores(
            np.asarray(entry)[keep],
            np.asarray(exit_)[keep],
            e[keep],
            x[keep],
            horizon_s,
            scale_offset_s,
        )
        modes[name] = ModeCalibration.from_scores(s)
    return Calibration(horizon_s, scale_offset_s, modes)
