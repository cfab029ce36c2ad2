"""A crossing car's observed history: what a sensor and a map give, never its intention.

The samples run oldest first and end with the car's state now. Beside the car's own motion
along its route the history holds what the car reacts to and an observer sees too: the gap to
and the speed of the car ahead on its route, whether the ego has passed this car's crossing,
how far the ego's front still has to go until it has, and the ego's speed. Map facts (where
the junction starts on the car's route, the car's conflict zone) come with it. Neither the
car's intention nor its sliding-mode parameters are in it.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np

from rlmpc_sumo.errors import ConfigError


@dataclass(frozen=True)
class CarHistory:
    """One car's last seconds, sampled every `dt_s` (oldest first, the last sample is now)."""

    dt_s: float  # [s] time between two samples (the control step)
    dist_m: np.ndarray  # [m] front bumper to its crossing point along its route (>0 before)
    speed_mps: np.ndarray  # [m/s] its speed
    accel_mps2: np.ndarray  # [m/s^2] its acceleration over the step that ended at the sample
    ego_passed: np.ndarray  # [bool] the ego's rear had left this car's lane at the sample
    ego_to_pass_m: np.ndarray  # [m] the ego front's distance left until it has passed (<= 0 once
    # passed)
    ego_speed_mps: np.ndarray  # [m/s] the ego's speed
    lead_gap_m: np.ndarray  # [m] bumper gap to the nearest car ahead on its route (inf: none)
    lead_speed_mps: np.ndarray  # [m/s] that car's speed (0 where there is none)
    max_speed_mps: float  # [m/s] the highest speed seen since the car was first observed (a
    # tracker's running maximum; the car's wished speed is not observable)
    junction_start_m: float  # [m] map: the junction starts this far before the crossing point
    zone_enter_m: float  # [m] the car is in its zone from dist_m <= zone_enter_m ...
    zone_clear_m: float  # [m] ... until dist_m < -zone_clear_m (padded as the MPC pads it)

    def __post_init__(self) -> None:
        n = len(self.dist_m)
        columns = (self.speed_mps, self.accel_mps2, self.ego_passed, self.ego_to_pass_m)
        columns += (self.ego_speed_mps, self.lead_gap_m, self.lead_speed_mps)
        if n < 1 or any(len(c) != n for c in columns):
            raise ConfigError(f"a car history needs >= 1 sample in every column, got {n}")
        if self.dt_s <= 0:
            raise ConfigError(f"history dt_s must be > 0, got {self.dt_s}")

    def __len__(self) -> int:
        return len(self.dist_m)

    @property
    def now(self) -> tuple[float, float]:
        """([m], [m/s]): the car's distance to its crossing point and its speed now."""
        return float(self.dist_m[-1]), float(self.speed_mps[-1])


class HistoryBuffer:
    """A car's history as a controller keeps it: push one sample per control step; the last
    `window_steps` samples (and the running maximum of the speed) make the `CarHistory`."""

    def __init__(self, window_steps: int, dt_s: float, junction_start_m: float, zone_m):
        if window_steps < 1:
            raise ConfigError(f"history window must be >= 1 step, got {window_steps}")
        self.dt_s, self.junction_start_m = dt_s, junction_start_m
        self.zone_enter_m, self.zone_clear_m = zone_m
        self._rows: deque = deque(maxlen=window_steps)
        self.max_speed_mps = 0.0

    def push(self, dist_m, speed_mps, accel_mps2, ego_passed, ego_to_pass_m, ego_speed_mps,
             lead_gap_m=np.inf, lead_speed_mps=0.0):  # fmt: skip
        """One sample, in CarHistory's order (a car with none ahead: the defaults)."""
        row = (dist_m, speed_mps, accel_mps2, ego_passed, ego_to_pass_m, ego_speed_mps)
        self._rows.append((*row, lead_gap_m, lead_speed_mps))
        self.max_speed_mps = max(self.max_speed_mps, speed_mps)

    def history(self) -> CarHistory:
        cols = list(zip(*self._rows, strict=True))
        return CarHistory(
            self.dt_s,
            *(np.asarray(c, dtype=float) for c in cols[:3]),
            np.asarray(cols[3], dtype=bool),
            *(np.asarray(c, dtype=float) for c in cols[4:]),
            self.max_speed_mps,
            self.junction_start_m,
            self.zone_enter_m,
            self.zone_clear_m,
        )
