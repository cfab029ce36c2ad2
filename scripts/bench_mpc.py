"""Closed-loop MPC benchmark on a synthetic intersection stream (no SUMO).

Random episodes: the ego starts U[10, 55] m before a crossing at U[10, 30] m/s (a second crossing
d_cross m further on in half of the episodes), 1-4 cars drive at constant speed U[10, 30] m/s from
U[10, 55] m before one of the crossing points, and a random valid action is held for 6 steps. The
ego is integrated with ``EgoModel``. Reports, for feasible (p_crash = 0) and soft-infeasible
(p_crash = 1) problems separately, the median, p99 and max solve time (OSQP plus, where used,
clarabel), the share of plans from OSQP alone / clarabel / the unpolished-OSQP last resort, and the
fallback count (fallbacks are counted apart and not timed in the two classes); on a subset of the
same QPs, the speed-up over a naive formulation (OSQP set up from scratch every step, no warm
start, the controller's tolerances, polishing and iteration cap).

    python scripts/bench_mpc.py --steps 20000
"""

import argparse
import time

import numpy as np
import osqp

from rlmpc_sumo.control.constraints import (
    N_SLOTS,
    CarPrediction,
    ConstraintBuilder,
    ConstraintConfig,
)
from rlmpc_sumo.control.mpc import MPCConfig, MPCController, osqp_settings
from rlmpc_sumo.sim.ego import EgoModel, EgoState

D_CROSS_M = (4.0, 8.0, 12.0, 25.0, 30.0, 40.0)
HOLD_STEPS = 6
TIMEOUT_S = 25.0


def get_options(args=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=20000, help="closed-loop control steps in total")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--naive-every", type=int, default=20, help="also solve every n-th QP naively")
    p.add_argument("--v-ref", type=float, default=30.0, help="[m/s] MPC speed reference")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an MPCConfig field",
    )
    return p.parse_args(args)


def naive_solve_time(ctrl: MPCController) -> tuple[float, float]:
    """Set up and solve the controller's current QP from scratch; (wall time, objective)."""
    t0 = time.perf_counter()
    s = osqp.OSQP()
    s.setup(
        ctrl._P,
        ctrl._q,
        ctrl._Acon,
        ctrl._l,
        ctrl._u,
        **osqp_settings(ctrl.cfg, warm_starting=False),
    )
    r = s.solve(raise_error=False)
    return time.perf_counter() - t0, float(r.info.obj_val)


def pct(a, q) -> float:
    return float(np.percentile(a, q)) * 1e3 if len(a) else float("nan")


def main(opt: argparse.Namespace) -> None:
    rng = np.random.default_rng(opt.seed)
    mcfg = MPCConfig()
    for item in opt.set:
        key, val = item.split("=", 1)
        kind = type(getattr(mcfg, key))
        setattr(mcfg, key, val.lower() in ("1", "true") if kind is bool else kind(float(val)))
    ccfg = ConstraintConfig()
    ctrl = MPCController(mcfg, opt.v_ref)
    builder = ConstraintBuilder(ccfg, mcfg.horizon, mcfg.dt_s)
    max_ep_steps = int(TIMEOUT_S / mcfg.dt_s)

    times = {"feas": [], "inf": []}
    solver = {"feas": [], "inf": []}
    ratios, iters = [], []
    fallbacks: list[str] = []
    n_episodes = 0
    steps = 0
    t_wall = time.perf_counter()
    while steps < opt.steps:
        n_episodes += 1
        ctrl.reset()
        p_c1 = rng.uniform(10, 55)
        crossings = [p_c1] if rng.random() < 0.5 else [p_c1, p_c1 + rng.choice(D_CROSS_M)]
        ego = EgoModel(mcfg.dt_s, EgoState(0.0, rng.uniform(10, 30), 0.0))
        n_cars = int(rng.integers(1, N_SLOTS + 1))
        slots = [None] * N_SLOTS
        cars = []  # [slot, p_cross, dist, speed]
        for slot in rng.choice(N_SLOTS, size=n_cars, replace=False):
            cars.append([int(slot), float(rng.choice(crossings)), rng.uniform(10, 55), 0.0])
            cars[-1][3] = rng.uniform(10, 30)
        action = 0
        for k in range(max_ep_steps):
            if steps >= opt.steps or ego.state.position_m > crossings[-1] + 20:
                break
            slots = [None] * N_SLOTS
            for slot, pc, d, v in cars:
                slots[slot] = CarPrediction(pc, d, v)
            if k % HOLD_STEPS == 0:
                valid = [0, 1] + [2 + s for s in range(N_SLOTS) if slots[s] is not None]
                action = int(rng.choice(valid))
            lo, up = builder.bounds(action, ego.state.position_m, slots)
            r = ctrl.solve(ego.state.as_array(), lo, up)
            steps += 1
            iters.append(r.iterations)
            if r.fallback:
                fallbacks.append(r.status)
            else:
                cls = "inf" if r.p_crash > 0 else "feas"
                times[cls].append(r.solve_time_s)
                solver[cls].append(r.status)
            if steps % opt.naive_every == 0:
                t_naive, _ = naive_solve_time(ctrl)
                ratios.append(t_naive / r.solve_time_s)
            ego.step(r.jerk_mps3)
            for c in cars:
                c[2] -= c[3] * mcfg.dt_s
    t_wall = time.perf_counter() - t_wall

    print(f"episodes {n_episodes}, steps {steps}, wall {t_wall:.1f} s, seed {opt.seed}")
    head = f"{'problems':<24}{'count':>7}{'median ms':>11}{'p99 ms':>9}{'max ms':>9}"
    print(head + f"{'osqp':>8}{'clarabel':>10}{'osqp-inacc':>11}")
    for name, cls in (("feasible (p_crash=0)", "feas"), ("soft-infeas (p_crash=1)", "inf")):
        t, sv = times[cls], solver[cls]
        share = [sv.count(k) / max(len(sv), 1) for k in ("osqp", "clarabel", "osqp-inaccurate")]
        print(
            f"{name:<24}{len(t):>7}{pct(t, 50):>11.3f}{pct(t, 99):>9.3f}{pct(t, 100):>9.3f}"
            f"{share[0]:>8.1%}{share[1]:>10.1%}{share[2]:>11.1%}"
        )
    print(
        f"fallbacks: {len(fallbacks)} of {steps} steps"
        + (f" ({fallbacks[0]})" if fallbacks else "")
        + f"; OSQP iterations median {np.median(iters):.0f}, p99 {np.percentile(iters, 99):.0f}"
    )
    if ratios:
        print(
            f"naive (setup + cold solve) / warm solve, median ratio over {len(ratios)} QPs: "
            f"{np.median(ratios):.1f}x"
        )


if __name__ == "__main__":
    main(get_options())
