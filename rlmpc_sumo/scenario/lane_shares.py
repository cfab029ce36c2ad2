"""Lanes two routes share, and how positions on one map to the other there.

Two routes of an own network that drive the same lanes (a merge: both end on one road; a
split: both start on one approach) share one contiguous run of lanes. On that run a car's
position on route a is its position on route b plus a constant offset (the difference of the
run's start on each route), so cars of both routes follow each other there
(sim/traffic.py) and a car of one route is placed ahead of or behind one of the other.
"""

from dataclasses import dataclass

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.paths import RoutePath


@dataclass(frozen=True)
class LaneShare:
    """The run of lanes two traffic routes share; each pair is (routes[0]'s, routes[1]'s)."""

    routes: tuple[int, int]  # the two crossings' indices (CrossingGeometry.index), lower first
    starts_m: tuple[float, float]  # [m] where the shared run starts on each route
    length_m: float  # [m] length of the run

    def on_run(self, position_m: float, route: int) -> bool:
        """Is a front at `position_m` on `route` on the shared run?"""
        along = position_m - self.starts_m[self.routes.index(route)]
        return 0.0 <= along <= self.length_m

    def to_route(self, position_m: float, from_route: int) -> float:
        """[m] a position on `from_route` as a position on the other route (the run's
        offset; beyond the run, where the two routes are not one lane, a mere coordinate)."""
        k = self.routes.index(from_route)
        return position_m - self.starts_m[k] + self.starts_m[1 - k]

    def other(self, route: int) -> int:
        return self.routes[1 - self.routes.index(route)]


def shared_run(a: RoutePath, b: RoutePath, who: str) -> tuple[int, int, int] | None:
    """(first shared lane's index on a, on b, number of shared lanes), or None: the lanes must
    be one contiguous run in the same order on both (else a ScenarioError naming `who`)."""
    shared = set(a.lane_ids) & set(b.lane_ids)
    if not shared:
        return None
    on_a = [k for k, lane in enumerate(a.lane_ids) if lane in shared]
    on_b = [k for k, lane in enumerate(b.lane_ids) if lane in shared]
    n = len(on_a)
    run_a = a.lane_ids[on_a[0] : on_a[0] + n]
    if (
        on_a[-1] - on_a[0] + 1 != n
        or on_b[-1] - on_b[0] + 1 != n
        or run_a != b.lane_ids[on_b[0] : on_b[0] + n]
    ):
        raise ScenarioError(
            f"{who} share lanes {sorted(shared)} but not as one run of lanes in one order "
            "(they meet, part and meet again): give them routes that share one stretch of road"
        )
    return on_a[0], on_b[0], n


def measure_lane_shares(paths: dict[int, RoutePath], names: dict[int, str]):
    """Every run of lanes shared by two traffic routes (keys: their final crossing indices)."""
    out = []
    keys = sorted(paths)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            pa, pb = paths[a], paths[b]
            run = shared_run(pa, pb, f"{names[a]} and {names[b]}")
            if run is None:
                continue
            ka, kb, n = run
            starts = (pa.lane_starts_m[ka], pb.lane_starts_m[kb])
            length = pa.lane_starts_m[ka + n] - starts[0]
            out.append(LaneShare((a, b), starts, length))
    return tuple(out)
