"""Statistics over a reproduction's test episodes: outcome rates with two-level bootstrap
intervals (seeds, then episodes within seeds), paired differences of two agents on the same
episodes, the hindsight ceiling of the fixed actions.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig, baseline_name, run_name
from rlmpc_sumo.rollout.diagnostics import fixed_action_wins


def bootstrap_rate(per_seed: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple:
    """Mean rate and 95% interval, resampling seeds then episodes within each seed."""
    means = []
    for _ in range(n):
        picks = rng.integers(len(per_seed), size=len(per_seed))
        vals = [per_seed[i][rng.integers(len(per_seed[i]), size=len(per_seed[i]))] for i in picks]
        means.append(np.mean(np.concatenate(vals)))
    pooled = float(np.mean(np.concatenate(per_seed)))
    return pooled, float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


SAME_EPISODE_COLUMNS = ("episode", "n_cars", "intentions")  # what makes two rows one episode


def outcome_matrix(
    folders, outcome: str = "success", on=SAME_EPISODE_COLUMNS, episodes: int | None = None
) -> pd.DataFrame:
    """(episodes x folders) 1.0 where an episode of each folder's episodes.csv ended in
    `outcome`, indexed by the columns `on` (with `episodes`: each folder's first that many);
    a ConfigError when a folder has no episodes.csv or the folders hold other episodes."""
    columns = []
    for folder in folders:
        path = Path(folder) / "episodes.csv"
        if not path.is_file():
            raise ConfigError(f"{folder}: no episodes.csv (run the study that makes it first)")
        frame = pd.read_csv(path).sort_values("episode")
        frame = frame if episodes is None else frame.head(episodes)
        columns.append(frame.set_index(list(on))["outcome"].eq(outcome).astype(float))
    table = pd.concat(columns, axis=1)
    if table.isna().any().any():
        raise ConfigError(f"{Path(folders[0]).parent}: the evaluations are not the same episodes")
    return table


def episode_outcomes(
    results: Path, controller: str, scenario: str, which: str, column: str = "outcome"
) -> pd.DataFrame:
    """(test episodes x seeds) outcomes (or another episodes.csv `column`) of one agent's
    `which` checkpoints; no seed: empty."""
    columns = {}
    for folder in sorted(
        (results / "evals").glob(f"{run_name(controller, scenario, '*')}_{which}")
    ):
        frame = pd.read_csv(folder / "episodes.csv").set_index(list(SAME_EPISODE_COLUMNS))
        seed = folder.name.removesuffix(f"_{which}").rsplit("_s", 1)[1]
        missing = pd.Series(np.nan, frame.index)  # evaluations from before the column
        columns[int(seed)] = frame[column] if column in frame else missing
    if not columns:
        return pd.DataFrame()
    table = pd.DataFrame(columns)
    if column == "outcome" and table.isna().any().any():
        raise ConfigError(
            f"{controller} {scenario}: the seeds' evaluations are not the same episodes"
        )
    return table


def paired_difference(
    a: np.ndarray, b: np.ndarray, n: int, rng: np.random.Generator, same_seeds: bool = False
) -> tuple:
    """Mean of a minus mean of b, with a 95 % interval. ``a``, ``b``: (episodes x seeds) 0/1
    arrays over the same episodes; each draw resamples the episodes once for both, then each
    array's seeds (`same_seeds`: once for both, where column i of each is the same agent)."""
    diffs = np.empty(n)
    for i in range(n):
        rows = rng.integers(a.shape[0], size=a.shape[0])
        seeds_a = rng.integers(a.shape[1], size=a.shape[1])
        seeds_b = seeds_a if same_seeds else rng.integers(b.shape[1], size=b.shape[1])
        diffs[i] = a[rows][:, seeds_a].mean() - b[rows][:, seeds_b].mean()
    return float(a.mean() - b.mean()), *np.percentile(diffs, [2.5, 97.5]).tolist()


def load_evals(out: Path, controller: str, scenario: str, seeds, which: str) -> list:
    frames = []
    for seed in seeds:
        path = out / "evals" / f"{run_name(controller, scenario, seed)}_{which}" / "episodes.csv"
        if path.is_file():
            frames.append(pd.read_csv(path))
    return frames


def outcome_rates(frames: list, n: int, rng: np.random.Generator) -> dict:
    """Outcome rates and CTR with two-level bootstrap intervals over `frames` (one per seed)."""
    row = {}
    for name in ("success", "collision", "timeout"):
        per_seed = [(f.outcome == name).to_numpy(float) for f in frames]
        rate = f"{name}_rate"
        row[rate], row[f"{rate}_lo"], row[f"{rate}_hi"] = bootstrap_rate(per_seed, n, rng)
    fails = [f[f.outcome != "success"] for f in frames]
    per_seed = [(f.outcome == "collision").to_numpy(float) for f in fails if len(f)]
    if per_seed:
        row["ctr"], row["ctr_lo"], row["ctr_hi"] = bootstrap_rate(per_seed, n, rng)
    return row


def hindsight_ceiling(cfg: ReproduceConfig, out: Path, controller: str, scenario: str) -> float:
    """Share of the test episodes that at least one fixed-action baseline solves (nan until
    every baseline has all its episodes)."""
    outcomes = {}
    for action in cfg.baseline_actions:
        path = out / "baselines" / baseline_name(controller, scenario, action) / "episodes.csv"
        if not path.is_file() or len(frame := pd.read_csv(path)) != cfg.eval_episodes:
            return np.nan
        outcomes[action] = frame.sort_values("episode")["outcome"].to_numpy()
    return float(fixed_action_wins(outcomes).mean()) if outcomes else np.nan


def switches_median(frames: list) -> float:
    """Median action switches per episode (nan for evaluations older than the column)."""
    if not frames or any("switches" not in f for f in frames):
        return np.nan
    return float(pd.concat([f["switches"] for f in frames]).median())
