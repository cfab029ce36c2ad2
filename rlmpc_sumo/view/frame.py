"""The env's top-down frame (`render()`): roads, cars to scale, the action and the MPC's plan.

Coordinates: x [m] along the ego route (the ego drives east), y [m] across it; crossing road j
is the vertical band at x = its crossing point, its traffic drives north ("right") or south
("left"). Background cars are coloured by their true intention (hidden from the ego: turn
it off with `env.show_intentions = False`). With the MPC ego the plan's positions over the
horizon are dots on the ego road, the tightest upper bound of the action (stop before here)
a red bar and the largest lower bound (be past here) a green bar.
"""

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle

from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M
from rlmpc_sumo.view.colours import INTENTION_COLOURS

FRAME_SIZE_PX = (800, 600)  # (width, height)
CAR_WIDTH_M = 1.8
ACTION_LABELS = (
    "take way",
    "give way",
    "follow car 1",
    "follow car 2",
    "follow car 3",
    "follow car 4",
)


def _car_box(car, spec_crossing) -> tuple[float, float, float, float]:
    """(x, y, width, height) of a background car's rectangle."""
    x = car.crossing.p_cross_ego_m - CAR_WIDTH_M / 2
    front = car.position_m - car.crossing.p_cross_own_m  # [m] along its road, 0 = crossing
    if spec_crossing.from_side == "right":  # drives north: front is the top edge
        return x, front - CAR_LENGTH_M, CAR_WIDTH_M, CAR_LENGTH_M
    return x, -front, CAR_WIDTH_M, CAR_LENGTH_M  # drives south: front is the bottom edge


def _roads(ax, env, x0: float, x1: float) -> None:
    w = env.sim.geometry.ego_lane_width_m
    ax.add_patch(Rectangle((x0, -w / 2), x1 - x0, w, color="0.85", zorder=0))
    for c, cs in zip(env.sim.geometry.crossings, env.scenario_spec.crossings, strict=True):
        ax.add_patch(
            Rectangle(
                (c.p_cross_ego_m - c.width_m / 2, -cs.approach_m - cs.exit_m),
                c.width_m,
                2 * (cs.approach_m + cs.exit_m),
                color="0.85",
                zorder=0,
            )
        )
        arrow = 1 if cs.from_side == "right" else -1
        ax.annotate(
            "",
            (c.p_cross_ego_m + 3, 12 * arrow),
            (c.p_cross_ego_m + 3, 4 * arrow),
            arrowprops={"arrowstyle": "->", "color": "0.5"},
        )


def _mpc_overlay(ax, env) -> None:
    out = env.last_control
    if out is None or out.plan_positions_m is None:
        return
    ax.plot(
        out.plan_positions_m[::5],
        np.zeros_like(out.plan_positions_m[::5]),
        ".",
        color="tab:blue",
        ms=3,
        zorder=3,
        label="MPC plan (every 5th step)",
    )
    upper, lower = out.upper_m[1:], out.lower_m[1:]
    bars = (
        (upper, np.min, "tab:red", "tightest upper bound"),
        (lower, np.max, "tab:green", "largest lower bound"),
    )
    for bounds, pick, colour, label in bars:
        if np.isfinite(bounds).any():
            ax.plot(
                [pick(bounds)] * 2,
                [-2.5, 2.5],
                color=colour,
                lw=3,
                zorder=3,
                label=f"{label} (time-varying)",
            )


