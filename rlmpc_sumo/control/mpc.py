"""Jerk-input MPC of the ego's longitudinal motion, with an exact p_crash.

Tram et al., ITSC 2019. Problem (paper eq. 2): minimise
``sum_{k=0}^{N-1} (x_k - r)' Q (x_k - r) + R u_k^2 + (x_N - r)' P (x_N - r)`` over states
``x_1..x_N`` (``x = [p, v, a]``) and jerks ``u_0..u_{N-1}``, with ``x_0`` the measured state,
``r = [0, v_ref, 0]``, ``Q = diag(q_position, q_speed, q_accel)`` (paper: diag(0, 1, 1)),
``R = r_jerk`` (paper: 1), ``P = Q`` (terminal weights), subject to

* dynamics ``x_{k+1} = A x_k + B u_k`` (``vehicle.kinematics.triple_integrator``, exact ZOH);
* hard limits ``0 <= v_k <= v_max``, ``a_min <= a_k <= a_max``, ``|u_k| <= j_max``;
* viability ``a_k + c v_k >= 0``, ``c = j_max / |a_min|`` (hard, not in the paper): without it
  the plan may end its horizon at low speed with strong braking, from which the jerk limit cannot
  stop the car before ``v < 0``, and the next QP's hard limits are infeasible. The line lies
  inside the viable set ``a >= -sqrt(2 j_max v)`` and is invariant under the discrete dynamics;
  it only limits braking below ``|a_min|^2 / j_max = 2.5`` m/s.
* the action's position bounds ``lower_k <= p_k <= upper_k``; at ``k = N`` the upper bound holds
  the *stop point* ``p_N + v_N / c`` (``terminal_stop_distance``, not in the paper): along the
  viability line the car still covers ``v / c`` after the horizon. Without it a give-way plan ends
  at the line still creeping and the receding horizon then crosses it by up to ~1 mm. ``v / c``
  is the real remaining distance only below 2.5 m/s; ``terminal_braking`` (beyond the paper)
  puts ``p_N`` plus the shortest stop (``braking.py``) under the bound at N, as tangent planes
  at the plans' end states, each kept once found (Kelley's cutting planes, ``_solve_tangent``).
  Its earlier braking rules "grow" and "fixed_point" were retired (``check_braking_rule``;
  commit 71f6c18 still runs them).

p_crash and the executed plan (``p_crash_rule = "exact"``)
-------------------------------------------------------
The paper makes the position bounds soft (slack ``s_k >= 0`` shared by both sides, L1 weight
``slack_weight``) and reports ``p_crash = 1`` when the soft plan uses its slack. An L1 penalty
is exact only while the weight exceeds the bounds' largest multiplier, and that multiplier grows
without limit as a problem approaches infeasibility, so no finite weight decides feasibility. The
controller therefore solves up to three problems, all with the same hard limits:

1. ``soft``: the paper's soft QP. If its plan meets every bound to ``feasibility_tol_m``, it is
   a plan of the hard problem and optimal for it (its slacks are zero, so its multipliers are the
   hard problem's): ``p_crash = 0``, done. This is the common case. After a solve with
   ``p_crash = 1`` (until ``reset``) this step is skipped: infeasibility usually persists, and
   when it does not, step 3 with zero widening finds the same optimum ("hard" phase).
2. ``feasibility``: the least total violation ``min sum_k s_k`` under the hard limits (an LP).
   ``p_crash = 1`` exactly when that least violation exceeds ``feasibility_tol_m`` at some step
   (with ``terminal_braking``: on the tangent rows without their 1 cm charge, `_solve_tangent`;
   the tangents are a relaxation, so p_crash = 1 is then a certificate for the shortest stop).
3. ``hard``: the paper's cost with the bounds made hard, each widened by step 2's violation at
   that step (at most ``feasibility_tol_m`` when feasible), and when infeasible also by
   ``relax_margin_m`` (0.1 mm: without it the widened problem has no interior and interior
   points stall). The executed plan is this one: it meets every bound the hard problem can
   meet, and violates the others by no more than needed (plus the margin).

``MPCResult.phase`` says which problem the executed plan solves ("soft", "hard", "relaxed"
(step 3 with p_crash = 1), "feasibility" (step 3 failed numerically: the least-violation plan),
"fallback"). ``p_crash_rule = "slack"`` is the rule of configs saved before this one existed:
the soft plan alone, ``p_crash = 1`` when its largest slack exceeds ``slack_tol_m``, the stop
point ignored.

Backends (``backend``): "ipm", a Riccati-structured interior point compiled by numba
(``riccati_ipm.py``, the default), and "osqp", OSQP with an optimality certificate and clarabel
behind it (``qp_osqp.py``). Both answer the three problems; the plan is always the exact rollout
of the backend's (clipped) jerks from ``x_0`` and is accepted only if it meets the hard limits to
``accept_tol`` (and, in step 3, the widened bounds). Agreement with an independent formulation
on recorded problems: ``tests/test_mpc_fixture.py``. Timings: ``scripts/bench/bench_mpc.py`` (and
docs/design.md, "MPC solver").

Fallback (no acceptable plan: possible only if the measured state already breaks the hard
limits): the remainder of the last accepted plan, shifted by the steps since it was made, and once
that runs out (or without one) a braking jerk towards ``a = -min(|a_min|, sqrt(2 j_max v))``.
It sets ``fallback = True`` and ``p_crash = 1``; the jerk is always finite and within the limit.

``p_comf`` (paper, "Reward function tuning") ``= (sum_{k<N} a_k^2 Qa + u_k^2 Rj + a_N^2 Qa) /
(sigma N)`` with ``Qa = Rj = 1`` and ``sigma N = (N + 1) a_hat^2 + N j_max^2``, ``a_hat =
max(|a_min|, a_max)``: the largest value the numerator can take under the hard limits, so
``p_comf in [0, 1]`` (clipped, in case the measured ``a_0`` is slightly outside the limits).
"""

