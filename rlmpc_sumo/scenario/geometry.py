"""Crossing geometry read from a generated .net.xml (not from the spec, so tests can compare).

For every crossing road i: where its path crosses the ego path, measured along the ego route
and along the crossing road's own route, and the paper's delta for each car: the distance from
the crossing point back to where the intersection (the junction) starts on that car's route.

Each crossing is a conflict zone: the front-bumper positions, along each car's route, at which
its body can touch the other car's path. On the generated right-angle roads that is the crossing
point minus W/2 to plus W/2 + L on both routes (the defaults below); on a network of one's own
(`NetworkScenarioSpec`) scenario/conflicts.py measures it from the lane geometry.
"""

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import sumolib
from sumolib.geomhelper import intersectsAtLengths2D

from rlmpc_sumo.config import differences
from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.names import crossing_edges, ego_edges, scenario_files
from rlmpc_sumo.scenario.paths import RoutePath
from rlmpc_sumo.scenario.spec import SCENARIO_DIR, ScenarioSpec, spec_record
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M

if TYPE_CHECKING:
    from rlmpc_sumo.scenario.lane_shares import LaneShare

LEGACY_EGO_SPEED_LIMIT_MPS = 30.0  # [m/s] an own network's ego limit before lane speeds were read


@dataclass(frozen=True)
class CrossingGeometry:
    """One crossing road, as the generated network has it."""

    index: int  # position of this crossing road in the spec
    p_cross_ego_m: float  # [m] crossing point along the ego route (from the route start)
    p_cross_own_m: float  # [m] crossing point along the crossing road's route
    delta_ego_m: float  # [m] crossing point minus junction start, on the ego route
    delta_own_m: float  # [m] crossing point minus junction start, on the crossing route
    route_length_m: float  # [m] length of the crossing road's route
    route_edges: tuple[str, ...]  # edge ids of the crossing route
    width_m: float  # [m] lane width of the crossing road
    ego_enter_m: float = CAR_WIDTH_M / 2  # [m] the ego's front enters the zone this far
    # before p_cross_ego_m ...
    ego_clear_m: float = CAR_WIDTH_M / 2 + CAR_LENGTH_M  # [m] ... and its rear has left it
    # with the front this far past it
    own_enter_m: float = CAR_WIDTH_M / 2  # [m] the same two along the crossing car's route
    own_clear_m: float = CAR_WIDTH_M / 2 + CAR_LENGTH_M  # [m]
    delta_exit_ego_m: float | None = None  # [m] junction end minus crossing point on the ego
    # route (None: delta_ego_m, a symmetric junction)
    delta_exit_own_m: float | None = None  # [m] the same on the crossing route
    path: RoutePath | None = None  # the crossing route's lanes (own networks: car poses)
    start_lane: int = 0  # lane index the crossing route starts on
    spec_speed_limit_mps: float = math.inf  # [m/s] generated roads: the spec's speed limit
    kind: str = "crossing"  # "crossing": the paths cross once; "merge": the crossing route
    # joins the ego's (they share their last lanes); the "crossing point" is then where the
    # first shared lane starts on each route, the zone's enter values how far before it the
    # bodies can first touch, the clear values L (the rear on the shared lane)
    offset_m: float = 0.0  # [m] merge: this route's position minus the ego route's at one
    # point of the shared lanes (p_cross_own_m - p_cross_ego_m)

    @property
    def speed_limit_mps(self) -> float:
        """[m/s] the road's speed limit before the junction: the spec's on a generated road,
        the network's lowest lane speed on the way there on an own network."""
        if self.path is None:
            return self.spec_speed_limit_mps
        return self.path.speed_limit_before(self.p_cross_own_m - self.delta_own_m)

    @property
    def zone_m(self) -> tuple[float, float, float, float]:
        """[m] (ego_enter_m, ego_clear_m, own_enter_m, own_clear_m), as CarPrediction.zone_m
        and the observation's conflict gaps take it."""
        return (self.ego_enter_m, self.ego_clear_m, self.own_enter_m, self.own_clear_m)

    @property
    def spawn_lead_own_m(self) -> float:
        """[m] spawn distances count from this far before the crossing point: 0 on a
        generated crossing (from the point, paper), the junction's start on an own network
        (a conflict deep inside a large junction would put cars where none can depart)."""
        return 0.0 if self.path is None else self.delta_own_m

    @property
    def spawn_lead_ego_m(self) -> float:
        """[m] the same for the ego's spawn before this (its first) crossing."""
        return 0.0 if self.path is None else self.delta_ego_m

    @property
    def junction_end_ego_m(self) -> float:
        """[m] ego route position where the junction of this crossing ends."""
        return self.p_cross_ego_m + (
            self.delta_ego_m if self.delta_exit_ego_m is None else self.delta_exit_ego_m
        )

    @property
    def junction_end_own_m(self) -> float:
        """[m] crossing route position where the junction ends."""
        return self.p_cross_own_m + (
            self.delta_own_m if self.delta_exit_own_m is None else self.delta_exit_own_m
        )


