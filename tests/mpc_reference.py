"""An independent formulation of the MPC's QPs (not the controller's matrices), solved by clarabel.

Used by tests/unit/test_mpc.py, tests/unit/test_mpc_fixture.py (imported as `mpc_reference`:
tests/ is on sys.path as conftest.py's folder) and by scripts/make_mpc_fixture.py for the
reference answers of the recorded problems in tests/data/mpc_fixture.npz. It takes only the
weights and limits from the package (``MPCConfig``): the dynamics are written out here, so a wrong
discretisation in ``vehicle.kinematics`` cannot pass by agreeing with itself.
"""

import clarabel
import numpy as np
import scipy.sparse as sp

from rlmpc_sumo.control.mpc import MPCConfig


def clarabel_solve(x0, lo, up, v_ref=25.0, kind="soft", cfg=None, terminal=None, cuts=()):
    """The MPC's QP built from scratch (not from the controller's matrices) and solved by clarabel.

    Variables [x_1..x_N (p, v, a each), u_0..u_{N-1}, s_1..s_N]; objective of paper eq. 2 plus the
    L1 slack penalty ("soft"), eq. 2 with every slack 0 ("hard"), or the total slack alone
    ("feasibility": the least violation); only the finite position bounds become rows. The upper
    bound at N holds ``p_N + w_v v_N + w_a a_N`` with ``terminal = (w_v, w_a)`` (default: the
    stop point ``1 / c, 0``); each ``(w_v, w_a, delta)`` of ``cuts`` adds the row ``p_N + w_v
    v_N + w_a a_N <= up_N + delta`` with a slack of its own (Kelley's cuts of the braking rule
    "tangent"; its slack is charged as every slack, and is 0 in "hard").
    Returns (objective, slacks s_1..s_N), (nan, None) if the problem is infeasible.
    """
    c = MPCConfig() if cfg is None else cfg
    N = c.horizon
    dt = c.dt_s  # the exact zero-order hold of p' = v, v' = a, a' = u, written out here
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt**3 / 6, dt * dt / 2, dt])
    nx, nz = 3 * N, 5 * N + len(cuts)
    ix = lambda k, i: 3 * (k - 1) + i  # noqa: E731  state i of x_k, k = 1..N
    iu = lambda k: nx + k  # noqa: E731  u_k, k = 0..N-1
    isl = lambda k: 4 * N + k - 1  # noqa: E731  s_k, k = 1..N
    pd = np.zeros(nz)
    q = np.zeros(nz)
    for k in range(1, N + 1):
        w = (c.q_speed, c.q_accel) if k < N else (c.terminal_q_speed, c.terminal_q_accel)
        pd[ix(k, 1)], pd[ix(k, 2)] = 2 * w[0], 2 * w[1]
        q[ix(k, 1)] = -2 * w[0] * v_ref
        pd[iu(k - 1)] = 2 * c.r_jerk
        q[isl(k)] = c.slack_weight
    if kind == "feasibility":
        pd[:], q[:] = 0.0, 0.0
        q[4 * N :] = 1.0
    for j in range(len(cuts)):
        q[5 * N + j] = 1.0 if kind == "feasibility" else c.slack_weight
    const = c.q_speed * (x0[1] - v_ref) ** 2 + c.q_accel * x0[2] ** 2
    const += v_ref**2 * ((N - 1) * c.q_speed + c.terminal_q_speed)
    eq, ineq = [], []  # rows (dict col -> coef, rhs): eq: a'z = b; ineq: a'z <= b
    for k in range(N):
        for i in range(3):
            row = {ix(k + 1, i): 1.0, iu(k): -B[i]}
            rhs = 0.0
            for j in range(3):
                if k == 0:
                    rhs += A[i, j] * x0[j]
                else:
                    row[ix(k, j)] = row.get(ix(k, j), 0.0) - A[i, j]
            eq.append((row, rhs))
    if kind == "hard":
        eq += [({isl(k): 1.0}, 0.0) for k in range(1, N + 1)]
        eq += [({5 * N + j: 1.0}, 0.0) for j in range(len(cuts))]
    cs = c.j_max_mps3 / -c.a_min_mps2
    w_v, w_a = (1.0 / cs, 0.0) if terminal is None else terminal
    for k in range(1, N + 1):
        v, a, p, s, u = ix(k, 1), ix(k, 2), ix(k, 0), isl(k), iu(k - 1)
        ineq += [({v: 1.0}, c.v_max_mps), ({v: -1.0}, 0.0)]
        ineq += [({a: 1.0}, c.a_max_mps2), ({a: -1.0}, -c.a_min_mps2)]
        ineq += [({u: 1.0}, c.j_max_mps3), ({u: -1.0}, c.j_max_mps3)]
        ineq += [({a: -1.0, v: -cs}, 0.0), ({s: -1.0}, 0.0)]
        if np.isfinite(up[k]):  # at k = N on the terminal row (default: p_N + v_N / c)
            ineq.append(({p: 1.0, s: -1.0} | ({v: w_v, a: w_a} if k == N else {}), up[k]))
        if np.isfinite(lo[k]):
            ineq.append(({p: -1.0, s: -1.0}, -lo[k]))
    for j, (cv, ca, delta) in enumerate(cuts):
        p, v, a, s = ix(N, 0), ix(N, 1), ix(N, 2), 5 * N + j
        ineq += [({p: 1.0, v: cv, a: ca, s: -1.0}, up[N] + delta), ({s: -1.0}, 0.0)]
    r_, c_, v_, b_ = [], [], [], []
    for r, (row, rhs) in enumerate(eq + ineq):
        for col, val in row.items():
            r_.append(r)
            c_.append(col)
            v_.append(val)
        b_.append(rhs)
    Am = sp.csc_matrix((v_, (r_, c_)), shape=(len(b_), nz))
    cones = [clarabel.ZeroConeT(len(eq)), clarabel.NonnegativeConeT(len(ineq))]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
    Pm = sp.diags(pd, format="csc")
    sol = clarabel.DefaultSolver(Pm, q, Am, np.array(b_), cones, st).solve()
    assert str(sol.status) in ("Solved", "AlmostSolved", "PrimalInfeasible"), str(sol.status)
    if str(sol.status) == "PrimalInfeasible":
        return np.nan, None
    slacks = np.asarray(sol.x)[4 * N : 5 * N]
    return sol.obj_val + (0.0 if kind == "feasibility" else const), slacks


def clarabel_cost(x0, lo, up, v_ref=25.0, kind="soft", cfg=None, terminal=None, cuts=()):
    """The objective of `clarabel_solve` (nan if infeasible)."""
    return clarabel_solve(x0, lo, up, v_ref, kind, cfg, terminal, cuts)[0]
