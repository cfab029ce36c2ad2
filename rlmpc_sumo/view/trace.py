"""The per-control-step trace behind the replay figures (IntersectionEnv.trace)."""

import math

import numpy as np

from rlmpc_sumo.control.constraints import N_SLOTS

TRACE_COLUMNS = [
    "time_s",  # [s] simulation time at the start of the step
    "decision",  # index of the DQN decision this step belongs to
    "action",  # executed action (0 take way, 1 give way, 2-5 follow car 1-4)
    "ego_position_m",  # [m] ego front along its route
    "ego_speed_mps",
    "ego_accel_mps2",
    "jerk_mps3",  # [m/s^3] commanded for this step
    "p_crash",  # 1 if the MPC could not meet the action's bounds (MPC only)
    "lower_next_m",  # [m] the action's lower position bound one step ahead (MPC only)
    "upper_next_m",  # [m] ... upper bound one step ahead (MPC only)
    "lower_max_m",  # [m] the largest lower bound over the horizon: be past here (MPC only)
    "upper_min_m",  # [m] the smallest upper bound over the horizon: stop before here (MPC)
] + [f"car{j}_{q}" for j in range(N_SLOTS) for q in ("position_m", "speed_mps", "dist_m")]
# with a prediction layer (EnvConfig.prediction): per car, the hull of its bound modes' windows
# [s from now] as the MPC reads them at this step, cut at the horizon (NaN under constant
# velocity, or no window)
TRACE_COLUMNS += [f"car{j}_{q}" for j in range(N_SLOTS) for q in ("window_from_s", "window_to_s")]


def _finite_or_nan(x: float) -> float:
    return float(x) if math.isfinite(x) else math.nan


def _window_hull(prediction, threshold: float, dt_s: float) -> tuple[float, float]:
    """([s], [s]) earliest start and latest end of the bound modes' windows, an open end cut
    at the horizon (the prediction says nothing beyond it); NaN: no bound mode has one."""
    modes = [m for m in prediction.bound_modes(threshold) if math.isfinite(m.lower_s)]
    if not modes:
        return math.nan, math.nan
    horizon_s = (len(modes[0].dist_m) - 1) * dt_s
    return min(m.lower_s for m in modes), min(max(m.upper_s for m in modes), horizon_s)


def step_record(sim, action: int, out, decision: int, predictions=None, threshold=0.1) -> dict:
    """One row of the trace: the state before the step and what the controller commanded;
    `predictions`: {veh_id: its ZonePrediction at this step} (a prediction layer's)."""
    e = sim.ego.state
    row = {
        "time_s": sim.time_s,
        "decision": decision,
        "action": action,
        "ego_position_m": e.position_m,
        "ego_speed_mps": e.speed_mps,
        "ego_accel_mps2": e.accel_mps2,
        "jerk_mps3": out.jerk_mps3,
        "p_crash": out.p_crash,
    }
    lo, up = out.lower_m, out.upper_m
    has = lo is not None and up is not None
    row["lower_next_m"] = _finite_or_nan(lo[1]) if has else math.nan
    row["upper_next_m"] = _finite_or_nan(up[1]) if has else math.nan
    row["lower_max_m"] = _finite_or_nan(np.max(lo[1:])) if has else math.nan
    row["upper_min_m"] = _finite_or_nan(np.min(up[1:])) if has else math.nan
    for j in range(N_SLOTS):
        car = sim.cars[j] if j < len(sim.cars) else None
        present = car is not None and car.in_network
        row[f"car{j}_position_m"] = car.position_m if present else math.nan
        row[f"car{j}_speed_mps"] = car.speed_mps if present else math.nan
        row[f"car{j}_dist_m"] = car.dist_to_cross_m if present else math.nan
        pred = (predictions or {}).get(car.veh_id) if present else None
        hull = _window_hull(pred, threshold, sim.dt_s) if pred is not None else (math.nan, math.nan)
        row[f"car{j}_window_from_s"], row[f"car{j}_window_to_s"] = hull
    return row