@dataclass(frozen=True)
class RouteConflict:
    """One crossing of two traffic routes (measured by scenario/route_conflicts.py); each pair
    is (route of `routes[0]`, of `routes[1]`)."""

    routes: tuple[int, int]  # the two crossings' indices (CrossingGeometry.index), lower first
    points_m: tuple[float, float]  # [m] where the centre lines cross, along each route
    zones_m: tuple[tuple[float, float], tuple[float, float]]  # [m] (enter, clear) front
    # positions along each route: between them the car's body can touch the other's path
    junction_starts_m: tuple[float, float]  # [m] where the junction holding the point starts
    # on each route (its first internal lane; the zone's entry where the point is on none)

    def side(self, crossing_index: int) -> int:
        """0 or 1: which of the pairs above belongs to the route of `crossing_index`."""
        return self.routes.index(crossing_index)


@dataclass(frozen=True)
class ScenarioGeometry:
    """The ego route and all crossings of one generated scenario."""

    name: str
    ego_route_length_m: float  # [m]
    ego_route_edges: tuple[str, ...]
    ego_lane_width_m: float  # [m]
    crossings: tuple[CrossingGeometry, ...]
    net_file: Path
    sumocfg_file: Path
    ego_path: RoutePath | None = None  # own networks: the ego's lanes (poses, any-angle checks)
    ego_start_lane: int = 0  # lane index the ego route starts on
    traffic_lights: tuple[str, ...] = ()  # signalised junctions, run with their lights off
    ego_spec_speed_limit_mps: float | None = None  # [m/s] the spec's [ego] speed_limit_mps
    route_conflicts: tuple[RouteConflict, ...] = ()  # own networks: where two traffic
    # routes cross (scenario/route_conflicts.py); generated roads are parallel: none
    lane_shares: tuple["LaneShare", ...] = ()  # own networks: lanes two traffic routes share
    # (scenario/lane_shares.py): their cars follow each other there

    def ego_speed_limit_mps(self, from_network: bool) -> float:
        """[m/s] the ego's speed limit (its MPC reference and start speed cap): the spec's if it
        sets one; else, on an own network, the network's lowest lane speed before the first
        junction (`from_network`) or 30 m/s (runs before network speed limits were read)."""
        if self.ego_spec_speed_limit_mps is not None:
            return self.ego_spec_speed_limit_mps
        if from_network and self.ego_path is not None:
            first = self.crossings[0]
            return self.ego_path.speed_limit_before(first.p_cross_ego_m - first.delta_ego_m)
        return LEGACY_EGO_SPEED_LIMIT_MPS

    @property
    def any_angle(self) -> bool:
        """True for a network of one's own: poses and collisions from the lane geometry."""
        return self.ego_path is not None


def _route_lanes(net, edge_ids: list[str]) -> list:
    """Lanes along a route in driving order, internal junction lanes included."""
    lanes = []
    for a, b in zip(edge_ids, edge_ids[1:] + [None], strict=True):
        lane = net.getEdge(a).getLane(0)
        lanes.append(lane)
        if b is not None:
            conns = [c for c in lane.getOutgoing() if c.getToLane().getEdge().getID() == b]
            lanes.append(net.getLane(conns[0].getViaLaneID()))
    return lanes


def _polyline_and_starts(lanes) -> tuple[list, list[float]]:
    """The route's shape and each lane's start position along the route."""
    shape, starts, pos = [], [], 0.0
    for lane in lanes:
        starts.append(pos)
        pts = lane.getShape()
        shape.extend(pts if not shape else pts[1:])
        pos += lane.getLength()
    return shape, starts + [pos]


