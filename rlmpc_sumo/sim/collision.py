"""Python frame-overlap check between the ego and a crossing car, in route coordinates.

Roads cross at right angles, so in a frame centred on the crossing point each car is an
axis-aligned rectangle: the ego spans [-d_e - L, -d_e] along its road and [-W/2, W/2] across it;
a crossing car spans [-d_c - L, -d_c] along its own road. The gap is the Euclidean distance
between the rectangles (negative: penetration depth). A collision is gap < safety margin (the
paper's "safety boundary"); with margin 0 only true overlap counts, as in SUMO with mingap 0.
"""

import math

import numpy as np

from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M


def _interval_gap(lo1: float, hi1: float, lo2: float, hi2: float) -> float:
    """Distance between two intervals; negative overlap depth when they overlap."""
    return max(lo2 - hi1, lo1 - hi2)


def crossing_gap_m(
    ego_dist_to_cross_m: float,
    car_dist_to_cross_m: float,
    length_m: float = CAR_LENGTH_M,
    width_m: float = CAR_WIDTH_M,
) -> float:
    """[m] gap between ego and a car on a perpendicular road, given both front distances."""
    half = width_m / 2
    gap_along_ego = _interval_gap(
        -ego_dist_to_cross_m - length_m, -ego_dist_to_cross_m, -half, half
    )
    gap_along_car = _interval_gap(
        -car_dist_to_cross_m - length_m, -car_dist_to_cross_m, -half, half
    )
    if gap_along_ego < 0 and gap_along_car < 0:
        return max(gap_along_ego, gap_along_car)
    return math.hypot(max(gap_along_ego, 0.0), max(gap_along_car, 0.0))


# --- any angle: oriented rectangles -------------------------------------------------------------
def _axes(box: np.ndarray) -> np.ndarray:
    """(2, 2) unit normals of a rectangle's edges (front-left, front-right, rear-right, ...)."""
    edges = np.stack([box[1] - box[0], box[2] - box[1]])
    return edges[:, ::-1] * np.array([1.0, -1.0]) / np.linalg.norm(edges, axis=1, keepdims=True)


def _penetration(a: np.ndarray, b: np.ndarray) -> float:
    """Separating-axis test: the shortest push along an edge normal that separates the two
    boxes (<= 0: they are apart)."""
    depth = math.inf
    for axis in np.concatenate([_axes(a), _axes(b)]):
        pa, pb = a @ axis, b @ axis
        depth = min(depth, pa.max() - pb.min(), pb.max() - pa.min())
    return depth


def _vertex_edge_distance(points: np.ndarray, box: np.ndarray) -> float:
    """[m] smallest distance from any of `points` (n, 2) to the edges of `box` (4, 2)."""
    s0, d = box, np.roll(box, -1, axis=0) - box  # edge i runs from s0[i] along d[i]
    rel = points[:, None, :] - s0[None]  # (n, 4, 2)
    t = np.clip(np.einsum("nij,ij->ni", rel, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.sqrt(((rel - t[..., None] * d) ** 2).sum(-1)).min())


def box_gap_m(a: np.ndarray, b: np.ndarray) -> float:
    """[m] gap between two rectangles (4, 2): their distance, or minus the penetration depth
    when they overlap (for axis-aligned boxes the value `crossing_gap_m` gives)."""
    depth = _penetration(a, b)
    if depth > 0:
        return -depth
    return min(_vertex_edge_distance(a, b), _vertex_edge_distance(b, a))


def pose_box(
    x_m: float, y_m: float, heading_deg: float, length_m=CAR_LENGTH_M, width_m=CAR_WIDTH_M
) -> np.ndarray:
    """[m] (4, 2) the body rectangle of a car whose front bumper is at (x, y), heading
    counter-clockwise from the x axis (SumoSession.pose): as RoutePath.box orders it."""
    axis = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))])
    front, back = np.array([x_m, y_m]), np.array([x_m, y_m]) - length_m * axis
    left = np.array([-axis[1], axis[0]]) * (width_m / 2)
    return np.stack([front + left, front - left, back - left, back + left])
