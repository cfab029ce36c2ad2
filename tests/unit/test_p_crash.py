"""The MPC's p_crash against an independent feasibility solver (tests/p_crash_reference.py).

p_crash = 1 must mean that no plan meets every bound (issue 38): the braking rule "tangent"
once set it when its solves ran out (a tangent alternating between two plan ends), and at the
boundary when its least-violation step traded the bound at N's 1 cm charge against another
bound. tests/data/p_crash_fixture.npz (`scripts/studies/make_p_crash_fixture.py`): the
problems where the solves ran out, recorded from the default env, and terminal-decided problems
with the bound at N moved to their boundary +-1, 5, 20 mm, each with the reference's g* (the
least largest bound violation; a plan meets every bound iff g* <= 0). The trade is on
problems built for it (`TRADE`): the recording had none.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from p_crash_reference import least_max_violation, stop_cut, stop_distance

from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.constraints import FOLLOW_0, CarPrediction, ConstraintBuilder
from rlmpc_sumo.control.ego_controllers import ControlOutput
from rlmpc_sumo.control.mpc import MPCController
from rlmpc_sumo.env.intersection_env import EpisodeStats
from rlmpc_sumo.train.trainer import chosen_env

FIXTURE = np.load(Path(__file__).resolve().parents[1] / "data" / "p_crash_fixture.npz")
ENV = chosen_env()
CFG = ENV.mpc  # the default env's MPC: terminal_braking, braking rule "tangent"
J, A_MIN = CFG.j_max_mps3, CFG.a_min_mps2
BAND_M = 0.01  # p_crash may go either way within this of the boundary (braking_tol_m)


def prior(va) -> tuple[float, float] | None:
    """The previous plan's end state as the controller keeps it (None: there was none)."""
    return (float(va[0]), float(va[1])) if np.all(np.isfinite(va)) else None


def controller(v_ref, prior_va, cfg=CFG) -> MPCController:
    """A controller as it was at the recorded step: the first tangent at the previous plan's
    end (the measured state when there was none)."""
    ctrl = MPCController(cfg, float(v_ref))
    ctrl._terminal_va = prior(prior_va)
    return ctrl


def overshoot(r, upper_n: float) -> float:
    """[m] how far the plan's own shortest stop ends beyond the bound at N."""
    v, a = r.speeds_mps[-1], r.accels_mps2[-1]
    return float(r.positions_m[-1] + shortest_stop(v, a, J, A_MIN)[0] - upper_n)


def test_the_references_shortest_stop_is_the_controllers():
    rng = np.random.default_rng(0)
    v = rng.uniform(0.0, 33.0, 3000)
    a = np.maximum(rng.uniform(-5.0, 5.0, 3000), -2.0 * v)  # viable: a >= -c v
    for vi, ai in zip(v, a, strict=True):
        ours, theirs = stop_cut(vi, ai, J, A_MIN), shortest_stop(vi, ai, J, A_MIN)
        assert ours[0] == pytest.approx(theirs[0], abs=1e-9)
        assert ours[1:] == pytest.approx(theirs[1:], abs=1e-6)  # central differences
    assert stop_distance(2.0, -4.0, J, A_MIN) == pytest.approx(1.0)  # on the line: v / c


def test_the_reference_moves_with_a_stop_line():
    """One line held over the horizon, from 27 m/s: g* is the plan's stop beyond the line,
    which is the continuous-time shortest stop up to the 33 ms steps, and moves 1:1 with it."""
    n = CFG.horizon
    x0, lower = np.array([0.0, 27.0, 0.0]), np.full(n + 1, -np.inf)
    stop = shortest_stop(27.0, 0.0, J, A_MIN)[0]
    g = [
        least_max_violation(CFG, x0, lower, np.r_[np.inf, np.full(n, stop + d)])[0] for d in (0, 1)
    ]
    assert 0.0 <= g[0] <= 0.005
    assert g[0] - g[1] == pytest.approx(1.0, abs=1e-8)


def test_the_oscillating_problems_are_feasible_and_solved():
    """The three recorded problems whose single tangent alternated between two plan ends until
    its 6 solves ran out (p_crash = 1; g* ~ -14 m): now p_crash = 0 on a plan that stops in
    time, also when the first tangent is at rest (only the stop point v / c: the first plans
    run far past the line and the kept tangents must close in on the stop)."""
    assert len(FIXTURE["osc_g"]) >= 3 and FIXTURE["osc_g"].max() < -10.0
    i = 0  # the reference, live, on one of them
    g = least_max_violation(
        CFG, FIXTURE["osc_x0"][i], FIXTURE["osc_lower"][i], FIXTURE["osc_upper"][i]
    )[0]
    assert g == pytest.approx(FIXTURE["osc_g"][i], abs=1e-6)
    solves = []
    for i in range(len(FIXTURE["osc_g"])):
        x0, lo, up = FIXTURE["osc_x0"][i], FIXTURE["osc_lower"][i], FIXTURE["osc_upper"][i]
        for va in (FIXTURE["osc_prior_va"][i], (0.0, 0.0)):
            r = controller(FIXTURE["osc_v_ref"][i], va).solve(x0, lo, up)
            assert r.p_crash == 0.0 and not r.undecided and not r.fallback
            assert overshoot(r, up[-1]) <= CFG.braking_tol_m
            assert r.max_slack_m <= CFG.braking_tol_m + CFG.feasibility_tol_m
            solves.append(r.solves)
    assert max(solves[1::2]) < CFG.tangent_iters and min(solves[1::2]) >= 2  # from rest: a cut


