"""The intention rollout (`intention.rollout`) as one compiled loop per row: the numpy form
steps every row together and pays numpy's call overhead ~30 times per step (about 3 ms for
4 cars x 3 modes x 106 steps, more than the MPC's whole control step); this is the same
arithmetic in the same order per row, so the same numbers (tested bit for bit against
`intention.rollout_numpy`)."""

import numpy as np
from numba import njit

from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M

GIVE, CAUTIOUS = 1, 2
# [m/s] a give-way car this slow waits wherever it stands: the "late" rule (late_m past its stop
# point it drives on) is for a car that can no longer stop, not one that already has
STANDING_MPS = 0.5


@njit(cache=True)
def rollout_rows(p, mode, d0, v0, v_wish, js, pass_s, gap0, lead_v0, n_steps, dt_s):  # noqa: PLR0913
    """(rows, n_steps + 1) distances; `p`: MotionParams as a float array in field order."""
    k_free, a_max, b_max, stop_gap, late_m, slow_gap, creep_fraction, creep_min = p[:8]
    approach_rate, approach_brake, k_track, follow_gap, follow_time, k_gap, k_rel = p[8:15]
    rows = d0.shape[0]
    out = np.empty((rows, n_steps + 1))
    lo, hi = -b_max, a_max
    for r in range(rows):
        give = mode[r] == GIVE
        gap = stop_gap if give else slow_gap
        vw = v_wish[r]
        v_t = 0.0 if give else max(creep_min, creep_fraction * vw)
        v_t2 = v_t * v_t
        holding = give or mode[r] == CAUTIOUS
        late = -late_m if give else -np.inf
        d, v = d0[r], v0[r]
        has_lead = np.isfinite(gap0[r])
        lead_d = d - (gap0[r] if has_lead else 0.0) - CAR_LENGTH_M
        lead_v = lead_v0[r]
        out[r, 0] = d
        for k in range(1, n_steps + 1):
            passed = (k - 1) * dt_s >= pass_s[r]
            free = min(max(k_free * (vw - v), lo), hi)
            x = d - js[r] - gap
            xp = max(x, 0.0)
            linear = v_t + approach_rate * xp
            braking = np.sqrt(v_t2 + 2.0 * approach_brake * xp)
            v_ref = min(min(vw, linear), braking)
            slope = approach_rate if linear <= braking else approach_brake / max(braking, 0.1)
            if not (x > 0 and v_ref < vw):
                slope = 0.0
            approach = min(max(-slope * v + k_track * (v_ref - v), lo), hi)
            waits = x > late or (give and v < STANDING_MPS)
            a = approach if (holding and not passed and waits) else free
            if has_lead:
                g = d - lead_d - CAR_LENGTH_M
                err = g - (follow_gap + follow_time * v)
                fa = min(max(k_gap * err + k_rel * (lead_v - v), lo), hi)
                a = min(a, fa)
                lead_a = min(max(k_free * (vw - lead_v), lo), hi) if passed else 0.0
                lead_v = max(lead_v + lead_a * dt_s, 0.0)
                lead_d = lead_d - lead_v * dt_s
            v = max(v + a * dt_s, 0.0)
            d = d - v * dt_s
            out[r, k] = d
    return out
