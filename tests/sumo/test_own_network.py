"""Own networks (issue 34): routes as SUMO drives them, conflict zones from the lane geometry,
collisions as SUMO detects them, and the refusals that name the route at fault."""

import math
import shutil

import numpy as np
import pytest
from own_networks import forced_encounters

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.scenario.conflicts import measure_own_geometry
from rlmpc_sumo.scenario.own_network import prepare_own_network
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, resolve_spec
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M
from rlmpc_sumo.vehicle.kinematics import EgoState

EXAMPLES = SCENARIO_DIR / "examples"
T_NET = EXAMPLES / "tjunction_left.net.xml"


def write_spec(folder, net, ego, traffic, name="own"):
    """A network spec in `folder` naming a copy of `net`; returns its path."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(net, folder / f"{name}.net.xml")
    tables = "".join(f"\n[[traffic]]\nroute = {list(r)!r}\n" for r in traffic)
    text = f'name = "{name}"\n[network]\nfile = "{name}.net.xml"\n[ego]\nroute = {list(ego)!r}\n'
    (folder / f"{name}.toml").write_text((text + tables).replace("'", '"'))
    return folder / f"{name}.toml"


@pytest.mark.parametrize("name", ["single", "double_d8"])
def test_zones_measured_on_a_generated_right_angle_network_are_the_paper_geometry(tmp_path, name):
    spec, geo = load_scenario(name)
    routes = [c.route_edges for c in geo.crossings]
    own = resolve_spec(str(write_spec(tmp_path, geo.net_file, geo.ego_route_edges, routes)))
    measured = measure_own_geometry(own, geo.net_file, geo.sumocfg_file)
    assert measured.ego_route_length_m == pytest.approx(geo.ego_route_length_m, abs=1e-9)
    for a, b in zip(geo.crossings, measured.crossings, strict=True):
        assert b.route_edges == a.route_edges
        assert b.p_cross_ego_m == pytest.approx(a.p_cross_ego_m, abs=1e-9)
        assert b.p_cross_own_m == pytest.approx(a.p_cross_own_m, abs=1e-9)
        assert b.delta_ego_m == pytest.approx(a.delta_ego_m, abs=1e-9)
        assert b.delta_own_m == pytest.approx(a.delta_own_m, abs=1e-9)
        zone = (b.ego_enter_m, b.ego_clear_m, b.own_enter_m, b.own_clear_m)
        assert zone == pytest.approx((a.ego_enter_m, a.ego_clear_m) * 2, abs=1e-3)
        paper = (CAR_WIDTH_M / 2, CAR_WIDTH_M / 2 + CAR_LENGTH_M) * 2
        assert zone == pytest.approx(paper, abs=1e-3)


def test_zone_of_the_60_degree_crossing_is_the_analytic_one():
    _, geo = load_scenario(str(EXAMPLES / "skewed_60.toml"))
    (c,) = geo.crossings
    # a W-wide body sweeping a W-wide path at 60 degrees: W/2 (1 + cos) / sin on each side
    half = CAR_WIDTH_M / 2 * (1 + math.cos(math.radians(60))) / math.sin(math.radians(60))
    assert (c.ego_enter_m, c.ego_clear_m) == pytest.approx((half, half + CAR_LENGTH_M), abs=2e-3)
    assert (c.own_enter_m, c.own_clear_m) == pytest.approx((half, half + CAR_LENGTH_M), abs=2e-3)


@pytest.mark.parametrize("example", ["tjunction_left", "fourway_2lane"])
def test_python_poses_are_sumos_along_turns_and_lanes(example):
    """Every car's front point and heading from its lanes, as SUMO has them, over whole routes."""
    _, geo = load_scenario(str(EXAMPLES / f"{example}.toml"))
    sim = CoSimulation(geo)
    try:
        rng = np.random.default_rng(0)
        cars = [
            BackgroundCar(f"car{k}", c, Intention.TAKE_WAY, 20.0, 9.0, 9.0, c.p_cross_own_m - 20)
            for k, c in enumerate(geo.crossings)
        ]
        sim.reset(rng, ego_state=EgoState(20.0, 8.0, 0.0), cars=cars)
        worst_m = worst_deg = 0.0
        turns = set()
        for _ in range(600):
            if sim.step(0.0) is not Outcome.RUNNING:
                break
            for veh, path, s in [("ego", geo.ego_path, sim.ego.state.position_m)] + [
                (c.veh_id, c.crossing.path, c.position_m) for c in sim.cars if c.in_network
            ]:
                x, y, heading = sim.session.pose(veh)
                worst_m = max(worst_m, float(np.hypot(*(path.xy(s) - (x, y)))))
                worst_deg = max(worst_deg, abs((path.heading_deg(s) - heading + 180) % 360 - 180))
                turns.add(round(heading))
        assert worst_m < 1e-6 and worst_deg < 1e-6
        assert len(turns) > 6  # the routes turned: the check covered curved internal lanes
    finally:
        sim.close()


