"""SUMO's own drivers as background traffic (traffic.model = "sumo"): they yield to the ego on
the priority road where a scripted take-way car does not, their episodes depend on their own
seed only (byte-identical CSVs), flows and a user's route file bring cars that take free
observation slots, and their trips are recorded like scripted cars'."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.env.observation import car_slots
from rlmpc_sumo.rollout.simulate import SimulateConfig, simulate
from rlmpc_sumo.sim.cosim import Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention, TrafficConfig
from rlmpc_sumo.vehicle.kinematics import EgoState

SUMO = TrafficConfig(model="sumo")


def _car(sim, dist_m: float, speed_mps: float, veh_id: str = "car0") -> BackgroundCar:
    c = sim.geometry.crossings[0]
    return BackgroundCar(
        veh_id, c, Intention.TAKE_WAY, c.p_cross_own_m - dist_m, speed_mps, speed_mps, dist_m
    )


def _drive(sim, ego_dist_m: float, ego_speed_mps: float, car_dist_m: float, speed_mps: float):
    """The ego at constant speed across the single crossing, one car arriving with it."""
    first = sim.geometry.crossings[0]
    ego = EgoState(first.p_cross_ego_m - ego_dist_m, ego_speed_mps, 0.0)
    sim.reset(np.random.default_rng(0), ego_state=ego, cars=[_car(sim, car_dist_m, speed_mps)])
    slowest = speed_mps
    while sim.step(0.0) is Outcome.RUNNING:
        slowest = min(slowest, sim.cars[0].speed_mps)
    return sim.outcome, slowest


def test_a_sumo_driver_yields_to_the_ego_where_a_take_way_car_hits_it(make_sim):
    # both reach the crossing point after 2 s; the car could stop (12 m/s, 24 m, decel 4.5)
    scripted, _ = _drive(make_sim("single"), 30.0, 15.0, 24.0, 12.0)
    assert scripted is Outcome.COLLISION
    outcome, slowest = _drive(make_sim("single", traffic_cfg=SUMO), 30.0, 15.0, 24.0, 12.0)
    assert outcome is Outcome.SUCCESS
    assert slowest < 6.0  # it braked for the ego (SUMO's junction model), then drove on


def test_a_sumo_driver_goes_on_from_its_drawn_speed_and_position(make_sim):
    sim = make_sim("single", traffic_cfg=SUMO)
    car = _car(sim, 60.0, 20.0)
    start = car.position_m
    sim.reset(np.random.default_rng(0), cars=[car])
    assert car.intention is None and car.label == "sumo"
    assert car.position_m == pytest.approx(start) and car.speed_mps == pytest.approx(20.0)
    sim.step(0.0)
    # SUMO's own model from there: it moved about one step at about its speed
    assert car.position_m - start == pytest.approx(20.0 * sim.dt_s, abs=0.05)


def _positions(sim, seed: int) -> list[float]:
    sim.reset(np.random.default_rng(seed))
    out = []
    while sim.step(0.0) is Outcome.RUNNING:
        out += [c.position_m for c in sim.cars if c.in_network]
    return out


def test_an_episode_of_sumo_drivers_depends_on_its_own_seed_only(make_sim):
    # sigma 0.9: SUMO's random dawdling matters; each reset reloads with the episode's seed
    cfg = replace(SUMO, driver={"sigma": 0.9})
    a = _positions(make_sim("single", traffic_cfg=cfg), 5)
    other = make_sim("single", traffic_cfg=cfg)
    _positions(other, 11)  # another episode first
    assert _positions(other, 5) == a
    assert _positions(other, 6) != a


def test_same_seed_gives_byte_identical_csvs_with_sumo_drivers(tmp_path):
    def run(name: str, seed: int = 1):
        cfg = SimulateConfig(scenario="double_d8", episodes=12, seed=seed, traffic=SUMO)
        simulate(cfg, tmp_path / name, show_progress=False)
        return tmp_path / name

    a, b, c = run("a"), run("b"), run("c", seed=2)
    for name in ("episodes.csv", "trips.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
        assert (a / name).read_bytes() != (c / name).read_bytes()
    trips = pd.read_csv(a / "trips.csv")
    bg = trips[trips.role == "background"]
    assert set(bg["intention"]) == {"sumo"}
    assert set(pd.read_csv(a / "episodes.csv")["intentions"].str.split(";").explode()) == {"sumo"}


def test_a_flow_brings_cars_that_take_the_slots_other_cars_left(make_sim):
    cfg = replace(SUMO, flow={"vehsPerHour": 3600})  # a car a second on the crossing road
    sim = make_sim("single", traffic_cfg=cfg)
    sim.reset(np.random.default_rng(3), ego_state=EgoState(10.0, 0.0, 0.0))  # the ego stands
    seen = set()
    for _ in range(int(12 / sim.dt_s)):
        if sim.step(0.0) is not Outcome.RUNNING:
            break
        slots = car_slots(sim)
        held = [c for c in slots if c is not None]
        assert len({c.veh_id for c in held}) == len(held)  # a car in one slot at most
        seen |= {c.veh_id for c in held}
    flow_cars = [c for c in sim.cars if c.veh_id.startswith("x0_route_flow")]
    assert len(flow_cars) >= 8  # about 12 departures in 12 s, SUMO's spacing permitting
    assert sum(v.startswith("x0_route_flow") for v in seen) >= 4  # they were observed
    assert any(not c.in_network for c in flow_cars)  # and left at their route's end


def test_a_route_file_departs_its_vehicles_and_on_a_spec_route_they_are_observed(
    make_sim, tmp_path
):
    demand = tmp_path / "demand.rou.xml"
    demand.write_text(
        '<routes>\n  <vehicle id="ego_follower" route="ego_route" depart="0" type="sumo_driver" '
        'departSpeed="5"/>\n  <vehicle id="mine" route="x0_route" depart="1" '
        'type="sumo_driver" departSpeed="10"/>\n</routes>\n'
    )  # sorted by departure, as SUMO needs
    sim = make_sim("single", traffic_cfg=replace(SUMO, routes_file=str(demand)))
    sim.reset(np.random.default_rng(0), ego_state=EgoState(30.0, 10.0, 0.0), cars=[])
    for _ in range(int(2 / sim.dt_s)):
        sim.step(0.0)
    mine = [c for c in sim.cars if c.veh_id == "mine"]
    assert len(mine) == 1 and mine[0].crossing.index == 0 and mine[0].speed_mps > 5.0
    assert sim.unobserved == {"ego_follower"}  # on the ego's route: SUMO's, not a slot's


def test_sumos_tripinfo_holds_every_car_of_trips_csv_flows_included(tmp_path):
    from rlmpc_sumo.sim.sumo_session import SumoConfig

    cfg = SimulateConfig(
        scenario="single", episodes=2, seed=1, sumo=SumoConfig(outputs=("tripinfo",)),
        traffic=replace(SUMO, flow={"vehsPerHour": 1800}),
    )  # fmt: skip
    simulate(cfg, tmp_path / "run", show_progress=False)
    trips = pd.read_csv(tmp_path / "run" / "trips.csv")
    for episode, rows in trips.groupby("episode"):
        xml = (tmp_path / "run" / "sumo" / f"episode_{episode:06d}.tripinfo.xml").read_text()
        assert xml.count("<tripinfo ") == rows["car_id"].nunique() > 2  # the ego, spawns, flow
        assert all(f'id="{car}"' in xml for car in rows["car_id"])


def test_a_scenario_switch_loads_the_flows_of_the_new_scenario(make_sim):
    # the double crossing's flows name x1_route, which the single crossing has not
    from rlmpc_sumo.scenario.catalog import load_scenario

    sim = make_sim("double_d8", traffic_cfg=replace(SUMO, flow={"vehsPerHour": 900}))
    rng = np.random.default_rng(0)
    sim.reset(rng)
    sim.step(0.0)
    sim.reset(rng, geometry=load_scenario("single")[1])
    for _ in range(60):
        sim.step(0.0)
    assert {c.crossing.index for c in sim.cars} == {0}
    assert any(c.veh_id == "x0_route_flow.0" for c in sim.cars)