def test_solves_that_run_out_are_undecided_not_p_crash():
    """With one solve allowed and the first tangent at rest, an oscillating problem ends
    undecided: p_crash = 0 (no certificate of infeasibility), the plan's stop beyond the bound
    reported, and counted in the episode's records."""
    cfg = replace(CFG, tangent_iters=1)
    x0, lo, up = FIXTURE["osc_x0"][0], FIXTURE["osc_lower"][0], FIXTURE["osc_upper"][0]
    r = controller(FIXTURE["osc_v_ref"][0], (0.0, 0.0), cfg).solve(x0, lo, up)
    assert r.undecided and r.p_crash == 0.0 and r.solves == 1
    assert r.terminal_gap_m == pytest.approx(overshoot(r, up[-1])) and r.terminal_gap_m > 0.01
    stats = EpisodeStats()
    stats.record_solve(ControlOutput(r.jerk_mps3, r.p_crash, undecided=r.undecided))
    stats.record_solve(ControlOutput(0.0))
    assert stats.undecided == 1 and stats.p_crash_steps == 0


def test_boundary_sweep_agrees_with_the_reference():
    """The terminal-decided problems with the bound at N at the reference's boundary +-1, 5,
    20 mm: p_crash = 1 never where a plan meets every bound, exactly when the reference finds
    none outside +-1 cm, monotone in the bound, and a plan with p_crash = 0 stops within
    braking_tol_m of the bound."""
    shifts, g = FIXTURE["sweep_shifts"], FIXTURE["sweep_g"]
    assert len(g) >= 40 and np.all(np.diff(shifts) > 0)
    decided = np.abs(g) > BAND_M
    assert np.sum(decided & (g > 0)) >= 20 and np.sum(decided & (g < 0)) >= 20  # both sides
    p_crash = np.zeros_like(g)
    for i in range(len(g)):
        ctrl = controller(FIXTURE["sweep_v_ref"][i], FIXTURE["sweep_prior_va"][i])
        for m, s in enumerate(shifts):
            up = FIXTURE["sweep_upper"][i].copy()
            up[-1] += s
            ctrl.reset()
            ctrl._terminal_va = prior(FIXTURE["sweep_prior_va"][i])
            r = ctrl.solve(FIXTURE["sweep_x0"][i], FIXTURE["sweep_lower"][i], up)
            assert not r.fallback and not r.undecided, (i, s)
            p_crash[i, m] = r.p_crash
            if r.p_crash == 0.0:
                assert overshoot(r, up[-1]) <= CFG.braking_tol_m + 1e-6, (i, s)
    assert np.all(p_crash[g <= CFG.feasibility_tol_m] == 0.0)  # never 1 where a plan exists
    assert np.array_equal(p_crash[decided], (g[decided] > 0).astype(float))
    assert np.all(np.diff(p_crash, axis=1) <= 0.0)  # a looser bound never flips to 1


# Follow car 1 (stopped 5 m before its crossing: the bound at N for the whole horizon) past car
# 0, which crosses earlier (a take-way lower bound from step 30 to 51): the ego must be fast at
# step 30 and stop after it, so both bounds bind at once. (ego speed, car 0 (p_cross, distance,
# speed), car 1's p_cross at the boundary: found by bisecting the reference's g* to 1e-10 m).
TRADE = [
    (10.0, (5.5, 11.4, 10.0), 29.60009722328323),
    (15.0, (10.5, 11.4, 10.0), 51.19282724817822),
]


def test_the_charge_at_n_is_not_traded_onto_a_take_way_bound():
    """Issue 38's boundary trade, built on purpose: the least-violation LP of 0bcea3f minimised
    the 1 cm charge at N as violation and, since 1 mm off the take-way bound shortens the stop
    by 17-27 mm here, moved it onto that bound (tolerance 1e-6 m): p_crash = 1 at the
    boundary +1 and +5 mm, where the reference has a plan. Now p_crash = 0 there, on a plan
    that keeps the take-way bound and stops within braking_tol_m of the line."""
    builder = ConstraintBuilder(ENV.constraints, CFG.horizon, CFG.dt_s)
    shifts = (-0.5, -0.02, -0.005, -0.001, 0.001, 0.005, 0.02)  # [m] car 1's crossing moved
    for v0, car0, boundary in TRADE:
        x0 = np.array([0.0, v0, 0.0])

        def problem(s, car0=car0, boundary=boundary):
            cars = [CarPrediction(*car0), CarPrediction(boundary + s, 5.0, 0.0), None, None]
            return builder.bounds(FOLLOW_0 + 1, 0.0, cars)

        g = {s: least_max_violation(CFG, x0, *problem(s))[0] for s in (-0.5, -0.001, 0.001)}
        assert g[-0.5] > BAND_M and 0.0 < g[-0.001] < 1e-4 and -1e-4 < g[0.001] < 0.0
        assert g[-0.001] - g[0.001] < 0.002 / 10  # 1 mm there is worth > 9 mm at N: both bind
        p_crash = []
        for s in shifts:
            lo, up = problem(s)
            r = MPCController(CFG, 25.0).solve(x0, lo, up)
            p_crash.append(r.p_crash)
            if s > 0.0:  # g* < 0 (a looser bound than +1 mm's): a plan meets every bound
                assert r.p_crash == 0.0, (v0, s)
                assert not r.undecided and not r.fallback, (v0, s)
                assert np.all(r.positions_m[1:] >= lo[1:] - CFG.feasibility_tol_m), (v0, s)
                assert overshoot(r, up[-1]) <= CFG.braking_tol_m + 1e-6, (v0, s)
        assert p_crash[0] == 1.0 and np.all(np.diff(p_crash) <= 0.0)  # decided; monotone
