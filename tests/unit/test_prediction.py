"""The prediction layer on synthetic histories: constant velocity is the MPC's arithmetic bit for
bit; the belief finds the intention of a car driven by the simulator's own law; the conformal
padding covers at 1 - delta; the predictors read a CarHistory only (no intention in it)."""

import dataclasses

import numpy as np
import pytest

from rlmpc_sumo.control.constraints import CarPrediction, ConstraintBuilder, ConstraintConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction import PredictionConfig, make_predictor
from rlmpc_sumo.prediction.base import zone_times
from rlmpc_sumo.prediction.calibration import calibrate, covered, padded
from rlmpc_sumo.prediction.constant_velocity import ConstantVelocityPredictor
from rlmpc_sumo.prediction.fit_file import load_fit
from rlmpc_sumo.prediction.history import CarHistory, HistoryBuffer
from rlmpc_sumo.scenario.geometry import CrossingGeometry
from rlmpc_sumo.sim.traffic import (
    BackgroundCar,
    Intention,
    TrafficConfig,
    _intention_accel,
    advance,
)
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig

DT, N = 0.033, 100
ZONE = (1.5, 5.5)  # [m] the right-angle zone with the margin (ConstraintConfig's paddings)
JUNCTION_M = 1.6  # [m] the generated crossing's junction start before its point


def _history(d, v, a=None, passed=False, window=61) -> CarHistory:
    d, v = np.atleast_1d(d).astype(float), np.atleast_1d(v).astype(float)
    n = len(d)
    return CarHistory(
        DT, d, v, np.zeros(n) if a is None else np.asarray(a, float), np.full(n, passed),
        np.full(n, 50.0), np.full(n, 10.0), np.full(n, np.inf), np.zeros(n), float(v.max()),
        JUNCTION_M, *ZONE,
    )  # fmt: skip


def test_constant_velocity_is_the_constraint_builders_prediction_bit_for_bit():
    builder = ConstraintBuilder(ConstraintConfig(), N, DT)
    rng = np.random.default_rng(0)
    predictor = ConstantVelocityPredictor()
    for d, v in zip(rng.uniform(-6, 90, 200), rng.uniform(0, 30, 200), strict=True):
        mode = predictor.predict(_history(d, v), N, DT).modes[0]
        expected = builder.predicted_dist(CarPrediction(50.0, d, v))
        assert mode.dist_m.tobytes() == expected.tobytes()
        assert mode.probability == 1.0
        occupancy = builder.occupancy(CarPrediction(50.0, d, v))
        assert np.array_equal(mode.occupancy(np.arange(N + 1) * DT), occupancy)


def test_zone_times_are_the_first_step_in_and_the_first_step_out():
    d = 10.0 - 2.0 * np.arange(20)  # 2 m per step: in the zone at d = 0 (k = 5) .. -4 (k = 7)
    entry, exit_ = zone_times(d, 0.1, *ZONE)
    assert (entry, exit_) == pytest.approx((0.5, 0.8))
    assert zone_times(np.full(10, 30.0), 0.1, *ZONE) == (np.inf, np.inf)


def _simulated_track(intention: Intention, steps: int, ego_passes_at=None, stop_at_m=-np.inf):
    """A car driven by the simulator's own law (sim/traffic.py) towards a generated crossing,
    for `steps` steps or until it is `stop_at_m` before its crossing point."""
    cross = CrossingGeometry(0, 100.0, 100.0, JUNCTION_M, JUNCTION_M, 200.0, ("e",), 3.2)
    cfg = TrafficConfig(sm=SlidingModeConfig(brake_envelope_mps2=2.5))
    car = BackgroundCar("c", cross, intention, 100.0 - 60.0, 12.0, 12.0, 60.0)
    buf = HistoryBuffer(61, DT, JUNCTION_M, ZONE)
    for k in range(steps):
        passed = ego_passes_at is not None and k >= ego_passes_at
        buf.push(car.dist_to_cross_m, car.speed_mps, car.accel_mps2, passed, 30.0, 10.0)
        if car.dist_to_cross_m <= stop_at_m:
            break
        advance(car, _intention_accel(car, passed, cfg), DT)
    return buf.history()


