"""The space-time diagram of one episode: where the ego was when each crossing was occupied.

y is the ego front's position [m] along its route, x the time [s]. A background car occupies
its crossing while its front is past the start of the intersection and its rear not past
its end; the ego is in the intersection while its front lies in [p_cross - delta_ego,
p_cross + delta_ego + car length]. So each car's occupancy is a rectangle in this plane, and
the ego's trajectory crossing a rectangle is a collision. Drawn: the actual rectangles
(filled), the window of each car predicted at every decision (hatched, what the MPC's bounds
are built from: constant speed, or with a prediction layer the hull of its bound modes'), the
MPC's lower/upper bounds one step ahead, the chosen action per decision as a colour band,
p_crash steps, and the outcome.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M  # noqa: E402
from rlmpc_sumo.view.colours import INTENTION_COLOURS  # noqa: E402
from rlmpc_sumo.view.frame import ACTION_LABELS  # noqa: E402

PREDICTED_BY = {False: "constant speed", True: "the prediction layer's bound modes"}
ACTION_COLOURS = ("tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:cyan")


def _occupied(dist_m: np.ndarray, delta_own_m: float) -> np.ndarray:
    """Steps at which a car (front dist_m before its crossing point) occupies the crossing."""
    return (dist_m <= delta_own_m) & (dist_m >= -delta_own_m - CAR_LENGTH_M)


def _zone(crossing) -> tuple[float, float]:
    """[m] ego front positions at which the ego is inside this crossing's intersection."""
    lo = crossing.p_cross_ego_m - crossing.delta_ego_m
    return lo, crossing.p_cross_ego_m + crossing.delta_ego_m + CAR_LENGTH_M


def _window_rect(ax, t0, t1, crossing, colour, **kw) -> None:
    lo, hi = _zone(crossing)
    ax.fill_between([t0, t1], lo, hi, color=colour, lw=0, **kw)


def _constant_speed_window(row, car_j, crossing) -> tuple[float, float] | None:
    """([s], [s]) enter/leave times of car j at the row's time under constant speed."""
    d, v = row[f"car{car_j}_dist_m"], row[f"car{car_j}_speed_mps"]
    if np.isnan(d) or d < -crossing.delta_own_m - CAR_LENGTH_M:
        return None
    v = max(v, 0.1)
    t_in = row.time_s + max(d - crossing.delta_own_m, 0.0) / v
    return t_in, row.time_s + (d + crossing.delta_own_m + CAR_LENGTH_M) / v


def _model_window(row, car_j) -> tuple[float, float] | None:
    """([s], [s]) the prediction layer's window hull of car j at the row (trace.py)."""
    lo, hi = row[f"car{car_j}_window_from_s"], row[f"car{car_j}_window_to_s"]
    return None if np.isnan(lo) else (row.time_s + lo, row.time_s + hi)


def _predicted_windows(ax, trace, car_j, crossing, colour, t_end=np.inf, model=False) -> bool:
    """At each decision: the window of car j the MPC was bound by, under constant speed or
    (`model`) the prediction layer's bound modes; whether any starts before `t_end` (the
    diagram's end)."""
    drawn = False
    starts = trace.groupby("decision").head(1)
    for _, row in starts.iterrows():
        window = (
            _model_window(row, car_j) if model else _constant_speed_window(row, car_j, crossing)
        )
        if window is None:
            continue
        t_in, t_out = window
        lo, hi = _zone(crossing)
        h = hi - lo
        ax.add_patch(
            Rectangle(
                (t_in, lo),
                min(t_out, t_in + 30.0) - t_in,
                h,
                fill=False,
                hatch="///",
                edgecolor=colour,
                lw=0.6,
                alpha=0.5,
            )
        )
        drawn |= t_in <= t_end
    return drawn


def draw_space_time(trace: pd.DataFrame, env, episode_label: str, out: Path) -> None:
    """Write the diagram of a traced episode (env: the IntersectionEnv it ran in, at its end)."""
    sim = env.sim
    fig, (ax, band) = plt.subplots(
        2, 1, figsize=(10, 6.5), sharex=True, gridspec_kw={"height_ratios": [12, 1]}
    )
    t = trace.time_s.to_numpy()
    model = env.cfg.controller == "mpc" and not env.cfg.prediction.is_constant_velocity
    shown = set()  # the intentions of the cars drawn (the legend's colours)
    for j, car in enumerate(sim.cars):
        c = car.crossing
        colour = INTENTION_COLOURS[car.label]
        occ = _occupied(trace[f"car{j}_dist_m"].to_numpy(), c.delta_own_m)
        if occ.any():
            ts = t[occ]
            _window_rect(ax, ts.min(), ts.max() + sim.dt_s, c, colour, alpha=0.45)
            ax.text(
                ts.min(),
                c.p_cross_ego_m + c.delta_ego_m + CAR_LENGTH_M + 0.5,
                f"car {j + 1} ({car.label.replace('_', ' ')})",
                fontsize=8,
            )
        if _predicted_windows(ax, trace, j, c, colour, sim.time_s, model) or occ.any():
            shown.add(car.label)
    for i, c in enumerate(sim.geometry.crossings):
        label = "ego front enters the intersection" if i == 0 else None
        ax.axhline(c.p_cross_ego_m - c.delta_ego_m, color="0.6", lw=0.8, ls="--", label=label)
    ax.plot(t, trace.ego_position_m, color="tab:blue", lw=2, label="ego front")
    if trace.lower_next_m.notna().any() or trace.upper_next_m.notna().any():
        ax.plot(t, trace.lower_next_m, color="tab:green", lw=1, label="MPC lower bound (next step)")
        ax.plot(t, trace.upper_next_m, color="tab:red", lw=1, label="MPC upper bound (next step)")
    crash = trace.p_crash > 0
    if crash.any():
        ax.plot(t[crash], trace.ego_position_m[crash], "x", color="k", ms=4, label="p_crash = 1")
    handles, _ = ax.get_legend_handles_labels()
    for intention in sorted(shown):
        colour, words = INTENTION_COLOURS[intention], intention.replace("_", " ")
        handles.append(Patch(color=colour, alpha=0.45, lw=0, label=f"occupied by a {words} car"))
    handles.append(
        Patch(
            fill=False,
            hatch="///",
            edgecolor="0.4",
            lw=0.6,
            label=f"its occupancy predicted at each decision ({PREDICTED_BY[model]})",
        )
    )
    p = trace.ego_position_m
    first = sim.geometry.crossings[0]
    ax.set_ylim(
        min(p.min(), first.p_cross_ego_m - 40) - 2,
        max(p.max(), sim.geometry.crossings[-1].p_cross_ego_m + 15) + 2,
    )
    ax.set_xlim(0.0, sim.time_s + 0.3)
    ax.set_ylabel("ego front position along its route [m]")
    ax.set_title(f"{episode_label}: {sim.outcome.value} after {sim.time_s:.2f} s")
    ax.legend(handles=handles, loc="lower right", fontsize=7)  # the ego climbs from lower left
    ax.grid(alpha=0.3)
    for _, g in trace.groupby("decision"):
        a = int(g.action.iloc[0])
        band.axvspan(g.time_s.iloc[0], g.time_s.iloc[-1] + sim.dt_s, color=ACTION_COLOURS[a])
    for a, label in enumerate(ACTION_LABELS):
        band.plot([], [], "s", color=ACTION_COLOURS[a], label=label)
    band.set_yticks([])
    band.set_ylabel("action", fontsize=8)
    band.set_xlabel("time [s]")
    band.legend(loc="upper center", bbox_to_anchor=(0.5, -1.6), ncol=6, fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
