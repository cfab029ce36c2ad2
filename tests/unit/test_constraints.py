"""Action -> position bounds (paper rules, constant-velocity prediction)."""

import numpy as np
import pytest

from rlmpc_sumo.control.constraints import CarPrediction, ConstraintBuilder, ConstraintConfig
from rlmpc_sumo.errors import ControllerError

N, DT = 100, 0.033
CFG = ConstraintConfig(margin_m=0.5)
STOP = CFG.stop_padding_m  # 1.5
PASS = CFG.pass_padding_m  # 5.5


@pytest.fixture
def b():
    return ConstraintBuilder(CFG, N, DT)


def window(b, car):
    k = np.flatnonzero(b.occupancy(car))
    return (int(k[0]), int(k[-1])) if k.size else None


def test_paddings_and_window(b):
    assert STOP == pytest.approx(1.5) and PASS == pytest.approx(5.5)
    car = CarPrediction(30.0, 10.0, 10.0)  # in from d = 1.5 (t = 0.85 s) to d = -5.5 (t = 1.55 s)
    assert window(b, car) == (int(np.ceil(0.85 / DT)), int(np.floor(1.55 / DT)))
    assert window(b, CarPrediction(30.0, 10.0, 0.0)) is None  # stopped before: never enters
    assert window(b, CarPrediction(30.0, 0.0, 0.0)) == (0, N)  # stopped inside: whole horizon


def test_take_way_and_give_way(b):
    c1 = CarPrediction(20.0, 10.0, 10.0)  # in its crossing at t in [0.85, 1.55] s: k = 26..46
    c2 = CarPrediction(28.0, 20.0, 10.0)  # at t in [1.85, 2.55] s: k = 57..77
    cars = [c1, None, c2, None]
    windows = np.zeros(N + 1, dtype=bool)
    windows[26:47] = windows[57:78] = True
    lo, up = b.bounds(0, 0.0, cars)  # take way: past the farther crossing in either window
    assert np.all(np.isposinf(up))
    np.testing.assert_array_equal(lo, np.where(windows, 28.0 + PASS, -np.inf))
    lo, up = b.bounds(1, 0.0, cars)  # give way: before the nearer one
    assert np.all(np.isneginf(lo))
    np.testing.assert_array_equal(up, np.where(windows, 20.0 - STOP, np.inf))


def test_give_way_until_passed_holds_for_moving_cars_only():
    hold = ConstraintBuilder(ConstraintConfig(margin_m=0.5, give_way_until_passed=True), N, DT)
    far = CarPrediction(20.0, 200.0, 10.0)  # beyond the horizon: the paper's rule ignores it
    waiting = CarPrediction(30.0, 3.0, 0.0)  # a give-way car stopped before its crossing
    cars = [far, waiting, None, None]
    lo, up = ConstraintBuilder(CFG, N, DT).bounds(1, 0.0, cars)
    assert np.all(np.isposinf(up))
    lo, up = hold.bounds(1, 0.0, cars)
    assert np.all(up[1:] == 20.0 - STOP) and np.isposinf(up[0]) and np.all(np.isneginf(lo))
    lo, up = hold.bounds(1, 0.0, [None, waiting, None, None])  # nobody moving: no bound
    assert np.all(np.isposinf(up))
    lo, up = hold.bounds(1, 30.0, [far, None, None, None])  # ego past that crossing: none
    assert np.all(np.isposinf(up))
    gone = CarPrediction(20.0, -10.0, 10.0)  # already left its crossing
    assert np.all(np.isposinf(hold.bounds(1, 0.0, [gone, None, None, None])[1]))
    paper = ConstraintBuilder(CFG, N, DT)
    for action in (0, 2, 3):  # the option changes give way only
        ours, theirs = hold.bounds(action, 0.0, cars), paper.bounds(action, 0.0, cars)
        assert np.array_equal(np.stack(ours), np.stack(theirs))


def test_irrelevant_cars_ignored(b):
    far = CarPrediction(20.0, 200.0, 10.0)  # arrives after the horizon
    cleared = CarPrediction(5.0, 3.0, 10.0)  # ego is already past this crossing + PASS
    lo, up = b.bounds(0, 12.0, [far, cleared, None, None])
    assert np.all(np.isneginf(lo)) and np.all(np.isposinf(up))


def test_follow_rules(b):
    # all at 10 m/s; a car is in its crossing for d in [-PASS, STOP] = [-5.5, 1.5], so at the
    # steps k (t = 0.033 k) with (d0 - 1.5) / 10 <= t <= (d0 + 5.5) / 10
    j = CarPrediction(30.0, 20.0, 10.0)  # the car followed: not passed while t <= 2.55 s: k <= 77
    early = CarPrediction(20.0, 10.0, 10.0)  # earlier on the ego route; t in [0.85, 1.55]: 26..46
    late = CarPrediction(40.0, 30.0, 10.0)  # later on the ego route; t in [2.85, 3.55]: 87..100
    lo, up = b.bounds(2, 0.0, [j, early, late, None])
    exp_up, exp_lo = np.full(N + 1, np.inf), np.full(N + 1, -np.inf)
    exp_up[1:78] = 30.0 - STOP  # behind j's crossing until j has passed it
    exp_up[87:] = 40.0 - STOP  # the later crossing is an upper bound in late's window
    exp_lo[26:47] = 20.0 + PASS  # the earlier crossing a lower bound in early's window
    np.testing.assert_array_equal(up, exp_up)
    np.testing.assert_array_equal(lo, exp_lo)


