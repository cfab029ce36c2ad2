"""Jerk-input MPC of the ego's longitudinal motion: OSQP, certified, with clarabel behind it.

Tram et al., ITSC 2019. Problem (paper eq. 2): minimise
``sum_{k=0}^{N-1} (x_k - r)' Q (x_k - r) + R u_k^2 + (x_N - r)' P (x_N - r) + w * sum_k s_k``
over states ``x_1..x_N`` (``x = [p, v, a]``), jerks ``u_0..u_{N-1}`` and slacks ``s_1..s_N``, with
``x_0`` the measured state, ``r = [0, v_ref, 0]``, jerk reference 0, ``Q = diag(q_position,
q_speed, q_accel)`` (paper: diag(0, 1, 1)), ``R = r_jerk`` (paper: 1), ``P = Q`` (terminal weights),
subject to

* dynamics ``x_{k+1} = A x_k + B u_k`` (``rlmpc_sumo.sim.ego.triple_integrator``, exact ZOH), hard;
* ``0 <= v_k <= v_max``, ``a_min <= a_k <= a_max``, ``|u_k| <= j_max``, hard;
* viability ``a_k + c v_k >= 0``, ``c = j_max / |a_min|``, hard (not in the paper): without it the
  plan may end its horizon at low speed with strong braking, from which the jerk limit cannot stop
  the car before ``v < 0``, and the next QP's hard limits are infeasible. The line lies inside the
  viable set ``a >= -sqrt(2 j_max v)`` and is invariant under the discrete dynamics; it only limits
  braking below ``|a_min|^2 / j_max = 2.5`` m/s.
* the action's position bounds, soft: ``p_k + s_k >= lower_k``, ``p_k - s_k <= upper_k``,
  ``s_k >= 0`` (one slack per step, shared by both sides). At ``k = N`` the upper bound holds the
  *stop point* ``p_N + v_N / c`` instead of ``p_N`` (``terminal_stop_distance``, not in the paper):
  along the viability line (``a = -c v``) the car still covers ``v / c`` after the horizon. Without
  it a give-way plan ends at the line still creeping (v_N ~ 0.15 m/s from 10 m/s, 13.5 m), and the
  receding horizon then has to cross the line by up to ~1 mm (slack, ``p_crash`` stays 0).

Design decisions
----------------
* Soft position bounds (DESIGN.md, "MPC infeasibility"): the QP is always solvable when the
  measured state meets the hard limits. An L1 penalty is *exact* -- the soft problem has the hard
  problem's minimiser -- when the weight exceeds the largest Lagrange multiplier of the position
  bounds (measured with clarabel on stop-line problems: below 2e3 per metre except next to the
  physical braking limit); ``slack_weight = 3e3``. ``p_crash = 1`` when the plan's largest bound
  violation exceeds ``slack_tol_m``.
* Positions inside the QP are relative to the measured ``p_0`` (the bounds are shifted by it).
* Both solvers are set up once (P, A and clarabel's cone form built in ``__init__``; clarabel with
  ``presolve_enable = input_sparse_dropzeros = False`` so that ``update(q=, b=)`` works in place);
  a solve only writes the bound vectors.
* Solver strategy, per solve:
  1. OSQP, warm-started from the previous primal and dual solution shifted by one step (cold, from
     0, after ``reset``), ``eps_abs = eps_rel = 1e-3``, ``max_iter = 50``, polishing on,
     ``adaptive_rho_interval = 25`` (deterministic). ADMM alone is slow on these problems
     (hundreds to thousands of iterations where the stop line or an impossible lower bound is
     active for many steps: the previous 4000-iteration cap was hit), so it is only the first try.
  2. A *polished* OSQP answer (whatever the ADMM status, "maximum iterations" included) is accepted
     only with an optimality certificate: the dual residual ``|P z + q + A' y|_inf / max|q|``,
     with multipliers of the wrong sign or on inactive rows (``active_tol``) set to 0, is at most
     ``kkt_tol = 1e-7``. Polishing's answers are bimodal (~1e-11, or >= 0.1 when it guessed the
     active set wrongly, which OSQP still reports as a successful polish), so the test is sharp.
  3. Otherwise clarabel (interior point) solves the same QP. Absent position bounds are finite
     stand-ins beyond reach (``2 v_max N dt + 10`` m): fixed sparsity, no infinities. Iterative
     refinement is off (``clarabel_refine``): it doubled the time (3.7 -> 1.8 ms median) and
     changed objective and row residuals by < 4e-9. 13-19 iterations, tolerances 1e-8.
  4. Only if clarabel fails too: the unpolished OSQP plan if its rollout breaks the hard limits by
     at most ``inaccurate_tol`` (status "osqp-inaccurate"), else the fallback (below).
  Every accepted plan is the exact rollout of the (clipped) QP jerks from ``x_0`` and must meet
  the hard speed/acceleration/viability limits to ``accept_tol = 1e-5`` and the position bounds up
  to the QP's own slack + ``accept_tol``. ``MPCResult.status`` names the solver: "osqp",
  "clarabel", "osqp-inaccurate", or "fallback: <both statuses>". The clarabel solution's duals
  (mapped to OSQP's sign convention) warm-start the next OSQP solve.
  Measured (``scripts/bench_mpc.py --steps 20000``, 2-CPU VM): see the report in the script's
  output; about 93 % of the feasible and 72 % of the soft-infeasible problems end at step 2.
  Tried and rejected: OSQP at eps 1e-4 or with 100-300 iterations (more OSQP time, hardly more
  certified answers), larger ``scaling``, ``sigma``, ``delta``, ``polish_refine_iter``, fixed rho,
  no dual warm start, no viability row (none made polishing succeed on the give-way problem).
* ``max_slack_m`` is the rollout's largest position-bound violation.
* Fallback (both solvers failed: possible only if the measured state already breaks the hard
  limits): the remainder of the last accepted plan, shifted by the steps since it was made, and
  once that runs out (or without one) a braking jerk towards ``a = -min(|a_min|, sqrt(2 j_max
  v))``, the hardest braking from which the jerk limit can still bring ``a`` back to 0 before
  ``v`` reaches 0. The fallback sets ``fallback = True`` and ``p_crash = 1``. The returned jerk is
  always finite and within ``[-j_max, j_max]``.
* ``p_comf`` (paper, "Reward function tuning") ``= (sum_{k<N} a_k^2 Qa + u_k^2 Rj + a_N^2 Qa) /
  (sigma N)`` with ``Qa = Rj = 1`` and ``sigma N = (N + 1) a_hat^2 + N j_max^2``, ``a_hat =
  max(|a_min|, a_max)``: the largest value the numerator can take under the hard limits, so
  ``p_comf in [0, 1]`` (clipped, in case the measured ``a_0`` is slightly outside the limits).
"""