def _own_network(ax, env) -> None:
    """An own network in its own x, y: the routes' lanes, every car's rectangle from its pose."""
    sim, geo = env.sim, env.sim.geometry
    for path in [geo.ego_path] + [c.path for c in geo.crossings]:
        ax.plot(*path.points.T, color="0.85", lw=6, solid_capstyle="butt", zorder=0)
    ego_box = geo.ego_path.box(sim.ego.state.position_m)
    ax.add_patch(Polygon(ego_box, color="tab:blue", zorder=4, label="ego"))
    for j, car in enumerate(sim.cars):
        if car.in_network:
            colour = INTENTION_COLOURS[car.label] if env.show_intentions else "0.3"
            box = car.crossing.path.box(car.position_m)
            ax.add_patch(Polygon(box, color=colour, zorder=4))
            ax.text(*box.mean(axis=0) + 2.5, f"car {j + 1}", fontsize=7, zorder=5)
    centre = geo.ego_path.xy(geo.crossings[0].p_cross_ego_m)
    ax.set_xlim(centre[0] - 60, centre[0] + 60)
    ax.set_ylim(centre[1] - 45, centre[1] + 45)
    ax.set_xlabel("x [m] (the network's coordinates)")


def draw_frame(env) -> np.ndarray:
    """uint8 (600, 800, 3) picture of the env's current state."""
    sim, spec = env.sim, env.scenario_spec
    fig = Figure(figsize=(FRAME_SIZE_PX[0] / 100, FRAME_SIZE_PX[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.07, 0.08, 0.9, 0.8))
    if sim.geometry.any_angle:
        _own_network(ax, env)
    else:
        _right_angle(ax, env, spec)
    ax.set_aspect("equal")
    ax.set_ylabel("[m]")
    action = "-" if env.last_action is None else ACTION_LABELS[env.last_action]
    ax.set_title(
        f"{spec.name}  t = {sim.time_s:5.2f} s  ego {sim.ego.state.speed_mps:4.1f} m/s  "
        f"action: {action}  [{sim.outcome.value}]",
        fontsize=10,
    )
    if env.show_intentions:
        for name, colour in INTENTION_COLOURS.items():
            ax.plot([], [], "s", color=colour, label=name.replace("_", " "))
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax.text(  # the numbers are the observation's slots: spawn order, kept for the episode
        0.01,
        0.01,
        "car j: the car of 'follow car j'\n(in order of appearance,\nnot by distance)",
        transform=ax.transAxes,
        fontsize=7,
        color="0.3",
        va="bottom",
    )
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


def _right_angle(ax, env, spec) -> None:
    """A generated scenario along the ego route: x along it, the crossing roads vertical."""
    sim = env.sim
    first, last = sim.geometry.crossings[0].p_cross_ego_m, sim.geometry.crossings[-1].p_cross_ego_m
    x0, x1 = first - 100.0, last + 50.0
    _roads(ax, env, x0, x1)
    ego = sim.ego.state
    ax.add_patch(
        Rectangle(
            (ego.position_m - CAR_LENGTH_M, -CAR_WIDTH_M / 2),
            CAR_LENGTH_M,
            CAR_WIDTH_M,
            color="tab:blue",
            zorder=4,
            label="ego",
        )
    )
    for j, car in enumerate(sim.cars):
        if not car.in_network:
            continue
        colour = INTENTION_COLOURS[car.label] if env.show_intentions else "0.3"
        x, y, w, h = _car_box(car, spec.crossings[car.crossing.index])
        ax.add_patch(Rectangle((x, y), w, h, color=colour, zorder=4))
        ax.text(
            x + 2.5,
            y + h / 2,
            f"car {j + 1}\n{car.speed_mps:.0f} m/s",
            fontsize=7,
            va="center",
            zorder=5,
        )
    _mpc_overlay(ax, env)
    ax.set_xlim(x0, x1)
    reach = max(c.approach_m for c in spec.crossings)
    ax.set_ylim(-reach, reach)
    ax.set_xlabel("position along the ego route [m]")


def show_frame(frame: np.ndarray) -> None:
    """Show a frame in a matplotlib window (render_mode 'human')."""
    import matplotlib.pyplot as plt

    if not plt.get_fignums():
        plt.figure("rlmpc-sumo", figsize=(FRAME_SIZE_PX[0] / 100, FRAME_SIZE_PX[1] / 100))
    plt.clf()
    plt.imshow(frame)
    plt.axis("off")
    plt.pause(0.001)
