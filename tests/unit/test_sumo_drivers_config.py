"""SUMO's drivers' configuration: clear errors for what SUMO would refuse, the files it
reads, the test sets, and the observation slots of cars that arrive during an episode."""

import xml.etree.ElementTree as ET
from types import SimpleNamespace

import pytest

from rlmpc_sumo.env.observation import car_slots
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.scenario.ood_sets import TEST_SETS, sets_for
from rlmpc_sumo.sim.sumo_drivers import (
    DEFAULT_DRIVER,
    DRIVER_VTYPE_ID,
    check_routes_file,
    driver_vtype_xml,
    flows_xml,
)
from rlmpc_sumo.sim.traffic import TrafficConfig


def test_an_unknown_driver_attribute_is_named_with_the_known_ones():
    with pytest.raises(
        ConfigError, match=r"'sigmaa' is not a SUMO vType attribute; known: .*sigma"
    ):
        TrafficConfig(model="sumo", driver={"sigmaa": 0.5})


def test_a_flow_needs_a_rate_and_known_attributes():
    with pytest.raises(ConfigError, match="a flow needs a rate"):
        TrafficConfig(model="sumo", flow={"departSpeed": "max"})
    with pytest.raises(ConfigError, match="'vph' is not a SUMO flow attribute"):
        TrafficConfig(model="sumo", flow={"vph": 600})


def test_sumo_options_without_the_sumo_model_and_an_unknown_model_are_refused():
    with pytest.raises(ConfigError, match='set traffic.model = "sumo" too'):
        TrafficConfig(flow={"vehsPerHour": 600})
    with pytest.raises(ConfigError, match="traffic.model must be one of intentions, sumo"):
        TrafficConfig(model="krauss")


def test_a_missing_or_foreign_route_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        check_routes_file(str(tmp_path / "no.rou.xml"))
    page = tmp_path / "page.rou.xml"
    page.write_text("<html><body>a saved web page</body></html>")
    with pytest.raises(ConfigError, match="is not a SUMO route file"):
        check_routes_file(str(page))
    unsorted = tmp_path / "unsorted.rou.xml"
    unsorted.write_text(
        '<routes>\n  <vehicle id="a" route="x0_route" depart="2"/>\n'
        '  <flow id="f" route="x0_route" begin="0" end="9" number="2"/>\n</routes>\n'
    )
    with pytest.raises(ConfigError, match="flow 'f' departs at 0 s, before 'a' above it"):
        check_routes_file(str(unsorted))
    sorted_file = tmp_path / "sorted.rou.xml"
    sorted_file.write_text(unsorted.read_text().replace('depart="2"', 'depart="0"'))
    assert check_routes_file(str(sorted_file)) == sorted_file.resolve()


def test_the_driver_type_is_sumos_passenger_car_with_our_size_and_the_users_changes():
    vtype = ET.fromstring(driver_vtype_xml({"sigma": 0.9, "impatience": 1.0})).find("vType")
    assert vtype.get("id") == DRIVER_VTYPE_ID
    assert float(vtype.get("sigma")) == 0.9 and float(vtype.get("impatience")) == 1.0
    assert float(vtype.get("decel")) == DEFAULT_DRIVER["decel"] == 4.5
    assert float(vtype.get("length")) == 4.0 and float(vtype.get("width")) == 2.0


def test_one_flow_per_traffic_route_and_none_without_a_rate():
    flows = ET.fromstring(flows_xml({"vehsPerHour": 600}, ["x0_route", "x1_route"], 26.0))
    rows = flows.findall("flow")
    assert [f.get("route") for f in rows] == ["x0_route", "x1_route"]
    assert {f.get("vehsPerHour") for f in rows} == {"600"} and rows[0].get("end") == "26.0"
    assert rows[0].get("type") == DRIVER_VTYPE_ID
    assert ET.fromstring(flows_xml({}, ["x0_route"], 26.0)).findall("flow") == []


def test_the_sumo_test_sets_change_the_traffic_model_only_and_stay_out_of_the_safety_study():
    assert TEST_SETS["sumo_drivers"].traffic == {"model": "sumo"}
    assert TEST_SETS["sumo_impatient"].traffic["driver"]["impatience"] == 1.0
    assert "sumo_drivers" in sets_for("single")
    assert not {"sumo_drivers", "sumo_impatient"} & set(sets_for("double", sumo_drivers=False))
    TrafficConfig(**TEST_SETS["sumo_impatient"].traffic)  # a valid config


def _car(veh_id: str, dist_m: float, in_network: bool = True):
    crossing = SimpleNamespace(own_clear_m=5.0)
    return SimpleNamespace(
        veh_id=veh_id, slot=None, in_network=in_network, dist_to_cross_m=dist_m, crossing=crossing
    )


def test_slots_keep_their_cars_and_a_freed_slot_goes_to_the_next_car_not_yet_past():
    cars = [_car(f"c{k}", 30.0) for k in range(4)]
    sim = SimpleNamespace(cars=cars)
    assert [c.veh_id for c in car_slots(sim)] == ["c0", "c1", "c2", "c3"]  # spawn order
    past, late = _car("past", -6.0), _car("late", 50.0)
    cars += [past, late]
    assert [c.veh_id for c in car_slots(sim)] == ["c0", "c1", "c2", "c3"]  # no free slot
    cars[1].in_network = False
    slots = car_slots(sim)
    assert slots[1] is late and past.slot is None  # past its crossing: never observed
    assert [c.veh_id for c in car_slots(sim)] == ["c0", "late", "c2", "c3"]  # it stays
