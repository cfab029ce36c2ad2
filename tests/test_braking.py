"""The shortest stop under the MPC's limits, and the MPC terminal condition built on it."""

import numpy as np
import pytest

from rlmpc_sumo.control.braking import braking_distance
from rlmpc_sumo.control.mpc import MPCConfig, MPCController
from rlmpc_sumo.sim.ego import EgoModel, EgoState

J, A_MIN = 10.0, -5.0


def simulated_stop(v, a, dt=1e-4):
    """Brake as hard as the limits allow (jerk -J, a >= A_MIN, a >= -2 v) until v = 0."""
    s = 0.0
    while v > 1e-4:
        a = max(a - J * dt, A_MIN, -(J / -A_MIN) * v)
        s += v * dt + 0.5 * a * dt**2
        v += a * dt
    return s


@pytest.mark.parametrize("v, a", [(27.2, 0.0), (30.0, 5.0), (12.0, -3.0), (4.0, -5.0), (3.0, 2.0)])
def test_braking_distance_matches_a_simulated_stop(v, a):
    # a ramp that ends below 2.5 m/s is cut at 2.5 m/s (3.0, 2.0: 2 cm short)
    assert braking_distance(v, a, J, A_MIN) == pytest.approx(simulated_stop(v, a), abs=3e-2)


def test_braking_distance_reduces_to_the_stop_point_below_the_viability_speed():
    assert braking_distance(2.0, -4.0, J, A_MIN) == pytest.approx(2.0 / 2.0)
    assert braking_distance(0.0, 0.0, J, A_MIN) == 0.0
    # 27 m/s: the stop point v / c charges 13.6 m, the real stop takes 81 m
    assert braking_distance(27.2, 0.0, J, A_MIN) == pytest.approx(81.4, abs=0.1)


def closed_loop_stop(terminal_braking: bool, gap_m: float, steps: int = 240):
    """Ego at 27 m/s, a line it may not pass held over the whole horizon, 8 s closed loop."""
    cfg = MPCConfig(terminal_braking=terminal_braking)
    mpc = MPCController(cfg, 30.0)
    line = braking_distance(27.0, 0.0, J, A_MIN) + gap_m
    ego = EgoModel(cfg.dt_s, EgoState(0.0, 27.0, 0.0))
    lower = np.full(cfg.horizon + 1, -np.inf)
    upper = np.r_[np.inf, np.full(cfg.horizon, line)]
    crashes = 0
    for _ in range(steps):
        r = mpc.solve(ego.state.as_array(), lower, upper)
        crashes += r.p_crash
        ego.step(r.jerk_mps3)
    return ego.state, line, crashes


def test_terminal_braking_stops_before_a_line_the_stop_point_runs_over():
    state, line, crashes = closed_loop_stop(terminal_braking=True, gap_m=1.0)
    assert crashes == 0 and state.position_m <= line + 1e-3 and state.speed_mps < 0.1
    # the paper's terminal condition keeps speed too long: infeasible later, over the line
    state, line, crashes = closed_loop_stop(terminal_braking=False, gap_m=1.0)
    assert crashes > 0 and state.position_m > line + 1.0


def test_terminal_braking_reports_a_line_closer_than_the_shortest_stop_at_once():
    _, _, crashes = closed_loop_stop(terminal_braking=True, gap_m=-0.5, steps=1)
    assert crashes == 1
    _, _, crashes = closed_loop_stop(terminal_braking=False, gap_m=-0.5, steps=1)
    assert crashes == 0  # the stop point alone does not see it yet


def _stops_beyond_the_line(braking_rule: str) -> tuple[int, int, float]:
    """(feasible steps, feasible steps whose plan cannot stop before the bound at N, share of
    the steps with a finite bound at N solved more than once): the MPC ego under random
    actions, double crossing, episode seed 3 (it has such steps)."""
    from dataclasses import replace

    from rlmpc_sumo.env import IntersectionEnv
    from rlmpc_sumo.train.trainer import chosen_env

    cfg = chosen_env()
    mpc_cfg = replace(cfg.mpc, braking_rule=braking_rule)
    env = IntersectionEnv(replace(cfg, scenario="double", controller="mpc", mpc=mpc_cfg))
    ctrl_solve, seen, solves = MPCController.solve, [], []

    def solve(self, x0, lower, upper):
        r = ctrl_solve(self, x0, lower, upper)
        if np.isfinite(upper[-1]):
            solves.append(r.solves)
        if np.isfinite(upper[-1]) and not r.p_crash:
            v, a = r.speeds_mps[-1], r.accels_mps2[-1]
            reach = r.positions_m[-1] + max(braking_distance(v, a, J, A_MIN), v / 2.0)
            seen.append(reach - upper[-1])
        return r

    rng = np.random.default_rng(0)
    MPCController.solve = solve
    try:
        _, info = env.reset(seed=3)
        done = False
        while not done:
            action = int(rng.choice(np.flatnonzero(info["action_mask"])))
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    finally:
        MPCController.solve = ctrl_solve
        env.close()
    over = np.asarray(seen) > MPCConfig().braking_tol_m + 1e-3
    assert 1 <= min(solves) and max(solves) <= MPCConfig().braking_iters
    return len(seen), int(over.sum()), float(np.mean(np.asarray(solves) > 1))


def test_grown_braking_charge_never_leaves_a_feasible_plan_unable_to_stop():
    feasible, unable, resolved = _stops_beyond_the_line("grow")
    assert feasible >= 10 and unable == 0
    # the rule before it alternates on some steps and may end on the plan that cannot stop;
    # guessing at its end (not one step past it) also re-solves more often
    feasible, unable, resolved_before = _stops_beyond_the_line("fixed_point")
    assert feasible >= 10 and unable >= 1
    assert resolved < resolved_before