import os
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.plan_check import all_finite, any_nan, bound_violations, rollout_check
from rlmpc_sumo.control.qp_osqp import OsqpBackend
from rlmpc_sumo.errors import ConfigError, ControllerError
from rlmpc_sumo.vehicle.kinematics import triple_integrator

BACKENDS = ("ipm", "osqp")
BRAKING_RULES = ("tangent",)
P_CRASH_RULES = ("exact", "slack")
# braking rules of terminal_braking that were removed, and the last commit that runs them
RETIRED_BRAKING_RULES = ("grow", "fixed_point")
RETIRED_AT = "71f6c18"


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
    backend: str = "ipm"  # QP solver: "ipm" (riccati_ipm.py) or "osqp" (qp_osqp.py)
    p_crash_rule: str = "exact"  # "exact" (module docstring) or "slack" (configs before it)
    slack_weight: float = 3e3  # L1 weight per metre of position-bound slack (soft QP)
    feasibility_tol_m: float = 1e-6  # [m] a bound counts as met within this (p_crash, "exact")
    relax_margin_m: float = 1e-4  # [m] p_crash = 1: added to each widened bound (an interior)
    slack_tol_m: float = 0.01  # [m] "slack" rule only: p_crash = 1 above this largest slack
    accept_tol: float = 1e-5  # max hard-limit violation of an accepted plan's rollout
    ipm_tol: float = 1e-9  # interior point: residuals and complementarity, relative
    ipm_max_iter: int = 60  # interior-point iteration cap
    ipm_mu0_scale: float = 1.0  # interior point: initial complementarity = this * max(w_s, 1)
    eps_abs: float = 1e-3  # OSQP absolute tolerance (ADMM; polishing then refines)
    eps_rel: float = 1e-3  # OSQP relative tolerance
    max_iter: int = 50  # OSQP iteration cap; beyond it clarabel is faster
    polish: bool = True  # OSQP solution polishing (active-set refinement); required to accept
    adaptive_rho_interval: int = 25  # OSQP rho update every this many iterations (deterministic)
    rho: float = 0.1  # OSQP initial ADMM step size
    warm_start_shift: bool = True  # OSQP: warm start from the previous solution, shifted
    kkt_tol: float = 1e-7  # accept a polished OSQP plan if its dual residual / max|q| <= this
    active_tol: float = 1e-6  # [row units] a row counts as active this close to its bound
    terminal_stop_distance: bool = True  # upper bound at N on p_N + v_N / c (see docstring)
    terminal_braking: bool = False  # the bound at N also charges the shortest stop beyond the
    # stop point (braking.py), on a tangent plane at the plan's end (beyond the paper)
    braking_tol_m: float = 0.01  # [m] terminal_braking: the tangent rows' extra charge (a
    # margin: feasibility is decided without it) and how far a plan's own stop may end beyond
    # the bound at N (`_solve_tangent`)
    braking_rule: str = "tangent"  # terminal_braking: the bound at N on a tangent plane of the
    # shortest stop (`_solve_tangent`), the one live rule; the key stays for the configs that
    # name it. "grow" / "fixed_point" were retired: a config that ran one is a ConfigError
    # (`check_braking_rule`), one that did not (terminal_braking false, or the SM ego) loads
    tangent_iters: int = 6  # terminal_braking: solves per step at most, each with every tangent
    # found so far (1 on 99.6 % of the steps of random-action double-crossing episodes, at most
    # 4 measured: results/p_crash_fix); when they run out the step is `MPCResult.undecided`
    use_clarabel: bool = True  # "osqp" backend: clarabel when OSQP's answer is not certified
    clarabel_tol: float = 1e-8  # clarabel tol_gap_abs = tol_gap_rel = tol_feas
    clarabel_max_iter: int = 60  # clarabel interior-point iteration cap
    clarabel_refine: bool = False  # iterative refinement of the KKT solves (2x slower, no gain)
    inaccurate_tol: float = 1e-4  # "osqp", last resort before the fallback: an unpolished OSQP
    # plan whose rollout breaks the hard limits by at most this (if clarabel fails too)

    # configs saved before these fields existed ran with these values (config.from_dict); each
    # entry is kept for the committed runs whose saved config lacks the key
    LEGACY_VALUES: ClassVar[dict] = {
        # OSQP + clarabel and the slack p_crash (both kept for these): the first results
        # (full_e10000, reduced_s123_e1500, crossing_reading_e10000), confirm_mpc_single and
        # most learner ablations (base ... ttc3_gaps_e10000)
        "backend": "osqp",
        "p_crash_rule": "slack",
        # the paper-derived stop point only: those, mpc_exact_e10000 and the ablations
        # ttc3_gaps_batch128_e10000, ttc3_gaps_e20000, ttc3_gaps_lrdecay_e10000
        "terminal_braking": False,
        # the rule before "grow": with terminal_braking (protocol_v2) a retired rule, so such a
        # run fails in check_braking_rule instead of becoming "tangent"; without it (all the
        # above) a record of a rule that was never used
        "braking_rule": "fixed_point",
    }
    # fields removed with the retired braking rules (nothing live read them): a saved config's
    # value is dropped on load (config.from_dict)
    RETIRED_KEYS: ClassVar[tuple[str, ...]] = ("braking_iters",)

    def __post_init__(self):
        if self.tangent_iters < 1 or self.braking_tol_m <= 0:
            raise ValueError("mpc.tangent_iters must be >= 1 and mpc.braking_tol_m > 0")
        if self.braking_rule not in BRAKING_RULES + RETIRED_BRAKING_RULES:
            raise ValueError(f"mpc.braking_rule must be 'tangent', got {self.braking_rule!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"mpc.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.p_crash_rule not in P_CRASH_RULES:
            raise ValueError(
                f"mpc.p_crash_rule must be one of {P_CRASH_RULES}, got {self.p_crash_rule!r}"
            )


def check_braking_rule(cfg: MPCConfig) -> None:
    """ConfigError if `cfg` runs a retired braking rule: ``terminal_braking`` with
    ``braking_rule`` "grow" or "fixed_point" (a config without the key ran "fixed_point").
    Without ``terminal_braking`` the rule was never used and such a config runs as it did."""
    if cfg.terminal_braking and cfg.braking_rule in RETIRED_BRAKING_RULES:
        raise ConfigError(
            f"mpc.braking_rule {cfg.braking_rule!r} (with mpc.terminal_braking = true) was "
            f"retired; results made with it are reproduced by `git checkout {RETIRED_AT}`"
        )


@dataclass
class MPCResult:
    """One MPC solve: the jerk to apply now, the whole plan and its diagnostics."""

    jerk_mps3: float  # [m/s^3] first planned input, to apply for the next step
    positions_m: np.ndarray  # [m] planned p_0..p_N (N + 1), ego-route coordinate
    speeds_mps: np.ndarray  # [m/s] planned v_0..v_N (N + 1)
    accels_mps2: np.ndarray  # [m/s^2] planned a_0..a_N (N + 1)
    jerks_mps3: np.ndarray  # [m/s^3] planned u_0..u_{N-1} (N)
    p_crash: float  # 1.0 if the hard problem is infeasible (module docstring) or fallback
    p_comf: float  # comfort term of the reward, in [0, 1]
    max_slack_m: float  # [m] the plan's largest bound violation (stop point at N included)
    violation_m: float  # [m] the plan's total bound violation, sum over k = 1..N
    phase: str  # problem the plan solves: "soft", "hard", "relaxed", "feasibility", "fallback"
    status: str  # solver of the plan: "ipm", "osqp", "clarabel", "osqp-inaccurate", "fallback: .."
    solve_time_s: float  # [s] wall time of the solver calls (every phase)
    fallback: bool  # True if the plan is the fallback, not an accepted QP solution
    cost: float  # paper eq. 2 of the plan, without the slack penalty (nan for the fallback)
    iterations: int  # solver iterations, all phases
    polished: bool  # True if the plan is OSQP's polished, certified answer
    solves: int = 1  # p_crash-rule solves this step (terminal_braking: up to tangent_iters)
    terminal_gap_m: float = 0.0  # [m] braking rule "tangent": how far the plan's shortest stop
    # ends beyond the bound at N (0: before it; at most braking_tol_m unless `undecided`)
    undecided: bool = False  # braking rule "tangent": the solves ran out before a plan was
    # shown to stop in time or the problem infeasible (p_crash = 0: no certificate; the plan
    # is the one whose shortest stop ends least beyond the bound at N)


@dataclass
class _Plan:
    """An accepted rollout."""

    jerks: np.ndarray
    positions: np.ndarray
    speeds: np.ndarray
    accels: np.ndarray
    violations: np.ndarray  # [m] per step k = 1..N


@dataclass
class _Outcome:
    """What the p_crash rule decided for one control step."""

    plan: _Plan | None  # None: no acceptable plan (the fallback follows)
    p_crash: bool
    phase: str  # see MPCResult.phase
    status: str  # solver of the plan, or why there is none
    iterations: int
    polished: bool = False  # the plan is OSQP's polished, certified soft answer
    terminal_gap_m: float = 0.0  # see MPCResult.terminal_gap_m
    undecided: bool = False  # see MPCResult.undecided


class MPCController:
    """The MPC set up once; ``solve`` plans from a measured state under an action's bounds."""

    def __init__(self, cfg: MPCConfig, v_ref_mps: float):
        if cfg.horizon < 2:
            raise ControllerError(f"MPC horizon must be >= 2, got {cfg.horizon}")
        if not cfg.a_min_mps2 < 0 < cfg.a_max_mps2 or cfg.j_max_mps3 <= 0 or cfg.v_max_mps <= 0:
            raise ControllerError("MPC limits must satisfy a_min < 0 < a_max, j_max > 0, v_max > 0")
        check_braking_rule(cfg)
        self.cfg = cfg
        n = cfg.horizon
        self.n = n
        self._A, self._B = triple_integrator(cfg.dt_s)
        self._c_stop = cfg.j_max_mps3 / -cfg.a_min_mps2  # [1/s] slope of the viability line
        if cfg.backend == "ipm":
            from rlmpc_sumo.control.riccati_ipm import RiccatiBackend  # numba: compiled lazily

            _load_compiled_kernels()
            self._backend = RiccatiBackend(cfg, self._A, self._B, self._c_stop)
        else:
            self._backend = OsqpBackend(cfg, self._A, self._B, self._c_stop)
        # eq. 2 weights of x_1..x_N, for the plan's cost
        self._wv = np.r_[np.full(n - 1, cfg.q_speed), cfg.terminal_q_speed]
        self._wa = np.r_[np.full(n - 1, cfg.q_accel), cfg.terminal_q_accel]
        self._wp = np.r_[np.full(n - 1, cfg.q_position), cfg.terminal_q_position]
        self.set_reference(v_ref_mps)

        # stop-point weight at N: the upper bound there holds p_N + v_N / c
        # (the "slack" rule ignored it, as configs before the exact rule did)
        exact = cfg.terminal_stop_distance and cfg.p_crash_rule == "exact"
        self._stop_w = 1.0 / self._c_stop if exact else 0.0
        self._terminal = (self._stop_w, 0.0)  # (w_v, w_a): the bound at N on p + w_v v + w_a a
        # braking rule "tangent": the earlier tangents, extra rows at N (w_v, w_a, delta):
        # p_N + w_v v_N + w_a a_N <= upper_N + delta
        self._cuts = np.zeros((0, 3))
        self._met_tol = np.full(n, cfg.feasibility_tol_m)  # [m] a bound k = 1..N is met within
        self._limits = (cfg.v_max_mps, cfg.a_min_mps2, cfg.a_max_mps2)
        # fallback memory: last accepted plan's jerks and how many steps ago it was made
        self._plan_jerks: np.ndarray | None = None
        self._steps_since_plan = 0
        self._last_infeasible = False  # the previous solve had p_crash = 1 (skip step 1)
        self._decide_only = False  # `is_feasible`: no step 3 once step 2 shows p_crash = 1
        self._terminal_va: tuple[float, float] | None = None  # last plan's (v_N, a_N)
        a_hat = max(-cfg.a_min_mps2, cfg.a_max_mps2)
        self._comf_norm = (n + 1) * a_hat**2 + n * cfg.j_max_mps3**2  # sigma * N

    # ------------------------------------------------------------------------------------
    def set_reference(self, v_ref_mps: float) -> None:
        """Set the speed reference [m/s] (acceleration and jerk references are 0)."""
        if not np.isfinite(v_ref_mps) or v_ref_mps < 0:
            raise ControllerError(f"v_ref must be finite and >= 0, got {v_ref_mps}")
        self.v_ref_mps = float(v_ref_mps)
        self._backend.set_reference(self.v_ref_mps)

    def reset(self) -> None:
        """Forget the previous plan (new episode): next solve is a cold start."""
        self._backend.reset()
        self._plan_jerks = None
        self._steps_since_plan = 0
        self._last_infeasible = False
        self._terminal_va = None

    # ------------------------------------------------------------------------------------
    def solve(self, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> MPCResult:
        """Plan from state ``x0 = [p, v, a]`` under position bounds for k = 0..N (k = 0 ignored)."""
        x0, lower, upper = self._checked(x0, lower, upper)
        t0 = time.perf_counter()
        out, upper, solves = self._solve_rule(x0, lower, upper)
        solve_time = time.perf_counter() - t0
        self._last_infeasible = out.p_crash
        plan = out.plan
        if plan is None:
            result = self._fallback(x0, lower, upper, out.status, solve_time, out.iterations)
            result.solves = solves
            return result
        self._plan_jerks = plan.jerks
        self._steps_since_plan = 0
        self._terminal_va = (float(plan.speeds[-1]), float(plan.accels[-1]))
        return MPCResult(
            jerk_mps3=float(plan.jerks[0]),
            positions_m=plan.positions,
            speeds_mps=plan.speeds,
            accels_mps2=plan.accels,
            jerks_mps3=plan.jerks,
            p_crash=1.0 if out.p_crash else 0.0,
            p_comf=self._p_comf(plan.accels, plan.jerks),
            max_slack_m=float(plan.violations.max()),
            violation_m=float(plan.violations.sum()),
            phase=out.phase,
            status=out.status,
            solve_time_s=solve_time,
            fallback=False,
            cost=self._plan_cost(plan),
            iterations=out.iterations,
            polished=out.polished,
            solves=solves,
            terminal_gap_m=out.terminal_gap_m,
            undecided=out.undecided,
        )

    def is_feasible(self, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        """``solve(x0, lower, upper).p_crash == 0``, without step 3 where step 2 has shown the
        problem infeasible: p_crash is decided by then, step 3 only makes the plan to execute.
        For what-if questions (the env's infeasible mask) on a controller that is reset before
        each: its plan after a False is the least-violation one, not the executed one."""
        self._decide_only = True
        try:
            return self.solve(x0, lower, upper).p_crash == 0.0
        finally:
            self._decide_only = False

    def last_plan_jerks(self, shift: int = 0) -> np.ndarray | None:
        """The jerks of the last solve's accepted plan (None after a fallback or a reset),
        with ``shift`` steps dropped from the front and zeros appended."""
        if self._plan_jerks is None or self._steps_since_plan:
            return None
        return np.concatenate((self._plan_jerks[shift:], np.zeros(shift)))

    def _solve_rule(self, x0, lower, upper) -> tuple[_Outcome, np.ndarray, int]:
        """The p_crash rule's outcome, the upper bounds it met and the solves it took (with
        ``terminal_braking`` and a finite bound at N: `_solve_tangent`)."""
        cfg = self.cfg
        rule = self._solve_slack_rule if cfg.p_crash_rule == "slack" else self._solve_exact
        if not (cfg.terminal_braking and np.isfinite(upper[-1])):
            self._set_terminal_row(self._stop_w, 0.0, cfg.feasibility_tol_m)
            self._set_cuts([])
            return rule(x0, lower, upper), upper, 1
        return self._solve_tangent(rule, x0, lower, upper)

    def _solve_tangent(self, rule, x0, lower, upper) -> tuple[_Outcome, np.ndarray, int]:
        """Braking rule "tangent": the bound at N holds ``p_N + d(v_N, a_N)``, the shortest stop
        (`braking.shortest_stop`; it includes the stop point ``v / c``), replaced by tangent
        planes at points ``(v, a)``: ``p_N + d + d_v (v_N - v) + d_a (a_N - a) <= upper_N``.

        Kelley's cutting planes: the first tangent is at the previous plan's end state (the
        measured state when there is none); while a plan's own shortest stop ends more than
        ``braking_tol_m`` beyond the bound at N, a tangent at that plan's end is added and the
        problem solved again with every tangent found so far (the newest as the terminal row,
        the earlier ones as extra rows at N), at most ``tangent_iters`` solves. ``d`` is convex,
        so every tangent, and the maximum of any set of them, lies below it: each tangent
        problem is a relaxation of the problem with ``d``, and the relaxations only tighten (a
        single tangent moved to each plan's end can alternate between two plan ends and never
        settle; the kept ones cannot: the last plan's end is cut off for good). Hence:

        * a relaxation that is infeasible (its least violation, step 2, exceeds
          ``feasibility_tol_m`` at some step) is a certificate: p_crash = 1, no re-solve;
        * a plan whose own stop ends within ``braking_tol_m`` of the bound stops in time (it is
          optimal for a relaxation and meets the bound with ``d``, so it is optimal for that
          problem up to the tolerance): p_crash = 0;
        * if the solves run out first, neither is shown. The plan executed is the one whose
          stop ends least beyond the bound, with p_crash = 0 (no certificate of infeasibility:
          a problem that may well have a safe plan is not reported as a collision) and
          `MPCResult.undecided`; `terminal_gap_m` says by how much that plan cannot stop.

        ``d`` is continuous-time: a plan of 33 ms steps cannot follow the switch from ``a_min``
        to the viability line exactly and loses about 3 mm against it. The tangent rows are
        therefore charged ``braking_tol_m`` (1 cm) more: a plan braking as hard as it may keeps
        the bound, the optimiser cannot creep into the tolerance (the closed-loop stop in
        tests/test_braking.py ends 0.5-1.5 cm before its line). The charge is a margin, not a
        bound: the soft plan may use it (its bound at N counts as met within the charge plus
        ``feasibility_tol_m``), and feasibility (step 2) is decided on the uncharged rows with
        ``feasibility_tol_m`` like every other bound, so the least-violation step never trades
        the charge against another bound, and p_crash = 1 only where the problem with ``d``
        itself has no plan: a problem made looser never flips to 1 while it has one (tested
        against an independent solver, tests/unit/test_p_crash.py). Step 3 then keeps as much of
        the charge as the least-violation plan does (its widening at N is measured against the
        charged rows)."""
        cfg = self.cfg
        charge = cfg.braking_tol_m
        v, a = self._terminal_va if self._terminal_va is not None else (x0[1], x0[2])
        last_infeasible = self._last_infeasible
        tangents: list[tuple[float, float, float]] = []  # (d_v, d_a, offset) of each tangent
        best = None  # (overshoot, outcome, bounds) of the plan that stops least beyond
        for solves in range(1, cfg.tangent_iters + 1):
            d, d_v, d_a = shortest_stop(v, a, cfg.j_max_mps3, cfg.a_min_mps2)
            offset = d - d_v * v - d_a * a  # the tangent: p_N + d_v v_N + d_a a_N + offset
            up = upper.copy()
            up[-1] -= offset + charge
            self._set_terminal_row(d_v, d_a, charge + cfg.feasibility_tol_m)
            self._set_cuts([(w_v, w_a, offset - off) for w_v, w_a, off in tangents])
            tangents.append((d_v, d_a, offset))
            self._last_infeasible = last_infeasible
            out = rule(x0, lower, up, charge)
            if out.plan is None or out.p_crash:
                return out, up, solves
            v_n, a_n = float(out.plan.speeds[-1]), float(out.plan.accels[-1])
            stop = shortest_stop(v_n, a_n, cfg.j_max_mps3, cfg.a_min_mps2)[0]
            over = float(out.plan.positions[-1]) + stop - upper[-1]
            out.terminal_gap_m = max(over, 0.0)
            if over <= charge:
                return out, up, solves
            if best is None or over < best[0]:
                best = (over, out, up)
            v, a = v_n, a_n
        _, out, up = best
        out.undecided = True
        return out, up, cfg.tangent_iters

    def _set_terminal_row(self, w_v: float, w_a: float, tol_m: float) -> None:
        """The bound at N holds ``p_N + w_v v_N + w_a a_N`` (plan checks and the backend) and
        counts as met within ``tol_m``."""
        self._met_tol[-1] = tol_m
        if self._terminal != (w_v, w_a):
            self._terminal = (w_v, w_a)
            self._backend.set_terminal_row(w_v, w_a)

    def _set_cuts(self, cuts: list) -> None:
        """Extra rows at N ``(w_v, w_a, delta)``: ``p_N + w_v v_N + w_a a_N <= upper_N + delta``
        (plan checks and the backend); [] for none."""
        if len(cuts) or len(self._cuts):
            self._cuts = np.array(cuts, dtype=float).reshape(-1, 3)
            self._backend.set_terminal_cuts(self._cuts)

    def _solve_exact(self, x0, lower, upper, charge=0.0) -> _Outcome:
        """Steps 1-3 of the module docstring. ``charge`` [m]: how much of the bound at N is a
        margin (braking rule "tangent", `_solve_tangent`): step 2 decides feasibility without it
        and step 3 widens the bound at N measured with it."""
        cfg, iters, why = self.cfg, 0, ""
        soft = None
        # after an infeasible step, infeasibility usually persists: skip step 1 (the answer
        # is the same optimum either way, step 3 with zero widening; only the phase differs)
        if not self._last_infeasible:
            ans = self._backend.solve("soft", x0, lower, upper)
            iters, why = ans.iterations, ans.status
            soft = self._accept(x0, ans.jerks, lower, upper)
            if soft is not None and np.all(soft.violations <= self._met_tol):
                return _Outcome(soft, False, "soft", ans.status, iters, ans.polished)
        free = upper  # the bounds without the margin: feasibility is decided on these
        if charge > 0.0:
            free = upper.copy()
            free[-1] += charge
        start = self._feasibility_start(soft, x0, lower, free)
        feas = self._backend.solve("feasibility", x0, lower, free, start)
        iters += feas.iterations
        least = self._accept(x0, feas.jerks, lower, free)
        if least is None:
            return _Outcome(None, False, "", f"{why}; feasibility {feas.status}", iters)
        p_crash = bool(np.any(least.violations > cfg.feasibility_tol_m))
        viol = least.violations if charge == 0.0 else self._violations(least, lower, upper)
        if p_crash and self._decide_only:  # `is_feasible`: decided, no plan to execute
            least.violations = viol
            return _Outcome(least, True, "feasibility", feas.status, iters)
        widen = np.concatenate(((0.0,), viol + (cfg.relax_margin_m if p_crash else 0.0)))
        lo, up = lower - widen, upper + widen
        hard = self._backend.solve("hard", x0, lo, up, (least.jerks, np.zeros(self.n)))
        iters += hard.iterations
        plan = self._accept(x0, hard.jerks, lo, up, bounds=True)
        if plan is None:  # numerically borderline: execute the least-violation plan
            least.violations = viol
            return _Outcome(least, p_crash, "feasibility", feas.status, iters)
        plan.violations = self._violations(plan, lower, upper)
        return _Outcome(plan, p_crash, "relaxed" if p_crash else "hard", hard.status, iters)

    def _solve_slack_rule(self, x0, lower, upper, charge=0.0) -> _Outcome:
        """The rule of configs before the exact one: the soft plan, p_crash from its slack
        (``charge`` is not read)."""
        cfg = self.cfg
        ans = self._backend.solve("soft", x0, lower, upper)
        plan, status = self._accept(x0, ans.jerks, lower, upper), ans.status
        if plan is None and ans.rough_jerks is not None:
            plan = self._accept(x0, ans.rough_jerks, lower, upper, cfg.inaccurate_tol)
            status = "osqp-inaccurate" if plan is not None else status
        p_crash = plan is not None and bool(plan.violations.max() > cfg.slack_tol_m)
        return _Outcome(plan, p_crash, "soft", status, ans.iterations, ans.polished)

    def _feasibility_start(self, plan, x0, lower, upper):
        """Where step 2 starts: the soft plan, or when step 1 was skipped the previous step's
        plan shifted by one step (a start changes the iterations, not the answer)."""
        if plan is None and self._plan_jerks is not None and self._steps_since_plan == 0:
            plan = self._accept(x0, np.concatenate((self._plan_jerks[1:], (0.0,))), lower, upper)
        return None if plan is None else (plan.jerks, plan.violations + 1.0)

    def _checked(self, x0, lower, upper):
        n = self.n
        x0 = np.asarray(x0, dtype=float)
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        if x0.shape != (3,) or not all_finite(x0):
            raise ControllerError(f"x0 must be a finite array of shape (3,), got {x0!r}")
        if lower.shape != (n + 1,) or upper.shape != (n + 1,):
            raise ControllerError(
                f"bounds must have shape ({n + 1},), got {lower.shape} and {upper.shape}"
            )
        if any_nan(lower, upper):
            raise ControllerError("position bounds contain NaN")
        return x0, lower, upper

    def _accept(self, x0, jerks, lower, upper, tol=None, bounds=False) -> _Plan | None:
        """The rollout of ``jerks``, or None if there are none or it breaks a hard limit (or,
        with ``bounds``, a position bound) by more than ``tol`` (default ``accept_tol``)."""
        if jerks is None or not all_finite(jerks):
            return None
        tol = self.cfg.accept_tol if tol is None else tol
        u, X, worst, viol = rollout_check(
            self._A, self._B, x0, jerks, self.cfg.j_max_mps3, self._limits, self._c_stop,
            *self._terminal, lower, upper,
        )  # fmt: skip
        if len(self._cuts):
            viol[-1] = max(viol[-1], self._cut_violation(X[-1], upper[-1]))
        if worst > tol or (bounds and viol.max() > tol):
            return None
        return _Plan(u, X[:, 0].copy(), X[:, 1].copy(), X[:, 2].copy(), viol)

    def _cut_violation(self, x_n: np.ndarray, upper_n: float) -> float:
        """[m] the largest violation of the extra rows at N by the end state ``x_n``."""
        c = self._cuts
        top = x_n[0] + c[:, 0] * x_n[1] + c[:, 1] * x_n[2] - (upper_n + c[:, 2])
        return float(max(top.max(), 0.0))

    def _violations(self, plan: _Plan, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """[m] per-step bound violation k = 1..N (the slack the plan needs)."""
        X = np.column_stack([plan.positions, plan.speeds, plan.accels])
        viol = bound_violations(X, *self._terminal, lower, upper)
        if len(self._cuts):
            viol[-1] = max(viol[-1], self._cut_violation(X[-1], upper[-1]))
        return viol

    def _plan_cost(self, plan: _Plan) -> float:
        """Paper eq. 2 of the plan (k = 0 stage included)."""
        c, v, a = self.cfg, plan.speeds, plan.accels
        k0 = c.q_speed * (v[0] - self.v_ref_mps) ** 2 + c.q_accel * a[0] ** 2
        k0 += c.q_position * plan.positions[0] ** 2
        rest = self._wv @ (v[1:] - self.v_ref_mps) ** 2 + self._wa @ a[1:] ** 2
        rest += self._wp @ plan.positions[1:] ** 2 + c.r_jerk * plan.jerks @ plan.jerks
        return float(k0 + rest)

    # ------------------------------------------------------------------------------------
    def _p_comf(self, accels: np.ndarray, jerks: np.ndarray) -> float:
        num = float(accels @ accels + jerks @ jerks)
        return float(min(max(num / self._comf_norm, 0.0), 1.0))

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
        self._terminal_va = (float(states[-1, 1]), float(states[-1, 2]))
        plan = _Plan(jerks, p.copy(), states[:, 1].copy(), states[:, 2].copy(), np.zeros(n))
        viol = self._violations(plan, lower, upper)
        return MPCResult(
            jerk_mps3=float(jerks[0]),
            positions_m=p.copy(),
            speeds_mps=states[:, 1].copy(),
            accels_mps2=states[:, 2].copy(),
            jerks_mps3=jerks,
            p_crash=1.0,
            p_comf=self._p_comf(states[:, 2], jerks),
            max_slack_m=float(viol.max()),
            violation_m=float(viol.sum()),
            phase="fallback",
            status=f"fallback: {status}",
            solve_time_s=solve_time,
            fallback=True,
            cost=float("nan"),
            iterations=iters,
            polished=False,
        )


_compiled_here = False  # warm_up compiles the kernels in its own process
_kernels_checked = False


def _cached_specializations(kernel) -> int:
    """How many specializations of the numba `kernel` its on-disk cache holds for this code,
    numba and CPU (numba's own cache index, read as numba reads it before compiling)."""
    cache, codegen = kernel._cache, kernel.targetctx.codegen()
    return sum(cache._index_key(key[0], codegen) == key for key in cache._cache_file._load_index())


def _load_compiled_kernels() -> None:
    """Before this process's first interior-point solve: if numba's cache lacks the kernels,
    compile them in a child process (`warm_up`), so that this one loads them like any other.

    A process that compiles `solve_ocp` itself runs other code than the cache holds: numba
    compiles and loads each callee (`_factor`, `_sub_rows_transpose`, ...) as a library of its
    own before the caller, the caller's object code holds its own copy of it (optimized again
    with the caller, so its fast-math arithmetic rounds otherwise), and the JIT links each
    call to the definition it loaded first. A process that loads the caller from the cache
    calls the caller's copies; one that compiled calls the callees' own (plans ~1e-9 m apart,
    closed loops carry that on)."""
    global _kernels_checked
    if _kernels_checked or _compiled_here:
        return
    _kernels_checked = True
    import rlmpc_sumo
    from rlmpc_sumo.control.riccati_ipm import solve_ocp

    if not hasattr(solve_ocp, "_cache"):  # NUMBA_DISABLE_JIT: plain Python
        return
    if _cached_specializations(solve_ocp) < 2:  # without cut rows and with them (warm_up)
        # the child imports this package's files: numba's cache is kept per source file
        path = [str(Path(rlmpc_sumo.__file__).parents[1]), os.environ.get("PYTHONPATH", "")]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, path))}
        warm = "from rlmpc_sumo.control.mpc import warm_up; warm_up()"
        subprocess.run([sys.executable, "-c", warm], check=True, env=env)
        if _cached_specializations(solve_ocp) < 2:
            warnings.warn(
                "numba could not cache the MPC's kernels: this process compiles them itself, "
                "and its plans differ by ~1e-9 m from those of one that loads them",
                stacklevel=3,
            )


def warm_up() -> None:
    """Compile the numba kernels of both backends' checks and the interior point in this
    process and cache them on disk (``scripts/setup.sh`` calls it, and a process that finds
    them missing from the cache runs it in a child: `_load_compiled_kernels`). Every other
    process loads the same code, so a rerun repeats bit for bit, after a cold cache or a warm
    one; this process's own solves may differ from theirs by ~1e-9 m."""
    global _compiled_here
    _compiled_here = True
    for terminal_braking in (False, True):  # the stop point's fixed row, then the tangent's
        ctrl = MPCController(MPCConfig(terminal_braking=terminal_braking), 20.0)
        lower = np.full(ctrl.n + 1, -np.inf)
        for line_m in (100.0, 30.0):  # feasible, then infeasible (least violation, widened)
            ctrl.reset()
            upper = np.r_[np.inf, np.full(ctrl.n, line_m)]
            ctrl.solve(np.array([0.0, 20.0, 0.0]), lower, upper)
    # the interior point's other specialization: with cut rows at N (a tangent re-solve)
    ctrl._set_cuts([(0.5, 0.1, 0.0)])
    ctrl._backend.solve("soft", np.array([0.0, 20.0, 0.0]), lower, upper)
