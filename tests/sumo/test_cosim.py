"""SUMO session and co-simulation: the ego mirror, insertion checks, collisions, outcomes."""

import math

import numpy as np
import pytest

from rlmpc_sumo.errors import SimulationError
from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.sim.cosim import EGO_ID, CoSimulation, EpisodeConfig, Outcome
from rlmpc_sumo.sim.sumo_session import SumoConfig, SumoSession
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.kinematics import EgoState


def car_at(sim, dist_m, speed, intention=Intention.TAKE_WAY, crossing=0, veh_id="car0"):
    c = sim.geometry.crossings[crossing]
    return BackgroundCar(veh_id, c, intention, c.p_cross_own_m - dist_m, speed, speed, dist_m)


def ego_at(sim, dist_m, speed, accel=0.0):
    return EgoState(sim.geometry.crossings[0].p_cross_ego_m - dist_m, speed, accel)


def test_a_second_live_session_runs_over_traci_and_says_so(make_sim):
    sim = make_sim("single")
    assert not sim.session.started  # SUMO starts at the first reset, not at construction
    sim.reset(np.random.default_rng(0))
    assert not sim.session.over_traci  # the first session holds libsumo
    second = SumoSession(sim.geometry)
    SumoSession._warned = False
    with pytest.warns(RuntimeWarning, match="over TraCI"):
        second.start()
    assert second.over_traci
    second.add_car("other", "ego_route", 10.0, 5.0)  # the second simulation runs a car
    second.step()
    second.step()
    assert second.vehicle_ids() == ("other",)
    second.close()
    # the first session still holds libsumo (a third would run over TraCI too) and drives
    # its own episode: the ego model's positions, no car of the second simulation
    assert SumoSession._live is sim.session and not sim.session.over_traci
    start = ego_at(sim, 50.0, 10.0)
    sim.reset(np.random.default_rng(1), start, [])
    for k in range(1, 31):
        assert sim.step(0.0) is Outcome.RUNNING and sim.step_count == k
    assert sim.session.vehicle_ids() == (EGO_ID,)
    assert sim.ego.state.position_m == pytest.approx(start.position_m + 30 * 10.0 * 0.033)
    driven = sim.session.distance_driven(EGO_ID)
    assert driven == pytest.approx(30 * 10.0 * 0.033, abs=1e-6)


def test_overlapping_spawn_is_an_error_not_a_pending_car(make_sim):
    sim = make_sim("single")
    cars = [car_at(sim, 40.0, 10.0), car_at(sim, 41.0, 10.0, veh_id="car1")]
    with pytest.raises(SimulationError, match=r"did not insert car\(s\) \['car1'\]"):
        sim.reset(np.random.default_rng(0), ego_at(sim, 50.0, 10.0), cars)


@pytest.mark.parametrize("name", ["single", "double_d4"])
def test_sumo_position_equals_ego_model_over_a_whole_episode(make_sim, name):
    sim = make_sim(name, episode_cfg=EpisodeConfig(mirror_tolerance_m=1e-6))
    rng = np.random.default_rng(3)
    sim.reset(rng, ego_at(sim, 50.0, 12.0), [])
    worst, steps = 0.0, 0
    while sim.outcome is Outcome.RUNNING:
        jerk = float(rng.uniform(-10, 10)) if sim.ego.state.speed_mps > 3 else 5.0
        sim.step(jerk)
        steps += 1
        if sim.outcome is Outcome.RUNNING:
            sumo_p = sim._ego_depart_m + sim.session.distance_driven(EGO_ID)
            worst = max(worst, abs(sumo_p - sim.ego.state.position_m))
    assert sim.outcome is Outcome.SUCCESS and steps > 100
    assert worst < 1e-6


def first_detection_steps(sim, extra_steps=5):
    """First step at which SUMO / Python report a collision; looks `extra_steps` beyond the
    first report so that a detector that is one step late is seen, not hidden."""
    sumo_step = python_step = None
    left = extra_steps
    while left > 0:
        outcome = sim.step(0.0)
        if sumo_step is None and sim.collision_sumo:
            sumo_step = sim.step_count
        if python_step is None and sim.collision_python:
            python_step = sim.step_count
        if outcome is Outcome.COLLISION:
            left -= 1
            sim.outcome = Outcome.RUNNING  # keep driving to watch the other detector
        elif outcome is not Outcome.RUNNING:
            break
    return sumo_step, python_step