def test_follow_far_or_stopped_car_bounds_whole_horizon(b):
    for car in (CarPrediction(30.0, 40.0, 0.0), CarPrediction(30.0, 300.0, 10.0)):
        lo, up = b.bounds(3, 0.0, [None, car, None, None])
        assert np.all(up[1:] == 30.0 - STOP)


def test_follow_passed_car_imposes_nothing(b):
    gone = CarPrediction(30.0, -10.0, 10.0)
    lo, up = b.bounds(2, 0.0, [gone, None, None, None])
    assert np.all(np.isposinf(up)) and np.all(np.isneginf(lo))


def test_follow_same_crossing_ahead_or_behind(b):
    j = CarPrediction(30.0, 20.0, 10.0)  # not passed while k <= 77 (t <= 2.55 s)
    ahead = CarPrediction(29.95, 10.0, 10.0)  # same crossing, enters before j: k = 26..46
    behind = CarPrediction(30.05, 25.0, 10.0)  # same crossing, enters after j: k = 72..92
    lo, up = b.bounds(2, 0.0, [j, ahead, None, behind])
    exp_up, exp_lo = np.full(N + 1, np.inf), np.full(N + 1, -np.inf)
    exp_up[1:78] = 30.0 - STOP
    exp_up[26:47] = 29.95 - STOP  # the car ahead of j: an upper bound (below j's)
    exp_lo[72:93] = 30.05 + PASS  # the car behind j: a lower bound
    np.testing.assert_array_equal(up, exp_up)
    np.testing.assert_array_equal(lo, exp_lo)
    # without the car ahead nothing is an upper bound except j's own
    lo2, up2 = b.bounds(2, 0.0, [j, None, None, behind])
    exp_up[26:47] = 30.0 - STOP
    np.testing.assert_array_equal(up2, exp_up)
    np.testing.assert_array_equal(lo2, exp_lo)


def test_bad_input(b):
    car = CarPrediction(30.0, 20.0, 10.0)
    with pytest.raises(ControllerError, match="out of range"):
        b.bounds(7, 0.0, [car, None, None, None])
    with pytest.raises(ControllerError, match="empty"):
        b.bounds(3, 0.0, [car, None, None, None])
    with pytest.raises(ControllerError):
        b.bounds(0, 0.0, [car, None, None])
    with pytest.raises(ControllerError):
        b.bounds(0, 0.0, [CarPrediction(30.0, 20.0, -1.0), None, None, None])


def test_creep_prediction_holds_a_slowing_car_until_it_could_have_left():
    creep = ConstraintConfig(margin_m=0.5, give_way_until_passed=True, creep_speed_mps=3.0)
    held_cv = ConstraintBuilder(ConstraintConfig(margin_m=0.5, give_way_until_passed=True), N, DT)
    robust = ConstraintBuilder(creep, N, DT)
    fast = CarPrediction(80.0, 60.0, 25.0)  # at 25 m/s it leaves (d = -5.5) after 2.62 s
    _, up_cv = held_cv.bounds(1, 0.0, [fast, None, None, None])
    assert np.flatnonzero(np.isfinite(up_cv)).max() == int(np.floor(65.5 / 25.0 / DT))
    # braking at 5 m/s^2 towards 3 m/s it covers 55.3 m in 3.3 s: not yet left at the horizon
    _, up_robust = robust.bounds(1, 0.0, [fast, None, None, None])
    assert np.all(up_robust[1:] == 80.0 - STOP)
    d = robust.creep_dist(fast)
    t = np.arange(N + 1) * DT
    np.testing.assert_allclose(d, 60.0 - 25.0 * t + 2.5 * t**2)  # still braking at 3.3 s
    assert np.all(np.diff(d) <= 0) and d[-1] > 60.0 - 25.0 * t[-1]  # never back, later than CV
    slow = CarPrediction(80.0, 10.0, 8.0)  # reaches 3 m/s after 1 s, then creeps
    np.testing.assert_allclose(robust.creep_dist(slow)[-1], 10.0 - (8.0 - 2.5 + 3.0 * (t[-1] - 1)))
    crawling = CarPrediction(60.0, 2.0, 2.0)  # slower than the creep speed: constant velocity
    np.testing.assert_allclose(robust.creep_dist(crawling), robust.predicted_dist(crawling))
    # follow j waits for j the same way; take way does not change
    assert np.all(np.isfinite(robust.bounds(2, 0.0, [fast, None, None, None])[1][1:]))
    for action in (0,):
        ours = robust.bounds(action, 0.0, [fast, None, None, None])
        theirs = held_cv.bounds(action, 0.0, [fast, None, None, None])
        assert np.array_equal(np.stack(ours), np.stack(theirs))
