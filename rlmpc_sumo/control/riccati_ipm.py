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

N_ROWS = 10  # inequality rows per step: the table above, then u >= -j_max and -u >= -j_max
N_Y = 5  # a step's variables y = [p, v, a, s] of x_{k+1} and its input u_k
STATUS = {0: "solved", 1: "max_iter", 2: "numerical"}


@njit(cache=True)
def _rows(n, c_stop, alpha_n, v_max, a_min, a_max, j_max, lower, upper, soft):
    """Row matrix C (n, 10, 5), right-hand side b (n, 10) and activity mask of the rows."""
    C = np.zeros((n, N_ROWS, N_Y))
    b = np.zeros((n, N_ROWS))
    act = np.ones((n, N_ROWS), dtype=np.bool_)
    sig = 1.0 if soft else 0.0
    for k in range(n):
        C[k, 0, 1] = 1.0
        C[k, 1, 1] = -1.0
        b[k, 1] = -v_max
        C[k, 2, 2] = 1.0
        b[k, 2] = a_min
        C[k, 3, 2] = -1.0
        b[k, 3] = -a_max
        C[k, 4, 1] = c_stop
        C[k, 4, 2] = 1.0
        C[k, 5, 0] = 1.0
        C[k, 5, 3] = sig
        C[k, 6, 0] = -1.0
        C[k, 6, 1] = -alpha_n if k == n - 1 else 0.0
        C[k, 6, 3] = sig
        C[k, 7, 3] = 1.0
        C[k, 8, 4] = 1.0
        b[k, 8] = -j_max
        C[k, 9, 4] = -1.0
        b[k, 9] = -j_max
        act[k, 5] = np.isfinite(lower[k])
        act[k, 6] = np.isfinite(upper[k])
        act[k, 7] = soft
        b[k, 5] = lower[k] if act[k, 5] else 0.0
        b[k, 6] = -upper[k] if act[k, 6] else 0.0
    return C, b, act


@njit(cache=True)
def _rollout(A, B, x0, u, X):
    """X[0] = x0, X[k + 1] = A X[k] + B u[k] (in place)."""
    X[0] = x0
    for k in range(u.shape[0]):
        for i in range(3):
            X[k + 1, i] = A[i, 0] * X[k, 0] + A[i, 1] * X[k, 1] + A[i, 2] * X[k, 2] + B[i] * u[k]


@njit(cache=True, fastmath=True)
def _factor(A, B, hx, hu, C, act, w, soft, Hk, Ru, mxs, mss):
    """Riccati factorisation of the Newton step's LQ problem (Hessian H + C'WC; see `_solve`).

    Per step: the coupling ``mxs`` (n, 3) and curvature ``mss`` (n,) of the slack (eliminated),
    and the gain data ``Hk = B'P A`` (n, 3), ``Ru = R + B'P B`` (n,) of the input.
    """
    n = Ru.shape[0]
    Q = np.zeros((3, 3))
    P = np.zeros((3, 3))
    PA = np.zeros((3, 3))
    PB = np.zeros(3)
    h = np.zeros(3)
    for k in range(n - 1, -1, -1):
        # step k + 1's Hessian in x with the slack eliminated, added to the cost-to-go
        for i in range(3):
            for j in range(3):
                Q[i, j] = 0.0
            Q[i, i] = hx[k, i]
            mxs[k, i] = 0.0
        m_s, r_u = 0.0, hu
        for r in range(N_ROWS):
            if act[k, r]:
                wr = w[k, r]
                for i in range(3):
                    ci = C[k, r, i]
                    if ci != 0.0:
                        for j in range(3):
                            Q[i, j] += wr * ci * C[k, r, j]
                        mxs[k, i] += wr * ci * C[k, r, 3]
                m_s += wr * C[k, r, 3] * C[k, r, 3]
                r_u += wr * C[k, r, 4] * C[k, r, 4]
        mss[k] = m_s if soft else 1.0
        for i in range(3):
            for j in range(3):
                P[i, j] += Q[i, j]
                if soft:
                    P[i, j] -= mxs[k, i] * mxs[k, j] / m_s
        # input k: u_k = -(Hk x_k + B'p + rho) / Ru
        for i in range(3):
            PB[i] = P[i, 0] * B[0] + P[i, 1] * B[1] + P[i, 2] * B[2]
        ru = r_u + B[0] * PB[0] + B[1] * PB[1] + B[2] * PB[2]
        for j in range(3):
            h[j] = PB[0] * A[0, j] + PB[1] * A[1, j] + PB[2] * A[2, j]
        Hk[k, :] = h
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
    p = np.zeros(3)
    pa = np.zeros(3)
    kf = np.zeros(n)
    for k in range(n - 1, -1, -1):
        for i in range(3):
            q = gl[k, i]
            if soft:
                q -= mxs[k, i] * gl[k, 3] / mss[k]
            p[i] += q
        kf[k] = -(gl[k, 4] + B[0] * p[0] + B[1] * p[1] + B[2] * p[2]) / Ru[k]
        for i in range(3):
            pa[i] = A[0, i] * p[0] + A[1, i] * p[1] + A[2, i] * p[2] + Hk[k, i] * kf[k]
        p[:] = pa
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
def _direction(C, act, t, z, inv_t, w, rp, rc, gy, gl, A, B, Hk, Ru, mxs, mss, soft, dy, dt, dz):
    """One Newton direction for the complementarity target ``rc`` (rows): dy, dt, dz; returns
    the largest step in (0, 1] that keeps t and z non-negative."""
    n = t.shape[0]
    for k in range(n):  # LQ gradient: gy - C'(rc / t - w rp)
        for i in range(N_Y):
            gl[k, i] = gy[k, i]
        for r in range(N_ROWS):
            if act[k, r]:
                f = rc[k, r] * inv_t[k, r] - w[k, r] * rp[k, r]
                for i in range(N_Y):
                    gl[k, i] -= C[k, r, i] * f
    _solve(A, B, Hk, Ru, mxs, mss, gl, soft, dy)
    alpha = 1.0
    for k in range(n):
        for r in range(N_ROWS):
            if act[k, r]:
                d = rp[k, r]
                for i in range(N_Y):
                    d += C[k, r, i] * dy[k, i]
                dt[k, r] = d
                dz[k, r] = (rc[k, r] - z[k, r] * d) * inv_t[k, r]
                if d < 0.0:
                    alpha = min(alpha, -t[k, r] / d)
                if dz[k, r] < 0.0:
                    alpha = min(alpha, -z[k, r] / dz[k, r])
    return alpha


