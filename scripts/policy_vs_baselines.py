"""What do the trained policies do, and where do they beat the fixed actions? Reads the
evaluations (results/NAME/evals/*) and baselines (results/NAME/baselines/*) of a reproduction,
which share their test episodes, and prints per evaluation: the share of each action over all
decisions, action switches per episode (mean and median, from the `switches` column), and the
episodes won/lost against each fixed action.

    python scripts/policy_vs_baselines.py results/NAME

Evaluations written before the `switches` column existed report no switches ("-"): their
`actions` column holds per-action totals, not the sequence, so switches cannot be recovered
from it (re-run the evaluation to get them).
"""

import argparse
from collections import Counter
from pathlib import Path

import pandas as pd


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("results", type=Path)
    args = ap.parse_args()
    rows = []
    for folder in sorted((args.results / "evals").glob("*_*_s*_*")):
        controller, scenario = folder.name.split("_")[:2]
        ep = pd.read_csv(folder / "episodes.csv").sort_values("episode")
        row = {"evaluation": folder.name, **describe(ep)}
        won = (ep["outcome"] == "success").to_numpy()
        for base in sorted((args.results / "baselines").glob(f"{controller}_{scenario}_*")):
            other = pd.read_csv(base / "episodes.csv").sort_values("episode")
            if len(other) != len(ep) or (other["seed"].to_numpy() != ep["seed"].to_numpy()).any():
                continue  # not the same test episodes
            action = base.name.split("_", 2)[2]
            base_won = (other["outcome"] == "success").to_numpy()
            row[f"wins_vs_{action}"] = int((won & ~base_won).sum())
            row[f"losses_vs_{action}"] = int((~won & base_won).sum())
        rows.append(row)
    if not rows:
        raise SystemExit(f"no evaluation folders under {args.results}/evals")
    pd.set_option("display.width", 160)
    table = pd.DataFrame(rows).set_index("evaluation").round(3).astype(object)
    print(table.fillna("-").T.to_string())


if __name__ == "__main__":
    main()
