"""Cars spawn anywhere on their route's approach, over as many short edges as it has (issue 46):
SUMO departs each where the Python model has it, internal lanes of upstream junctions included,
and only an approach too short for any car is refused."""

import numpy as np
import pytest
from own_networks import short_edge_crossing

from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.scenario.own_network import prepare_own_network
from rlmpc_sumo.scenario.spec import resolve_spec
from rlmpc_sumo.sim.cosim import EGO_ID, CoSimulation, Outcome
from rlmpc_sumo.sim.sumo_session import depart_on
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.kinematics import EgoState


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    """The crossing of two three-edge approaches (35 m each, the traffic's first one bent)."""
    path = short_edge_crossing(tmp_path_factory.mktemp("multi"))
    prepare_own_network(resolve_spec(str(path)), path.parent / "multi")
    return str(path)


def _route_position(sim, veh_id, path):
    """[m] SUMO's route position of a car: its lane's start on the route plus its lane position."""
    lane, pos = sim.session.lane_position(veh_id)
    return path.lane_starts_m[path.lane_ids.index(lane)] + pos


def _spots(path):
    """Route positions on the 2nd and 3rd edges, on both upstream internal lanes and at a
    lane's very start."""
    s = path.lane_starts_m
    return [s[2] + 12.3, s[4] + 0.7, s[1] + 0.04, s[3] + 0.05, s[2], s[1] + 0.6 * (s[2] - s[1])]


def test_cars_depart_on_later_edges_where_python_has_them(multi):
    _, geo = load_scenario(multi)
    (c,) = geo.crossings
    ego_spots, car_spots = _spots(geo.ego_path), _spots(c.path)
    lanes = {geo.ego_path.lane_ids[geo.ego_path.lane_at(s)] for s in ego_spots}
    lanes |= {c.path.lane_ids[c.path.lane_at(s)] for s in car_spots}
    assert {":s1_0_0", ":s2_0_0", ":w1_0_0", ":w2_0_0", "s1_0", "s2_0", "w1_0", "w2_0"} <= lanes
    assert c.path.lane_starts_m[2] - c.path.lane_starts_m[1] > 0.5  # the bend's internal lane
    sim = CoSimulation(geo)
    try:
        for ego_s, car_s in zip(ego_spots, car_spots, strict=True):
            car = BackgroundCar(
                "car0", c, Intention.TAKE_WAY, car_s, 6.0, 6.0, c.p_cross_own_m - car_s
            )
            sim.reset(np.random.default_rng(0), ego_state=EgoState(ego_s, 5.0, 0.0), cars=[car])
            worst = 0.0
            for step in range(40):
                for veh, path, s in ((EGO_ID, geo.ego_path, sim.ego.state.position_m),
                                     ("car0", c.path, car.position_m)):  # fmt: skip
                    worst = max(worst, abs(_route_position(sim, veh, path) - s))
                    xy = np.asarray(sim.session.pose(veh)[:2])
                    worst = max(worst, float(np.hypot(*(path.xy(s) - xy))))
                if step == 0:  # the insertion step moved nothing
                    assert (sim.ego.state.position_m, car.position_m) == (ego_s, car_s)
                assert sim.step(0.0) is Outcome.RUNNING  # the mirror check held
            assert worst < 1e-6, (ego_s, car_s, worst)
    finally:
        sim.close()


