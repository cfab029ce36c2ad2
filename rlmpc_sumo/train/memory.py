"""Memory of a training run: the resident set size (RSS) of the learner (after returning its
freed heap to the OS) and of each rollout worker, recorded at every checkpoint into
memory.csv, and the growth after warm-up (the replay fills up first, so RSS rises until it
holds `replay_capacity_episodes`; after that a flat RSS means no leak). Linux only (/proc);
elsewhere the values are empty."""

from pathlib import Path

import numpy as np
import pandas as pd

MEMORY_COLUMNS = ["episode", "learner_rss_mb", "worker_rss_mb_max", "replay_episodes"]


def rss_mb(pid: int | str = "self") -> float:
    """[MB] resident set size of a process; nan where /proc is not available."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    return float("nan")


def release_free_memory() -> None:
    """Return freed heap pages to the OS (glibc malloc_trim; nothing elsewhere). The learner
    frees a checkpoint's serialisation buffer (~19 MB with the replay) and an evaluation's
    arrays; without this, its RSS moves between levels depending on what the allocator
    kept, which hides a real trend."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def memory_row(episode: int, worker_pids: list[int], replay_episodes: int) -> dict:
    release_free_memory()
    workers = [rss_mb(pid) for pid in worker_pids]
    return {
        "episode": episode,
        "learner_rss_mb": rss_mb(),
        "worker_rss_mb_max": max(workers) if workers else float("nan"),
        "replay_episodes": replay_episodes,
    }


def growth_after_warmup(memory: pd.DataFrame, warmup_episodes: int) -> dict[str, float]:
    """Relative RSS change after `warmup_episodes` (0.03 = +3 %): the median of the last fifth
    of the records (`_end`) over the median of the first fifth (`_start`; a checkpoint right
    after an evaluation reads a transient peak, medians ignore it), and the slope in MB per
    1,000 episodes (least squares), per column."""
    after = memory[memory["episode"] >= warmup_episodes]
    out: dict[str, float] = {"records": float(len(after))}
    for col in ("learner_rss_mb", "worker_rss_mb_max"):
        values = after[col].to_numpy(dtype=float)
        k = max(1, len(values) // 5)
        start, end = (float(np.median(v)) if len(v) else np.nan for v in (values[:k], values[-k:]))
        out[f"{col}_start"], out[f"{col}_end"] = start, end
        if len(values) < 2 or np.isnan(values).any():
            out[f"{col}_growth"] = out[f"{col}_mb_per_1000_episodes"] = float("nan")
            continue
        out[f"{col}_growth"] = float(end / start - 1.0)
        slope = np.polyfit(after["episode"].to_numpy(dtype=float), values, 1)[0]
        out[f"{col}_mb_per_1000_episodes"] = float(slope * 1000.0)
    return out
