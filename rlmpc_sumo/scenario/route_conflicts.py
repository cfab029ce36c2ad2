"""Where two traffic routes of an own network cross: the conflict zone on each route, measured
from the lane geometry exactly as the ego's zones are (scenario/conflicts.py).

Background cars see each other with these zones (sim/yielding.py): at a route-route conflict
one car waits before its zone while the other is in it. On the generated networks the crossing
roads are parallel, so there are none. Two routes whose centre lines never cross (say, two
turns into adjacent lanes of one road) have no conflict here, nor have two whose zone would
reach beyond 40 m (paths side by side: zones.zone_along refuses to measure it; the
network loads as it did before); cosim's bg-bg overlap check counts their overlaps all the same.
"""

from itertools import combinations

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.geometry import CrossingGeometry, RouteConflict
from rlmpc_sumo.scenario.lane_shares import shared_run
from rlmpc_sumo.scenario.zones import centre_crossings, junction_span, zone_along


def measure_route_conflicts(net, crossings: tuple[CrossingGeometry, ...]):
    """Every crossing of two traffic routes (crossings with their final indices and paths)."""
    out = []
    for a, b in combinations(sorted(crossings, key=lambda c: c.index), 2):
        run = shared_run(a.path, b.path, f"traffic routes {a.route_edges} and {b.route_edges}")
        for s_a, s_b in centre_crossings(a.path, b.path):
            if run is not None and _on_run(a.path, run, s_a):
                continue  # where the routes split or join: they follow each other there
            try:
                zone_a = zone_along(a.path, s_a, b.path, s_b)
                zone_b = zone_along(b.path, s_b, a.path, s_a)
            except ScenarioError:  # side by side: not modelled (module docstring)
                continue
            out.append(
                RouteConflict(
                    routes=(a.index, b.index),
                    points_m=(s_a, s_b),
                    zones_m=(
                        (s_a - zone_a[0], s_a + zone_a[1]),
                        (s_b - zone_b[0], s_b + zone_b[1]),
                    ),
                    junction_starts_m=(
                        junction_span(net, a.path, s_a, *zone_a)[0],
                        junction_span(net, b.path, s_b, *zone_b)[0],
                    ),
                )
            )
    return tuple(out)


def _on_run(path, run, s_m: float) -> bool:
    """Is route position s_m on `path` within (or at an end of) the shared run of lanes?"""
    start, n = run[0], run[2]
    return path.lane_starts_m[start] - 1e-6 <= s_m <= path.lane_starts_m[start + n] + 1e-6
