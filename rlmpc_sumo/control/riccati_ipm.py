"""A Riccati-structured primal-dual interior point for the ego MPC's QP (numba).

The MPC's QP (``mpc.py``) is an optimal-control problem with 3 states ``x = [p, v, a]``, one input
(the jerk ``u``) and, in its soft form, one position slack ``s`` per step. Every inequality is a
row over one step's ``y = [p, v, a, s]`` (or over its ``u``), ``c' y >= b``:

====  =========================  ===================================================
row   ``c' y >= b``              meaning
====  =========================  ===================================================
0     ``v >= 0``                 no reversing
1     ``-v >= -v_max``           speed limit
2     ``a >= a_min``             braking limit
3     ``-a >= -a_max``           acceleration limit
4     ``a + c_stop v >= 0``      viability (``mpc.py``)
5     ``p + s >= lower``         position lower bound (``s`` only in the soft form)
6     ``-p - alpha v + s >= -upper``  position upper bound; ``alpha = 1 / c_stop`` at step N
7     ``s >= 0``                 slack sign (soft form only)
====  =========================  ===================================================

plus ``-j_max <= u <= j_max``. A row whose bound is infinite is left out. The cost is
``sum_k 1/2 x_k' diag(hx_k) x_k + gx_k' x_k + 1/2 hu u_k^2 + ws s_k`` over steps 1..N (inputs
0..N-1), with ``x_0`` fixed.

Method: Mehrotra's predictor-corrector on the inequality slacks ``t = C y - b`` and their
multipliers ``z`` (Wright, *Primal-Dual Interior-Point Methods*, 1997; the Riccati treatment of
the Newton step as in Rao, Wright & Rawlings, JOTA 1998). Each Newton step is an unconstrained
LQ problem in the step directions; the slack ``s_k`` touches only step ``k``'s position, so it is
eliminated per step and the Riccati recursion has one input: a scalar division per step, no
matrix factorisation. The dynamics hold exactly along every iterate (the start is a rollout
and each direction satisfies the linearised dynamics), so the returned plan *is* the rollout of
its jerks. Cost per iteration: O(N) with small constants (about 10 us for N = 100).

All functions are compiled by numba on first use and cached on disk (``cache=True``).
"""

import numpy as np
from numba import njit

from rlmpc_sumo.control.qp_answer import QPAnswer

N_ROWS = 10  # inequality rows per step: the table above, then 8: u >= -j_max, 9: -u >= -j_max
N_Y = 5  # a step's variables y = [p, v, a, s] of x_{k+1} and its input u_k
STATUS = {0: "solved", 1: "max_iter", 2: "numerical"}


@njit(cache=True)
def _bounds(n, v_max, a_min, a_max, j_max, lower, upper, soft):
    """Right-hand sides b (n, 10) of the rows (table above) and their activity (1.0 or 0.0)."""
    b = np.zeros((n, N_ROWS))
    on = np.ones((n, N_ROWS))
    for k in range(n):
        b[k, 1], b[k, 2], b[k, 3] = -v_max, a_min, -a_max
        b[k, 8], b[k, 9] = -j_max, -j_max
        if np.isfinite(lower[k]):
            b[k, 5] = lower[k]
        else:
            on[k, 5] = 0.0
        if np.isfinite(upper[k]):
            b[k, 6] = -upper[k]
        else:
            on[k, 6] = 0.0
        on[k, 7] = 1.0 if soft else 0.0
    return b, on


@njit(cache=True, fastmath=True)
def _rows_times(y, c, alpha, sig, out):
    """out[r] = c_r' y for the 10 rows of one step (the table; ``alpha`` at this step)."""
    p, v, a, s, u = y[0], y[1], y[2], y[3], y[4]
    out[0], out[1], out[2], out[3] = v, -v, a, -a
    out[4] = c * v + a
    out[5] = p + sig * s
    out[6] = -p - alpha * v + sig * s
    out[7], out[8], out[9] = s, u, -u


@njit(cache=True, fastmath=True)
def _rows_transpose(f, c, alpha, sig, out):
    """out -= C' f for one step: the rows' pull on y = [p, v, a, s, u]."""
    out[0] -= f[5] - f[6]
    out[1] -= f[0] - f[1] + c * f[4] - alpha * f[6]
    out[2] -= f[2] - f[3] + f[4]
    out[3] -= sig * (f[5] + f[6]) + f[7]
    out[4] -= f[8] - f[9]


