"""The tangent braking rule in the loop: the MPC ego under random actions on the double
crossing never keeps a feasible plan that cannot stop (tests/unit/test_braking.py has the
shortest stop and the terminal condition on hand-made states)."""

import numpy as np

from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.control.mpc import MPCConfig, MPCController

J, A_MIN = 10.0, -5.0


def _stops_beyond_the_line() -> tuple[int, int, float]:
    """(feasible steps, feasible steps whose plan cannot stop before the bound at N, share of
    the steps with a finite bound at N solved more than once): the MPC ego under random
    actions, double crossing, episode seed 3 (it has such steps)."""
    from dataclasses import replace

    from rlmpc_sumo.env import IntersectionEnv
    from rlmpc_sumo.train.trainer import chosen_env

    cfg = chosen_env()
    env = IntersectionEnv(replace(cfg, scenario="double", controller="mpc"))
    ctrl_solve, seen, solves = MPCController.solve, [], []

    def solve(self, x0, lower, upper):
        r = ctrl_solve(self, x0, lower, upper)
        if np.isfinite(upper[-1]):
            solves.append(r.solves)
        if np.isfinite(upper[-1]) and not r.p_crash:
            v, a = r.speeds_mps[-1], r.accels_mps2[-1]
            reach = r.positions_m[-1] + max(shortest_stop(v, a, J, A_MIN)[0], v / 2.0)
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
    assert 1 <= min(solves) and max(solves) <= MPCConfig().tangent_iters
    return len(seen), int(over.sum()), float(np.mean(np.asarray(solves) > 1))


def test_tangent_rule_never_leaves_a_feasible_plan_unable_to_stop():
    feasible, unable, resolved = _stops_beyond_the_line()
    assert feasible >= 10 and unable == 0
    assert resolved < 0.05  # 2.2 % of this episode's steps with a bound at N were re-solved
