"""The paper's prediction: the car keeps its speed. One mode, probability 1.

`dist_m` is computed with exactly the float operations of `ConstraintBuilder.predicted_dist`
(d - v * (arange(N + 1) * dt)), so an MPC that takes it from here builds the same bounds.
"""

import numpy as np

from rlmpc_sumo.prediction.base import Mode, ZonePrediction, check_horizon, zone_times
from rlmpc_sumo.prediction.calibration import Calibration
from rlmpc_sumo.prediction.history import CarHistory

NAME = "constant_velocity"


def constant_velocity_dist(dist_m: float, speed_mps: float, horizon_steps: int, dt_s: float):
    """[m] d - v t at t = k dt, k = 0..N (ConstraintBuilder.predicted_dist's arithmetic)."""
    return dist_m - speed_mps * (np.arange(horizon_steps + 1) * dt_s)


class ConstantVelocityPredictor:
    """d_k = d - v k dt from the last sample of the history; windows padded if calibrated."""

    name = NAME

    def __init__(self, calibration: Calibration | None = None, delta: float = 0.05):
        self.calibration, self.delta = calibration, delta

    def predict(
        self, history: CarHistory, horizon_steps: int, dt_s: float, ego_pass_s=None
    ) -> ZonePrediction:
        check_horizon(horizon_steps, dt_s)
        d, v = history.dist_m[-1], history.speed_mps[-1]
        dist = constant_velocity_dist(float(d), float(v), horizon_steps, dt_s)
        entry, exit_ = zone_times(dist, dt_s, history.zone_enter_m, history.zone_clear_m)
        lower, upper = entry, exit_
        if self.calibration is not None:
            lower, upper = self.calibration.window(NAME, entry, exit_, self.delta)
        return ZonePrediction((Mode(NAME, 1.0, dist, entry, exit_, lower, upper),))
