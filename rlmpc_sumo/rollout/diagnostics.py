"""Learning diagnostics of a greedy evaluation: why a policy is weak, without a script.

Per evaluation (columns of evals.csv, drawn by `rlmpc-sumo plot curve`):
- Q calibration: the mean Q of the chosen action at the last decision before each outcome,
  to compare with that outcome's terminal reward (+1 success, -1 collision, +0.5 timeout);
  a Q near +1 before collisions means the learner does not see them coming;
- the median action gap: best minus second-best allowed Q-value over all decisions with two
  or more allowed actions (tiny gaps: the policy dithers on noise);
- action switches per episode (mean and median);
- the hindsight comparison with the fixed actions on the same episodes: the share some fixed
  action solves (the ceiling) and the share the policy loses although a fixed action wins.
"""

import numpy as np

OUTCOMES = ("success", "collision", "timeout")
DIAGNOSTIC_COLUMNS = [
    *(f"q_last_{o}" for o in OUTCOMES),
    "action_gap_median",
    "switches_mean",
    "switches_median",
    "fixed_ceiling",
    "lost_to_fixed",
]


def episode_diagnostics(qs: list[np.ndarray], masks: list[np.ndarray], actions: list[int]):
    """One greedy episode: Q of the last chosen action and the action gap of every decision."""
    gaps = []
    for q, mask in zip(qs, masks, strict=True):
        allowed = np.sort(q[np.asarray(mask, dtype=bool)])
        if allowed.size >= 2:
            gaps.append(float(allowed[-1] - allowed[-2]))
    return {"q_last": float(qs[-1][actions[-1]]), "gaps": gaps}


def fixed_action_wins(outcomes) -> np.ndarray:
    """The hindsight ceiling's episodes: ``outcomes`` maps each fixed action to its outcomes on
    the same episodes (in one order); True where at least one of the actions succeeds."""
    return np.any([np.asarray(o) == "success" for o in outcomes.values()], axis=0)


def evaluation_diagnostics(results, fixed_wins: np.ndarray | None) -> dict:
    """Aggregate over the episodes of one evaluation (EpisodeResults in episode order).

    ``fixed_wins``: bool (n_episodes,), True where some fixed action solves that episode
    (None: not measured, the hindsight columns are nan).
    """
    out = {}
    for outcome in OUTCOMES:
        q = [r.diagnostics["q_last"] for r in results if r.outcome == outcome]
        out[f"q_last_{outcome}"] = float(np.mean(q)) if q else np.nan
    gaps = [g for r in results for g in r.diagnostics["gaps"]]
    out["action_gap_median"] = float(np.median(gaps)) if gaps else np.nan
    switches = np.array([r.episode_row["switches"] for r in results], dtype=float)
    out["switches_mean"] = float(switches.mean())
    out["switches_median"] = float(np.median(switches))
    if fixed_wins is None:
        out["fixed_ceiling"] = out["lost_to_fixed"] = np.nan
    else:
        won = np.array([r.outcome == "success" for r in results])
        out["fixed_ceiling"] = float(fixed_wins.mean())
        out["lost_to_fixed"] = float((fixed_wins & ~won).mean())
    return out
