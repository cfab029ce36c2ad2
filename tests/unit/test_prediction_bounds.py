"""The MPC's bounds from the prediction layer: a car that carries a ZonePrediction binds by its
bound modes' windows (take way's lower and give way's upper bound over their union, follow j
until the latest bound mode's window ends, the ordering by the most likely mode), a mode below
the threshold binds nothing, a one-mode constant-velocity prediction is today's bounds bit for
bit; one prediction per decision read at a later control step is the shifted rollout; the
compiled intention rollout is the numpy one bit for bit; the config says what is wrong."""

import math
from dataclasses import replace

import numpy as np
import pytest

from rlmpc_sumo.config import from_dict, to_dict, with_overrides
from rlmpc_sumo.control.constraints import (
    FOLLOW_0,
    GIVE_WAY,
    N_ACTIONS,
    TAKE_WAY,
    CarPrediction,
    ConstraintBuilder,
    ConstraintConfig,
)
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction.base import Mode, ZonePrediction, zone_times
from rlmpc_sumo.prediction.constant_velocity import ConstantVelocityPredictor
from rlmpc_sumo.prediction.dataset import WINDOW_COLUMNS
from rlmpc_sumo.prediction.decision import predict_decision
from rlmpc_sumo.prediction.fit_file import load_fit
from rlmpc_sumo.prediction.history import CarHistory
from rlmpc_sumo.prediction.intention import IntentionPredictor, rollout, rollout_numpy

DT, N = 0.033, 100
CFG = ConstraintConfig()
ENTER, CLEAR = CFG.stop_padding_m, CFG.pass_padding_m  # the car's zone on its own route
T = np.arange(N + 1) * DT


def mode(name, p, lower, upper, d0=20.0) -> Mode:
    dist = np.full(N + 1, d0)  # only not_passed's "no window" case reads it
    return Mode(name, p, dist, lower, upper, lower, upper)


def car(p_cross, modes, threshold=0.1, d=20.0, v=8.0) -> CarPrediction:
    return CarPrediction(p_cross, d, v, prediction=ZonePrediction(tuple(modes)),
                         mode_threshold=threshold)  # fmt: skip


def window(lo, hi) -> np.ndarray:
    w = (T >= lo) & (T < hi)
    w[0] = False  # k = 0 is never constrained
    return w


def builder() -> ConstraintBuilder:
    return ConstraintBuilder(CFG, N, DT)


def test_take_and_give_way_bind_the_union_of_the_bound_modes_windows():
    modes = [mode("take_way", 0.6, 0.5, 1.0), mode("give_way", 0.3, 2.0, 2.6),
             mode("cautious", 0.05, 1.2, 1.8)]  # fmt: skip
    c = car(40.0, modes)
    union = window(0.5, 1.0) | window(2.0, 2.6)  # cautious is below the threshold
    lower, _ = builder().bounds(TAKE_WAY, 0.0, [c, None, None, None])
    assert np.array_equal(np.isfinite(lower), union)
    assert np.all(lower[union] == 40.0 + CFG.pass_padding_m)
    _, upper = builder().bounds(GIVE_WAY, 0.0, [c, None, None, None])
    assert np.array_equal(np.isfinite(upper), union)
    assert np.all(upper[union] == 40.0 - CFG.stop_padding_m)
    # the same modes with cautious at the threshold: its window binds too
    c2 = car(40.0, modes, threshold=0.05)
    lower2, _ = builder().bounds(TAKE_WAY, 0.0, [c2, None, None, None])
    assert np.array_equal(np.isfinite(lower2), union | window(1.2, 1.8))


def test_the_most_likely_mode_binds_whatever_the_threshold():
    c = car(40.0, [mode("take_way", 0.4, 0.5, 1.0), mode("give_way", 0.35, 2.0, 2.6),
                   mode("cautious", 0.25, 1.2, 1.8)], threshold=0.9)  # fmt: skip
    lower, _ = builder().bounds(TAKE_WAY, 0.0, [c, None, None, None])
    assert np.array_equal(np.isfinite(lower), window(0.5, 1.0))


