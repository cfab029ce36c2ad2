"""Episode and trip records -> rows of episodes.csv and trips.csv (columns documented in README).

Rows are appended and flushed after every episode, so an interrupted batch keeps every finished
episode. Floats are written with a fixed format so the same seed gives byte-identical files.
"""

import math
from pathlib import Path

import pandas as pd

from rlmpc_sumo.sim.cosim import EGO_ID, CoSimulation, Outcome

FLOAT_FORMAT = "%.6f"

EPISODE_COLUMNS = [
    "episode",
    "scenario",
    "d_cross_m",
    "seed",
    "ego_policy",
    "n_cars",
    "intentions",
    "outcome",
    "time_to_cross_s",
    "episode_time_s",
    "min_gap_m",
    "max_abs_accel_mps2",
    "max_abs_jerk_mps3",
    "collision_sumo",
    "collision_python",
    "bg_overlaps",
]
TRIP_COLUMNS = [
    "episode",
    "car_id",
    "role",
    "intention",
    "crossing",
    "spawn_speed_mps",
    "spawn_distance_m",
    "enter_s",
    "leave_s",
    "outcome",
]


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def episode_row(
    sim: CoSimulation, episode: int, scenario: str, seed: int, policy: str, d_cross_m: float | None
) -> dict:
    """One row of episodes.csv for a finished episode."""
    track = sim.track
    last = len(sim.geometry.crossings) - 1
    return {
        "episode": episode,
        "scenario": scenario,
        "d_cross_m": _nan(d_cross_m),
        "seed": seed,
        "ego_policy": policy,
        "n_cars": len(sim.cars),
        "intentions": ";".join(c.label for c in sim.cars),
        "outcome": sim.outcome.value,
        "time_to_cross_s": _nan(track.left_s.get(last)),
        "episode_time_s": sim.time_s,
        "min_gap_m": track.min_gap_m if math.isfinite(track.min_gap_m) else math.nan,
        "max_abs_accel_mps2": track.max_abs_accel,
        "max_abs_jerk_mps3": track.max_abs_jerk,
        "collision_sumo": int(sim.collision_sumo),
        "collision_python": int(sim.collision_python),
        "bg_overlaps": sim.bg_overlaps,
    }


def trip_rows(sim: CoSimulation, episode: int) -> list[dict]:
    """Rows of trips.csv: the ego (one row per crossing) and every background car."""
    rows = []
    for c in sim.geometry.crossings:
        rows.append(
            {
                "episode": episode,
                "car_id": EGO_ID,
                "role": "ego",
                "intention": "",
                "crossing": c.index,
                "spawn_speed_mps": sim.ego_spawn[0],
                "spawn_distance_m": sim.ego_spawn[1],
                "enter_s": _nan(sim.track.entered_s.get(c.index)),
                "leave_s": _nan(sim.track.left_s.get(c.index)),
                "outcome": sim.outcome.value,
            }
        )
    for car in sim.cars:
        outcome = "arrived" if not car.in_network else "in_network"
        if sim.outcome is Outcome.COLLISION and car.veh_id in sim.colliders:
            outcome = "collision"
        rows.append(
            {
                "episode": episode,
                "car_id": car.veh_id,
                "role": "background",
                "intention": car.label,
                "crossing": car.crossing.index,
                "spawn_speed_mps": car.set_speed_mps,
                "spawn_distance_m": car.spawn_distance_m,
                "enter_s": _nan(car.entered_s),
                "leave_s": _nan(car.left_s),
                "outcome": outcome,
            }
        )
    return rows


class CsvAppender:
    """Appends rows to a CSV with fixed columns, writing the header once; flushed per call."""

    def __init__(self, path: Path, columns: list[str]):
        self.path, self.columns = Path(path), columns

    def append(self, rows: list[dict]) -> None:
        if not rows:
            return
        frame = pd.DataFrame(rows, columns=self.columns)
        header = not self.path.exists() or self.path.stat().st_size == 0
        frame.to_csv(
            self.path,
            mode="a",
            header=header,
            index=False,
            float_format=FLOAT_FORMAT,
            lineterminator="\n",
        )
