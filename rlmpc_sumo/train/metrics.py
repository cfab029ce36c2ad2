"""Outcome rates with 95% confidence intervals (Wilson score interval for a binomial rate)."""

import math

import pandas as pd

Z95 = 1.959963984540054
# said wherever a CTR is printed (evaluate, reproduce, sweep, analyze)
CTR_MEANING = (
    "CTR = collisions / (collisions + timeouts): the share of the failed episodes that collided"
)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """(rate, low, high) of k successes in n trials; nan for n = 0."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends: no rounding residue
    high = 1.0 if k == n else min(1.0, centre + half)
    return p, low, high


def outcome_summary(outcomes: pd.Series) -> dict:
    """Success, collision and timeout rates and CTR = collisions / (collisions + timeouts)."""
    n = len(outcomes)
    counts = {k: int((outcomes == k).sum()) for k in ("success", "collision", "timeout")}
    out = {"n_episodes": n, **{f"n_{k}": v for k, v in counts.items()}}
    for name, (k, m) in {
        "success_rate": (counts["success"], n),
        "collision_rate": (counts["collision"], n),
        "timeout_rate": (counts["timeout"], n),
        "ctr": (counts["collision"], counts["collision"] + counts["timeout"]),
    }.items():
        rate, lo, hi = wilson(k, m)
        out[name], out[f"{name}_lo"], out[f"{name}_hi"] = rate, lo, hi
    return out
