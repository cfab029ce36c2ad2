"""Benchmark: env control steps/s of the default env (`mpc-safe-mask` of bench_env.py: the
train/reproduce MPC with the infeasible mask) under each prediction.

    python scripts/bench/bench_env_prediction.py [--episodes 20] [--scenario double] [--cpu-time]

Rows: constant velocity (today's), intention, intention calibrated; the policies of
bench_env.py (random allowed action, always take way); the ratio to constant velocity. The
predictions take turns episode by episode (each env closed after its episode: libsumo runs
one simulation per process), so a load that comes and goes on a shared machine moves them
alike; steps/s count the steps only (not the reset).
"""

import argparse
import statistics
import time
from dataclasses import replace

import bench_env
import numpy as np
from bench_env import POLICIES, env_config

from rlmpc_sumo.env import IntersectionEnv
from rlmpc_sumo.prediction import PredictionConfig

PREDICTIONS = {
    "constant_velocity": PredictionConfig(),
    "intention": PredictionConfig(model="intention"),
    "intention_calibrated": PredictionConfig(model="intention", calibrated=True),
}


def episode_rate(env: IntersectionEnv, seed: int, policy: str, clock) -> float:
    """Control steps per second of one episode (random actions drawn from `seed`)."""
    rate = bench_env.episode_rate(env, seed, np.random.default_rng(seed), policy, clock)
    env.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--scenario", default="double")
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--cpu-time", action="store_true", help="steps per CPU second")
    args = ap.parse_args()
    clock = time.process_time if args.cpu_time else time.perf_counter
    base = env_config("mpc-safe-mask", args.scenario)
    envs = {k: IntersectionEnv(replace(base, prediction=p)) for k, p in PREDICTIONS.items()}
    for env in envs.values():  # compile and load everything once, outside the timing
        episode_rate(env, 10_000, "random", clock)
    print(f"scenario {args.scenario}, {args.episodes} episodes per row, mpc-safe-mask, steps per "
          f"{'CPU' if args.cpu_time else 'wall'} second (median over episodes, p10)")  # fmt: skip
    print(f"{'prediction':>21} {'policy':>9} {'ctrl steps/s':>13} {'p10 steps/s':>12} {'vs cv':>6}")
    for policy in args.policies.split(","):
        rates = {k: [] for k in envs}
        for ep in range(args.episodes):
            for name, env in envs.items():
                rates[name].append(episode_rate(env, ep, policy, clock))
        cv = statistics.median(rates["constant_velocity"])
        for name, r in rates.items():
            med = statistics.median(r)
            print(
                f"{name:>21} {policy:>9} {med:13,.0f} {np.quantile(r, 0.1):12,.0f} "
                f"{cv / med:5.2f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