def _junction_start(lanes, starts, junction_id: str) -> float:
    for lane, start in zip(lanes, starts, strict=False):
        if lane.getEdge().getFunction() == "internal" and lane.getID().startswith(
            f":{junction_id}_"
        ):
            return start
    raise ScenarioError(f"no internal lane of junction {junction_id} on the route")


def _generate_hint(spec: ScenarioSpec, folder: Path) -> str:
    """The command that regenerates the network in `folder`: by name for a committed spec,
    else by the path of the spec next to it (a user's own spec has no name to look up)."""
    if Path(folder).resolve().parent == SCENARIO_DIR.resolve():
        return f"run `rlmpc-sumo scenarios generate {spec.name}`"
    toml = Path(folder).parent / f"{spec.name}.toml"
    if toml.is_absolute() and toml.is_relative_to(Path.cwd()):
        toml = toml.relative_to(Path.cwd())
    return f"run `rlmpc-sumo scenarios generate {toml}`"


def check_not_stale(spec: ScenarioSpec, files: dict[str, Path], folder: Path) -> None:
    """The network must come from this spec: refuse one generated from an edited spec."""
    fix = _generate_hint(spec, folder)
    if not files["net.xml"].is_file():
        raise ScenarioError(f"network {files['net.xml']} is missing; {fix}")
    try:
        recorded = json.loads(files["spec.json"].read_text())
    except (OSError, ValueError):
        raise ScenarioError(
            f"{files['net.xml']} does not record the spec it was generated from "
            f"({files['spec.json'].name} is missing or unreadable); {fix}"
        ) from None
    changed = differences(recorded, json.loads(json.dumps(spec_record(spec))))
    if changed:
        raise ScenarioError(
            f"scenario {spec.name!r}: the spec changed since its network was generated "
            f"({'; '.join(changed[:3])}); {fix}"
        )


def measure_geometry(spec: ScenarioSpec, folder: Path) -> ScenarioGeometry:
    """Geometry of `spec` from the network in `folder` (no cache); the network must have been
    generated from this very spec."""
    files = scenario_files(spec.name, Path(folder))
    check_not_stale(spec, files, Path(folder))
    net = sumolib.net.readNet(str(files["net.xml"]), withInternal=True)
    ego_lanes = _route_lanes(net, ego_edges(spec))
    ego_shape, ego_starts = _polyline_and_starts(ego_lanes)
    crossings = []
    for i, c in enumerate(spec.crossings):
        lanes = _route_lanes(net, crossing_edges(i))
        shape, starts = _polyline_and_starts(lanes)
        on_ego = intersectsAtLengths2D(ego_shape, shape)
        on_own = intersectsAtLengths2D(shape, ego_shape)
        if len(on_ego) != 1 or len(on_own) != 1:
            raise ScenarioError(
                f"{spec.name}: in the generated network the ego route and crossing {i} meet "
                f"{len(on_ego)} / {len(on_own)} times (measured along each), expected once; "
                "check the spec's lane widths and lengths"
            )
        crossings.append(
            CrossingGeometry(
                index=i,
                p_cross_ego_m=on_ego[0],
                p_cross_own_m=on_own[0],
                delta_ego_m=on_ego[0] - _junction_start(ego_lanes, ego_starts, f"c{i}"),
                delta_own_m=on_own[0] - _junction_start(lanes, starts, f"c{i}"),
                route_length_m=starts[-1],
                route_edges=tuple(crossing_edges(i)),
                width_m=c.lane_width_m,
                spec_speed_limit_mps=c.speed_limit_mps,
            )
        )
    return ScenarioGeometry(
        spec.name,
        ego_starts[-1],
        tuple(ego_edges(spec)),
        spec.ego.lane_width_m,
        tuple(crossings),
        files["net.xml"],
        files["sumocfg"],
        ego_spec_speed_limit_mps=spec.ego.speed_limit_mps,
    )


@lru_cache(maxsize=32)
def _read_geometry(spec: ScenarioSpec, folder: str) -> ScenarioGeometry:
    return measure_geometry(spec, Path(folder))


def read_geometry(spec: ScenarioSpec, folder: Path) -> ScenarioGeometry:
    """Geometry of `spec` from its generated network in `folder` (cached per process)."""
    return _read_geometry(spec, str(Path(folder).resolve()))