import time
from dataclasses import dataclass

import clarabel
import numpy as np
import osqp
import scipy.sparse as sp

from rlmpc_sumo.errors import ControllerError
from rlmpc_sumo.sim.ego import triple_integrator

_INF = 1e30  # OSQP's infinity
_OSQP_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_OSQP_USABLE = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_CLARABEL_OK = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)


@dataclass
class MPCConfig:
    """Settings of the ego MPC; defaults from the paper where published, else stand-ins."""

    horizon: int = 100  # prediction steps N (paper)
    dt_s: float = 0.033  # [s] step, = SUMO step (paper: 30 Hz)
    q_position: float = 0.0  # weight on (p - p_ref)^2 (paper: 0; position has no reference)
    q_speed: float = 1.0  # weight on (v - v_ref)^2 [1/(m/s)^2] (paper)
    q_accel: float = 1.0  # weight on a^2 [1/(m/s^2)^2] (paper)
    r_jerk: float = 1.0  # weight on jerk^2 [1/(m/s^3)^2] (paper)
    terminal_q_position: float = 0.0  # terminal weight on p (paper: P = Q)
    terminal_q_speed: float = 1.0  # terminal weight on v (paper: P = Q)
    terminal_q_accel: float = 1.0  # terminal weight on a (paper: P = Q)
    a_min_mps2: float = -5.0  # [m/s^2] hard lower acceleration limit (paper)
    a_max_mps2: float = 5.0  # [m/s^2] hard upper acceleration limit (paper)
    j_max_mps3: float = 10.0  # [m/s^3] hard jerk limit, |u| <= this (stand-in)
    v_max_mps: float = 33.0  # [m/s] hard speed limit, 10 % above the 30 m/s reference (stand-in):
    # a hard bound equal to the reference makes the cruise optimum degenerate (measured: OSQP
    # then certifies only half of the feasible env problems, clarabel solves the rest)
    slack_weight: float = 3e3  # L1 weight per metre of position-bound slack (exact penalty)
    slack_tol_m: float = 0.01  # [m] p_crash = 1 when the largest slack exceeds this
    accept_tol: float = 1e-5  # max hard-limit violation of an accepted plan's rollout
    eps_abs: float = 1e-3  # OSQP absolute tolerance (ADMM; polishing then refines)
    eps_rel: float = 1e-3  # OSQP relative tolerance
    max_iter: int = 50  # OSQP iteration cap; beyond it clarabel is faster
    polish: bool = True  # OSQP solution polishing (active-set refinement); required to accept
    adaptive_rho_interval: int = 25  # OSQP rho update every this many iterations (deterministic)
    rho: float = 0.1  # OSQP initial ADMM step size
    warm_start_shift: bool = True  # warm start from the previous solution shifted by one step
    kkt_tol: float = 1e-7  # accept a polished OSQP plan if its dual residual / max|q| <= this
    active_tol: float = 1e-6  # [row units] a row counts as active this close to its bound
    terminal_stop_distance: bool = True  # upper bound at N on p_N + v_N / c (see docstring)
    use_clarabel: bool = True  # re-solve with clarabel when OSQP's answer is not accepted
    clarabel_tol: float = 1e-8  # clarabel tol_gap_abs = tol_gap_rel = tol_feas
    clarabel_max_iter: int = 60  # clarabel interior-point iteration cap
    clarabel_refine: bool = False  # iterative refinement of the KKT solves (2x slower, no gain)
    inaccurate_tol: float = 1e-4  # last resort before the fallback: an unpolished OSQP plan
    # whose rollout breaks the hard limits by at most this (used only if clarabel fails too)


