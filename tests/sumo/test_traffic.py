"""Background intentions in the co-simulation, with numbers: give way stops, cautious slows but
never stops, take way never yields; the SM law's stop and follow behaviour."""

import numpy as np
import pytest

from rlmpc_sumo.sim.cosim import Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention, TrafficConfig, spawn_traffic
from rlmpc_sumo.vehicle.kinematics import EgoState
from rlmpc_sumo.vehicle.sliding_mode import SlidingModeConfig, follow_target, sm_command


def run_with_waiting_ego(sim, intention, speed=12.0, dist=50.0, seconds=12.0):
    """Ego stands 30 m before the crossing (never passes); returns the car's speed trace."""
    c = sim.geometry.crossings[0]
    car = BackgroundCar("car0", c, intention, c.p_cross_own_m - dist, speed, speed, dist)
    sim.reset(np.random.default_rng(0), EgoState(c.p_cross_ego_m - 30.0, 0.0, 0.0), [car])
    speeds, positions = [], []
    while sim.time_s < seconds and sim.step(0.0) is Outcome.RUNNING:
        speeds.append(car.speed_mps)
        positions.append(car.position_m)
    return car, np.array(speeds), np.array(positions)


def test_give_way_stops_before_the_intersection_while_ego_waits(make_sim):
    sim = make_sim("single")
    car, speeds, positions = run_with_waiting_ego(sim, Intention.GIVE_WAY)
    assert speeds[-1] == 0.0 and speeds[-60:].max() == 0.0  # at rest for the last 2 s
    assert positions.max() < car.stop_line_m  # never entered the intersection
    assert car.stop_line_m - positions[-1] < 2.0  # ... but stopped close to it
    assert car.entered_s is None


def test_give_way_drives_on_after_the_ego_has_passed(make_sim):
    sim = make_sim("single")
    c = sim.geometry.crossings[0]
    car = BackgroundCar("car0", c, Intention.GIVE_WAY, c.p_cross_own_m - 40, 12.0, 12.0, 40)
    sim.reset(np.random.default_rng(0), EgoState(c.p_cross_ego_m - 60.0, 8.0, 0.0), [car])
    speed_when_passed = None
    while sim.step(0.0) is Outcome.RUNNING:
        if speed_when_passed is None and sim.ego_passed(0):
            speed_when_passed = car.speed_mps
    assert sim.outcome is Outcome.SUCCESS
    assert speed_when_passed is not None and speed_when_passed < 3.0  # it was yielding
    assert car.speed_mps > speed_when_passed + 3.0  # and drove on once the ego had passed
    assert car.entered_s is None or car.entered_s > sim.track.left_s[0]


def test_cautious_slows_but_never_stops_and_crosses(make_sim):
    sim = make_sim("single")
    cfg = TrafficConfig()
    car, speeds, _ = run_with_waiting_ego(sim, Intention.CAUTIOUS, seconds=20.0)
    slow = max(cfg.cautious_min_speed_mps, cfg.cautious_speed_fraction * 12.0)
    assert speeds.min() > 0.9 * slow
    assert speeds.min() < 0.5 * 12.0  # it did slow down
    assert car.entered_s is not None  # and crossed although the ego never passed


def test_take_way_never_yields(make_sim):
    sim = make_sim("single")
    car, speeds, _ = run_with_waiting_ego(sim, Intention.TAKE_WAY, seconds=6.0)
    assert np.abs(speeds - 12.0).max() < 1e-9
    assert car.entered_s is not None and car.left_s is not None


def test_spawn_ranges_and_safe_gaps(make_sim):
    sim = make_sim("double_d8")
    cfg = TrafficConfig()
    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(300):
        cars = spawn_traffic(rng, sim.geometry.crossings, cfg)
        assert 1 <= len(cars) <= 4
        for car in cars:
            seen.add(car.intention)
            assert 10.0 <= car.speed_mps <= 30.0 and 10.0 <= car.spawn_distance_m <= 55.0
        for a in cars:
            for b in cars:
                if a is not b and a.crossing.index == b.crossing.index:
                    assert abs(a.position_m - b.position_m) >= 4.0 + cfg.spawn_extra_gap_m
    assert seen == set(Intention)


def test_sm_follow_keeps_its_distance():
    cfg = SlidingModeConfig()
    lead_p, lead_v, p, v = 30.0, 10.0, 0.0, 20.0
    gaps = []
    for _ in range(900):
        target = follow_target(cfg, lead_p - 4.0, v)
        a = sm_command(cfg, p, v, 25.0, target, lead_v)
        v = max(0.0, v + a * 0.033)
        p += v * 0.033
        lead_p += lead_v * 0.033
        gaps.append(lead_p - 4.0 - p)
    assert min(gaps) > cfg.follow_gap_m  # never closer than the standstill gap
    assert gaps[-1] == pytest.approx(cfg.follow_gap_m + cfg.follow_time_gap_s * 10.0, abs=0.1)
    assert v == pytest.approx(10.0, abs=0.01)


def _stop_run(cfg: SlidingModeConfig, p: float, v: float, target: float, v_set: float = 30.0):
    """Integrate the SM stop law (as the SM ego does: accel reached in one step)."""
    ps = []
    for _ in range(900):
        a = sm_command(cfg, p, v, v_set, target, 0.0)
        v = max(0.0, v + a * 0.033)
        p += v * 0.033
        ps.append(p)
    return np.array(ps), v


def test_sm_stop_overshoots_from_speed_without_the_envelope_and_stops_with_it():
    # 80 m and 22 m/s before the target: 48 m of braking at 5 m/s^2 would do
    plain = SlidingModeConfig()
    ps, _ = _stop_run(plain, 0.0, 22.0, 80.0)
    assert ps.max() > 80.0 + 5.0  # the linear surface cannot be tracked above 10 m/s
    env = SlidingModeConfig(brake_envelope_mps2=2.5)
    ps, v = _stop_run(env, 0.0, 22.0, 80.0)
    assert ps.max() <= 80.0 + 0.05 and v == 0.0  # stops at the target
    assert 80.0 - ps[-1] < 1.0
    # below the envelope nothing changes: a slow car far from the target
    for p, v in ((0.0, 5.0), (60.0, 8.0)):
        assert sm_command(env, p, v, 30.0, 80.0, 0.0) == sm_command(plain, p, v, 30.0, 80.0, 0.0)