@pytest.mark.parametrize(
    "example, same_step",
    [("skewed_60", 1.0), ("tjunction_left", 0.9), ("fourway_2lane", 0.8)],
)
def test_collisions_are_detected_as_sumo_detects_them(example, same_step):
    """Oriented rectangles against SUMO's junction check on the same forced episodes: SUMO never
    reports an overlap the rectangles do not see (their gap < 1 cm when it does), and it reports
    most at the very step the rectangles first overlap. The rest it reports later or not at all
    (it compares only cars on foe lanes of the junction logic: after a left turn's internal stop
    and at the signalised junction, not every pair): Python's check decides there."""
    _, geo = load_scenario(str(EXAMPLES / f"{example}.toml"))
    reports = forced_encounters(geo, 60)
    assert len(reports) >= 55
    lags = [lag for lag, _ in reports]
    assert lags.count(0) >= same_step * len(reports)
    assert max(gap for lag, gap in reports if lag is not None) < 0.01


def test_a_spec_names_the_route_that_is_wrong(tmp_path):
    cases = [
        (["S_J", "nope"], [["W_J", "J_E"]], "edge 'nope' does not exist"),
        (["S_J", "J_S"], [["W_J", "J_E"]], "edge 'S_J' has no connection to 'J_S'"),
        (["E_J", "J_W"], [["W_J", "J_E"]], "traffic route 0 ['W_J', 'J_E'] never meets"),
        (["S_J", "J_W"], [["S_J", "J_E"]], "shares lane 'S_J_0' with the ego route from the start"),
        (["S_J", "J_W"], [["W_J", "J_E"], ["W_J", "J_S"]], "traffic route 1 ['W_J', 'J_S'] never"),
    ]
    for k, (ego, traffic, message) in enumerate(cases):
        spec = resolve_spec(str(write_spec(tmp_path / str(k), T_NET, ego, traffic)))
        pattern = message.replace("[", r"\[").replace("]", r"\]").replace(r".\*", ".*")
        with pytest.raises(ScenarioError, match=pattern):
            prepare_own_network(spec, tmp_path / str(k) / "own")
        assert not (tmp_path / str(k) / "own").exists()  # nothing half-written


def test_missing_network_and_edited_network_are_clear_errors(tmp_path):
    path = write_spec(tmp_path, T_NET, ["S_J", "J_W"], [["W_J", "J_E"]])
    prepare_own_network(resolve_spec(str(path)), tmp_path / "own")
    load_scenario(str(path))
    (tmp_path / "own.net.xml").write_text((tmp_path / "own.net.xml").read_text() + "\n")
    with pytest.raises(ScenarioError, match="spec changed since its network was generated"):
        load_scenario(str(path))
    (tmp_path / "own.net.xml").unlink()
    with pytest.raises(ScenarioError, match="does not exist"):
        resolve_spec(str(path))