def test_sm_ego_episodes_with_cars_on_later_edges_mirror_exactly(multi):
    env = IntersectionEnv(EnvConfig(scenario=multi, controller="sm"))
    try:
        geo, departures, outcomes = env.scenarios[0][1], [], []
        rng = np.random.default_rng(1)
        for episode in range(4):
            env.reset(seed=episode)
            ego = depart_on(geo.ego_path, env.sim.ego.state.position_m)
            departures += [ego.edge_index] + [
                depart_on(car.crossing.path, car.position_m).edge_index for car in env.sim.cars
            ]
            done, worst = False, 0.0
            while not done:  # the cosim's mirror check (1e-6 m) raises on any ego mismatch
                _, _, terminated, truncated, _ = env.step(int(rng.integers(6)))
                done = terminated or truncated
                present = env.sim.session.vehicle_ids()
                for car in env.sim.cars:  # and the cars are where the model has them
                    if car.in_network and car.veh_id in present:
                        sumo_s = _route_position(env.sim, car.veh_id, car.crossing.path)
                        worst = max(worst, abs(sumo_s - car.position_m))
            outcomes.append(env.sim.outcome)
            assert worst < 1e-6
        assert set(departures) == {1, 2} and len(departures) >= 8  # 2nd and 3rd edges only
        assert Outcome.RUNNING not in outcomes
    finally:
        env.close()


def test_a_route_with_a_short_first_edge_is_accepted(tmp_path):
    """Its first edge (10 m) was refused: "cars spawn 10-55 m before the junction ..., on the
    route's first edge"; a car now spawns 50 m before the junction on its second edge."""
    path = short_edge_crossing(tmp_path, traffic_m=(10, 35, 35), bend_m=0.0)
    geo = prepare_own_network(resolve_spec(str(path)), tmp_path / "multi")
    (c,) = geo.crossings
    start = c.p_cross_own_m - c.delta_own_m
    assert c.path.lane_starts_m[1] == pytest.approx(10.0) and start == pytest.approx(76.2)
    d = c.p_cross_own_m - start + 50
    car = BackgroundCar("car0", c, Intention.TAKE_WAY, start - 50, 8.0, 8.0, d)
    assert depart_on(c.path, car.position_m).lane_id == "w1_0"
    sim = CoSimulation(geo)
    try:
        sim.reset(np.random.default_rng(0), ego_state=EgoState(30.0, 8.0, 0.0), cars=[car])
        assert _route_position(sim, "car0", c.path) == pytest.approx(start - 50, abs=1e-6)
    finally:
        sim.close()


def test_an_approach_too_short_for_a_car_is_refused_naming_its_lengths(tmp_path):
    path = short_edge_crossing(tmp_path, traffic_m=(12,), bend_m=0.0)
    with pytest.raises(ScenarioError) as err:
        prepare_own_network(resolve_spec(str(path)), tmp_path / "multi")
    assert str(err.value).startswith(
        "traffic route 0 ['w0', 'e_out']: its approach to the junction where it meets the ego "
        "is 8.0 m (w0 8.0 m); a car spawns at least 10 m before the junction with its whole "
        "4 m on the route, which needs 14 m: start the route further upstream"
    )


def test_the_single_crossing_episodes_are_unchanged():
    """The generated scenarios depart as before, on the first edge: these numbers are the
    code's before issue 46."""
    _, geo = load_scenario("single")
    sim = CoSimulation(geo)
    try:
        out = []
        for seed in (3, 4):
            sim.reset(np.random.default_rng(seed))
            # the mirror check compares distances driven only: the depart spots are checked here
            for veh, s, edge in [(EGO_ID, sim.ego.state.position_m, geo.ego_route_edges[0])] + [
                (c.veh_id, c.position_m, c.crossing.route_edges[0]) for c in sim.cars
            ]:
                lane, pos = sim.session.lane_position(veh)
                assert lane == f"{edge}_0" and abs(pos - s) < 1e-6
            total = 0.0
            while sim.step(0.0) is Outcome.RUNNING:
                total += sim.ego.state.position_m + sum(c.position_m for c in sim.cars)
            out.append(
                (sim.outcome, sim.step_count, len(sim.cars), sim.ego.state.position_m, total)
            )
    finally:
        sim.close()
    assert out == [
        (Outcome.SUCCESS, 131, 1, 129.9787541944141, 29320.42553914507),
        (Outcome.SUCCESS, 67, 4, 130.80220111176376, 28630.428694546754),
    ]