@njit(cache=True)
def _rollout(A, B, x0, u, X):
    """X[0] = x0, X[k + 1] = A X[k] + B u[k] (in place)."""
    X[0] = x0
    for k in range(u.shape[0]):
        for i in range(3):
            X[k + 1, i] = A[i, 0] * X[k, 0] + A[i, 1] * X[k, 1] + A[i, 2] * X[k, 2] + B[i] * u[k]


@njit(cache=True, fastmath=True)
def _factor(A, B, hx, hu, c, alpha, sig, w, Hk, Ru, mxs, mss):
    """Riccati factorisation of the Newton step's LQ problem (Hessian H + C'WC; see `_solve`).

    Per step: C'WC from the row weights ``w`` (table above), the slack's coupling ``mxs``
    (n, 3) and curvature ``mss`` (n,) (it is eliminated), and the input's gain data ``Hk =
    B'P A`` (n, 3), ``Ru = R + B'P B`` (n,).
    """
    n = Ru.shape[0]
    P = np.zeros((3, 3))
    PA = np.zeros((3, 3))
    PB = np.zeros(3)
    h = np.zeros(3)
    for k in range(n - 1, -1, -1):
        wk, al = w[k], alpha[k]
        # step k + 1's Hessian in x: diag(hx) + C'WC, then the slack eliminated
        P[0, 0] += hx[k, 0] + wk[5] + wk[6]
        P[0, 1] += al * wk[6]
        P[1, 0] += al * wk[6]
        P[1, 1] += hx[k, 1] + wk[0] + wk[1] + c * c * wk[4] + al * al * wk[6]
        P[1, 2] += c * wk[4]
        P[2, 1] += c * wk[4]
        P[2, 2] += hx[k, 2] + wk[2] + wk[3] + wk[4]
        mxs[k, 0] = sig * (wk[5] - wk[6])
        mxs[k, 1] = -al * sig * wk[6]
        mxs[k, 2] = 0.0
        mss[k] = sig * sig * (wk[5] + wk[6]) + wk[7] if sig > 0.0 else 1.0
        if sig > 0.0:
            for i in range(2):
                for j in range(2):
                    P[i, j] -= mxs[k, i] * mxs[k, j] / mss[k]
        # input k: u_k = -(Hk x_k + B'p + rho) / Ru
        for i in range(3):
            PB[i] = P[i, 0] * B[0] + P[i, 1] * B[1] + P[i, 2] * B[2]
        ru = hu + wk[8] + wk[9] + B[0] * PB[0] + B[1] * PB[1] + B[2] * PB[2]
        for j in range(3):
            h[j] = PB[0] * A[0, j] + PB[1] * A[1, j] + PB[2] * A[2, j]
        Hk[k, 0], Hk[k, 1], Hk[k, 2] = h[0], h[1], h[2]
        Ru[k] = ru
        # cost-to-go Hessian of x_k: A'PA - h h' / ru
        for i in range(3):
            for j in range(3):
                PA[i, j] = P[i, 0] * A[0, j] + P[i, 1] * A[1, j] + P[i, 2] * A[2, j]
        for i in range(3):
            for j in range(3):
                P[i, j] = A[0, i] * PA[0, j] + A[1, i] * PA[1, j] + A[2, i] * PA[2, j]
                P[i, j] -= h[i] * h[j] / ru


