"""Benchmark: env control steps/s of the default env (`mpc-safe-mask` of bench_env.py: the
train/reproduce MPC with the infeasible mask) under each prediction, in one process.

    python scripts/bench/bench_env_prediction.py [--episodes 20] [--scenario double] [--cpu-time]

Rows: constant velocity (today's), intention, intention calibrated; the policies of
bench_env.py (random allowed action, always take way); the ratio to constant velocity.
"""

import argparse
import time
from dataclasses import replace

import bench_env

from rlmpc_sumo.prediction import PredictionConfig

PREDICTIONS = {
    "constant_velocity": PredictionConfig(),
    "intention": PredictionConfig(model="intention"),
    "intention_calibrated": PredictionConfig(model="intention", calibrated=True),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--scenario", default="double")
    ap.add_argument("--policies", default=",".join(bench_env.POLICIES))
    ap.add_argument("--cpu-time", action="store_true", help="steps per CPU second")
    args = ap.parse_args()
    clock = time.process_time if args.cpu_time else time.perf_counter
    base_config = bench_env.env_config
    print(f"scenario {args.scenario}, {args.episodes} episodes per row, mpc-safe-mask, steps per "
          f"{'CPU' if args.cpu_time else 'wall'} second")  # fmt: skip
    print(f"{'prediction':>21} {'policy':>9} {'ctrl steps/s':>13} {'p10 steps/s':>12} {'vs cv':>6}")
    for policy in args.policies.split(","):
        base = None
        for name, pred in PREDICTIONS.items():
            bench_env.env_config = lambda e, s, p=pred: replace(base_config(e, s), prediction=p)
            r = bench_env.run("mpc-safe-mask", args.scenario, args.episodes, policy, clock=clock)
            base = base or r["steps_per_s"]
            print(
                f"{name:>21} {policy:>9} {r['steps_per_s']:13,.0f} {r['steps_per_s_p10']:12,.0f} "
                f"{base / r['steps_per_s']:5.2f}x",
                flush=True,
            )
    bench_env.env_config = base_config


if __name__ == "__main__":
    main()
