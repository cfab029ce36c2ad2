"""Feasible starts: a drawn start speed lowered to what a driver could still stop from.

The paper draws each car's start speed and distance independently (10-30 m/s, 10-55 m), so a
car can start where no braking within its limits stops it before the crossing: an ego that must
give way has then lost before its first decision, and a give-way car drives on. With
``feasible_start`` the draws stay the paper's (the same random numbers, so an episode whose
draws were all feasible is unchanged), and each speed is then

1. mapped linearly into the part of the speed range at or below the road's speed limit (a no-op
   where the limit is at least the range's top: the generated scenarios' 30 m/s), and
2. lowered, only where it must be, to the fastest speed from which the car stops before its
   first conflict zone: the ego with the MPC's braking (jerk ramp to ``a_min``, the shortest
   stop of control/braking.py), a background car at its braking limit before its stop line.
"""

import math

from rlmpc_sumo.control.braking import shortest_stop

BISECT_STEPS = 60  # halvings of the speed interval: far below a micrometre per second


def within_limit(v_mps: float, drawn_range: tuple[float, float], limit_mps: float) -> float:
    """[m/s] a speed drawn uniformly from `drawn_range`, mapped linearly into the range's part
    at or below `limit_mps` (the same quantile of it); unchanged where the limit is no lower."""
    lo, hi = drawn_range
    if limit_mps >= hi or hi <= lo:
        return min(v_mps, limit_mps)
    top = limit_mps
    bottom = min(lo, top)
    return bottom + (v_mps - lo) * (top - bottom) / (hi - lo)


def ego_stoppable_speed(distance_m: float, a_min_mps2: float, j_max_mps3: float) -> float:
    """[m/s] the fastest speed (at zero acceleration) from which the MPC's shortest stop ends
    within `distance_m`; 0 where the distance is not positive."""
    if distance_m <= 0.0:
        return 0.0
    lo, hi = 0.0, 1.0
    while shortest_stop(hi, 0.0, j_max_mps3, a_min_mps2)[0] <= distance_m:
        lo, hi = hi, 2.0 * hi
    for _ in range(BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (
            (mid, hi)
            if shortest_stop(mid, 0.0, j_max_mps3, a_min_mps2)[0] <= distance_m
            else (lo, mid)
        )
    return lo


def car_stoppable_speed(distance_m: float, brake_mps2: float) -> float:
    """[m/s] the fastest speed from which a car braking at `brake_mps2` stops within
    `distance_m` (0 where it is not positive)."""
    return math.sqrt(2.0 * brake_mps2 * distance_m) if distance_m > 0.0 else 0.0
