"""Conflict zones on a network of one's own, measured from the lane geometry (any angle, turns).

For the ego route and each traffic route: their lanes as SUMO drives them (paths.py), the point
where the two centre lines cross, and the conflict zone around it on each route: the
front-bumper positions at which the car's body (an oriented rectangle, placed as SUMO places
it) overlaps the other car's body somewhere along the other path. The zone replaces the right
angle's "crossing point -W/2 .. +W/2 + L"; on a right-angle crossing it measures exactly that
(tests/sumo/test_own_network.py). The paper's delta is the distance from the crossing point back
to where that junction starts on the route (the first of its internal lanes).

Spawn distances count from the junction's start on each route (the default preset: 45-90 m
before it), not from the crossing point: in a large junction the point lies deep inside, where
no car can depart. The zones themselves are measured in zones.py.

A traffic route that joins the ego's (from another approach, sharing the lanes after the
junction to the end of both routes) is a merge (`kind = "merge"`, docs/design.md "Merges"): the
merge point is the first shared lane's start on each route, the zone's entry how far before it
the bodies can first touch, and `offset_m` maps positions between the two routes on the shared
lanes. Traffic routes may share lanes with each other (scenario/lane_shares.py).

Refused, with the routes named: a traffic route that shares lanes with the ego's from the start
of either (a car ahead of or behind the ego on its own road: not modelled) or leaves them again,
routes that share lanes in more than one run, one whose path never
crosses the ego's, one that crosses it more than once, and routes whose whole approach to the
junction (all its edges) cannot hold a car spawned 10 m before it (cars depart on any edge of
their route; the env checks the configured spawn range against the approach).
"""

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import sumolib

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.geometry import (
    CrossingGeometry,
    ScenarioGeometry,
    check_not_stale,
)
from rlmpc_sumo.scenario.lane_shares import measure_lane_shares, shared_run
from rlmpc_sumo.scenario.names import scenario_files
from rlmpc_sumo.scenario.paths import RoutePath, route_lanes
from rlmpc_sumo.scenario.route_conflicts import measure_route_conflicts
from rlmpc_sumo.scenario.spec import NetworkScenarioSpec
from rlmpc_sumo.scenario.zones import (
    centre_crossings,
    junction_span,
    merge_entry,
    zone_along,
)
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M

MIN_SPAWN_M = 10.0  # [m] a route's approach must hold a car this far before its junction


def _route_name(spec: NetworkScenarioSpec, i: int) -> str:
    return f"traffic route {i} {list(spec.traffic[i].route)}"


def _check_spawnable(net, path: RoutePath, junction_start: float, who: str) -> None:
    """A car departs anywhere on the route's approach (any of its edges, sim/sumo_session.py),
    at least MIN_SPAWN_M before the junction: the approach must hold that and a whole car."""
    need = MIN_SPAWN_M + CAR_LENGTH_M
    if junction_start >= need:
        return
    before = [
        f"{e} {net.getEdge(e).getLength():.1f} m"
        for e in dict.fromkeys(
            lane.rsplit("_", 1)[0]
            for lane, start in zip(path.lane_ids, path.lane_starts_m, strict=False)
            if start < junction_start and not lane.startswith(":")
        )
    ]
    raise ScenarioError(
        f"{who}: its approach to the junction where it meets the ego is {junction_start:.1f} m "
        f"({', '.join(before)}); a car spawns at least {MIN_SPAWN_M:g} m before the junction "
        f"with its whole {CAR_LENGTH_M:g} m on the route, which needs {need:g} m: start the "
        f"route further upstream, on the edge(s) leading to {path.edges[0]!r}"
    )


def _crossing(
    net, spec, i: int, ego: RoutePath, path: RoutePath, start_lane: int
) -> tuple[float, CrossingGeometry]:
    who = _route_name(spec, i)
    run = shared_run(ego, path, f"the ego route and {who}")
    if run is not None:
        return _merge(net, who, ego, path, start_lane, run)
    points = centre_crossings(ego, path)
    if len(points) != 1:
        what = "never meets" if not points else f"crosses {len(points)} times"
        raise ScenarioError(f"{who} {what} the ego route; each traffic route must cross it once")
    ((s_e, s_c),) = points
    ego_enter, ego_clear = zone_along(ego, s_e, path, s_c)
    own_enter, own_clear = zone_along(path, s_c, ego, s_e)
    ego_start, ego_end = junction_span(net, ego, s_e, ego_enter, ego_clear)
    own_start, own_end = junction_span(net, path, s_c, own_enter, own_clear)
    _check_spawnable(net, path, own_start, who)
    return s_e, _geometry(
        net, path, start_lane, (s_e, s_c), (ego_start, own_start),
        ego_enter_m=ego_enter,
        ego_clear_m=ego_clear,
        own_enter_m=own_enter,
        own_clear_m=own_clear,
        delta_exit_ego_m=ego_end - s_e,
        delta_exit_own_m=own_end - s_c,
    )  # fmt: skip


