"""What do the trained policies do, and where do they beat the fixed actions? Reads the
evaluations (results/NAME/evals/*) and baselines (results/NAME/baselines/*) of a reproduction,
which share their test episodes (their episodes.csv), and prints per evaluation: the share of
each action over all decisions, action switches per episode (mean and median, from the
`switches` column), the success rate, and against each fixed action the episodes won/lost
and the paired success difference with its 95 % interval.

    rlmpc-sumo analyze baselines --results results/NAME

Writes nothing (redirect the output to keep it).

Evaluations written before the `switches` column existed report no switches ("-"): their
`actions` column holds per-action totals, not the sequence, so switches cannot be recovered
from it (re-run the evaluation to get them).
"""

from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.statistics import paired_difference

BOOTSTRAP = 2000  # resamples per interval


def action_counts(actions: str) -> list[tuple[str, int]]:
    """'take_way:8;follow_1:20' -> [('take_way', 8), ('follow_1', 20)]: decisions per action
    over the whole episode (totals, not runs: the order of the decisions is not in it)."""
    totals = [part.rsplit(":", 1) for part in actions.split(";") if part]
    return [(name, int(n)) for name, n in totals]


def describe(ep: pd.DataFrame) -> dict:
    shares = Counter()
    for actions in ep["actions"]:
        for name, n in action_counts(actions):
            shares[name] += n
    total = sum(shares.values())
    row = {f"share_{k}": v / total for k, v in sorted(shares.items())}
    if "switches" in ep:
        row["switches_mean"] = float(ep["switches"].mean())
        row["switches_median"] = float(ep["switches"].median())
    row["success_rate"] = float((ep["outcome"] == "success").mean())
    return row


def _episodes(folder: Path) -> pd.DataFrame:
    path = folder / "episodes.csv"
    if not path.is_file():
        raise ConfigError(f"{folder} has no episodes.csv: an unfinished evaluation?")
    return pd.read_csv(path).sort_values("episode")


def _paired(won, base_won) -> str:
    """Success rate minus the fixed action's on the same episodes, with a 95 % bootstrap
    interval over the episodes: '+0.013 [+0.003, +0.027]'."""
    a, b = won.astype(float)[:, None], base_won.astype(float)[:, None]
    diff, lo, hi = paired_difference(a, b, BOOTSTRAP, np.random.default_rng(0))
    return f"{diff:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def report(results: Path) -> str:
    """The printed table: one column per evaluation, one row per quantity."""
    require_folder(results, "a `rlmpc-sumo reproduce` output folder")
    rows = []
    for folder in sorted((results / "evals").glob("*_*_s*_*")):
        controller, scenario = folder.name.split("_")[:2]
        ep = _episodes(folder)
        row = {"evaluation": folder.name, **describe(ep)}
        won = (ep["outcome"] == "success").to_numpy()
        run = folder.name.rsplit("_", 2)[0]  # CONTROLLER_SCENARIO (a scenario may hold "_")
        for base in sorted((results / "baselines").glob(f"{run}_*")):
            other = _episodes(base)
            if len(other) != len(ep) or (other["seed"].to_numpy() != ep["seed"].to_numpy()).any():
                continue  # not the same test episodes
            action = base.name.removeprefix(f"{run}_")
            base_won = (other["outcome"] == "success").to_numpy()
            row[f"wins_vs_{action}"] = int((won & ~base_won).sum())
            row[f"losses_vs_{action}"] = int((~won & base_won).sum())
            row[f"success_vs_{action}"] = _paired(won, base_won)
        rows.append(row)
    if not rows:
        raise ConfigError(f"no evaluation folders under {results}/evals")
    table = pd.DataFrame(rows).set_index("evaluation").round(3).astype(object)
    with pd.option_context("display.width", 160):
        return table.fillna("-").T.to_string() + "\n"