@njit(cache=True, fastmath=True)
def solve_ocp(A, B, x0, hx, gx, hu, ws, C, b, act, u, s, soft, tol, max_iter, mu0):
    """Solve the QP from the initial jerks ``u`` (n,) and slacks ``s`` (n,), both updated in place.

    Returns (status, iterations, states X (n + 1, 3)): status 0 solved (complementarity, primal
    and dual residuals <= tol, relative to the data's scale), 1 iteration cap, 2 numerical.
    The start is the rollout of ``u`` with ``t = max(row value, 1)`` and ``z = mu0 / t``.
    """
    n = u.shape[0]
    X = np.zeros((n + 1, 3))
    _rollout(A, B, x0, u, X)
    y = np.zeros((n, N_Y))
    t = np.ones((n, N_ROWS))
    z = np.zeros((n, N_ROWS))
    inv_t = np.zeros((n, N_ROWS))
    w = np.zeros((n, N_ROWS))
    rp = np.zeros((n, N_ROWS))
    rc = np.zeros((n, N_ROWS))
    dt = np.zeros((n, N_ROWS))
    dz = np.zeros((n, N_ROWS))
    dta = np.zeros((n, N_ROWS))
    dza = np.zeros((n, N_ROWS))
    gy = np.zeros((n, N_Y))
    gl = np.zeros((n, N_Y))
    dy = np.zeros((n, N_Y))
    Hk = np.zeros((n, 3))
    Ru = np.zeros(n)
    mxs = np.zeros((n, 3))
    mss = np.ones(n)
    m = 0
    for k in range(n):
        for r in range(N_ROWS):
            m += 1 if act[k, r] else 0
    scale = 1.0 + max(np.abs(gx).max(), ws, hu * np.abs(b[:, 8]).max())
    b_scale = 1.0 + np.abs(b).max()
    for k in range(n):
        y[k, 0], y[k, 1], y[k, 2] = X[k + 1, 0], X[k + 1, 1], X[k + 1, 2]
        y[k, 3], y[k, 4] = s[k], u[k]
        for r in range(N_ROWS):
            if act[k, r]:
                g = -b[k, r]
                for i in range(N_Y):
                    g += C[k, r, i] * y[k, i]
                t[k, r] = max(g, 1.0)
                z[k, r] = mu0 / t[k, r]
    for it in range(max_iter + 1):
        # ---- residuals, complementarity, Lagrangian gradient, barrier weights (one pass)
        mu, rp_max = 0.0, 0.0
        for k in range(n):
            for i in range(3):
                gy[k, i] = hx[k, i] * y[k, i] + gx[k, i]
            gy[k, 3] = ws if soft else 0.0
            gy[k, 4] = hu * y[k, 4]
            for r in range(N_ROWS):
                if act[k, r]:
                    g = -b[k, r]
                    zr = z[k, r]
                    for i in range(N_Y):
                        g += C[k, r, i] * y[k, i]
                        gy[k, i] -= C[k, r, i] * zr
                    rp[k, r] = g - t[k, r]
                    rp_max = max(rp_max, abs(rp[k, r]))
                    mu += t[k, r] * zr
                    inv_t[k, r] = 1.0 / t[k, r]
                    w[k, r] = zr * inv_t[k, r]
        mu /= m
        # dual residual along the dynamics: adjoint lam_{k+1} of x_{k+1}, reduced input gradient
        rd_max, l0, l1, l2 = 0.0, 0.0, 0.0, 0.0
        for k in range(n - 1, -1, -1):
            n0 = gy[k, 0] + A[0, 0] * l0 + A[1, 0] * l1 + A[2, 0] * l2
            n1 = gy[k, 1] + A[0, 1] * l0 + A[1, 1] * l1 + A[2, 1] * l2
            n2 = gy[k, 2] + A[0, 2] * l0 + A[1, 2] * l1 + A[2, 2] * l2
            l0, l1, l2 = n0, n1, n2
            rd_max = max(rd_max, abs(gy[k, 4] + B[0] * l0 + B[1] * l1 + B[2] * l2))
            if soft:
                rd_max = max(rd_max, abs(gy[k, 3]))
        if mu <= tol * scale and rp_max <= tol * b_scale and rd_max <= tol * scale:
            return 0, it, X
        if it == max_iter:
            return 1, it, X
        _factor(A, B, hx, hu, C, act, w, soft, Hk, Ru, mxs, mss)
        # ---- predictor (affine scaling): complementarity target 0
        for k in range(n):
            for r in range(N_ROWS):
                rc[k, r] = -t[k, r] * z[k, r]
        alpha = _direction(
            C, act, t, z, inv_t, w, rp, rc, gy, gl, A, B, Hk, Ru, mxs, mss, soft, dy, dt, dz
        )
        mu_aff = 0.0
        for k in range(n):
            for r in range(N_ROWS):
                if act[k, r]:
                    mu_aff += (t[k, r] + alpha * dt[k, r]) * (z[k, r] + alpha * dz[k, r])
                    dta[k, r] = dt[k, r]
                    dza[k, r] = dz[k, r]
        sigma_mu = (mu_aff / m / mu) ** 3 * mu
        # ---- corrector: centring plus the second-order term of the affine step
        for k in range(n):
            for r in range(N_ROWS):
                rc[k, r] = sigma_mu - t[k, r] * z[k, r] - dta[k, r] * dza[k, r]
        alpha = _direction(
            C, act, t, z, inv_t, w, rp, rc, gy, gl, A, B, Hk, Ru, mxs, mss, soft, dy, dt, dz
        )
        alpha = min(1.0, 0.99 * alpha)
        if not np.isfinite(alpha) or alpha <= 0.0:
            return 2, it, X
        for k in range(n):
            for i in range(N_Y):
                y[k, i] += alpha * dy[k, i]
            for r in range(N_ROWS):
                if act[k, r]:
                    t[k, r] += alpha * dt[k, r]
                    z[k, r] += alpha * dz[k, r]
        for k in range(n):
            u[k] = y[k, 4]
            s[k] = y[k, 3]
        _rollout(A, B, x0, u, X)  # exact dynamics (the directions keep them up to rounding)
        for k in range(n):
            y[k, 0], y[k, 1], y[k, 2] = X[k + 1, 0], X[k + 1, 1], X[k + 1, 2]
    return 1, max_iter, X