@dataclass
class MPCResult:
    """One MPC solve: the jerk to apply now, the whole plan and its diagnostics."""

    jerk_mps3: float  # [m/s^3] first planned input, to apply for the next step
    positions_m: np.ndarray  # [m] planned p_0..p_N (N + 1), ego-route coordinate
    speeds_mps: np.ndarray  # [m/s] planned v_0..v_N (N + 1)
    accels_mps2: np.ndarray  # [m/s^2] planned a_0..a_N (N + 1)
    jerks_mps3: np.ndarray  # [m/s^3] planned u_0..u_{N-1} (N)
    p_crash: float  # 1.0 if the action's bounds could not be met (slack > tol) or fallback, else 0
    p_comf: float  # comfort term of the reward, in [0, 1]
    max_slack_m: float  # [m] largest position-bound violation in the plan
    status: str  # solver of the plan: "osqp", "clarabel", "osqp-inaccurate", "fallback: ..."
    solve_time_s: float  # [s] wall time of the solver calls (OSQP and, if used, clarabel)
    fallback: bool  # True if the plan is the fallback, not an accepted QP solution
    cost: float  # objective value of the QP solution incl. slack penalty (nan for the fallback)
    iterations: int  # OSQP ADMM iterations (clarabel's are not counted)
    polished: bool  # True if OSQP's polishing succeeded (solution accurate to ~1e-9)


def osqp_settings(cfg: MPCConfig, warm_starting: bool = True) -> dict:
    """The controller's OSQP settings (the naive benchmark sets up OSQP with the same)."""
    return {
        "eps_abs": cfg.eps_abs,
        "eps_rel": cfg.eps_rel,
        "max_iter": cfg.max_iter,
        "polishing": cfg.polish,
        "adaptive_rho_interval": cfg.adaptive_rho_interval,
        "rho": cfg.rho,
        "warm_starting": warm_starting,
        "verbose": False,
    }