@pytest.mark.parametrize("intention", list(Intention))
def test_the_belief_finds_the_intention_of_a_car_near_its_junction(intention):
    """60 m out at 12 m/s every intention drives alike (the belief is the prior); 4 m before
    its crossing point (or stopped: after 10 s) the true one is clearly the most likely."""
    predictor = make_predictor(PredictionConfig(model="intention"))
    far = predictor.predict(_simulated_track(intention, 30), N, DT).probabilities()
    near = _simulated_track(intention, 300, stop_at_m=JUNCTION_M + 4.0)
    belief = predictor.predict(near, N, DT).probabilities()
    assert max(far.values()) < 0.5
    assert belief[intention.value] > 0.8, belief


def test_a_give_way_car_standing_past_its_stop_point_is_read_and_predicted_as_waiting():
    """A give-way car that braked late stands 0.35 m before its junction (protocol v3's starts),
    1.2 m past the fitted stop point: past the law's late point, where a moving one would drive
    on. Standing for 2 s it is a
    give-way car (not cautious: a cautious one creeps on) and waits until the ego passes; read
    as cautious it would be predicted into the crossing, and the ego would wait for a car that
    waits for it (the deadlocks of results/prediction_rescore before this rule)."""
    predictor = make_predictor(PredictionConfig(model="intention"))
    buf = HistoryBuffer(61, DT, JUNCTION_M, ZONE)
    d = JUNCTION_M + 0.35  # as in protocol v3's test episode 195 (single crossing)
    buf.push(d + 20.0, 12.0, -4.0, False, 30.0, 0.0)  # how fast it came (its wished speed)
    for _ in range(61):
        buf.push(d, 0.0, 0.0, False, 30.0, 0.0)
    prediction = predictor.predict(buf.history(), N, DT, ego_pass_s=np.inf)
    belief = prediction.probabilities()
    assert belief["give_way"] > 0.8, belief
    give_way = prediction.most_likely
    assert give_way.name == "give_way" and give_way.entry_s == np.inf
    assert np.all(give_way.dist_m == d)  # it stays where it stands


def test_a_waiting_give_way_car_is_predicted_to_wait_and_to_go_once_the_ego_passed():
    predictor = make_predictor(PredictionConfig(model="intention"))
    history = _simulated_track(Intention.GIVE_WAY, 300)
    assert history.speed_mps[-1] < 0.5
    waiting = predictor.predict(history, N, DT, ego_pass_s=np.inf).most_likely
    assert waiting.name == "give_way" and waiting.entry_s == np.inf
    going = predictor.predict(history, N, DT, ego_pass_s=0.5)
    give_way = dict(zip([m.name for m in going.modes], going.modes, strict=True))["give_way"]
    assert 0.5 < give_way.entry_s < 3.0


def test_conformal_padding_covers_new_samples_at_one_minus_delta():
    """Truth = prediction + noise growing with the look-ahead: calibrate on 20,000 samples,
    cover at 1 - delta on 50,000 new ones (+- 0.01: five standard errors)."""
    rng = np.random.default_rng(1)
    horizon = 3.3

    def draw(n):
        entry = rng.uniform(0.0, 3.0, n)
        exit_ = entry + rng.uniform(0.2, 1.0, n)
        noise = (0.1 + 0.3 * entry) * rng.standard_normal((2, n))
        return entry, exit_, np.maximum(entry + noise[0], 0.0), exit_ + noise[1]

    cal = calibrate({"m": draw(20_000)}, horizon)
    entry, exit_, t_entry, t_exit = draw(50_000)
    keep = np.minimum(t_entry, horizon) < np.minimum(t_exit, horizon)
    for delta in (0.05, 0.2):
        q = cal.modes["m"].padding(delta)
        lo, hi = padded(entry, exit_, q, horizon, cal.scale_offset_s)
        rate = covered(lo, hi, t_entry, t_exit, horizon)[keep].mean()
        assert abs(rate - (1 - delta)) <= 0.01, (delta, rate)


def test_the_predictors_read_a_car_history_and_nothing_hidden():
    hidden = {"intention", "set_speed_mps", "sm", "spawn_distance_m", "veh_id"}
    assert not hidden & {f.name for f in dataclasses.fields(CarHistory)}
    predictor = make_predictor(PredictionConfig(model="intention"))
    cross = CrossingGeometry(0, 100.0, 100.0, JUNCTION_M, JUNCTION_M, 200.0, ("e",), 3.2)
    car = BackgroundCar("c", cross, Intention.GIVE_WAY, 40.0, 12.0, 12.0, 60.0)
    with pytest.raises(ConfigError, match="CarHistory"):
        predictor.predict(car, N, DT)


