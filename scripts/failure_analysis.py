"""Which situations do the failures come from? Reads the evaluation folders of a reproduction
(results/NAME/evals/*_final), or its fixed-action baselines (results/NAME/baselines/*), and
prints failure rates by ego spawn distance and speed, by the number of cars, by whether a
take-way car was present, and by d_cross.

    python scripts/failure_analysis.py results/NAME [--which final|best|baselines]
"""

import argparse
from pathlib import Path

import pandas as pd


def folders(results: Path, which: str) -> list[tuple[str, Path]]:
    """(label, folder) per evaluation: the controller for a checkpoint's evaluation,
    controller:action for a fixed-action baseline (folders controller_scenario_action)."""
    if which == "baselines":
        found = sorted((results / "baselines").glob("*_*_*"))
        return [(f"{f.name.split('_')[0]}:{f.name.split('_', 2)[2]}", f) for f in found]
    return [(f.name.split("_")[0], f) for f in sorted((results / "evals").glob(f"*_{which}"))]


def load(results: Path, which: str) -> pd.DataFrame:
    frames = []
    for label, folder in folders(results, which):
        ep = pd.read_csv(folder / "episodes.csv").assign(controller=label)
        trips = pd.read_csv(folder / "trips.csv")
        ego = trips[(trips.role == "ego") & (trips.crossing == 0)].set_index("episode")
        ep = ep.set_index("episode").join(ego[["spawn_speed_mps", "spawn_distance_m"]])
        ep["run"] = folder.name
        frames.append(ep.reset_index())
    if not frames:
        raise SystemExit(f"no evaluation folders for --which {which} under {results}")
    df = pd.concat(frames)
    df["take_way_car"] = df["intentions"].str.contains("take_way")
    # time the ego needs to stop from its spawn speed at 5 m/s^2, vs its distance
    df["can_stop"] = df["spawn_speed_mps"] ** 2 / 10.0 < df["spawn_distance_m"] - 2.0
    return df


def colliders(results: Path, which: str) -> pd.DataFrame:
    """Intention of the background car the ego collided with, per controller."""
    rows = []
    for label, folder in folders(results, which):
        trips = pd.read_csv(folder / "trips.csv")
        hit = trips[(trips.role == "background") & (trips.outcome == "collision")]
        rows.append(hit.assign(controller=label))
    hits = pd.concat(rows)
    return hits.groupby("controller")["intention"].value_counts(normalize=True).round(3)


def rates(df: pd.DataFrame, by) -> pd.DataFrame:
    g = df.groupby(["controller", by], observed=True)["outcome"]
    out = g.value_counts(normalize=True).unstack(fill_value=0.0)
    out["episodes"] = g.size()
    return out.round(3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("results", type=Path)
    ap.add_argument("--which", default="final", choices=["final", "best", "baselines"])
    args = ap.parse_args()
    df = load(args.results, args.which)
    # thirds of the observed ranges (the spawn reading decides the distances: 10-55 or 45-90 m)
    df["spawn_distance"] = pd.cut(df["spawn_distance_m"], 3, precision=0)
    df["spawn_speed"] = pd.cut(df["spawn_speed_mps"], 3, precision=0)
    pd.set_option("display.width", 120)
    for by in (
        "scenario",
        "can_stop",
        "spawn_distance",
        "spawn_speed",
        "n_cars",
        "take_way_car",
        "d_cross_m",
    ):
        print(f"\n== outcome shares by {by} ==")
        print(rates(df, by).to_string())
    print("\n== intention of the car the ego collided with ==")
    print(colliders(args.results, args.which).to_string())


if __name__ == "__main__":
    main()
