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

N_ROWS = 8  # inequality rows per step (table above); input rows are kept apart
STATUS = {0: "solved", 1: "max_iter", 2: "numerical"}


@njit(cache=True)
def _rows(n, c_stop, alpha_n, v_max, a_min, a_max, lower, upper, soft):
    """Row matrix C (n, 8, 4), right-hand side b (n, 8) and activity mask of the table above."""
    C = np.zeros((n, N_ROWS, 4))
    b = np.zeros((n, N_ROWS))
    act = np.zeros((n, N_ROWS), dtype=np.bool_)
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
        act[k, 0:5] = True
        C[k, 5, 0] = 1.0
        C[k, 5, 3] = sig
        b[k, 5] = lower[k]
        act[k, 5] = np.isfinite(lower[k])
        C[k, 6, 0] = -1.0
        C[k, 6, 1] = -alpha_n if k == n - 1 else 0.0
        C[k, 6, 3] = sig
        b[k, 6] = -upper[k]
        act[k, 6] = np.isfinite(upper[k])
        C[k, 7, 3] = 1.0
        act[k, 7] = soft
        for i in range(N_ROWS):
            if not act[k, i]:
                b[k, i] = 0.0
    return C, b, act


@njit(cache=True)
def _rollout(A, B, x0, u, X):
    """X[0] = x0, X[k + 1] = A X[k] + B u[k] (in place)."""
    X[0] = x0
    for k in range(u.shape[0]):
        for i in range(3):
            X[k + 1, i] = A[i, 0] * X[k, 0] + A[i, 1] * X[k, 1] + A[i, 2] * X[k, 2] + B[i] * u[k]


@njit(cache=True, fastmath=True)
def _factor(A, B, hx, hu, C, act, w, wu, soft, Hk, Ru, mxs, mss):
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
        m_s = 0.0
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
        mss[k] = m_s if soft else 1.0
        for i in range(3):
            for j in range(3):
                P[i, j] += Q[i, j]
                if soft:
                    P[i, j] -= mxs[k, i] * mxs[k, j] / m_s
        # input k: u_k = -(Hk x_k + B'p + rho) / Ru
        for i in range(3):
            PB[i] = P[i, 0] * B[0] + P[i, 1] * B[1] + P[i, 2] * B[2]
        ru = hu + wu[k, 0] + wu[k, 1] + B[0] * PB[0] + B[1] * PB[1] + B[2] * PB[2]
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
def _solve(A, B, Hk, Ru, mxs, mss, gy, gu, soft, dX, du, ds):
    """Newton directions from the factorisation and the gradients ``gy`` (n, 4), ``gu`` (n,):
    min 1/2 d'(H + C'WC) d + g'd subject to the linearised dynamics, dX[0] = 0."""
    n = Ru.shape[0]
    p = np.zeros(3)
    pa = np.zeros(3)
    kf = np.zeros(n)
    for k in range(n - 1, -1, -1):
        for i in range(3):
            q = gy[k, i]
            if soft:
                q -= mxs[k, i] * gy[k, 3] / mss[k]
            p[i] += q
        kf[k] = -(gu[k] + B[0] * p[0] + B[1] * p[1] + B[2] * p[2]) / Ru[k]
        for i in range(3):
            pa[i] = A[0, i] * p[0] + A[1, i] * p[1] + A[2, i] * p[2] + Hk[k, i] * kf[k]
        p[:] = pa
    dX[0, :] = 0.0
    for k in range(n):
        hdx = Hk[k, 0] * dX[k, 0] + Hk[k, 1] * dX[k, 1] + Hk[k, 2] * dX[k, 2]
        du[k] = -hdx / Ru[k] + kf[k]
        for i in range(3):
            dX[k + 1, i] = (
                A[i, 0] * dX[k, 0] + A[i, 1] * dX[k, 1] + A[i, 2] * dX[k, 2] + B[i] * du[k]
            )
        if soft:
            mdx = mxs[k, 0] * dX[k + 1, 0] + mxs[k, 1] * dX[k + 1, 1] + mxs[k, 2] * dX[k + 1, 2]
            ds[k] = -(mdx + gy[k, 3]) / mss[k]
        else:
            ds[k] = 0.0


@njit(cache=True, fastmath=True)
def _max_step(t, dt, z, dz, act, tu, dtu, zu, dzu):
    """Largest alpha <= 1 keeping t + alpha dt >= 0 and z + alpha dz >= 0 on active rows."""
    alpha = 1.0
    n = t.shape[0]
    for k in range(n):
        for r in range(N_ROWS):
            if act[k, r]:
                if dt[k, r] < 0.0:
                    alpha = min(alpha, -t[k, r] / dt[k, r])
                if dz[k, r] < 0.0:
                    alpha = min(alpha, -z[k, r] / dz[k, r])
        for r in range(2):
            if dtu[k, r] < 0.0:
                alpha = min(alpha, -tu[k, r] / dtu[k, r])
            if dzu[k, r] < 0.0:
                alpha = min(alpha, -zu[k, r] / dzu[k, r])
    return alpha


