"""Memory of training runs: resident set size after warm-up, from each run's memory.csv.

    python scripts/memory_report.py RUN [RUN ...] [--warmup EPISODES]

The warm-up defaults to the run's replay capacity (config.json: dqn.replay_capacity_episodes):
RSS grows while the replay fills, and must be flat after it (issue: reliability, "within 5 %").
"""

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from rlmpc_sumo.train.memory import growth_after_warmup


def report(run: Path, warmup: int | None = None) -> dict:
    memory = pd.read_csv(run / "memory.csv")
    if warmup is None:
        warmup = json.loads((run / "config.json").read_text())["dqn"]["replay_capacity_episodes"]
    after = memory[memory["episode"] >= warmup]
    g = growth_after_warmup(memory, warmup)
    return {
        "run": str(run),
        "episodes": f"{int(after['episode'].min())}-{int(after['episode'].max())}"
        if len(after)
        else "-",
        "learner_mb_first": after["learner_rss_mb"].iloc[0] if len(after) else float("nan"),
        "learner_mb_last": after["learner_rss_mb"].iloc[-1] if len(after) else float("nan"),
        "learner_growth_%": 100 * g["learner_rss_mb_growth"],
        "learner_mb_per_1000": g["learner_rss_mb_mb_per_1000_episodes"],
        "worker_mb_first": after["worker_rss_mb_max"].iloc[0] if len(after) else float("nan"),
        "worker_mb_last": after["worker_rss_mb_max"].iloc[-1] if len(after) else float("nan"),
        "worker_growth_%": 100 * g["worker_rss_mb_max_growth"],
        "worker_mb_per_1000": g["worker_rss_mb_max_mb_per_1000_episodes"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--warmup", type=int, default=None, help="episodes (default: replay)")
    args = parser.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / "memory.csv").is_file()]
    if missing:
        print(f"error: no memory.csv in {', '.join(missing)}", file=sys.stderr)
        return 2
    rows = [report(r, args.warmup) for r in args.runs]
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda x: f"{x:.1f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