def test_bound_modes_are_those_above_the_threshold_and_the_most_likely():
    predictor = make_predictor(PredictionConfig(model="intention"))
    prediction = predictor.predict(_simulated_track(Intention.TAKE_WAY, 240), N, DT)
    names = {m.name for m in prediction.bound_modes(0.999)}
    assert names == {prediction.most_likely.name}
    assert len(prediction.bound_modes(0.0)) == 3


def test_constant_velocity_reads_no_fit_and_a_bad_fit_file_is_one_message(tmp_path):
    make_predictor(PredictionConfig(fit_file=str(tmp_path / "none.json")))  # no file read
    with pytest.raises(ConfigError, match="not found"):
        make_predictor(PredictionConfig(model="intention", fit_file=str(tmp_path / "none.json")))
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ConfigError, match="not a prediction fit"):
        load_fit(tmp_path / "bad.json")


@pytest.mark.parametrize(
    "field, value, match",
    [("model", "kalman", "unknown prediction model"), ("delta", 1.5, "delta"),
     ("mode_threshold", -0.1, "mode_threshold"), ("history_s", 0.0, "history_s")],
)  # fmt: skip
def test_prediction_config_rejects_bad_values(field, value, match):
    with pytest.raises(ConfigError, match=match):
        PredictionConfig(**{field: value})


def test_history_buffer_keeps_the_window_and_the_running_maximum():
    buf = HistoryBuffer(3, DT, JUNCTION_M, ZONE)
    for k, v in enumerate([5.0, 9.0, 4.0, 3.0, 2.0]):
        buf.push(50.0 - k, v, 0.0, False, 20.0, 8.0)
    h = buf.history()
    assert list(h.speed_mps) == [4.0, 3.0, 2.0] and h.max_speed_mps == 9.0
    assert h.lead_gap_m[0] == np.inf


def test_predict_many_is_predict_car_by_car_and_a_car_stops_behind_a_standing_one():
    predictor = make_predictor(PredictionConfig(model="intention"))
    free = _simulated_track(Intention.TAKE_WAY, 60)  # 37 m before its crossing at 12 m/s
    n = len(free)
    blocked = dataclasses.replace(free, lead_gap_m=np.full(n, 20.0), lead_speed_mps=np.zeros(n))
    histories = [free, blocked, _simulated_track(Intention.GIVE_WAY, 150)]
    passes = [None, np.inf, 1.0]  # the car ahead of `blocked` stands: the ego never passes
    many = predictor.predict_many(histories, N, DT, passes)
    for h, t, together in zip(histories, passes, many, strict=True):
        alone = predictor.predict(h, N, DT, t)
        for a, b in zip(alone.modes, together.modes, strict=True):
            assert a.dist_m.tobytes() == b.dist_m.tobytes() and a.probability == b.probability
    take_way = {m.name: m for m in many[0].modes}["take_way"]
    assert take_way.entry_s < N * DT  # in its zone within 3.3 s
    behind = {m.name: m for m in many[1].modes}["take_way"]
    leader_m = free.dist_m[-1] - 20.0 - 4.0  # the standing car's front
    assert behind.entry_s == np.inf and behind.dist_m[-1] > leader_m + 4.0


def test_the_rollout_steps_the_belief_law_bit_for_bit():
    """The rollout's precomputed law (_Law) is `mode_accel`, the belief's likelihood law."""
    from rlmpc_sumo.prediction.intention import mode_accel, rollout

    motion = load_fit().motion
    rng = np.random.default_rng(3)
    n = 300
    mode = np.tile(np.arange(3), n // 3)
    d, v = rng.uniform(-3, 60, n), rng.uniform(0, 20, n)
    v_wish, js = v + rng.uniform(0, 5, n), np.full(n, JUNCTION_M)
    pass_s = rng.choice([0.0, 0.5, np.inf], n)
    got = rollout(motion, mode, d, v, v_wish, js, pass_s, (np.inf, 0.0), 40, DT)
    for k in range(1, 41):
        passed = (k - 1) * DT >= pass_s
        a = mode_accel(motion, mode, d, v, v_wish, js, passed, None)
        v = np.maximum(v + a * DT, 0.0)
        d = d - v * DT
        assert got[:, k].tobytes() == d.tobytes(), k
