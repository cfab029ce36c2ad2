"""Fit the intention predictor on recorded tracks and calibrate both predictors; the JSON file.

1. Motion law (intention.py): least squares (soft-L1, robust to the car-following and yielding
   rows the law does not model) of each recorded one-step acceleration against the law of the
   car's labelled intention at the state before it.
2. Belief: each mode's Laplace scale is the mean absolute residual of its own rows; the
   temperature is the one of a grid with the smallest log loss of the belief on the training
   samples (the labels say which intention was right).
3. Calibration (calibration.py), on samples of other episodes: constant velocity as one mode,
   the intention predictor per mode on the cars of that intention.
Offline only (pandas, scipy); the predictors read the JSON (`load_fit`).
"""

import itertools
from dataclasses import replace

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from rlmpc_sumo.prediction.batch import constant_velocity_times, intention_beliefs, intention_times
from rlmpc_sumo.prediction.calibration import calibrate
from rlmpc_sumo.prediction.constant_velocity import NAME as CV
from rlmpc_sumo.prediction.dataset import Samples
from rlmpc_sumo.prediction.fit_file import Fit, load_fit, write_fit  # noqa: F401  (re-exported)
from rlmpc_sumo.prediction.intention import (
    INTENTIONS,
    BeliefParams,
    IntentionPredictor,
    MotionParams,
    applied_accel,
)

TEMPERATURES = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
OUTLIER_SHARES = (0.01, 0.05, 0.2, 0.5)
LOWER = dict(stop_gap_m=-3.0, slow_gap_m=-3.0)  # gaps may lie past the junction start
UPPER = dict(stop_gap_m=10.0, slow_gap_m=10.0, late_m=5.0, creep_fraction=1.0)
MAX_FIT_ROWS = 60_000
START_RANGES = dict(  # generic ranges the approach's multi-start draws from
    stop_gap_m=(-1.0, 5.0), slow_gap_m=(-1.0, 5.0), creep_fraction=(0.1, 0.8),
    creep_min_mps=(0.5, 5.0), approach_rate=(0.2, 2.0), approach_brake_mps2=(1.0, 6.0),
    k_track=(0.5, 10.0), b_max_mps2=(2.0, 8.0),
)  # fmt: skip


def accel_rows(tracks: pd.DataFrame) -> pd.DataFrame:
    """One row per recorded step of a car: its state before the step and the acceleration
    over it, with its intention label."""
    t = tracks.sort_values(["episode", "car", "step"], kind="stable").reset_index(drop=True)
    same = (t["episode"].shift() == t["episode"]) & (t["car"].shift() == t["car"])
    same &= t["step"].diff() == 1
    key = ["episode", "car"]
    prev = pd.DataFrame(
        {
            "d": t["dist_m"].shift(),
            "v": t["speed_mps"].shift(),
            "passed": t["ego_passed"].shift(fill_value=False).astype(bool),
            "v_wish": t.groupby(key)["speed_mps"].cummax().shift(),
            "js": t["junction_start_m"],
            "gap": t["lead_gap_m"].shift(),
            "v_lead": t["lead_speed_mps"].shift(),
            "a": t["accel_mps2"],
            "mode": t["intention"].map({name: k for k, name in enumerate(INTENTIONS)}),
        }
    )
    return prev[same.to_numpy()].reset_index(drop=True)


FREE = ("k_free", "a_max_mps2", "b_max_mps2")
FOLLOW = ("follow_gap_m", "follow_time_s", "k_gap", "k_rel")
ALONE_M = 40.0  # [m] a car farther than this behind the next one drives by its intention


