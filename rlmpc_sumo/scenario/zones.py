"""A conflict zone between two paths, measured from the lane geometry (any angle, turns).

Where two centre lines cross (`centre_crossings`), the zone on each path is the range of
front-bumper positions at which a car's body (an oriented rectangle, placed as SUMO places it:
paths.py) overlaps a car anywhere along the other path (`zone_along`); `merge_entry` is the
same for two paths that join, `junction_span` the junction holding a point. Used for the ego
against each traffic route (conflicts.py) and for two traffic routes (route_conflicts.py).
"""

import numpy as np

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.paths import RoutePath
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M

REACH_M = 40.0  # [m] how far along a path from the crossing point a zone is looked for
SWEEP_STEP_M = 0.02  # [m] spacing of the other car's positions along its path
BISECT_TOL_M = 1e-6  # [m] precision of a zone's ends


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the 2-D cross product, broadcast over leading axes."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def centre_crossings(a: RoutePath, b: RoutePath) -> list[tuple[float, float]]:
    """Route positions (along a, along b) where the two centre lines cross."""
    p0, r = a.points[:-1], np.diff(a.points, axis=0)
    q0, d = b.points[:-1], np.diff(b.points, axis=0)
    denom = _cross(r[:, None], d[None])  # (na, nb)
    qp = q0[None] - p0[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(qp, d[None]) / denom
        u = _cross(qp, r[:, None]) / denom
    hit = (denom != 0) & (t >= 0) & (t < 1) & (u >= 0) & (u < 1)
    out = []
    for i, j in zip(*np.nonzero(hit), strict=True):
        sa = a.positions_m[i] + t[i, j] * (a.positions_m[i + 1] - a.positions_m[i])
        sb = b.positions_m[j] + u[i, j] * (b.positions_m[j + 1] - b.positions_m[j])
        if not any(abs(sa - x) < 1e-6 and abs(sb - y) < 1e-6 for x, y in out):
            out.append((float(sa), float(sb)))
    return sorted(out)


def _overlaps_any(box: np.ndarray, others: np.ndarray) -> bool:
    """Does rectangle `box` (4, 2) overlap any of `others` (n, 4, 2)? Separating axes."""

    def axes(b):  # (..., 2, 2) unit normals of two edges
        e = np.stack([b[..., 1, :] - b[..., 0, :], b[..., 2, :] - b[..., 1, :]], axis=-2)
        n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    all_axes = np.concatenate([np.broadcast_to(axes(box), (len(others), 2, 2)), axes(others)], 1)
    pa = np.einsum("vc,nac->nav", box, all_axes)  # (n, 4 axes, 4 vertices)
    pb = np.einsum("nvc,nac->nav", others, all_axes)
    apart = (pa.max(-1) <= pb.min(-1)) | (pb.max(-1) <= pa.min(-1))
    return bool((~apart.any(-1)).any())


def _toucher(path: RoutePath, other: RoutePath, u_centre: float):
    """touching(s): does the car's body with its front at s on `path` overlap a car anywhere
    on `other` within REACH_M of u_centre along it?"""
    u = np.arange(u_centre - REACH_M, u_centre + REACH_M, SWEEP_STEP_M)
    swept = other.box(u[(u >= -CAR_LENGTH_M) & (u <= other.length_m + CAR_LENGTH_M)])
    centres = swept.mean(axis=1)
    reach = 2 * np.linalg.norm(swept[0, 0] - centres[0])  # two half-diagonals

    def touching(s: float) -> bool:
        box = path.box(s)
        near = np.linalg.norm(centres - box.mean(axis=0), axis=1) < reach
        return near.any() and _overlaps_any(box, swept[near])

    return touching


def _zone_end(touching, s0: float, sign: float) -> float:
    """[m] how far from s0 (towards `sign`) the touching positions reach, to BISECT_TOL_M."""
    inside, step = 0.0, 0.25
    outside = step
    while touching(s0 + sign * outside):
        inside, outside = outside, outside + step
        if outside > REACH_M:
            raise ScenarioError("a conflict zone reaches beyond 40 m: paths run side by side")
    while outside - inside > BISECT_TOL_M:
        mid = (inside + outside) / 2
        inside, outside = (mid, outside) if touching(s0 + sign * mid) else (inside, mid)
    return round(inside, 4)


def zone_along(path: RoutePath, s_cross: float, other: RoutePath, u_cross: float):
    """[m] (enter, clear): the car's front on `path` can touch a car anywhere on `other` from
    s_cross - enter to s_cross + clear (its body over the other's swept path)."""
    touching = _toucher(path, other, u_cross)
    return _zone_end(touching, s_cross, -1.0), _zone_end(touching, s_cross, 1.0)


def merge_entry(path: RoutePath, s_join: float, other: RoutePath, u_join: float) -> float:
    """[m] how far before s_join (where `path` joins `other`'s lanes, at u_join on it) the
    car's front first can touch a car anywhere on `other`: the two connections' internal
    lanes converge, so the bodies meet before the shared lane starts."""
    return _zone_end(_toucher(path, other, u_join), s_join, -1.0)


def _junction_of(net, lane_id: str) -> str | None:
    """The junction an internal lane belongs to (its id is ':JUNCTION_...')."""
    if not lane_id.startswith(":"):
        return None
    names = [n.getID() for n in net.getNodes() if lane_id.startswith(f":{n.getID()}_")]
    return max(names, key=len) if names else None


def junction_span(net, path: RoutePath, s_cross: float, enter: float, clear: float):
    """[m] (start, end) route positions of the junction holding the crossing point (its
    internal lanes on this path); the conflict zone itself where the point is on no junction."""
    k = path.lane_at(s_cross)
    junction = _junction_of(net, path.lane_ids[k])
    if junction is None:
        return s_cross - enter, s_cross + clear - CAR_LENGTH_M
    first = last = k
    while first > 0 and _junction_of(net, path.lane_ids[first - 1]) == junction:
        first -= 1
    while last + 1 < len(path.lane_ids) and _junction_of(net, path.lane_ids[last + 1]) == junction:
        last += 1
    return path.lane_starts_m[first], path.lane_starts_m[last + 1]