@njit(cache=True, fastmath=True)
def _solve(A, B, Hk, Ru, mxs, mss, gl, soft, dy):
    """Newton directions ``dy`` (n, 5) from the factorisation and the LQ gradient ``gl`` (n, 5):
    min 1/2 d'(H + C'WC) d + gl'd subject to the linearised dynamics (dx_0 = 0)."""
    n = Ru.shape[0]
    kf = np.zeros(n)
    p0, p1, p2 = 0.0, 0.0, 0.0  # linear term of the cost-to-go
    for k in range(n - 1, -1, -1):
        gs = gl[k, 3] / mss[k] if soft else 0.0
        p0 += gl[k, 0] - mxs[k, 0] * gs
        p1 += gl[k, 1] - mxs[k, 1] * gs
        p2 += gl[k, 2] - mxs[k, 2] * gs
        kf[k] = -(gl[k, 4] + B[0] * p0 + B[1] * p1 + B[2] * p2) / Ru[k]
        q0 = A[0, 0] * p0 + A[1, 0] * p1 + A[2, 0] * p2 + Hk[k, 0] * kf[k]
        q1 = A[0, 1] * p0 + A[1, 1] * p1 + A[2, 1] * p2 + Hk[k, 1] * kf[k]
        q2 = A[0, 2] * p0 + A[1, 2] * p1 + A[2, 2] * p2 + Hk[k, 2] * kf[k]
        p0, p1, p2 = q0, q1, q2
    x0, x1, x2 = 0.0, 0.0, 0.0  # dx_k
    for k in range(n):
        du = -(Hk[k, 0] * x0 + Hk[k, 1] * x1 + Hk[k, 2] * x2) / Ru[k] + kf[k]
        n0 = A[0, 0] * x0 + A[0, 1] * x1 + A[0, 2] * x2 + B[0] * du
        n1 = A[1, 0] * x0 + A[1, 1] * x1 + A[1, 2] * x2 + B[1] * du
        n2 = A[2, 0] * x0 + A[2, 1] * x1 + A[2, 2] * x2 + B[2] * du
        x0, x1, x2 = n0, n1, n2
        dy[k, 0], dy[k, 1], dy[k, 2], dy[k, 4] = x0, x1, x2, du
        if soft:
            dy[k, 3] = -(mxs[k, 0] * x0 + mxs[k, 1] * x1 + mxs[k, 2] * x2 + gl[k, 3]) / mss[k]
        else:
            dy[k, 3] = 0.0


@njit(cache=True, fastmath=True)
def _direction(
    c, alpha, sig, on, inv_t, inv_z, z, w, rp, rc, gy, A, B, Hk, Ru, mxs, mss, wk, dy, dt, dz
):
    """One Newton direction for the complementarity target ``rc`` (rows): dy, dt, dz; returns
    the largest step in (0, 1] that keeps t and z non-negative. ``wk``: (n, 10) work array.
    (Reciprocals and branch-free maxima: divisions and mispredicted branches were the cost.)"""
    n = z.shape[0]
    gl = np.empty((n, N_Y))
    for k in range(n):  # LQ gradient: gy - C'(rc / t - w rp)
        for r in range(N_ROWS):
            wk[k, r] = rc[k, r] * inv_t[k, r] - w[k, r] * rp[k, r]
        for i in range(N_Y):
            gl[k, i] = gy[k, i]
        _rows_transpose(wk[k], c, alpha[k], sig, gl[k])
    _solve(A, B, Hk, Ru, mxs, mss, gl, sig > 0.0, dy)
    ratio = 1.0  # max over rows of -dt / t and -dz / z: the step is 1 / ratio
    for k in range(n):
        _rows_times(dy[k], c, alpha[k], sig, dt[k])
        for r in range(N_ROWS):
            d = (dt[k, r] + rp[k, r]) * on[k, r]
            dt[k, r] = d
            dz[k, r] = (rc[k, r] - z[k, r] * d) * inv_t[k, r]
            ratio = max(ratio, -d * inv_t[k, r], -dz[k, r] * inv_z[k, r])
    return 1.0 / ratio


