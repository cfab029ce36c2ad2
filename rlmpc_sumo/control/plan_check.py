"""The controller's check of a backend's jerks: exact rollout, hard-limit and bound violations.

One compiled call per candidate plan (numba): the numpy version of the same arithmetic cost
about as much as the interior point itself (measured: 42 % of the MPC's time on env problems).
"""

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def rollout_check(A, B, x0, jerks, j_max, limits, c_stop, w_v, w_a, lower, upper):
    """Rollout of the clipped ``jerks`` from ``x0``, with its violations.

    ``limits = (v_max, a_min, a_max)``; ``w_v``, ``w_a``: the weights of v_N and a_N in the
    upper bound at N (the terminal row: the stop point ``1 / c_stop, 0``; 0, 0 for none).
    Returns (clipped jerks (N,), states (N + 1, 3), largest hard-limit violation over k = 1..N
    (speed, acceleration, viability a + c v >= 0), per-step bound violations (N,), k = 1..N).
    """
    n = jerks.shape[0]
    v_max, a_min, a_max = limits
    u = np.empty(n)
    X = np.empty((n + 1, 3))
    X[0] = x0
    worst = 0.0
    for k in range(n):
        u[k] = min(max(jerks[k], -j_max), j_max)
        for i in range(3):
            X[k + 1, i] = A[i, 0] * X[k, 0] + A[i, 1] * X[k, 1] + A[i, 2] * X[k, 2] + B[i] * u[k]
        v, a = X[k + 1, 1], X[k + 1, 2]
        worst = max(worst, -v, v - v_max, a_min - a, a - a_max, -(a + c_stop * v))
    return u, X, worst, bound_violations(X, w_v, w_a, lower, upper)


@njit(cache=True, error_model="numpy")
def bound_violations(X, w_v, w_a, lower, upper):
    """[m] per-step violation of ``lower_k <= p_k``, ``p_k (+ w_v v_N + w_a a_N at N) <=
    upper_k``."""
    n = X.shape[0] - 1
    out = np.empty(n)
    for k in range(n):
        top = X[k + 1, 0] + (w_v * X[k + 1, 1] + w_a * X[k + 1, 2] if k == n - 1 else 0.0)
        out[k] = max(lower[k + 1] - X[k + 1, 0], top - upper[k + 1], 0.0)
    return out


@njit(cache=True, error_model="numpy")
def all_finite(x):
    """Whether every entry of the 1-D array ``x`` is finite (np.isfinite(x).all(), without its
    temporaries: the controller asks it of every candidate plan)."""
    for k in range(x.shape[0]):
        if not np.isfinite(x[k]):
            return False
    return True


@njit(cache=True, error_model="numpy")
def any_nan(lower, upper):
    """Whether a bound of ``lower`` or ``upper`` (1-D) is NaN."""
    for k in range(lower.shape[0]):
        if np.isnan(lower[k]):
            return True
    for k in range(upper.shape[0]):
        if np.isnan(upper[k]):
            return True
    return False
