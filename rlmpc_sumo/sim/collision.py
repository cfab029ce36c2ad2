"""Python frame-overlap check between the ego and a crossing car, in route coordinates.

Roads cross at right angles, so in a frame centred on the crossing point each car is an
axis-aligned rectangle: the ego spans [-d_e - L, -d_e] along its road and [-W/2, W/2] across it;
a crossing car spans [-d_c - L, -d_c] along its own road. The gap is the Euclidean distance
between the rectangles (negative: penetration depth). A collision is gap < safety margin (the
paper's "safety boundary"); with margin 0 only true overlap counts, as in SUMO with mingap 0.
"""

import math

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
