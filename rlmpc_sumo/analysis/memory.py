"""Memory of training runs: resident set size after warm-up, from each run's memory.csv.

    rlmpc-sumo analyze memory --results RUN [--results RUN ...] [--warmup EPISODES]

Prints one row per run (writes nothing): the episodes after warm-up, and for the learner and
the largest worker their RSS at the start and end of them (medians of the first and last fifth
of the records, `rlmpc_sumo.train.memory.growth_after_warmup`), its range, the growth in % and
in MB per 1,000 episodes.

The warm-up defaults to twice the run's replay capacity (config.json:
dqn.replay_capacity_episodes): RSS grows while the replay fills, and the allocator settles
within about half a capacity more (measured on a 10,000-episode run: peak at 2,600 episodes,
flat from 3,000 with a 2,000-episode replay); after that it must stay flat (issue:
reliability, "within 5 %").
"""

import json
from pathlib import Path

import pandas as pd

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.train.memory import growth_after_warmup


def report(run: Path, warmup: int | None = None) -> dict:
    memory = pd.read_csv(run / "memory.csv")
    if warmup is None:
        if not (run / "config.json").is_file():
            raise ConfigError(f"{run} has no config.json: give --warmup EPISODES")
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


def table(runs: list[Path], warmup: int | None = None) -> str:
    """The printed table, one row per run (`report`)."""
    missing = [str(r) for r in runs if not (Path(r) / "memory.csv").is_file()]
    if missing:
        raise ConfigError(f"no memory.csv in {', '.join(missing)}: give training run folders")
    rows = [report(Path(r), warmup) for r in runs]
    return pd.DataFrame(rows).to_string(index=False, float_format=lambda x: f"{x:.1f}") + "\n"
