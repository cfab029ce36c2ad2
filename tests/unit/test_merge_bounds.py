"""Merge bounds (control/constraints.py, docs/design.md "Merges"): give way = before the zone
entry until the car reaches its merge zone, then behind its rear by the gap; take way = ahead of
its front by the gap from then on; follow j = behind j, ahead of the cars j goes before."""

import numpy as np
import pytest

from rlmpc_sumo.control.constraints import (
    FOLLOW_0,
    GIVE_WAY,
    TAKE_WAY,
    CarPrediction,
    ConstraintBuilder,
    ConstraintConfig,
)

P = 151.83  # [m] merge point on the ego route (tjunction_right)
ZONE = (4.43, 4.0, 5.05, 4.0)  # [m] ego enter, clear (L), car enter, clear (L)
DT, N = 0.1, 100


def merge_car(d, v):
    return CarPrediction(P, d, v, ZONE, "merge")


def builder(**kw):
    return ConstraintBuilder(ConstraintConfig(**kw), N, DT)


def test_give_way_waits_before_the_zone_then_follows_the_car_with_the_gap():
    b = builder()
    lower, upper = b.bounds(GIVE_WAY, 120.0, [merge_car(40.0, 10.0), None, None, None])
    t = np.arange(N + 1) * DT
    d = 40.0 - 10.0 * t
    reached = d <= 5.05 + 0.5  # the car's front at its zone entry (+ margin): t >= 3.445 s
    entry = P - 4.43 - 0.5
    behind = np.maximum(entry, P - d - 4.0 - (2.0 + 1.0 * 10.0))
    expected = np.where(reached, behind, entry)
    assert np.allclose(upper[1:], expected[1:])
    assert np.all(np.isneginf(lower))
    assert upper[34] == pytest.approx(entry) and upper[35] == pytest.approx(entry)
    assert upper[100] == pytest.approx(P + 60.0 - 4.0 - 12.0)  # 10 s on: 60 m past the point


def test_take_way_is_ahead_of_the_car_by_the_gap_from_when_it_would_reach_the_zone():
    b = builder()
    lower, upper = b.bounds(TAKE_WAY, 120.0, [merge_car(40.0, 10.0), None, None, None])
    t = np.arange(N + 1) * DT
    d = 40.0 - 10.0 * t
    expected = np.where(d <= 5.55, P - d + 4.0 + 12.0, -np.inf)
    assert np.array_equal(np.isneginf(lower[1:]), np.isneginf(expected[1:]))
    assert np.allclose(lower[35:], expected[35:])
    assert np.all(np.isposinf(upper))


def test_a_car_that_does_not_reach_the_zone_in_the_horizon_holds_nothing():
    b = builder()
    for car in (merge_car(40.0, 0.0), merge_car(150.0, 10.0)):  # waiting; far
        for action in (TAKE_WAY, GIVE_WAY, FOLLOW_0):
            lower, upper = b.bounds(action, 120.0, [car, None, None, None])
            assert np.all(np.isneginf(lower)) and np.all(np.isposinf(upper))


def test_a_car_the_ego_passed_holds_nothing_a_leading_car_is_followed_under_take_way():
    b = builder()
    passed = merge_car(20.0, 10.0)  # car front 131.8 in ego coordinates
    lower, upper = b.bounds(GIVE_WAY, P + 4.5, [passed, None, None, None])
    assert np.all(np.isneginf(lower)) and np.all(np.isposinf(upper))
    ahead = merge_car(-20.0, 10.0)  # already 20 m past the merge point, ego behind it
    lower, upper = b.bounds(TAKE_WAY, P - 5.0, [ahead, None, None, None])
    assert np.all(np.isneginf(lower))
    assert upper[1] == pytest.approx(P + 20.0 + 1.0 - 4.0 - 12.0)
    # the ego in the zone ahead of a car: kept ahead even under give way
    behind = merge_car(8.0, 10.0)  # car front 143.8, ego front 149
    lower, upper = b.bounds(GIVE_WAY, 149.0, [behind, None, None, None])
    assert np.all(np.isposinf(upper)) and lower[10] == pytest.approx(P + 2.0 + 16.0)


def test_follow_j_merges_behind_j_and_ahead_of_the_car_behind_it():
    b = builder()
    first, second = merge_car(20.0, 10.0), merge_car(60.0, 10.0)
    lower, upper = b.bounds(FOLLOW_0, 100.0, [first, second, None, None])
    t = np.arange(N + 1) * DT
    d1, d2 = 20.0 - 10.0 * t, 60.0 - 10.0 * t
    entry = P - 4.93
    assert np.allclose(upper[1:], np.where(d1 <= 5.55, np.maximum(entry, P - d1 - 16.0), entry)[1:])
    assert np.allclose(lower[60:], (P - d2 + 16.0)[60:])  # second reaches its zone at 5.445 s
    assert np.all(np.isneginf(lower[1:54]))


def test_creep_prediction_keeps_the_ego_behind_the_slowest_car():
    b = builder(creep_speed_mps=3.0)
    _, upper = b.bounds(GIVE_WAY, 120.0, [merge_car(10.0, 10.0), None, None, None])
    t = np.arange(N + 1) * DT
    v = np.maximum(3.0, 10.0 - 5.0 * t)
    tb = np.minimum(t, 1.4)
    d = 10.0 - (10.0 * tb - 2.5 * tb**2 + 3.0 * (t - tb))
    reached = 10.0 - 10.0 * t <= 5.55  # reaching is constant velocity (earliest)
    expected = np.where(reached, np.maximum(P - 4.93, P - d - 4.0 - (2.0 + v)), P - 4.93)
    assert np.allclose(upper[1:], expected[1:])