@njit(cache=True, fastmath=True)
def solve_ocp(A, B, x0, hx, gx, hu, ws, c, alpha, b, on, u, s, soft, tol, max_iter, mu0):
    """Solve the QP from the initial jerks ``u`` (n,) and slacks ``s`` (n,), both updated in place.

    ``c``: the viability slope; ``alpha`` (n,): the stop-point weight of row 6 per step; ``b``,
    ``on``: from `_bounds`. Returns (status, iterations, states X (n + 1, 3)): status 0 solved
    (complementarity, primal and dual residuals <= tol, relative to the data's scale), 1
    iteration cap, 2 numerical. The start is the rollout of ``u`` with ``t = max(row value, 1)``
    and ``z = mu0 / t`` on active rows (inactive rows: t = 1, z = 0, and they stay so).
    """
    n = u.shape[0]
    sig = 1.0 if soft else 0.0
    X = np.zeros((n + 1, 3))
    _rollout(A, B, x0, u, X)
    y = np.zeros((n, N_Y))
    t = np.ones((n, N_ROWS))
    z = np.zeros((n, N_ROWS))
    inv_t = np.ones((n, N_ROWS))
    inv_z = np.zeros((n, N_ROWS))
    w = np.zeros((n, N_ROWS))
    rp = np.zeros((n, N_ROWS))
    rc = np.zeros((n, N_ROWS))
    g = np.zeros((n, N_ROWS))
    dt = np.zeros((n, N_ROWS))
    dz = np.zeros((n, N_ROWS))
    dta = np.zeros((n, N_ROWS))
    dza = np.zeros((n, N_ROWS))
    wk = np.zeros((n, N_ROWS))
    gy = np.zeros((n, N_Y))
    dy = np.zeros((n, N_Y))
    Hk = np.zeros((n, 3))
    Ru = np.zeros(n)
    mxs = np.zeros((n, 3))
    mss = np.ones(n)
    m = on.sum()
    scale = 1.0 + max(np.abs(gx).max(), ws, hu * np.abs(b[:, 8]).max())
    b_scale = 1.0 + np.abs(b).max()
    for k in range(n):
        y[k, 0], y[k, 1], y[k, 2] = X[k + 1, 0], X[k + 1, 1], X[k + 1, 2]
        y[k, 3], y[k, 4] = s[k], u[k]
        _rows_times(y[k], c, alpha[k], sig, g[k])
        for r in range(N_ROWS):
            if on[k, r] > 0.0:
                t[k, r] = max(g[k, r] - b[k, r], 1.0)
                z[k, r] = mu0 / t[k, r]
    for it in range(max_iter + 1):
        # ---- residuals, complementarity, Lagrangian gradient, barrier weights (one pass)
        mu, rp_max = 0.0, 0.0
        for k in range(n):
            _rows_times(y[k], c, alpha[k], sig, g[k])
            for r in range(N_ROWS):
                rp[k, r] = (g[k, r] - b[k, r] - t[k, r]) * on[k, r]
                rp_max = max(rp_max, abs(rp[k, r]))
                mu += t[k, r] * z[k, r]
                inv_t[k, r] = 1.0 / t[k, r]
                inv_z[k, r] = on[k, r] / (z[k, r] + 1.0 - on[k, r])  # 0 on inactive rows
                w[k, r] = z[k, r] * inv_t[k, r]
            for i in range(3):
                gy[k, i] = hx[k, i] * y[k, i] + gx[k, i]
            gy[k, 3] = ws * sig
            gy[k, 4] = hu * y[k, 4]
            _rows_transpose(z[k], c, alpha[k], sig, gy[k])
        mu /= m
        # dual residual along the dynamics: adjoint lam_{k+1} of x_{k+1}, reduced input gradient
        rd_max, l0, l1, l2 = 0.0, 0.0, 0.0, 0.0
        for k in range(n - 1, -1, -1):
            n0 = gy[k, 0] + A[0, 0] * l0 + A[1, 0] * l1 + A[2, 0] * l2
            n1 = gy[k, 1] + A[0, 1] * l0 + A[1, 1] * l1 + A[2, 1] * l2
            n2 = gy[k, 2] + A[0, 2] * l0 + A[1, 2] * l1 + A[2, 2] * l2
            l0, l1, l2 = n0, n1, n2
            rd_max = max(rd_max, abs(gy[k, 4] + B[0] * l0 + B[1] * l1 + B[2] * l2))
            rd_max = max(rd_max, abs(gy[k, 3]) * sig)
        if mu <= tol * scale and rp_max <= tol * b_scale and rd_max <= tol * scale:
            return 0, it, X
        if it == max_iter:
            return 1, it, X
        _factor(A, B, hx, hu, c, alpha, sig, w, Hk, Ru, mxs, mss)
        # ---- predictor (affine scaling): complementarity target 0
        for k in range(n):
            for r in range(N_ROWS):
                rc[k, r] = -t[k, r] * z[k, r]
        step = _direction(
            c,
            alpha,
            sig,
            on,
            inv_t,
            inv_z,
            z,
            w,
            rp,
            rc,
            gy,
            A,
            B,
            Hk,
            Ru,
            mxs,
            mss,
            wk,
            dy,
            dt,
            dz,
        )
        mu_aff = 0.0
        for k in range(n):
            for r in range(N_ROWS):
                mu_aff += (t[k, r] + step * dt[k, r]) * (z[k, r] + step * dz[k, r])
                dta[k, r] = dt[k, r]
                dza[k, r] = dz[k, r]
        sigma_mu = (mu_aff / m / mu) ** 3 * mu
        # ---- corrector: centring plus the second-order term of the affine step
        for k in range(n):
            for r in range(N_ROWS):
                rc[k, r] = (sigma_mu - t[k, r] * z[k, r] - dta[k, r] * dza[k, r]) * on[k, r]
        step = _direction(
            c,
            alpha,
            sig,
            on,
            inv_t,
            inv_z,
            z,
            w,
            rp,
            rc,
            gy,
            A,
            B,
            Hk,
            Ru,
            mxs,
            mss,
            wk,
            dy,
            dt,
            dz,
        )
        step = min(1.0, 0.99 * step)
        if not np.isfinite(step) or step <= 0.0:
            return 2, it, X
        for k in range(n):
            for r in range(N_ROWS):
                t[k, r] += step * dt[k, r]
                z[k, r] += step * dz[k, r]
            u[k] = y[k, 4] + step * dy[k, 4]
            s[k] = y[k, 3] + step * dy[k, 3]
        _rollout(A, B, x0, u, X)  # exact dynamics (the directions keep them up to rounding)
        for k in range(n):
            y[k, 0], y[k, 1], y[k, 2] = X[k + 1, 0], X[k + 1, 1], X[k + 1, 2]
            y[k, 3], y[k, 4] = s[k], u[k]
    return 1, max_iter, X