class RiccatiBackend:
    """MPC backend "ipm": the three kinds of ``mpc.py``'s QP by `solve_ocp`, cold-started.

    ``soft``: the paper's cost plus ``slack_weight * sum s``; ``feasibility``: ``sum s`` alone
    (an LP: every input keeps the curvature of its jerk-limit barrier, so the Riccati step stays
    defined); ``hard``: the paper's cost, no slacks. Every solve starts from zero jerks, so its
    answer depends only on the problem (no warm start: an interior point gains little from one).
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
        self._alpha_n = 1.0 / c_stop if cfg.terminal_stop_distance else 0.0

    def set_reference(self, v_ref_mps: float) -> None:
        self._gx[:, 1] = -2.0 * self._w[:, 1] * v_ref_mps

    def reset(self) -> None:
        pass

    def solve(self, kind: str, x0, lower, upper):
        cfg, n = self.cfg, self.n
        soft = kind != "hard"
        C, b, act = _rows(
            n,
            self._c,
            self._alpha_n,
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
        u, s = np.zeros(n), np.zeros(n)
        xr = np.array([0.0, x0[1], x0[2]])
        status, iters, _ = solve_ocp(
            self._A, self._B, xr, hx, gx, hu, ws, C, b, act, u, s, soft,
            cfg.ipm_tol, cfg.ipm_max_iter, max(ws, 1.0) * cfg.ipm_mu0_scale,
        )  # fmt: skip
        if status != 0:
            return QPAnswer(None, f"ipm {STATUS[status]}", iters)
        return QPAnswer(u, "ipm", iters)
