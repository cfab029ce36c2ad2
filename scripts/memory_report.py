"""Memory of training runs: resident set size after warm-up, from each run's memory.csv.

    python scripts/memory_report.py RUN [RUN ...] [--warmup EPISODES]

The warm-up defaults to twice the run's replay capacity (config.json:
dqn.replay_capacity_episodes): RSS grows while the replay fills, and the allocator settles
within about half a capacity more (measured on a 10,000-episode run: peak at 2,600 episodes,
flat from 3,000 with a 2,000-episode replay); after that it must stay flat (issue:
reliability, "within 5 %").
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
        capacity = json.loads((run / "config.json").read_text())["dqn"]["replay_capacity_episodes"]
        warmup = 2 * capacity
    after = memory[memory["episode"] >= warmup]
    g = growth_after_warmup(memory, warmup)
    row = {"run": str(run), "episodes": "-"}
    if len(after):
        row["episodes"] = f"{int(after['episode'].min())}-{int(after['episode'].max())}"
    for name, col in (("learner", "learner_rss_mb"), ("worker", "worker_rss_mb_max")):
        row[f"{name}_mb_start"], row[f"{name}_mb_end"] = g[f"{col}_start"], g[f"{col}_end"]
        row[f"{name}_mb_min"], row[f"{name}_mb_max"] = after[col].min(), after[col].max()
        row[f"{name}_growth_%"] = 100 * g[f"{col}_growth"]
        row[f"{name}_mb_per_1000"] = g[f"{col}_mb_per_1000_episodes"]
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--warmup", type=int, default=None, help="episodes (default: 2 x replay)")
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
