"""Which situations do the failures come from? Reads the evaluation folders of a reproduction
(results/NAME/evals/*_final: episodes.csv and trips.csv), or its fixed-action baselines
(results/NAME/baselines/*), and prints the outcome shares by scenario, by whether the ego could
stop from its spawn, by ego spawn distance and speed, by the number of cars, by whether a
take-way car was present and by d_cross, and the intention of the car the ego collided with.

    rlmpc-sumo analyze failures --results results/NAME [--which final|best|baselines]

Writes nothing (redirect the output to keep it).
"""

from pathlib import Path

import pandas as pd

from rlmpc_sumo.analysis.output import require_folder
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.scenario.spec import natural_key

GROUPINGS = (
    "scenario",
    "can_stop",
    "spawn_distance",
    "spawn_speed",
    "n_cars",
    "take_way_car",
    "d_cross_m",
)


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
        for name in ("episodes.csv", "trips.csv"):
            if not (folder / name).is_file():
                raise ConfigError(f"{folder} has no {name}: an unfinished evaluation?")
        ep = pd.read_csv(folder / "episodes.csv").assign(controller=label)
        trips = pd.read_csv(folder / "trips.csv")
        ego = trips[(trips.role == "ego") & (trips.crossing == 0)].set_index("episode")
        ep = ep.set_index("episode").join(ego[["spawn_speed_mps", "spawn_distance_m"]])
        ep["run"] = folder.name
        frames.append(ep.reset_index())
    if not frames:
        raise ConfigError(f"no evaluation folders for --which {which} under {results}")
    df = pd.concat(frames)
    names = sorted(df["scenario"].unique(), key=natural_key)  # double_d4 before double_d30
    df["scenario"] = pd.Categorical(df["scenario"], categories=names, ordered=True)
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


def report(results: Path, which: str = "final") -> str:
    """The printed report: one table per grouping, then the colliders' intentions."""
    require_folder(results, "a `rlmpc-sumo reproduce` output folder")
    df = load(results, which)
    # thirds of the observed ranges (the spawn reading decides the distances: 10-55 or 45-90 m)
    df["spawn_distance"] = pd.cut(df["spawn_distance_m"], 3, precision=0)
    df["spawn_speed"] = pd.cut(df["spawn_speed_mps"], 3, precision=0)
    parts = []
    with pd.option_context("display.width", 120):
        for by in GROUPINGS:
            parts.append(f"\n== outcome shares by {by} ==\n{rates(df, by).to_string()}\n")
        parts.append("\n== intention of the car the ego collided with ==\n")
        parts.append(colliders(results, which).to_string() + "\n")
    return "".join(parts)