def test_follow_j_holds_until_the_latest_bound_mode_has_left_and_orders_by_the_likeliest():
    j = car(40.0, [mode("take_way", 0.7, 0.5, 1.0), mode("give_way", 0.3, 2.0, 2.6)])
    lower, upper = builder().bounds(FOLLOW_0, 0.0, [j, None, None, None])
    held = T < 2.6
    held[0] = False
    assert np.array_equal(np.isfinite(upper), held)  # until give way's window ends
    assert not np.isfinite(lower).any()
    # a mode standing before its zone all horizon (no window) holds j's bound over all of it
    stands = car(40.0, [mode("take_way", 0.2, 0.5, 1.0), mode("give_way", 0.8, math.inf,
                                                              math.inf, d0=5.0)])  # fmt: skip
    _, upper = builder().bounds(FOLLOW_0, 0.0, [stands, None, None, None])
    assert np.isfinite(upper[1:]).all()
    # at the same crossing: i enters first by its most likely mode -> i is ahead of j: upper
    i = car(40.0, [mode("take_way", 0.8, 0.3, 0.6), mode("give_way", 0.2, 3.0, 3.2)])
    j_late = car(40.0, [mode("take_way", 0.9, 1.5, 1.8)])
    lower, upper = builder().bounds(FOLLOW_0 + 1, 0.0, [i, j_late, None, None])
    assert not np.isfinite(lower).any()  # i goes first: upper bounds only ...
    assert np.isfinite(upper[window(3.0, 3.2)]).all()  # ... also past j's hold (to 1.8 s)
    i_late = car(40.0, [mode("take_way", 0.8, 2.5, 2.8), mode("give_way", 0.2, 0.1, 0.2)])
    lower, _ = builder().bounds(FOLLOW_0 + 1, 0.0, [i_late, j_late, None, None])
    # behind j (its likeliest mode enters later): lower bounds over both its bound windows
    assert np.array_equal(np.isfinite(lower), window(2.5, 2.8) | window(0.1, 0.2))


def test_a_held_give_way_also_holds_while_the_creeping_car_has_not_passed():
    """The hedge: with creep_speed_mps a moving car binds a held give way until its creep
    prediction (braking at creep_brake_mps2, then creeping) has passed too, however sure the
    belief is that it takes its way now (a far give-way car read as take way)."""
    cfg = ConstraintConfig(give_way_until_passed=True, creep_speed_mps=3.0)
    b = ConstraintBuilder(cfg, N, DT)
    # 30 m out at 12 m/s, believed to take its way with its window [2.2, 2.6) s
    c = car(40.0, [mode("take_way", 0.95, 2.2, 2.6), mode("give_way", 0.05, 5.0, 5.2)], d=30.0,
            v=12.0)  # fmt: skip
    _, upper = b.bounds(GIVE_WAY, 0.0, [c, None, None, None])
    # the creeping car: 1.8 s braking (12 -> 3 m/s) covers 13.5 m, then 3 m/s: 30 + 4 m of
    # zone take it past at t = 1.8 + (34 - 13.5) / 3 = 8.6 s > the 3.3 s horizon
    assert np.isfinite(upper[1:]).all()
    # without the creep (or a car below moving_speed_mps) the belief's window alone binds
    no_creep = ConstraintBuilder(replace(cfg, creep_speed_mps=0.0), N, DT)
    _, upper = no_creep.bounds(GIVE_WAY, 0.0, [c, None, None, None])
    held = T < 2.6
    held[0] = False
    assert np.array_equal(np.isfinite(upper), held)
    # a near car creeping on passes within the horizon: held until then, free after it
    near = car(40.0, [mode("take_way", 0.95, 0.1, 0.4)], d=2.0, v=3.0)
    _, upper = b.bounds(GIVE_WAY, 0.0, [near, None, None, None])
    gone = (2.0 + CFG.pass_padding_m) / 3.0  # creep speed = its speed: never brakes
    assert np.isfinite(upper[1:][T[1:] < gone - DT]).all()
    assert not np.isfinite(upper[T > gone + DT]).any()


def test_one_constant_velocity_mode_is_todays_bounds_bit_for_bit():
    pred = ConstantVelocityPredictor()
    cars = [(25.0, 18.0, 9.0), (60.0, 30.0, 7.5), (90.0, 3.0, 0.0), (25.0, -2.0, 6.0)]
    legacy, predicted = [], []
    for p_cross, d, v in cars:
        h = CarHistory(DT, np.array([d]), np.array([v]), np.zeros(1), np.zeros(1, bool),
                       np.ones(1), np.ones(1), np.full(1, np.inf), np.zeros(1), v, 2.0,
                       ENTER, CLEAR)  # fmt: skip
        legacy.append(CarPrediction(p_cross, d, v))
        predicted.append(CarPrediction(p_cross, d, v, prediction=pred.predict(h, N, DT)))
    b = builder()
    for action in range(N_ACTIONS):
        for ego in (0.0, 20.0, 31.0):
            if action >= FOLLOW_0 and action - FOLLOW_0 in (0, 3):
                continue  # the same crossing point: the ordering reads the zone entry in steps
            for a, z in zip(b.bounds(action, ego, legacy), b.bounds(action, ego, predicted),
                            strict=True):  # fmt: skip
                assert a.tobytes() == z.tobytes(), (action, ego)