def _geometry(net, path: RoutePath, start_lane: int, points, starts, **zone) -> CrossingGeometry:
    """A crossing's (or merge's) geometry from its point and junction start on each route
    (ego's, own) and its zone fields; the index is set once crossings are ordered."""
    (s_e, s_c), (ego_start, own_start) = points, starts
    return CrossingGeometry(
        index=-1,
        p_cross_ego_m=s_e,
        p_cross_own_m=s_c,
        delta_ego_m=s_e - ego_start,
        delta_own_m=s_c - own_start,
        route_length_m=path.length_m,
        route_edges=path.edges,
        width_m=net.getLane(path.lane_ids[path.lane_at(s_c)]).getWidth(),
        path=path,
        start_lane=start_lane,
        **zone,
    )


def _check_merge_run(who: str, ego: RoutePath, path: RoutePath, run) -> None:
    """A merge: each route has its own approach and both drive the shared lanes to their end."""
    k_e, k_c, n = run
    lane = ego.lane_ids[k_e]
    if k_e == 0 or k_c == 0:
        raise ScenarioError(
            f"{who} shares lane {lane!r} with the ego route from the start of one of them: a "
            "car ahead of or behind the ego on its own road is not modelled (only a merge, "
            "where the two routes come from different approaches); start it on another approach"
        )
    if k_e + n != len(ego.lane_ids) or k_c + n != len(path.lane_ids):
        raise ScenarioError(
            f"{who} joins the ego route at lane {lane!r} and leaves it again: a merge then a "
            "split is not modelled; end both routes on the shared road (or part them before)"
        )


def _merge(net, who, ego: RoutePath, path: RoutePath, start_lane: int, run):
    """A traffic route that joins the ego's: the merge point is the first shared lane's start
    on each route, the zone's entry how far before it the bodies can first touch (the two
    connections' internal lanes converge), the offset the difference of the two points."""
    _check_merge_run(who, ego, path, run)
    k_e, k_c, _ = run
    s_e, s_c = ego.lane_starts_m[k_e], path.lane_starts_m[k_c]
    ego_enter = merge_entry(ego, s_e, path, s_c)
    own_enter = merge_entry(path, s_c, ego, s_e)
    ego_start = min(junction_span(net, ego, s_e - 1e-6, ego_enter, 0.0)[0], s_e - ego_enter)
    own_start = min(junction_span(net, path, s_c - 1e-6, own_enter, 0.0)[0], s_c - own_enter)
    _check_spawnable(net, path, own_start, who)
    return s_e, _geometry(
        net, path, start_lane, (s_e, s_c), (ego_start, own_start),
        ego_enter_m=ego_enter,
        ego_clear_m=CAR_LENGTH_M,
        own_enter_m=own_enter,
        own_clear_m=CAR_LENGTH_M,
        delta_exit_ego_m=0.0,
        delta_exit_own_m=0.0,
        kind="merge",
        offset_m=s_c - s_e,
    )  # fmt: skip


def measure_own_geometry(spec: NetworkScenarioSpec, net_file: Path, sumocfg: Path):
    """Geometry of `spec` on the network `net_file`; crossings ordered along the ego route
    (crossing i drives route x{i}_route)."""
    net = sumolib.net.readNet(str(net_file), withInternal=True)
    ego_lanes = route_lanes(net, spec.ego.route, f"ego route {list(spec.ego.route)}")
    ego = RoutePath(ego_lanes, spec.ego.route)
    lanes = [route_lanes(net, t.route, _route_name(spec, i)) for i, t in enumerate(spec.traffic)]
    paths = [RoutePath(ls, t.route) for ls, t in zip(lanes, spec.traffic, strict=True)]
    measured = [
        _crossing(net, spec, i, ego, path, ls[0].getIndex())
        for i, (path, ls) in enumerate(zip(paths, lanes, strict=True))
    ]
    measured.sort(key=lambda m: m[0])
    crossings = tuple(replace(c, index=k) for k, (_, c) in enumerate(measured))
    spec_index = {tuple(t.route): i for i, t in enumerate(spec.traffic)}
    first = crossings[0]
    ego_who = f"ego route {list(spec.ego.route)}"
    _check_spawnable(net, ego, first.p_cross_ego_m - first.delta_ego_m, ego_who)
    return ScenarioGeometry(
        spec.name,
        ego.length_m,
        ego.edges,
        net.getLane(ego.lane_ids[0]).getWidth(),
        crossings,
        Path(net_file),
        Path(sumocfg),
        ego_path=ego,
        ego_start_lane=ego_lanes[0].getIndex(),
        traffic_lights=tuple(sorted(t.getID() for t in net.getTrafficLights())),
        ego_spec_speed_limit_mps=spec.ego.speed_limit_mps,
        route_conflicts=measure_route_conflicts(net, crossings),
        lane_shares=measure_lane_shares(
            {c.index: c.path for c in crossings},
            {c.index: _route_name(spec, spec_index[c.route_edges]) for c in crossings},
        ),
    )


@lru_cache(maxsize=16)
def _read(spec: NetworkScenarioSpec, folder: str, stamp: tuple) -> ScenarioGeometry:
    files = scenario_files(spec.name, Path(folder))
    check_not_stale(spec, files, Path(folder))
    return measure_own_geometry(spec, files["net.xml"], files["sumocfg"])


def read_own_geometry(spec: NetworkScenarioSpec, folder: Path) -> ScenarioGeometry:
    """Geometry of a prepared network spec in `folder` (cached per process, and again once
    the spec's network file changes, so an edited network is recognised as stale)."""
    stat = spec.network_path.stat()
    return _read(spec, str(Path(folder).resolve()), (stat.st_mtime_ns, stat.st_size))
