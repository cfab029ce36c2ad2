"""A route as SUMO drives it: its lanes (internal junction lanes included) and where a car is at
any route position, placed as SUMO places it.

Route position s is SUMO's lane coordinate summed over the route's lanes (the odometer a car
drives). A lane's shape may be a little longer or shorter than its length (netconvert rounds
lengths); SUMO then stretches positions along the shape, and so does `RoutePath.xy`. A car's
pose is SUMO's: the front bumper at s, the back at s - L along the path, the heading from back to
front (`MSVehicle::computeAngle`), the body the rectangle of the car's width from the front to the
back point (`MSVehicle::getBoundingBox`; on a curve its length is the chord, a little under L).
"""

from collections.abc import Sequence

import numpy as np

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M


class RoutePath:
    """The centre line of a route through its lanes, with route positions on its vertices."""

    def __init__(self, lanes: Sequence, edges: Sequence[str]):
        self.edges = tuple(edges)
        self.lane_ids = tuple(lane.getID() for lane in lanes)
        starts, points, positions, at = [], [], [], 0.0
        for lane in lanes:
            shape = np.asarray(lane.getShape(), dtype=float)[:, :2]
            along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(shape, axis=0).T))])
            stretch = lane.getLength() / along[-1] if along[-1] > 0 else 1.0
            starts.append(at)
            points.append(shape)
            positions.append(at + along * stretch)
            at += lane.getLength()
        self.lane_starts_m = tuple(starts) + (at,)  # [m] route position of each lane's start
        self.lane_speeds_mps = tuple(lane.getSpeed() for lane in lanes)  # [m/s] lane limits
        self.length_m = at  # [m]
        self.points = np.concatenate(points)  # (n, 2) [m] x, y of every vertex
        self.positions_m = np.concatenate(positions)  # (n,) [m] route position of each vertex

    def speed_limit_before(self, s_m: float) -> float:
        """[m/s] the lowest speed limit of the route's normal lanes that start before route
        position s (a junction's internal lanes carry SUMO's turning speeds, not a limit)."""
        speeds = [
            v
            for v, start, lane in zip(
                self.lane_speeds_mps, self.lane_starts_m, self.lane_ids, strict=False
            )
            if start < s_m and not lane.startswith(":")
        ]
        return min(speeds, default=self.lane_speeds_mps[0])

    def lane_at(self, s_m: float) -> int:
        """Index (into lane_ids) of the lane holding route position s."""
        i = int(np.searchsorted(self.lane_starts_m, s_m, side="right")) - 1
        return min(max(i, 0), len(self.lane_ids) - 1)

    def xy(self, s_m) -> np.ndarray:
        """[m] (..., 2) the centre-line point at route position(s) s; extrapolated along the
        first / last segment beyond the route's ends (a rear still behind its start)."""
        s = np.asarray(s_m, dtype=float)
        p, pos = self.points, self.positions_m
        out = np.stack([np.interp(s, pos, p[:, 0]), np.interp(s, pos, p[:, 1])], axis=-1)
        for mask, (a, b) in ((s < pos[0], (0, 1)), (s > pos[-1], (-2, -1))):
            if np.any(mask):
                d = (p[b] - p[a]) / max(pos[b] - pos[a], 1e-12)
                end = p[0] if a == 0 else p[-1]
                ref = pos[0] if a == 0 else pos[-1]
                out = np.where(mask[..., None], end + (s - ref)[..., None] * d, out)
        return out

    def box(self, s_m, length_m: float = CAR_LENGTH_M, width_m: float = CAR_WIDTH_M):
        """[m] (..., 4, 2) the body rectangle of a car with its front at route position(s) s:
        front-left, front-right, rear-right, rear-left."""
        s = np.asarray(s_m, dtype=float)
        front, back = self.xy(s), self.xy(s - length_m)
        axis = front - back
        axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
        left = np.stack([-axis[..., 1], axis[..., 0]], axis=-1) * (width_m / 2)
        return np.stack([front + left, front - left, back - left, back + left], axis=-2)

    def heading_deg(self, s_m: float, length_m: float = CAR_LENGTH_M) -> float:
        """[deg] direction of travel at s, counter-clockwise from the x axis."""
        d = self.xy(s_m) - self.xy(s_m - length_m)
        return float(np.degrees(np.arctan2(d[1], d[0])))


def route_lanes(net, edges: Sequence[str], who: str) -> list:
    """The lanes a car drives along `edges` without changing lanes: the rightmost start lane
    from which every next edge is reached by a connection, internal lanes included. A route
    that is not connected, or needs a lane change, is a ScenarioError naming the edge."""
    for e in edges:
        if not net.hasEdge(e):
            raise ScenarioError(f"{who}: edge {e!r} does not exist in the network")
        if net.getEdge(e).getFunction() == "internal":
            raise ScenarioError(f"{who}: {e!r} is an internal junction edge; name normal edges")
    for start in net.getEdge(edges[0]).getLanes():
        lanes = _follow(net, start, edges[1:])
        if lanes is not None:
            return lanes
    for a, b in zip(edges, edges[1:], strict=False):
        if not any(c.getToLane().getEdge().getID() == b for c in _outgoing(net.getEdge(a))):
            raise ScenarioError(
                f"{who}: edge {a!r} has no connection to {b!r} (the route is not connected)"
            )
    raise ScenarioError(
        f"{who}: no single lane sequence drives the route {list(edges)} (it would need a lane "
        "change, which the cars here never make); start it on the lane's own approach"
    )


def _outgoing(edge) -> list:
    return [c for lane in edge.getLanes() for c in lane.getOutgoing()]


def _follow(net, lane, rest: Sequence[str]) -> list | None:
    """Lanes from `lane` on through the edges `rest` (depth first, rightmost first)."""
    if not rest:
        return [lane]
    for conn in lane.getOutgoing():
        if conn.getToLane().getEdge().getID() != rest[0]:
            continue
        tail = _follow(net, conn.getToLane(), rest[1:])
        if tail is not None:
            return [lane, *_internal_chain(net, conn), *tail]
    return None


def _internal_chain(net, conn) -> list:
    """The internal lanes of one connection (two where the junction has an internal stop)."""
    chain, via = [], conn.getViaLaneID()
    while via:
        lane = net.getLane(via)
        chain.append(lane)
        nxt = [c for c in lane.getOutgoing() if c.getToLane() is conn.getToLane()]
        via = nxt[0].getViaLaneID() if nxt else ""
    return chain
