"""The shortest stop of the ego under the MPC's limits, for the MPC's terminal condition.

The MPC's horizon (3.3 s) is shorter than a stop from speed (about 6 s from 30 m/s), so whether a
plan can still stop before a line after its horizon is decided by a terminal condition. The
paper-derived one (``terminal_stop_distance``, ``mpc.py``) charges ``v_N / c``, the distance
covered along the viability line ``a = -c v``; that is the true remaining distance only below
``v = |a_min| / c = 2.5`` m/s. Above it the car must first ramp its braking up at the jerk limit,
then brake at ``a_min``, and covers about ``v^2 / (2 |a_min|)``: 74 m more than ``v / c`` at
27 m/s. A give-way plan that respects only ``v_N / c`` keeps its speed and meets the line too fast
to stop a few decisions later (docs/design.md, "MPC give way").

`braking_distance` is that shortest stop: jerk ``-j_max`` until ``a = a_min`` (time-optimal and
distance-optimal under these box limits), ``a_min`` down to ``v = 2.5`` m/s, then the viability
line. Continuous time; the MPC's 33 ms steps differ from it by centimetres, and a ramp that
reaches 2.5 m/s before a_min is cut there (up to 2 cm short, tests/test_braking.py).
"""

import math


def braking_distance(v_mps: float, a_mps2: float, j_max_mps3: float, a_min_mps2: float) -> float:
    """[m] shortest distance to a stop from speed ``v`` and acceleration ``a``.

    ``a_min_mps2 < 0`` and ``j_max_mps3 > 0`` are the MPC's limits; the state is assumed viable
    (``a >= a_min`` and ``a >= -c v`` with ``c = j_max / |a_min|``), as every MPC plan is.
    """
    am = -a_min_mps2
    c = j_max_mps3 / am  # [1/s] slope of the viability line a = -c v
    v_line = am / c  # [m/s] below this speed the viability line, not a_min, limits braking
    v = max(float(v_mps), 0.0)
    if v <= v_line:
        return v / c
    a = max(float(a_mps2), a_min_mps2)
    t1 = (a + am) / j_max_mps3  # [s] ramp of the braking up to a_min
    v1 = v + a * t1 - 0.5 * j_max_mps3 * t1**2
    if v1 <= v_line:  # the ramp ends below v_line: stop the ramp where v reaches v_line
        # v + a t - j t^2 / 2 = v_line, the root in [0, t1]
        disc = a * a + 2.0 * j_max_mps3 * (v - v_line)
        t1 = (a + math.sqrt(disc)) / j_max_mps3
        v1 = v_line
    s1 = v * t1 + 0.5 * a * t1**2 - j_max_mps3 * t1**3 / 6.0
    s2 = (v1**2 - v_line**2) / (2.0 * am)
    return s1 + s2 + v_line / c