class RiccatiBackend:
    """MPC backend "ipm": the three kinds of ``mpc.py``'s QP by `solve_ocp`, cold-started.

    ``soft``: the paper's cost plus ``slack_weight * sum s``; ``feasibility``: ``sum s`` alone
    (an LP: every input keeps the curvature of its jerk-limit barrier, so the Riccati step stays
    defined); ``hard``: the paper's cost, no slacks. A solve starts from zero jerks, or from the
    controller's ``start``: within one control step, the soft plan for the feasibility problem
    and the least-violation plan for the hard one (measured on env problems: 16 -> 11 and 13 ->
    11 median iterations). Nothing is carried from one control step to the next.
    """

    def __init__(self, cfg, A: np.ndarray, B: np.ndarray, c_stop: float):
        self.cfg, n = cfg, cfg.horizon
        self.n, self._A, self._B, self._c = n, A, B, c_stop
        w = np.tile([cfg.q_position, cfg.q_speed, cfg.q_accel], (n, 1))
        w[-1] = [cfg.terminal_q_position, cfg.terminal_q_speed, cfg.terminal_q_accel]
        self._w = w
        self._hx = 2.0 * w
        self._gx = np.zeros((n, 3))
        self._zero = np.zeros((n, 3))
        self._alpha = np.zeros(n)  # row 6's weight on v: the stop point at N
        self._alpha[-1] = 1.0 / c_stop if cfg.terminal_stop_distance else 0.0

    def set_reference(self, v_ref_mps: float) -> None:
        self._gx[:, 1] = -2.0 * self._w[:, 1] * v_ref_mps

    def reset(self) -> None:
        pass

    def solve(self, kind: str, x0, lower, upper, start=None):
        """``start``: (jerks, slacks) to begin from, e.g. the previous step's plan; else 0."""
        cfg, n = self.cfg, self.n
        soft = kind != "hard"
        b, on = _bounds(
            n,
            cfg.v_max_mps,
            cfg.a_min_mps2,
            cfg.a_max_mps2,
            cfg.j_max_mps3,
            lower[1:] - x0[0],
            upper[1:] - x0[0],
            soft,
        )
        feas = kind == "feasibility"
        hx, gx = (self._zero, self._zero) if feas else (self._hx, self._gx)
        hu = 0.0 if feas else 2.0 * cfg.r_jerk
        ws = 1.0 if feas else cfg.slack_weight
        u, s = (np.zeros(n), np.zeros(n)) if start is None else (start[0].copy(), start[1].copy())
        xr = np.array([0.0, x0[1], x0[2]])
        status, iters, _ = solve_ocp(
            self._A, self._B, xr, hx, gx, hu, ws, self._c, self._alpha, b, on, u, s, soft,
            cfg.ipm_tol, cfg.ipm_max_iter, max(ws, 1.0) * cfg.ipm_mu0_scale,
        )  # fmt: skip
        if status != 0:
            return QPAnswer(None, f"ipm {STATUS[status]}", iters)
        return QPAnswer(u, "ipm", iters)