def forced(sim, crossing, speed, car_ahead_m):
    """Ego and car at `speed`, both fronts 20 m before crossing `crossing`'s point, the car
    `car_ahead_m` further along its road: 0 makes the two front corners meet first, more than
    the car's width/2 + 0.4 m drives the ego's front into the car's side."""
    ego = EgoState(sim.geometry.crossings[crossing].p_cross_ego_m - 20.0, speed, 0.0)
    car = car_at(sim, 20.0 - car_ahead_m, speed, crossing=crossing)
    sim.reset(np.random.default_rng(0), ego, [car])


def steps_until_within(sim, d_m, speed):
    """Steps at `speed` until a front 20 m before the crossing point is less than d_m before it."""
    return math.floor((20.0 - d_m) / (speed * sim.dt_s)) + 1


@pytest.mark.parametrize("name, crossing, speed", [("single", 0, 10.0), ("double_d8", 1, 15.0)])
def test_a_front_into_the_side_is_detected_by_both_in_the_same_step(
    make_sim, name, crossing, speed
):
    sim = make_sim(name)
    forced(sim, crossing, speed, car_ahead_m=2.0)  # the car's front is 2 m past the point
    sumo_step, python_step = first_detection_steps(sim)
    # the ego's front enters the car's lane (CAR_WIDTH_M / 2 = 1 m before the point)
    assert python_step == steps_until_within(sim, 1.0, speed)
    assert sumo_step == python_step
    assert sim.colliders == {"car0"}


@pytest.mark.parametrize(
    "name, crossing, speed, lag", [("single", 0, 10.0, 1), ("double_d8", 1, 8.0, 2)]
)
def test_front_corners_meeting_are_seen_by_sumo_once_past_its_cut_corners(
    make_sim, name, crossing, speed, lag
):
    """SUMO's junction collision polygon of the default (passenger) shape, which the committed
    networks use, cuts 0.1 L x 0.2 W = 0.4 m x 0.4 m off each corner (docs/design.md); the
    Python check uses the whole 4 x 2 m rectangle. Where the two front corners meet first,
    Python reports as the fronts enter the other lane (1 m before the point), SUMO once both
    are 0.4 m further in: on `single` at 10 m/s (0.33 m a step) exactly one step after Python,
    at 8 m/s (0.264 m a step) two. Python's check decides the outcome."""
    sim = make_sim(name)
    forced(sim, crossing, speed, car_ahead_m=0.0)
    sumo_step, python_step = first_detection_steps(sim)
    assert python_step == steps_until_within(sim, 1.0, speed)
    assert sumo_step == steps_until_within(sim, 1.0 - 0.4, speed)
    assert sumo_step - python_step == lag
    assert sim.colliders == {"car0"}


def test_near_miss_with_positive_gap_is_detected_by_neither(make_sim):
    sim = make_sim("single")
    # the car clears the ego lane (rear past +1 m) 0.25 s before the ego's front reaches -1 m
    speed = 10.0
    ego_d = 20.0
    car_d = ego_d - (2.0 + 4.0) - speed * 0.25  # car is ahead by its clearing distance + 2.5 m
    sim.reset(np.random.default_rng(0), ego_at(sim, ego_d, speed), [car_at(sim, car_d, speed)])
    assert first_detection_steps(sim) == (None, None)
    assert sim.outcome is Outcome.SUCCESS
    assert 0.0 < sim.track.min_gap_m < 3.0


def test_safety_margin_turns_a_near_miss_into_a_failure(make_sim):
    sim = make_sim("single", episode_cfg=EpisodeConfig(safety_margin_m=3.0))
    speed, ego_d = 10.0, 20.0
    car_d = ego_d - 6.0 - speed * 0.25
    sim.reset(np.random.default_rng(0), ego_at(sim, ego_d, speed), [car_at(sim, car_d, speed)])
    sumo_step, python_step = first_detection_steps(sim)
    assert python_step is not None and sumo_step is None


def test_sumo_misses_a_rear_corner_clip_that_python_catches(make_sim):
    """Pins a SUMO limitation (eclipse-sumo/sumo#3394): a car whose front has left the junction
    is only a partial occupant and takes no part in junction collision checks. The Python
    check is therefore the authority for outcomes; episodes.csv records both."""
    sim = make_sim("single")
    # ego crosses first; the car arrives as the ego's rear is still over its lane
    sim.reset(np.random.default_rng(0), ego_at(sim, 10.0, 10.0), [car_at(sim, 15.5, 10.0)])
    sumo_step, python_step = first_detection_steps(sim)
    assert python_step is not None and sumo_step is None