def _histories():
    out = []
    # approaching (entering within the horizon or not), in the zone, leaving it during the decision
    for d, v, a in ((30.0, 9.0, -1.5), (12.0, 4.0, -2.0), (50.0, 12.0, 0.0), (1.0, 8.0, 0.0),
                    (-5.3, 3.0, 0.0)):  # fmt: skip
        n = 61
        dist = d + v * DT * np.arange(n)[::-1]
        out.append(CarHistory(DT, dist, np.full(n, v), np.full(n, a), np.zeros(n, bool),
                              np.full(n, 40.0), np.full(n, 10.0), np.full(n, np.inf), np.zeros(n),
                              v, 2.0, ENTER, CLEAR))  # fmt: skip
    return out


@pytest.mark.parametrize("calibrated", [False, True])
def test_a_decision_prediction_read_later_is_the_shifted_rollout(calibrated):
    fit = load_fit()
    cal = fit.calibration["intention"] if calibrated else None
    pred = IntentionPredictor(fit.motion, fit.belief, cal, 0.05)
    hs = _histories()
    dec = predict_decision(pred, hs, N, 6, DT)
    whole = pred.predict_many(hs, N + 5, DT)
    for age in range(6):
        for car_pred, full in zip(dec.at(age), whole, strict=True):
            for m, f in zip(car_pred.modes, full.modes, strict=True):
                d = f.dist_m[age : age + N + 1]
                assert m.dist_m.tobytes() == d.tobytes()
                assert m.probability == f.probability  # the decision's belief
                entry, exit_ = zone_times(d, DT, ENTER, CLEAR)
                assert (m.entry_s, m.exit_s) == (entry, exit_)
                if not math.isfinite(entry):  # not reached within the horizon: no window
                    assert m.lower_s == m.upper_s == math.inf
                elif calibrated:
                    assert (m.lower_s, m.upper_s) == cal.window(m.name, entry, exit_, 0.05)
                else:
                    assert (m.lower_s, m.upper_s) == (entry, exit_)
    with pytest.raises(ConfigError, match="age 6"):
        dec.at(6)


def test_the_compiled_rollout_is_the_numpy_one_bit_for_bit():
    motion = load_fit().motion
    rng = np.random.default_rng(1)
    n = 600
    speeds = rng.uniform(0, 15, n)
    speeds[:100] = 0.0  # standing cars, give-way ones past their stop point among them
    args = (
        rng.integers(0, 3, n), rng.uniform(-5, 60, n), speeds,
        rng.uniform(8, 20, n), rng.uniform(1, 12, n),
        np.where(rng.random(n) < 0.3, np.inf, rng.uniform(0, 3, n)),
        (np.where(rng.random(n) < 0.5, np.inf, rng.uniform(0, 20, n)), rng.uniform(0, 12, n)),
    )  # fmt: skip
    a = rollout(motion, *args, 106, DT)
    b = rollout_numpy(motion, *args, 106, DT)
    assert a.tobytes() == b.tobytes()


def test_the_env_config_takes_the_prediction_and_says_what_is_wrong():
    assert EnvConfig().prediction.model == "constant_velocity"
    saved = to_dict(EnvConfig())
    del saved["prediction"]  # a config saved before the field: constant velocity
    assert from_dict(EnvConfig, saved).prediction == EnvConfig().prediction
    cfg = with_overrides(EnvConfig(), {"prediction": {"model": "intention"}}, "--set")
    assert cfg.prediction.model == "intention"
    for bad, says in (({"model": "kalman"}, "unknown prediction model 'kalman'"),
                      ({"delta": 1.5}, "delta must be in"),
                      ({"mode_threshold": -0.1}, "mode_threshold must be in")):  # fmt: skip
        with pytest.raises(ConfigError, match=says) as err:
            with_overrides(EnvConfig(), {"prediction": bad}, "--set")
        assert "\n" not in str(err.value)


def test_the_beliefs_of_many_cars_in_one_pass_are_each_ones_belief():
    fit = load_fit()
    pred = IntentionPredictor(fit.motion, fit.belief)
    hs = _histories()[:3]
    short = hs[1]
    hs[1] = CarHistory(
        DT,
        *(
            getattr(short, k)[-20:]
            for k in WINDOW_COLUMNS  # CarHistory's per-step fields, in its order
        ),
        short.max_speed_mps,
        short.junction_start_m,
        ENTER,
        CLEAR,
    )  # fmt: skip  (a car seen for less than the window)
    hs[2] = CarHistory(DT, *(getattr(hs[2], k) for k in ("dist_m", "speed_mps")),
                       np.linspace(-3, 1, 61), *(getattr(hs[2], k) for k in (
                           "ego_passed", "ego_to_pass_m", "ego_speed_mps", "lead_gap_m",
                           "lead_speed_mps")), 14.0, 2.0, ENTER, CLEAR)  # fmt: skip
    together = pred.beliefs(hs)
    for h, b in zip(hs, together, strict=True):
        assert np.allclose(pred.belief(h), b, rtol=0, atol=1e-12)
    assert len({tuple(np.round(b, 3)) for b in together}) == 3  # the cars differ
