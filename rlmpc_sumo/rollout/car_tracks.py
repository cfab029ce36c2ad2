"""Record every background car's track, as a sensor sees it, beside its hidden intention label
and its true zone entry and exit times: the data the prediction layer is fitted, calibrated
and scored on (rlmpc_sumo/prediction/, `rlmpc-sumo analyze prediction`).

The ego drives the env's controller (the default preset: the MPC) under a random allowed
action per decision (`FixedPolicy("random")`), so the cars meet egos that take and give way.
One row per car in the network per control step (the reset's state included); the env and the
simulation are only read (the recorder wraps the instance's `sim.step`).
"""

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from rlmpc_sumo.env.car_history import car_sample
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.rollout.episodes import FixedPolicy, episode_rng, episode_seed

TRACK_COLUMNS = [
    "episode",  # index within the recording (seed episode_seed(seed, episode))
    "scenario",  # the spec's name
    "car",  # vehicle id
    "crossing",  # the car's crossing index
    "kind",  # "crossing" or "merge"
    "intention",  # hidden label: for fitting, calibrating and scoring only
    "step",  # control step (0: the reset's state)
    "time_s",  # [s]
    "dist_m",  # [m] front bumper to its crossing point (>0 before)
    "speed_mps",  # [m/s]
    "accel_mps2",  # [m/s^2] over the step that ended here (0 at the reset)
    "ego_passed",  # the ego's rear has left this car's lane
    "ego_to_pass_m",  # [m] the ego front's distance left until it has passed (<= 0: passed)
    "ego_speed_mps",  # [m/s]
    "lead_gap_m",  # [m] bumper gap to the nearest car ahead on its route (inf: none)
    "lead_speed_mps",  # [m/s] that car's speed (0: none)
    "junction_start_m",  # [m] map: the junction starts this far before the crossing point
    "zone_enter_m",  # [m] in its zone from dist <= this (the MPC's padding, margin included)
    "zone_clear_m",  # [m] ... until dist < -this
    "end_s",  # [s] the episode's end (nothing is known of the car after it)
    "outcome",  # the episode's outcome
    "entry_s",  # [s] true first time in its zone (NaN: not before the episode ended)
    "exit_s",  # [s] true first time out of it after the entry (NaN: not before the end)
]


def _car_row(sim, car, margin_m: float) -> dict:
    c = sim.geometry.crossings[car.crossing.index]
    row = {
        "car": car.veh_id,
        "crossing": c.index,
        "kind": c.kind,
        "intention": car.label,
        "step": sim.step_count,
        "time_s": sim.time_s,
    }
    row.update(car_sample(sim, car, margin_m))  # the env's history buffers read the same
    return row


def true_zone_times(track: pd.DataFrame) -> tuple[float, float]:
    """([s], [s]) one car's first time in its zone and first time out after it (NaN: not
    within the recorded track)."""
    d = track["dist_m"].to_numpy()
    enter, clear = track["zone_enter_m"].iloc[0], track["zone_clear_m"].iloc[0]
    t = track["time_s"].to_numpy()
    inside = (d >= -clear) & (d <= enter)
    if not inside.any():
        return math.nan, math.nan
    k_in = int(inside.argmax())
    out = d[k_in:] < -clear
    return float(t[k_in]), float(t[k_in + int(out.argmax())]) if out.any() else math.nan


def record_episode(env: IntersectionEnv, index: int, seed: int) -> list[dict]:
    """Run episode `index` of the recording with seed `seed`; its rows (without the truth)."""
    rows: list[dict] = []
    margin = env.cfg.constraints.margin_m
    sim = env.sim

    def note() -> None:
        for car in sim.cars:
            if car.in_network:
                rows.append(_car_row(sim, car, margin))

    step = sim.step

    def recording_step(jerk):
        outcome = step(jerk)
        note()
        return outcome

    sim.step = recording_step  # the instance's attribute: the class is left as it is
    try:
        policy = FixedPolicy("random", episode_rng(seed, index))
        obs, info = env.reset(seed=episode_seed(seed, index))
        note()
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs, info["action_mask"] > 0))
            if terminated or truncated:
                break
    finally:
        del sim.step
    for row in rows:
        row.update(episode=index, scenario=env.scenario_spec.name)
        row.update(end_s=sim.time_s, outcome=info["outcome"])
    return rows


def record_tracks(env_cfg: EnvConfig, episodes: int, seed: int) -> pd.DataFrame:
    """Every background car's track over `episodes` episodes of `env_cfg` (TRACK_COLUMNS)."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {episodes}")
    env = IntersectionEnv(replace(env_cfg))
    try:
        rows = [r for k in range(episodes) for r in record_episode(env, k, seed)]
    finally:
        env.close()
    tracks = pd.DataFrame(rows)
    truth = {
        key: true_zone_times(track) for key, track in tracks.groupby(["episode", "car"], sort=False)
    }
    keys = list(zip(tracks["episode"], tracks["car"], strict=True))
    tracks["entry_s"] = np.array([truth[k][0] for k in keys])
    tracks["exit_s"] = np.array([truth[k][1] for k in keys])
    return tracks[TRACK_COLUMNS]