def test_timeout_after_25_s(make_sim):
    sim = make_sim("single")
    sim.reset(np.random.default_rng(0), ego_at(sim, 50.0, 0.0), [])
    while sim.step(0.0) is Outcome.RUNNING:
        pass
    assert sim.outcome is Outcome.TIMEOUT
    assert sim.time_s == pytest.approx(25.0, abs=0.033)


def test_ego_success_agrees_with_sumo_arrival(make_sim):
    sim = make_sim("double_d8")
    sim.reset(np.random.default_rng(0), ego_at(sim, 30.0, 20.0), [])
    while sim.step(0.0) is Outcome.RUNNING:
        assert EGO_ID in sim.session.vehicle_ids()
    assert sim.outcome is Outcome.SUCCESS
    assert EGO_ID not in sim.session.vehicle_ids()
    assert math.isclose(sim.track.left_s[1], (30.0 + 8.0 + 4.0 + 1.6) / 20.0, abs_tol=0.034)


def test_scenario_switch_inside_one_session(make_sim):
    sim = make_sim("double_d4")
    _, other = load_scenario("double_d40")
    sim.reset(np.random.default_rng(0), geometry=other)
    assert sim.geometry.name == "double_d40"
    sim.step(0.0)
    assert sim.session.vehicle_ids()


def test_cannot_step_a_finished_episode(make_sim):
    sim: CoSimulation = make_sim("single")
    sim.reset(np.random.default_rng(0), ego_at(sim, 50.0, 0.0), [])
    sim.outcome = Outcome.TIMEOUT
    with pytest.raises(SimulationError, match="already ended"):
        sim.step(0.0)


def test_ego_never_moves_backwards_within_a_step():
    """Regression: hard braking at low speed then a large jerk made the exact cubic dip
    backwards; the commanded speed went negative, which hands the car back to SUMO."""
    from rlmpc_sumo.vehicle.kinematics import EgoModel

    model = EgoModel(0.033, EgoState(98.1416, 0.019, -5.0))
    before = model.state.position_m
    after = model.step(10.0 / 0.033)  # a from -5 to +5 in one step: the cubic dips back
    assert after.position_m >= before and after.speed_mps >= 0.0


def test_mirror_holds_for_the_sm_ego_stop_and_go(make_sim):
    """The SM ego (accel reached in one step) brakes hard for the line, then takes way while
    still braking: the mirror check (1e-6 m) raises on any mismatch."""
    from rlmpc_sumo.control.ego_controllers import SMEgo, SMEgoConfig
    from rlmpc_sumo.env.intersection_env import control_input

    sim = make_sim("single", episode_cfg=EpisodeConfig(mirror_tolerance_m=1e-6))
    sim.reset(np.random.default_rng(0), ego_at(sim, 30.0, 10.0), [])
    ego, go = SMEgo(SMEgoConfig(), 30.0, sim.dt_s), False
    while sim.outcome is Outcome.RUNNING:
        state = sim.ego.state
        go = go or (state.speed_mps < 0.3 and state.accel_mps2 <= -4.0)  # still braking hard
        inp = control_input(sim, [None] * 4)
        sim.step(ego.control(inp, 0 if go else 1).jerk_mps3)  # give, then take way
    assert go and sim.outcome is Outcome.SUCCESS


def _traced_episode(make_sim, backend: str) -> list[tuple]:
    """An episode with traffic and a random jerk profile: (SUMO ego position, collisions)."""
    sim = make_sim("single", sumo_cfg=SumoConfig(backend=backend))
    rng = np.random.default_rng(5)
    sim.reset(rng)
    trace = []
    while sim.outcome is Outcome.RUNNING:
        jerk = float(rng.uniform(-10, 10)) if sim.ego.state.speed_mps > 3 else 5.0
        sim.step(jerk)
        trace.append(
            (
                sim.session.distance_driven(EGO_ID) if sim.outcome is Outcome.RUNNING else None,
                sim.collision_sumo,
                sim.outcome.value,
            )
        )
    sim.close()
    return trace


def test_the_traci_backend_simulates_the_same_episode_as_libsumo(make_sim):
    # the sumo-gui path (replay --gui) runs over TraCI: it must be the same simulation
    assert _traced_episode(make_sim, "traci") == _traced_episode(make_sim, "libsumo")


def test_sumo_gui_without_the_traci_backend_is_a_clear_error(make_sim):
    with pytest.raises(SimulationError, match="traci backend"):
        make_sim("single", sumo_cfg=SumoConfig(gui=True))
