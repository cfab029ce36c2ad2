"""The ego's longitudinal model: a triple integrator (position, speed, acceleration) driven by jerk.

Exact zero-order-hold discretisation, shared by the ego mirror and the MPC so that the plan and
the executed motion agree to floating-point precision.
"""

from dataclasses import dataclass

import numpy as np


def triple_integrator(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) with x_{k+1} = A x_k + B u_k, x = [p, v, a], u = jerk; exact for constant jerk."""
    A = np.array([[1.0, dt_s, dt_s**2 / 2], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
    B = np.array([dt_s**3 / 6, dt_s**2 / 2, dt_s])
    return A, B


@dataclass
class EgoState:
    """Ego state along its route (front bumper)."""

    position_m: float  # [m] distance of the front bumper from the start of the route
    speed_mps: float  # [m/s]
    accel_mps2: float  # [m/s^2]

    def as_array(self) -> np.ndarray:
        return np.array([self.position_m, self.speed_mps, self.accel_mps2])


class EgoModel:
    """Integrates jerk commands; the car never reverses: speed >= 0, position non-decreasing."""

    def __init__(self, dt_s: float, state: EgoState):
        self.dt_s = dt_s
        self._A, self._B = triple_integrator(dt_s)
        self.state = state

    def step(self, jerk_mps3: float) -> EgoState:
        """Advance one step with constant jerk; clamp at standstill instead of rolling backwards."""
        x = self._A @ self.state.as_array() + self._B * jerk_mps3
        p, v, a = float(x[0]), float(x[1]), float(x[2])
        # The cubic position can dip backwards within a step (strong braking at low speed
        # followed by a large jerk) even when the end speed is positive: a car stops instead.
        if v < 0.0 or p < self.state.position_m:
            p, v, a = self.state.position_m, 0.0, max(a, 0.0)
        self.state = EgoState(p, v, a)
        return self.state
