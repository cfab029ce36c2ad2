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
    second.close()
    sim.reset(np.random.default_rng(1))  # the first session still works
    assert sim.step(0.0) in (Outcome.RUNNING, Outcome.COLLISION, Outcome.SUCCESS)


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


def test_forced_crossing_collision_is_detected_by_both_in_the_same_step(make_sim):
    sim = make_sim("single")
    sim.reset(np.random.default_rng(0), ego_at(sim, 20.0, 10.0), [car_at(sim, 20.0, 10.0)])
    sumo_step, python_step = first_detection_steps(sim)
    assert sumo_step is not None and python_step is not None
    assert abs(sumo_step - python_step) <= 1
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