def fit_motion(rows: pd.DataFrame, dt_s: float, seed: int = 0, starts: int = 8) -> MotionParams:
    """Least-squares motion law over (a subsample of) the one-step rows, in stages from generic
    starting values (`MotionParams()`): the free-driving gains on the cars driven freely (take
    way, or the ego passed) with no car close ahead; the approach on the other cars with none
    (the best of `starts` starting points drawn in START_RANGES: its min() branches make local
    minima); then the following on the cars close behind another."""
    if len(rows) > MAX_FIT_ROWS:
        rows = rows.sample(MAX_FIT_ROWS, random_state=seed)
    alone = rows["gap"] > ALONE_M
    free = (rows["mode"] == 0) | rows["passed"]
    params, _ = _least_squares(rows[free & alone], FREE, MotionParams(), dt_s)
    approach = ("b_max_mps2",) + tuple(n for n in MotionParams.names() if n not in FREE + FOLLOW)
    rng = np.random.default_rng(seed)
    best = None
    for k in range(starts):
        start = params
        if k > 0:
            draws = {n: float(rng.uniform(*START_RANGES[n])) for n in approach if n in START_RANGES}
            start = replace(params, **draws)
        fitted, cost = _least_squares(rows[~free & alone], approach, start, dt_s)
        if best is None or cost < best[1]:
            best = (fitted, cost)
    return _least_squares(rows[~alone], FOLLOW, best[0], dt_s)[0]


def _least_squares(rows: pd.DataFrame, names, start: MotionParams, dt_s: float):
    """(`start` with the parameters `names` fitted to the rows (soft-L1 loss), its cost)."""
    cols = [rows[c].to_numpy() for c in ("mode", "d", "v", "v_wish", "js", "passed")]
    cols.append((rows["gap"].to_numpy(), rows["v_lead"].to_numpy()))
    observed = rows["a"].to_numpy()

    def params(x) -> MotionParams:
        return replace(start, **dict(zip(names, (float(v) for v in x), strict=True)))

    def residual(x):
        return applied_accel(params(x), *cols, dt_s) - observed

    x0 = np.array([getattr(start, n) for n in names])
    lo = np.array([LOWER.get(n, 0.0) for n in names])
    hi = np.array([UPPER.get(n, 50.0) for n in names])
    fit = least_squares(residual, x0, bounds=(lo, hi), loss="soft_l1", f_scale=1.0)
    return params(fit.x), float(fit.cost)


def fit_belief(motion: MotionParams, rows: pd.DataFrame, train: Samples) -> BeliefParams:
    """Laplace scales from the residuals, the prior from the labels, the temperature and the
    outlier share by a grid (the smallest log loss of the belief on the training samples)."""
    cols = [rows[c].to_numpy() for c in ("d", "v", "v_wish", "js", "passed")]
    cols.append((rows["gap"].to_numpy(), rows["v_lead"].to_numpy()))
    mode = rows["mode"].to_numpy()
    residual = np.abs(applied_accel(motion, mode, *cols, train.dt_s) - rows["a"].to_numpy())
    scales = tuple(max(0.05, float(residual[mode == m].mean())) for m in range(3))
    labels = label_index(train)
    prior = tuple(float(np.mean(labels == m)) for m in range(3))
    best = None
    for temp, share in itertools.product(TEMPERATURES, OUTLIER_SHARES):
        b = BeliefParams(prior, scales, temp, share)
        p = intention_beliefs(IntentionPredictor(motion, b), train)
        loss = -np.mean(np.log(np.maximum(p[np.arange(len(p)), labels], 1e-12)))
        if best is None or loss < best[0]:
            best = (loss, b)
    return best[1]


def label_index(s: Samples) -> np.ndarray:
    return s.meta["intention"].map({name: k for k, name in enumerate(INTENTIONS)}).to_numpy()


def calibrate_both(pred: IntentionPredictor, cal: Samples, horizon_steps: int, s0_s: float):
    """{"constant_velocity": ..., "intention": ...} Calibrations on the samples `cal`."""
    horizon_s = horizon_steps * cal.dt_s
    cal = cal.subset(cal.known_within(horizon_s))
    truth = (cal.true_entry_s, cal.true_exit_s)
    cv = calibrate({CV: (*constant_velocity_times(cal, horizon_steps), *truth)}, horizon_s, s0_s)
    entry, exit_ = intention_times(pred, cal, horizon_steps)
    labels = label_index(cal)
    per_mode = {}
    for m, name in enumerate(INTENTIONS):
        k = labels == m
        per_mode[name] = (entry[k, m], exit_[k, m], truth[0][k], truth[1][k])
    return {CV: cv, "intention": calibrate(per_mode, horizon_s, s0_s)}
