"""The shortest stop of the ego under the MPC's limits, for the MPC's terminal condition.

The MPC's horizon (3.3 s) is shorter than a stop from speed (about 6 s from 30 m/s), so whether a
plan can still stop before a line after its horizon is decided by a terminal condition. The
paper-derived one (``terminal_stop_distance``, ``mpc.py``) charges ``v_N / c``, the distance
covered along the viability line ``a = -c v``; that is the true remaining distance only below
``v = |a_min| / c = 2.5`` m/s. Above it the car must first ramp its braking up at the jerk limit,
then brake at ``a_min``, and covers about ``v^2 / (2 |a_min|)``: 74 m more than ``v / c`` at
27 m/s. A give-way plan that respects only ``v_N / c`` keeps its speed and meets the line too fast
to stop a few decisions later (docs/design.md, "MPC give way").

`shortest_stop` is that shortest stop and its gradient: jerk ``-j_max`` until the braking meets
the floor ``max(a_min, -c v)`` (time-optimal and distance-optimal under these box limits), then
that floor down to a stop. Continuous time; the MPC's 33 ms steps differ from it by millimetres
(tests/test_braking.py).
"""

import math


def shortest_stop(
    v_mps: float, a_mps2: float, j_max_mps3: float, a_min_mps2: float
) -> tuple[float, float, float]:
    """[m] the shortest stop from ``(v, a)`` and its gradient ``(d, dd/dv [s], dd/da [s^2])``.

    The braking rule ``"tangent"`` (``mpc.py``) uses it. It also ramps the braking up when it
    starts below 2.5 m/s above the viability line (the stop point ``v / c`` alone is short
    there, by up to 3.3 m at 2.5 m/s). The braking ramps at ``-j_max`` until it meets the
    floor ``max(a_min, -c v)``: either ``a_min`` at a speed
    ``v1 >= 2.5`` m/s (then ``a_min`` down to 2.5 m/s, then the line), or the line
    ``a = -c v`` itself (then the line, ``v / c``). Continuous and convex over the viable set
    ``a >= max(a_min, -c v)`` (checked on a grid, tests/test_braking.py): every tangent plane
    is below it, so a plan that meets a tangent's bound is the tightest that can.

    On the line the distance does not change with the meeting time (``dd/dt = v + a / c = 0``
    there), so its gradient is the partial derivative at that time.
    """
    j, a_min = float(j_max_mps3), float(a_min_mps2)
    am = -a_min
    c = j / am  # [1/s] slope of the viability line
    v_line = am / c  # [m/s]
    v = max(float(v_mps), 0.0)
    a = max(float(a_mps2), a_min, -c * v)  # a viable state (MPC plans are, to rounding)
    t1 = (a - a_min) / j  # [s] ramp down to a_min
    v1 = v + a * t1 - 0.5 * j * t1**2
    if v1 >= v_line:  # the ramp meets a_min, then a_min down to the line
        s1 = v * t1 + 0.5 * a * t1**2 - j * t1**3 / 6.0
        d = s1 + (v1**2 - v_line**2) / (2.0 * am) + v_line / c
        return d, t1 + v1 / am, 0.5 * t1**2 + v1 / j + (v1 / am) * (t1 + a_min / j)
    # the ramp meets the line a = -c v at time t: (c j / 2) t^2 + (j - c a) t - (a + c v) = 0
    q = j - c * a
    t = (-q + math.sqrt(q * q + 2.0 * c * j * (a + c * v))) / (c * j)
    s = v * t + 0.5 * a * t**2 - j * t**3 / 6.0
    vt = v + a * t - 0.5 * j * t**2
    return s + vt / c, t + 1.0 / c, 0.5 * t**2 + t / c
