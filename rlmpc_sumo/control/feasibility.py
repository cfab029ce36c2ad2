"""Feasibility certificates for the infeasible mask: a plan that proves ``p_crash = 0``.

The env's infeasible mask (`MPCEgo.feasible_actions`) needs, at every decision, whether each
allowed action's MPC problem from the ego's current state is feasible: whether a cold-start
`MPCController.solve` of it would report ``p_crash = 0``. Under the exact p_crash rule that
solve reports ``p_crash = 1`` only when a least-violation problem (step 2, ``mpc.py``) finds
that no plan meets every bound under the hard limits (with ``terminal_braking``: when a
relaxation of the shortest-stop bound at N is infeasible; its tangent planes lie below the
shortest stop, so a plan that meets the shortest stop meets every one of them). Hence one plan
that

* meets every hard limit of the MPC (``0 <= v <= v_max``, ``a_min <= a <= a_max``, ``|u| <=
  j_max``, the viability line ``a + c v >= 0``) at k = 1..N, exactly, and
* keeps every position bound of the action by `CERTIFICATE_MARGIN_M`, the bound at N with the
  MPC's terminal rule (``p_N + shortest_stop(v_N, a_N)`` with ``terminal_braking``, else the
  stop point ``p_N + v_N / c``),

shows that the solve would say ``p_crash = 0``: a certificate. It can only prove feasibility;
an action without one is decided by the solve itself. Candidates cost one rollout each: the
driving controller's plan shifted by a step, the plans of the actions solved at this decision,
a hardest-braking rollout (every position as small as the limits allow: it certifies actions
bounded from above only, e.g. give way) and a hardest-acceleration one (bounded from below
only, e.g. take way). Each is checked by `plan_check.rollout_check`, the arithmetic the MPC
checks its own plans with. Equality with the full solves: tests/sumo/test_mask_certificates.py.
"""

import numpy as np
from numba import njit

from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.plan_check import rollout_check

CERTIFICATE_MARGIN_M = 0.01
"""[m] a candidate certifies an action only if it keeps each of the action's position bounds by
this much. The solve decides feasibility to ``feasibility_tol_m`` (1e-6 m) with an interior
point; a problem that holds a plan 1 cm inside its bounds is far from the boundary where its
numerics could decide otherwise, and 1 cm is the terminal braking rule's own charge
(``braking_tol_m``), so a plan the MPC itself drives with also certifies."""

CUSHION = 1e-9
"""[m/s^2] the braking and acceleration rollouts aim this far inside the acceleration limits and
the viability line, so that their rounding never breaks a hard limit (the check is exact)."""


@njit(cache=True, error_model="numpy")
def braking_jerks(A, B, x0, n, j_max, a_min, c_stop):
    """Jerks (n,) of the hardest braking from ``x0``: each step the smallest jerk that keeps
    ``a >= a_min``, ``a + c v >= 0`` and ``v >= 0`` at the next step (with `CUSHION`)."""
    u = np.empty(n)
    x = x0.copy()
    for k in range(n):
        nv = A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2]
        na = A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2]
        lo = -j_max
        lo = max(lo, (a_min + CUSHION - na) / B[2])
        lo = max(lo, (CUSHION - na - c_stop * nv) / (B[2] + c_stop * B[1]))
        lo = max(lo, -nv / B[1])
        u[k] = min(lo, j_max)
        x = _step(A, B, x, u[k])
    return u


@njit(cache=True, error_model="numpy")
def accel_jerks(A, B, x0, n, j_max, a_max, v_max):
    """Jerks (n,) of the hardest acceleration from ``x0``: the largest jerk that keeps ``a <=
    a_max`` and leaves room to ramp the acceleration down before ``v_max``, else a ramp down."""
    u = np.empty(n)
    x = x0.copy()
    for k in range(n):
        na = A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2]
        up = min(j_max, (a_max - CUSHION - na) / B[2])
        nxt = _step(A, B, x, up)
        a = max(nxt[2], 0.0)
        if nxt[1] + a * a / (2.0 * j_max) + a * B[2] > v_max - CUSHION:
            up = max(-j_max, -na / B[2])  # ramp towards a = 0
            nxt = _step(A, B, x, up)
        u[k] = up
        x = nxt
    return u


@njit(cache=True, error_model="numpy")
def _step(A, B, x, u):
    out = np.empty(3)
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2] + B[i] * u
    return out


@njit(cache=True, error_model="numpy")
def keeps_bounds(X, w_v, lower, upper, margin):
    """Whether the states X (N + 1, 3) keep ``lower_k + margin <= p_k`` and ``p_k (+ w_v v_N at
    N) <= upper_k - margin`` at k = 1..N."""
    n = X.shape[0] - 1
    for k in range(1, n + 1):
        top = X[k, 0] + (w_v * X[k, 1] if k == n else 0.0)
        if X[k, 0] < lower[k] + margin or top > upper[k] - margin:
            return False
    return True


def certificates_apply(cfg) -> bool:
    """Whether a certificate decides as the solve would: the exact p_crash rule (the "slack"
    rule's p_crash is the soft plan's slack, which a feasible problem may need) on the
    interior-point backend (the one the equality is tested on)."""
    return cfg.p_crash_rule == "exact" and cfg.backend == "ipm"


class Certifier:
    """Candidate plans from one state and the check of an action's bounds against them."""

    def __init__(self, ctrl, x0: np.ndarray):
        """``ctrl``: an `MPCController` (its limits, dynamics and terminal rule)."""
        self._ctrl, self._x0 = ctrl, np.asarray(x0, dtype=float)
        cfg = ctrl.cfg
        self._braking = cfg.terminal_braking
        self._stop_w = ctrl._stop_w
        self.plans: list[np.ndarray] = []  # the states (N + 1, 3) of each hard-limit plan

    def add(self, jerks) -> None:
        """Roll `jerks` out from the state; keep the plan if it meets every hard limit."""
        if jerks is None or not np.all(np.isfinite(jerks)):
            return
        c = self._ctrl
        none = np.full(c.n + 1, np.inf)
        _, X, worst, _ = rollout_check(
            c._A, c._B, self._x0, np.asarray(jerks, dtype=float), c.cfg.j_max_mps3, c._limits,
            c._c_stop, 0.0, 0.0, -none, none,
        )  # fmt: skip
        if worst <= 0.0:
            self.plans.append(X)

    def add_extremes(self) -> None:
        """The hardest-braking and the hardest-acceleration rollouts."""
        c, cfg = self._ctrl, self._ctrl.cfg
        A, B, x0, n = c._A, c._B, self._x0, c.n
        self.add(braking_jerks(A, B, x0, n, cfg.j_max_mps3, cfg.a_min_mps2, c._c_stop))
        self.add(accel_jerks(A, B, x0, n, cfg.j_max_mps3, cfg.a_max_mps2, cfg.v_max_mps))

    def certifies(self, lower: np.ndarray, upper: np.ndarray) -> bool:
        """Whether a kept plan meets the action's bounds (the module docstring's certificate)."""
        return any(self._meets(X, lower, upper) for X in self.plans)

    def _meets(self, X: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        m = CERTIFICATE_MARGIN_M
        shortest = self._braking and np.isfinite(upper[-1])  # the bound at N: the shortest stop
        if not keeps_bounds(X, 0.0 if shortest else self._stop_w, lower, upper, m):
            return False
        if not shortest:
            return True
        cfg = self._ctrl.cfg
        stop = shortest_stop(X[-1, 1], X[-1, 2], cfg.j_max_mps3, cfg.a_min_mps2)[0]
        return X[-1, 0] + stop <= upper[-1] - m