@njit(cache=True, fastmath=True)
def solve_ocp(A, B, x0, hx, gx, hu, ws, C, b, act, j_max, u, s, soft, tol, max_iter, mu0, t_min):
    """Solve the QP from the initial jerks ``u`` (n,) and slacks ``s`` (n,), both updated in place.

    Returns (status, iterations, states X (n + 1, 3), row multipliers z (n, 8), input
    multipliers zu (n, 2)): status 0 solved (complementarity, primal and dual residuals <= tol,
    relative to the data's scale), 1 iteration cap, 2 numerical failure.
    """
    n = u.shape[0]
    X = np.zeros((n + 1, 3))
    _rollout(A, B, x0, u, X)
    t = np.ones((n, N_ROWS))
    z = np.ones((n, N_ROWS))
    tu = np.ones((n, 2))
    zu = np.ones((n, 2))
    y = np.zeros((n, 4))
    g = np.zeros((n, N_ROWS))  # row values C y - b
    m = 0
    for k in range(n):
        for r in range(N_ROWS):
            m += 1 if act[k, r] else 0
    m += 2 * n
    scale = 1.0 + max(np.abs(gx).max(), ws, hu * j_max)
    # work arrays
    gy = np.zeros((n, 4))
    gu = np.zeros(n)
    w = np.zeros((n, N_ROWS))
    wu = np.zeros((n, 2))
    rp = np.zeros((n, N_ROWS))
    rpu = np.zeros((n, 2))
    rc = np.zeros((n, N_ROWS))
    rcu = np.zeros((n, 2))
    Hk = np.zeros((n, 3))
    Ru = np.zeros(n)
    mxs = np.zeros((n, 3))
    mss = np.ones(n)
    b_scale = 1.0 + np.abs(b).max()
    dX = np.zeros((n + 1, 3))
    du = np.zeros(n)
    ds = np.zeros(n)
    dt = np.zeros((n, N_ROWS))
    dz = np.zeros((n, N_ROWS))
    dtu = np.zeros((n, 2))
    dzu = np.zeros((n, 2))
    dta = np.zeros((n, N_ROWS))
    dza = np.zeros((n, N_ROWS))
    dtua = np.zeros((n, 2))
    dzua = np.zeros((n, 2))
    lam = np.zeros(3)
    lam2 = np.zeros(3)
    gyl = np.zeros((n, 4))
    gul = np.zeros(n)
    first = True
    for it in range(max_iter + 1):
        # ---- residuals: rows, complementarity, Lagrangian gradient
        for k in range(n):
            y[k, 0:3] = X[k + 1]
            y[k, 3] = s[k] if soft else 0.0
            for r in range(N_ROWS):
                if act[k, r]:
                    g[k, r] = (
                        C[k, r, 0] * y[k, 0]
                        + C[k, r, 1] * y[k, 1]
                        + C[k, r, 2] * y[k, 2]
                        + C[k, r, 3] * y[k, 3]
                        - b[k, r]
                    )
                else:
                    g[k, r] = 0.0
        if first:  # start inside, centred: t from the row values, t z = mu0
            for k in range(n):
                for r in range(N_ROWS):
                    t[k, r] = max(g[k, r], t_min) if act[k, r] else 1.0
                    z[k, r] = mu0 / t[k, r]
                tu[k, 0] = max(u[k] + j_max, t_min)
                tu[k, 1] = max(j_max - u[k], t_min)
                zu[k, 0] = mu0 / tu[k, 0]
                zu[k, 1] = mu0 / tu[k, 1]
            first = False
        mu = 0.0
        rp_max = 0.0
        for k in range(n):
            for r in range(N_ROWS):
                if act[k, r]:
                    rp[k, r] = g[k, r] - t[k, r]
                    mu += t[k, r] * z[k, r]
                    rp_max = max(rp_max, abs(rp[k, r]))
            rpu[k, 0] = u[k] + j_max - tu[k, 0]
            rpu[k, 1] = j_max - u[k] - tu[k, 1]
            mu += tu[k, 0] * zu[k, 0] + tu[k, 1] * zu[k, 1]
            rp_max = max(rp_max, abs(rpu[k, 0]), abs(rpu[k, 1]))
        mu /= m
        # Lagrangian gradient in (y, u) and the dual residual along the dynamics (adjoint pass)
        for k in range(n):
            for i in range(3):
                gy[k, i] = hx[k, i] * y[k, i] + gx[k, i]
            gy[k, 3] = ws if soft else 0.0
            for r in range(N_ROWS):
                if act[k, r]:
                    for i in range(4):
                        gy[k, i] -= C[k, r, i] * z[k, r]
            gu[k] = hu * u[k] - zu[k, 0] + zu[k, 1]
        rd_max = 0.0
        lam[:] = 0.0
        for k in range(n - 1, -1, -1):  # lam: adjoint of x_{k+1}
            for i in range(3):
                lam2[i] = gy[k, i] + A[0, i] * lam[0] + A[1, i] * lam[1] + A[2, i] * lam[2]
            lam[:] = lam2
            rd_max = max(rd_max, abs(gu[k] + B[0] * lam[0] + B[1] * lam[1] + B[2] * lam[2]))
            if soft:
                rd_max = max(rd_max, abs(gy[k, 3]))
        if mu <= tol * scale and rp_max <= tol * b_scale and rd_max <= tol * scale:
            return 0, it, X, z, zu
        if it == max_iter:
            return 1, it, X, z, zu
        for k in range(n):
            for r in range(N_ROWS):
                w[k, r] = z[k, r] / t[k, r] if act[k, r] else 0.0
            wu[k, 0] = zu[k, 0] / tu[k, 0]
            wu[k, 1] = zu[k, 1] / tu[k, 1]
        _factor(A, B, hx, hu, C, act, w, wu, soft, Hk, Ru, mxs, mss)
        # ---- predictor (affine) and corrector: the same LQ factorisation pattern
        sigma_mu = 0.0
        for phase in range(2):
            for k in range(n):
                for r in range(N_ROWS):
                    if act[k, r]:
                        rc[k, r] = sigma_mu - t[k, r] * z[k, r]
                        if phase == 1:
                            rc[k, r] -= dta[k, r] * dza[k, r]
                for r in range(2):
                    rcu[k, r] = sigma_mu - tu[k, r] * zu[k, r]
                    if phase == 1:
                        rcu[k, r] -= dtua[k, r] * dzua[k, r]
            # LQ gradient: grad f - C'(z + rc / t - w rp), i.e. gy + C'z - C'(...)
            gyl[:] = gy
            gul[:] = gu
            for k in range(n):
                for r in range(N_ROWS):
                    if act[k, r]:
                        f = rc[k, r] / t[k, r] - w[k, r] * rp[k, r]
                        for i in range(4):
                            gyl[k, i] -= C[k, r, i] * f
                fu0 = rcu[k, 0] / tu[k, 0] - wu[k, 0] * rpu[k, 0]
                fu1 = rcu[k, 1] / tu[k, 1] - wu[k, 1] * rpu[k, 1]
                gul[k] -= fu0 - fu1
            _solve(A, B, Hk, Ru, mxs, mss, gyl, gul, soft, dX, du, ds)
            for k in range(n):
                for r in range(N_ROWS):
                    if act[k, r]:
                        dt[k, r] = (
                            C[k, r, 0] * dX[k + 1, 0]
                            + C[k, r, 1] * dX[k + 1, 1]
                            + C[k, r, 2] * dX[k + 1, 2]
                            + C[k, r, 3] * ds[k]
                            + rp[k, r]
                        )
                        dz[k, r] = (rc[k, r] - z[k, r] * dt[k, r]) / t[k, r]
                    else:
                        dt[k, r] = 0.0
                        dz[k, r] = 0.0
                dtu[k, 0] = du[k] + rpu[k, 0]
                dtu[k, 1] = -du[k] + rpu[k, 1]
                for r in range(2):
                    dzu[k, r] = (rcu[k, r] - zu[k, r] * dtu[k, r]) / tu[k, r]
            alpha = _max_step(t, dt, z, dz, act, tu, dtu, zu, dzu)
            if phase == 0:
                mu_aff = 0.0
                for k in range(n):
                    for r in range(N_ROWS):
                        if act[k, r]:
                            mu_aff += (t[k, r] + alpha * dt[k, r]) * (z[k, r] + alpha * dz[k, r])
                    for r in range(2):
                        mu_aff += (tu[k, r] + alpha * dtu[k, r]) * (zu[k, r] + alpha * dzu[k, r])
                mu_aff /= m
                sigma_mu = (mu_aff / mu) ** 3 * mu
                dta[:] = dt
                dza[:] = dz
                dtua[:] = dtu
                dzua[:] = dzu
        alpha = min(1.0, 0.99 * alpha)
        if not np.isfinite(alpha) or alpha <= 0.0:
            return 2, it, X, z, zu
        for k in range(n):
            u[k] += alpha * du[k]
            s[k] += alpha * ds[k]
            for r in range(N_ROWS):
                if act[k, r]:
                    t[k, r] += alpha * dt[k, r]
                    z[k, r] += alpha * dz[k, r]
            for r in range(2):
                tu[k, r] += alpha * dtu[k, r]
                zu[k, r] += alpha * dzu[k, r]
        _rollout(A, B, x0, u, X)
    return 1, max_iter, X, z, zu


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
        status, iters, _, _, _ = solve_ocp(
            self._A, self._B, xr, hx, gx, hu, ws, C, b, act, cfg.j_max_mps3, u, s, soft,
            cfg.ipm_tol, cfg.ipm_max_iter, max(ws, 1.0) * cfg.ipm_mu0_scale, 1.0,
        )  # fmt: skip
        if status != 0:
            return QPAnswer(None, f"ipm {STATUS[status]}", iters)
        return QPAnswer(u, "ipm", iters)