class MPCController:
    """OSQP + clarabel MPC set up once; ``solve`` updates bounds, warm-starts and re-solves."""

    def __init__(self, cfg: MPCConfig, v_ref_mps: float):
        if cfg.horizon < 2:
            raise ControllerError(f"MPC horizon must be >= 2, got {cfg.horizon}")
        if not cfg.a_min_mps2 < 0 < cfg.a_max_mps2 or cfg.j_max_mps3 <= 0 or cfg.v_max_mps <= 0:
            raise ControllerError("MPC limits must satisfy a_min < 0 < a_max, j_max > 0, v_max > 0")
        self.cfg = cfg
        n = cfg.horizon
        self.n = n
        self._A, self._B = triple_integrator(cfg.dt_s)
        self.nx, self.nu, self.ns = 3 * n, n, n
        self.nz = self.nx + self.nu + self.ns
        self._iu = self.nx  # first jerk variable
        self._is = self.nx + self.nu  # first slack variable
        self._c_stop = cfg.j_max_mps3 / -cfg.a_min_mps2  # [1/s] slope of the viability line

        # ---- cost: paper eq. 2 (no 1/2), the solvers minimise 1/2 z'Pz + q'z -> P = 2 blockdiag
        qd = np.array([cfg.q_position, cfg.q_speed, cfg.q_accel])
        qt = np.array([cfg.terminal_q_position, cfg.terminal_q_speed, cfg.terminal_q_accel])
        self._wx = np.concatenate([np.tile(qd, n - 1), qt])  # weights of x_1..x_N
        pdiag = np.concatenate([2 * self._wx, np.full(n, 2 * cfg.r_jerk), np.zeros(n)])
        P = sp.diags(pdiag, format="csc")
        self._q = np.zeros(self.nz)
        self._q[self._is :] = cfg.slack_weight

        # ---- constraints, row blocks (each indexed by step):
        # D: dynamics (3n) | V: speed (n) | G: accel (n) | J: jerk (n) | PL, PU: position (2n) | S
        # | W: viability (n)
        A, B = self._A, self._B
        rows, cols, vals = [], [], []

        def add(r, c, v):
            rows.append(r)
            cols.append(c)
            vals.append(v)

        for k in range(n):  # x_{k+1} - A x_k - B u_k = (A x_0 if k == 0 else 0)
            for i in range(3):
                r = 3 * k + i
                add(r, 3 * k + i, 1.0)
                if k > 0:
                    for c in range(3):
                        if A[i, c] != 0.0:
                            add(r, 3 * (k - 1) + c, -A[i, c])
                add(r, self._iu + k, -B[i])
        self._rV = 3 * n
        self._rG = self._rV + n
        self._rJ = self._rG + n
        self._rPL = self._rJ + n
        self._rPU = self._rPL + n
        self._rS = self._rPU + n
        self._rW = self._rS + n  # viability: a_k + c v_k >= 0 (see the module docstring)
        self.m = self._rW + n
        for k in range(n):  # step k + 1
            add(self._rV + k, 3 * k + 1, 1.0)
            add(self._rG + k, 3 * k + 2, 1.0)
            add(self._rJ + k, self._iu + k, 1.0)
            add(self._rPL + k, 3 * k, 1.0)
            add(self._rPL + k, self._is + k, 1.0)
            add(self._rPU + k, 3 * k, 1.0)
            if k == n - 1 and cfg.terminal_stop_distance:  # p_N + v_N / c: stop point after N
                add(self._rPU + k, 3 * k + 1, 1.0 / self._c_stop)
            add(self._rPU + k, self._is + k, -1.0)
            add(self._rS + k, self._is + k, 1.0)
            add(self._rW + k, 3 * k + 2, 1.0)
            add(self._rW + k, 3 * k + 1, self._c_stop)
        Acon = sp.csc_matrix((vals, (rows, cols)), shape=(self.m, self.nz))
        self._P, self._Acon = P, Acon
        self._AconT = Acon.T.tocsr()

        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        self._l[self._rV : self._rG] = 0.0
        self._u[self._rV : self._rG] = cfg.v_max_mps
        self._l[self._rG : self._rJ] = cfg.a_min_mps2
        self._u[self._rG : self._rJ] = cfg.a_max_mps2
        self._l[self._rJ : self._rPL] = -cfg.j_max_mps3
        self._u[self._rJ : self._rPL] = cfg.j_max_mps3
        self._l[self._rPL : self._rPU] = -_INF
        self._u[self._rPL : self._rPU] = _INF
        self._l[self._rPU : self._rS] = -_INF
        self._u[self._rPU : self._rS] = _INF
        self._l[self._rS :] = 0.0
        self._u[self._rS :] = _INF  # slack >= 0 and viability rows

        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            self._q,
            Acon,
            self._l,
            self._u,
            **osqp_settings(cfg),
        )
        self._setup_clarabel()
        self.set_reference(v_ref_mps)

        # exact rollout matrices: [p; v; a] over k = 0..N = phi @ x0 + gamma @ u
        phi = np.zeros((n + 1, 3, 3))
        gamma = np.zeros((n + 1, 3, n))
        phi[0] = np.eye(3)
        for k in range(n):
            phi[k + 1] = A @ phi[k]
            gamma[k + 1] = A @ gamma[k]
            gamma[k + 1][:, k] = B
        self._phi = np.ascontiguousarray(phi.transpose(1, 0, 2).reshape(3 * (n + 1), 3))
        self._gamma = np.ascontiguousarray(gamma.transpose(1, 0, 2).reshape(3 * (n + 1), n))
        # warm-start buffers
        self._xw = np.zeros(self.nz)
        self._yw = np.zeros(self.m)
        self._have_prev = False
        self._prev_p0 = 0.0
        # fallback memory: last accepted plan's jerks and how many steps ago it was made
        self._plan_jerks: np.ndarray | None = None
        self._steps_since_plan = 0
        a_hat = max(-cfg.a_min_mps2, cfg.a_max_mps2)
        self._comf_norm = (n + 1) * a_hat**2 + n * cfg.j_max_mps3**2  # sigma * N

    def _setup_clarabel(self) -> None:
        """The same QP in clarabel's form ``A z + s = b``, ``s`` in {0}^3n x R+^(10n).

        Row blocks: D (= 0) | V, G, J upper | V, G, J lower | PL | PU | S | W. Every row exists
        in every solve (fixed sparsity, so ``update(b=...)`` works); an absent position bound is a
        finite bound that the plan cannot reach (see ``_reach_m``).
        """
        cfg, n = self.cfg, self.n
        A = sp.csr_matrix(self._Acon)
        D = A[: self._rV]
        box = A[self._rV : self._rPL]  # V, G, J
        blocks = [D, box, -box, -A[self._rPL : self._rPU], A[self._rPU : self._rS]]
        blocks += [-A[self._rS : self._rW], -A[self._rW :]]
        Ac = sp.vstack(blocks).tocsc()
        self._cb = np.zeros(Ac.shape[0])  # b
        nd, nb = 3 * n, 3 * n
        self._cPL = nd + 2 * nb  # first PL row in clarabel's rows
        self._cPU = self._cPL + n
        self._cb[nd : nd + nb] = self._u[self._rV : self._rPL]
        self._cb[nd + nb : nd + 2 * nb] = -self._l[self._rV : self._rPL]
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False  # both needed for in-place data updates
        st.input_sparse_dropzeros = False
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = cfg.clarabel_tol
        st.max_iter = cfg.clarabel_max_iter
        st.iterative_refinement_enable = cfg.clarabel_refine
        cones = [clarabel.ZeroConeT(nd), clarabel.NonnegativeConeT(Ac.shape[0] - nd)]
        self._cl_data = (sp.triu(self._P).tocsc(), Ac, cones)
        self._clarabel = clarabel.DefaultSolver(self._cl_data[0], self._q, Ac, self._cb, cones, st)
        # a finite stand-in for an absent position bound: farther than any reachable position
        self._reach_m = 2.0 * cfg.v_max_mps * n * cfg.dt_s + 10.0

    # ------------------------------------------------------------------------------------
    def set_reference(self, v_ref_mps: float) -> None:
        """Set the speed reference [m/s] (acceleration and jerk references are 0)."""
        if not np.isfinite(v_ref_mps) or v_ref_mps < 0:
            raise ControllerError(f"v_ref must be finite and >= 0, got {v_ref_mps}")
        self.v_ref_mps = float(v_ref_mps)
        # linear term of (v - v_ref)^2: -2 w v_ref v
        self._q[1 : self.nx : 3] = -2.0 * self._wx[1::3] * self.v_ref_mps
        self._q_scale = max(1.0, float(np.abs(self._q).max()))
        self._solver.update(q=self._q)
        self._clarabel.update(q=self._q)

    def reset(self) -> None:
        """Forget the previous plan (new episode): next solve is a cold start."""
        self._have_prev = False
        self._plan_jerks = None
        self._steps_since_plan = 0

    def _cost_constant(self, x0: np.ndarray) -> float:
        """Terms of the objective that the QP's 1/2 z'Pz + q'z leaves out."""
        c = self.cfg
        k0 = c.q_speed * (x0[1] - self.v_ref_mps) ** 2 + c.q_accel * x0[2] ** 2  # k = 0 stage
        return float(k0 + self.v_ref_mps**2 * self._wx[1::3].sum())

    # ------------------------------------------------------------------------------------
    def solve(self, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> MPCResult:
        """Plan from state ``x0 = [p, v, a]`` under position bounds for k = 0..N (k = 0 ignored)."""
        n, cfg = self.n, self.cfg
        x0 = np.asarray(x0, dtype=float)
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        if x0.shape != (3,) or not np.all(np.isfinite(x0)):
            raise ControllerError(f"x0 must be a finite array of shape (3,), got {x0!r}")
        if lower.shape != (n + 1,) or upper.shape != (n + 1,):
            raise ControllerError(
                f"bounds must have shape ({n + 1},), got {lower.shape} and {upper.shape}"
            )
        if np.isnan(lower).any() or np.isnan(upper).any():
            raise ControllerError("position bounds contain NaN")
        p0 = float(x0[0])
        xr = np.array([0.0, x0[1], x0[2]])  # positions relative to p0 inside the QP

        l_, u_ = self._l, self._u
        ax0 = self._A @ xr
        l_[0:3] = ax0
        u_[0:3] = ax0
        np.clip(lower[1:] - p0, -_INF, _INF, out=l_[self._rPL : self._rPU])
        np.clip(upper[1:] - p0, -_INF, _INF, out=u_[self._rPU : self._rS])
        self._solver.update(l=l_, u=u_)
        if self._have_prev and cfg.warm_start_shift:
            self._shift_warm_start(p0)
            self._solver.warm_start(x=self._xw, y=self._yw)
        else:  # cold start: deterministic, independent of the previous episode
            self._xw[:] = 0.0
            self._yw[:] = 0.0
            self._solver.warm_start(x=self._xw, y=self._yw)

        t0 = time.perf_counter()
        res = self._solver.solve(raise_error=False)
        iters = int(res.info.iter)
        polished = int(res.info.status_polish) == 1
        sv = res.info.status_val
        z, y = res.x, res.y
        osqp_usable = sv in _OSQP_USABLE and z is not None and bool(np.all(np.isfinite(z)))
        plan = None
        self._last_kkt = float("nan")
        if polished and z is not None and bool(np.all(np.isfinite(z))):
            # a polished solution is accepted whatever the ADMM status, if it is certified
            self._last_kkt = self._kkt_residual(z, y)
            if self._last_kkt <= cfg.kkt_tol:
                plan = self._check(x0, lower, upper, z, cfg.accept_tol)
        status, cost = "osqp", float(res.info.obj_val)
        why = f"osqp {res.info.status}" + ("" if polished else " (unpolished)")
        if plan is None and cfg.use_clarabel:
            zc, yc, cstat, cobj = self._solve_clarabel(p0, ax0)
            why += f"; clarabel {cstat}"
            if zc is not None:
                plan = self._check(x0, lower, upper, zc, cfg.accept_tol)
                if plan is not None:
                    z, y, status, cost = zc, yc, "clarabel", cobj
        if plan is None and osqp_usable:  # last resort: rough OSQP plan within inaccurate_tol
            plan = self._check(x0, lower, upper, z, cfg.inaccurate_tol)
            status = "osqp-inaccurate"
        solve_time = time.perf_counter() - t0
        if plan is None:
            self._have_prev = False  # do not warm start from garbage
            return self._fallback(x0, lower, upper, why, solve_time, iters)

        jerks, positions, speeds, accels, max_slack = plan
        self._xw[:] = z
        self._yw[:] = y
        self._have_prev = True
        self._prev_p0 = p0
        self._plan_jerks = jerks
        self._steps_since_plan = 0
        return MPCResult(
            jerk_mps3=float(jerks[0]),
            positions_m=positions,
            speeds_mps=speeds,
            accels_mps2=accels,
            jerks_mps3=jerks,
            p_crash=1.0 if max_slack > cfg.slack_tol_m else 0.0,
            p_comf=self._p_comf(accels, jerks),
            max_slack_m=max_slack,
            status=status,
            solve_time_s=solve_time,
            fallback=False,
            cost=cost + self._cost_constant(x0),
            iterations=iters,
            polished=polished and status == "osqp",
        )

    def _solve_clarabel(self, p0: float, ax0: np.ndarray):
        """Clarabel on the current QP: (z, OSQP-convention duals y, status, objective) or Nones."""
        n, cb, big = self.n, self._cb, self._reach_m
        cb[0:3] = ax0
        # l/u hold the bounds relative to p0; an absent bound (1e30) becomes the unreachable big
        np.minimum(-self._l[self._rPL : self._rPU], big, out=cb[self._cPL : self._cPU])
        np.minimum(self._u[self._rPU : self._rS], big, out=cb[self._cPU : self._cPU + n])
        self._clarabel.update(b=cb)
        sol = self._clarabel.solve()
        stat = sol.status
        if stat not in _CLARABEL_OK:
            return None, None, str(stat), float("nan")
        zc = np.asarray(sol.x, dtype=float)
        if not np.all(np.isfinite(zc)):
            return None, None, str(stat), float("nan")
        d = np.asarray(sol.z, dtype=float)
        nd, nb = 3 * n, 3 * n
        y = np.empty(self.m)  # OSQP convention: P z + q + A' y = 0
        y[:nd] = d[:nd]
        y[self._rV : self._rPL] = d[nd : nd + nb] - d[nd + nb : nd + 2 * nb]
        y[self._rPL :] = d[self._cPL :]
        y[self._rPL : self._rPU] *= -1.0
        y[self._rS :] *= -1.0
        return zc, y, str(stat), float(sol.obj_val)

    def _kkt_residual(self, z: np.ndarray, y: np.ndarray) -> float:
        """Optimality certificate of (z, y): the dual residual ``|P z + q + A' y|_inf`` with every
        multiplier of the wrong sign or on an inactive row set to 0, relative to ``max |q|``.

        With a primal-feasible ``z`` (checked on the rollout) a small value means ``z`` solves the
        QP with ``q`` perturbed by that residual, i.e. the plan is optimal up to it.
        """
        az = self._Acon @ z
        act = self.cfg.active_tol
        yp = np.where(y > 0.0, np.where(az >= self._u - act, y, 0.0), 0.0)
        yp += np.where(y < 0.0, np.where(az <= self._l + act, y, 0.0), 0.0)
        yp[: self._rV] = y[: self._rV]  # dynamics: equality rows, free sign
        r = self._P @ z + self._q + self._AconT @ yp
        return float(np.abs(r).max() / self._q_scale)

    def _check(self, x0, lower, upper, z, tol):
        """Rollout of the QP jerks; ``None`` if it breaks a hard limit or a bound beyond ``tol``."""
        jmax = self.cfg.j_max_mps3
        jerks = np.clip(z[self._iu : self._is], -jmax, jmax)
        positions, speeds, accels = self._rollout(x0, jerks)
        if self._limit_violation(speeds, accels) > tol:
            return None
        max_slack = self._bound_violation(positions, lower, upper)
        if max_slack > max(float(z[self._is :].max()), 0.0) + tol:
            return None  # the rollout breaks a bound the QP solution claims to meet
        return jerks, positions, speeds, accels, max_slack

    def _rollout(
        self, x0: np.ndarray, jerks: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ZOH rollout of a jerk sequence: positions, speeds, accels for k = 0..N."""
        out = self._phi @ x0 + self._gamma @ jerks  # (3 (N+1),), ordered [p..., v..., a...]
        n1 = self.n + 1
        return out[:n1], out[n1 : 2 * n1], out[2 * n1 :]

    def _limit_violation(self, speeds: np.ndarray, accels: np.ndarray) -> float:
        """Largest violation of the hard speed/acceleration/viability limits over k = 1..N."""
        c = self.cfg
        v, a = speeds[1:], accels[1:]
        return float(
            max(
                (-v).max(),
                (v - c.v_max_mps).max(),
                (c.a_min_mps2 - a).max(),
                (a - c.a_max_mps2).max(),
                -(a + self._c_stop * v).min(),
                0.0,
            )
        )

    @staticmethod
    def _bound_violation(positions: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
        """[m] largest violation of the position bounds over k = 1..N (the slack needed)."""
        v = np.maximum(lower[1:] - positions[1:], positions[1:] - upper[1:])
        return float(max(v.max(), 0.0))

    # ------------------------------------------------------------------------------------
    def _p_comf(self, accels: np.ndarray, jerks: np.ndarray) -> float:
        num = float(accels @ accels + jerks @ jerks)
        return float(min(max(num / self._comf_norm, 0.0), 1.0))

    def _shift_warm_start(self, p0: float) -> None:
        """Shift the stored primal/dual solution one step forward in every per-step block."""
        n = self.n
        xw, yw = self._xw, self._yw
        X = xw[: self.nx].reshape(n, 3)
        last = self._A @ X[-1]  # extend with zero jerk
        X[:-1] = X[1:]
        X[-1] = last
        X[:, 0] -= p0 - self._prev_p0  # re-reference positions to the new p0
        for a, b in ((self._iu, self._is), (self._is, self.nz)):
            xw[a : b - 1] = xw[a + 1 : b]
        xw[self._is - 1] = 0.0
        yw[0 : 3 * n - 3] = yw[3 : 3 * n]
        for a in range(self._rV, self.m, n):
            yw[a : a + n - 1] = yw[a + 1 : a + n]

    def _brake_jerk(self, v: float, a: float) -> float:
        cfg = self.cfg
        a_target = -min(-cfg.a_min_mps2, np.sqrt(2.0 * cfg.j_max_mps3 * max(v, 0.0)))
        j = (a_target - a) / cfg.dt_s
        return float(min(max(j, -cfg.j_max_mps3), cfg.j_max_mps3))

    def _fallback(
        self,
        x0: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        status: str,
        solve_time: float,
        iters: int,
    ) -> MPCResult:
        """Safe plan when neither solver gives an acceptable solution (see the module docstring)."""
        n, cfg = self.n, self.cfg
        jmax = cfg.j_max_mps3
        self._steps_since_plan += 1
        start = self._steps_since_plan
        prev = self._plan_jerks
        jerks = np.empty(n)
        states = np.empty((n + 1, 3))
        states[0] = x0
        for k in range(n):
            idx = start + k
            if prev is not None and idx < n:
                j = float(min(max(prev[idx], -jmax), jmax))
            else:
                j = self._brake_jerk(states[k, 1], states[k, 2])
            jerks[k] = j
            nxt = self._A @ states[k] + self._B * j
            if nxt[1] < 0.0:  # same clamp as EgoModel: never reverse
                nxt = np.array([states[k, 0], 0.0, max(nxt[2], 0.0)])
            states[k + 1] = nxt
        p = states[:, 0]
        return MPCResult(
            jerk_mps3=float(jerks[0]),
            positions_m=p.copy(),
            speeds_mps=states[:, 1].copy(),
            accels_mps2=states[:, 2].copy(),
            jerks_mps3=jerks,
            p_crash=1.0,
            p_comf=self._p_comf(states[:, 2], jerks),
            max_slack_m=self._bound_violation(p, lower, upper),
            status=f"fallback: {status}",
            solve_time_s=solve_time,
            fallback=True,
            cost=float("nan"),
            iterations=iters,
            polished=False,
        )
