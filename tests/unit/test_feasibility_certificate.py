"""Feasibility certificates (control/feasibility.py) and the decide-only solve
(`MPCController.is_feasible`) against the full solve and an independent feasibility solver.

The problems: tests/data/p_crash_fixture.npz's sweep (terminal-decided problems of the default
env with the bound at N at the reference's boundary +-1, 5, 20 mm, each with the reference's
g*: a plan meets every bound iff g* <= 0), solved from a cold start as the mask's probe does.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np

from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.feasibility import (
    CERTIFICATE_MARGIN_M,
    Certifier,
    accel_jerks,
    braking_jerks,
    certificates_apply,
)
from rlmpc_sumo.control.mpc import MPCConfig, MPCController
from rlmpc_sumo.control.plan_check import rollout_check
from rlmpc_sumo.train.trainer import chosen_env

FIXTURE = np.load(Path(__file__).resolve().parents[1] / "data" / "p_crash_fixture.npz")
CFG = chosen_env().mpc  # terminal_braking, braking rule "tangent"
J, A_MIN = CFG.j_max_mps3, CFG.a_min_mps2


def sweep():
    """(x0, lower, upper, v_ref, g*) of every sweep problem and shift."""
    for i in range(len(FIXTURE["sweep_g"])):
        for m, shift in enumerate(FIXTURE["sweep_shifts"]):
            up = FIXTURE["sweep_upper"][i].copy()
            up[-1] += shift
            yield (
                FIXTURE["sweep_x0"][i],
                FIXTURE["sweep_lower"][i],
                up,
                FIXTURE["sweep_v_ref"][i],
                FIXTURE["sweep_g"][i, m],
            )


def rollout(ctrl, x0, jerks):
    """(states, largest hard-limit violation) of `jerks` from x0, as the MPC checks a plan."""
    free = np.full(ctrl.n + 1, np.inf)
    _, X, worst, _ = rollout_check(
        ctrl._A, ctrl._B, x0, jerks, J, ctrl._limits, ctrl._c_stop, 0.0, 0.0, -free, free
    )
    return X, worst


def test_the_hardest_braking_meets_the_limits_and_stops_as_short_as_the_shortest_stop():
    """From viable states: every hard limit exactly, and the stop (p_N plus the remaining
    shortest stop) ends within 1 cm after the continuous shortest stop (33 ms steps cannot
    follow its switch exactly): about the smallest positions a plan can have."""
    ctrl = MPCController(CFG, 20.0)
    rng = np.random.default_rng(1)
    for _ in range(300):
        v = rng.uniform(0.0, 33.0)
        a = max(rng.uniform(A_MIN, 5.0), -ctrl._c_stop * v)
        if v + max(a, 0.0) ** 2 / (2 * J) > CFG.v_max_mps - 0.1:
            continue  # v_max is broken before the braking takes hold: not a viable state
        x0 = np.array([0.0, v, a])
        jerks = braking_jerks(ctrl._A, ctrl._B, x0, ctrl.n, J, A_MIN, ctrl._c_stop)
        X, worst = rollout(ctrl, x0, jerks)
        assert worst <= 0.0
        end = X[-1, 0] + shortest_stop(X[-1, 1], X[-1, 2], J, A_MIN)[0]
        assert -1e-3 <= end - shortest_stop(v, a, J, A_MIN)[0] <= 0.01


def test_the_hardest_acceleration_meets_the_limits_and_reaches_v_max():
    ctrl = MPCController(CFG, 20.0)
    rng = np.random.default_rng(2)
    for _ in range(300):
        v = rng.uniform(0.0, 33.0)
        x0 = np.array([0.0, v, max(rng.uniform(A_MIN, 5.0), -ctrl._c_stop * v)])
        if v + max(x0[2], 0.0) ** 2 / (2 * J) > CFG.v_max_mps - 0.1:
            continue  # not a viable state
        jerks = accel_jerks(ctrl._A, ctrl._B, x0, ctrl.n, J, CFG.a_max_mps2, CFG.v_max_mps)
        X, worst = rollout(ctrl, x0, jerks)
        assert worst <= 0.0
        if v < 15.0:  # 3.3 s at up to 5 m/s^2
            assert X[-1, 1] > min(v + 10.0, CFG.v_max_mps - 0.5)


def test_a_certificate_means_the_solve_says_feasible_and_the_reference_agrees():
    """On every sweep problem: where a candidate (hardest braking and acceleration, and the
    cold solve's own plan) certifies, the cold solve says p_crash = 0 and the reference finds
    a plan (g* < 0); none certifies within the margin of the boundary; and the decide-only
    solve says what the full one does."""
    certified = decided = 0
    for x0, lo, up, v_ref, g in sweep():
        ctrl = MPCController(CFG, float(v_ref))
        full = ctrl.solve(x0, lo, up)
        ctrl.reset()
        assert ctrl.is_feasible(x0, lo, up) == (full.p_crash == 0.0)
        cert = Certifier(ctrl, x0)
        cert.add_extremes()
        cert.add(full.jerks_mps3)
        if cert.certifies(lo, up):
            certified += 1
            assert full.p_crash == 0.0 and g < -CERTIFICATE_MARGIN_M + 1e-3
        decided += g > 0
    assert certified >= 100 and decided >= 100  # both sides of the boundary are exercised


def test_certificates_apply_only_to_the_exact_rule_on_the_interior_point():
    assert certificates_apply(CFG)
    assert not certificates_apply(replace(CFG, p_crash_rule="slack"))
    assert not certificates_apply(replace(CFG, backend="osqp"))
    assert certificates_apply(MPCConfig())  # the paper's stop point at N


def test_the_stop_point_rule_certifies_on_p_plus_v_over_c():
    """Without terminal_braking the bound at N holds the stop point p_N + v_N / c: a plan
    that stops exactly on the line certifies a bound the margin beyond it, not one before."""
    ctrl = MPCController(MPCConfig(), 20.0)
    x0 = np.array([0.0, 2.0, -4.0])  # on the viability line: a = -c v
    cert = Certifier(ctrl, x0)
    cert.add_extremes()
    brake = cert.plans[0]
    stop = brake[-1, 0] + brake[-1, 1] / ctrl._c_stop
    lower = np.full(ctrl.n + 1, -np.inf)
    for line, certifies in ((stop + 0.011, True), (stop + 0.009, False)):
        upper = np.r_[np.inf, np.full(ctrl.n, line)]
        assert cert.certifies(lower, upper) == certifies
