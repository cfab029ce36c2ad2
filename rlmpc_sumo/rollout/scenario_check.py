"""`rlmpc-sumo scenarios check`: is a scenario worth training on? Before anyone trains, run
every fixed action on the same sampled episodes (simulate's batches, `run_action_batch`) and
say what a user needs to know:

- the hindsight ceiling: the share of episodes some fixed action survives (what the trainer's
  eval_fixed_actions.csv and a reproduction's baselines give; `fixed_action_wins`); an
  episode no fixed action survives is a start no decision can save;
- collisions with "give way" always and when they happen: one in the first seconds hits a
  waiting (or not yet stopped) ego, a spawn problem more than a decision problem;
- background-background collisions, from SUMO's own collision output of the same episodes,
  and those between cars of different routes from episodes.csv's bg_overlaps (cosim's check);
- the spawn ranges and speeds drawn, and the conflict zones of the geometry.

Degenerate (exit 1) when the ceiling is below `min_ceiling` or "give way" collides in the first
`early_s` seconds in more than `max_early_give_way` of the episodes.
"""

import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig, validate_config
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.presets import chosen_env
from rlmpc_sumo.rollout.diagnostics import fixed_action_wins
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.rundir import prepare_run_dir, strict_json, write_run_info
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.sim.cosim import EGO_ID
from rlmpc_sumo.sim.sumo_session import episode_output_name, output_files


@dataclass
class CheckConfig:
    """What `scenarios check` samples and when it calls a scenario degenerate."""

    scenario: str = "single"  # scenario name, family ("double") or path to a .toml spec
    episodes: int = 100  # sampled episodes; each fixed action runs on all of them
    seed: int = 1  # episode k has seed episode_seed(seed, k), as in simulate and evaluations
    env: EnvConfig = field(default_factory=chosen_env)  # the default preset's env (`train`'s)
    actions: tuple[str, ...] = ACTION_NAMES  # the fixed actions of the hindsight ceiling
    min_ceiling: float = 0.9  # below this share of survivable episodes: degenerate
    early_s: float = 2.0  # [s] a give-way collision this early is a start no one could survive
    max_early_give_way: float = 0.02  # above this share of episodes: degenerate


def validate(cfg: CheckConfig) -> None:
    if cfg.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {cfg.episodes}")
    unknown = sorted(set(cfg.actions) - set(ACTION_NAMES))
    if unknown or "give_way" not in cfg.actions:
        raise ConfigError(
            f"actions must include give_way and name only {', '.join(ACTION_NAMES)}; got "
            f"{list(cfg.actions)}"
        )
    validate_config(cfg.env)


def run_check(cfg: CheckConfig, out: Path, show_progress: bool = True) -> dict:
    """Run every fixed action on the same episodes into OUT/actions/ACTION/ (episodes.csv,
    trips.csv, sumo/episode_K.collision.xml) and return the summary (`summarize`)."""
    validate(cfg)
    scenarios = load_scenarios(cfg.scenario)  # a bad name or spec fails before any run
    env = replace(cfg.env, scenario=cfg.scenario)
    if (Path(out) / "actions").exists():
        raise ConfigError(f"{out} already holds a check; choose a new --out")
    out = prepare_run_dir(out)
    write_run_info(out, cfg, cfg.seed)
    frames = {}
    for k, action in enumerate(cfg.actions):
        if show_progress:  # which of the batches the bar below is
            tqdm.write(f"fixed action {k + 1}/{len(cfg.actions)}: {action}", file=sys.stderr)
        folder = out / "actions" / action
        sumo = replace(env.sumo, outputs=("collision",), output_dir=str(folder / "sumo"))
        run_action_batch(
            replace(env, sumo=sumo), action, cfg.episodes, cfg.seed, folder, cfg, show_progress
        )
        frames[action] = pd.read_csv(folder / "episodes.csv").sort_values("episode")
    summary = summarize(cfg, frames, background_collisions(out, cfg), scenarios)
    (out / "check.json").write_text(strict_json(summary, indent=2) + "\n")
    (out / "check.md").write_text("\n".join(["# scenarios check", "", *report_lines(summary), ""]))
    return summary


def background_collisions(out: Path, cfg: CheckConfig) -> dict | None:
    """Background-background collisions over all fixed-action episodes: episodes with one in
    SUMO's collision output (pairs without the ego), and episodes in which cars of different
    routes overlapped (episodes.csv's bg_overlaps, cosim's Python box check); None where an
    episode's file is missing (not measured)."""
    with_one = across = 0
    for action in cfg.actions:
        folder = out / "actions" / action
        across += int((pd.read_csv(folder / "episodes.csv")["bg_overlaps"] > 0).sum())
        for k in range(cfg.episodes):
            path = output_files(folder / "sumo", episode_output_name(k), ("collision",))
            if not path["collision"].is_file():
                return None
            with_one += any(
                EGO_ID not in (c.get("collider"), c.get("victim"))
                for c in ET.parse(path["collision"]).getroot().iter("collision")
            )
    return {
        "episodes_with": with_one,
        "episodes_with_different_routes": across,
        "episodes": cfg.episodes * len(cfg.actions),
    }


def summarize(cfg: CheckConfig, frames: dict, background: dict | None, scenarios) -> dict:
    """The numbers `scenarios check` prints, from each fixed action's episodes.csv."""
    wins = fixed_action_wins({a: f["outcome"].to_numpy() for a, f in frames.items()})
    gw = frames["give_way"]
    hit = gw[gw["outcome"] == "collision"]
    early = int((hit["episode_time_s"] <= cfg.early_s).sum())
    n = len(gw)
    env = cfg.env
    summary = {
        "scenario": cfg.scenario,
        "controller": env.controller,
        "episodes": n,
        "seed": cfg.seed,
        "hindsight_ceiling": float(wins.mean()),
        "no_fixed_action_survives": int((~wins).sum()),
        "success_rate": {a: float((f["outcome"] == "success").mean()) for a, f in frames.items()},
        "give_way_collisions": len(hit),
        "give_way_collision_rate": len(hit) / n,
        "give_way_collision_time_s": _quantiles(hit["episode_time_s"]),
        "give_way_early_collisions": early,
        "give_way_early_rate": early / n,
        "early_s": cfg.early_s,
        "background_collisions": background,
        "spawn": {
            "ego_speed_mps": list(env.episode.ego_spawn_speed_mps),
            "ego_distance_m": list(env.episode.ego_spawn_distance_m),
            "ego_measured_from": env.episode.spawn_measured_from,
            "ego_speed_limit_mps": sorted(
                {g.ego_speed_limit_mps(env.episode.network_speed_limit) for _, g in scenarios}
            ),
            "feasible_start": [env.episode.feasible_start, env.traffic.feasible_start],
            "ego_stop_distance_m": max(env.episode.ego_spawn_speed_mps) ** 2
            / (2 * abs(env.mpc.a_min_mps2)),
            "a_min_mps2": env.mpc.a_min_mps2,
            "cars": [env.traffic.min_cars, env.traffic.max_cars],
            "car_speed_mps": list(env.traffic.spawn_speed_mps),
            "car_distance_m": list(env.traffic.spawn_distance_m),
            "car_measured_from": env.traffic.spawn_measured_from,
        },
        "conflict_zones": {
            geo.name: [
                {
                    "crossing": c.index,
                    "route": " ".join(c.route_edges),
                    "point_m": c.p_cross_ego_m,
                    "zone_m": [c.p_cross_ego_m - c.ego_enter_m, c.p_cross_ego_m + c.ego_clear_m],
                }
                for c in geo.crossings
            ]
            for _, geo in scenarios
        },
    }
    if any(geo.any_angle for _, geo in scenarios):  # own networks measure to the junction
        for key in ("ego_measured_from", "car_measured_from"):
            if summary["spawn"][key] == "crossing":
                summary["spawn"][key] = "junction start"
    summary["degenerate"] = degenerate_reasons(cfg, summary)
    return summary


def _quantiles(times: pd.Series) -> dict | None:
    if times.empty:
        return None
    q = np.quantile(times.to_numpy(float), [0.0, 0.5, 1.0])
    return {"min": float(q[0]), "median": float(q[1]), "max": float(q[2])}


def degenerate_reasons(cfg: CheckConfig, s: dict) -> list[str]:
    """Why the scenario is not worth training on (empty: it is)."""
    reasons = []
    if s["hindsight_ceiling"] < cfg.min_ceiling:
        reasons.append(
            f"hindsight ceiling {s['hindsight_ceiling']:.3f} < {cfg.min_ceiling}: no fixed "
            f"action survives {s['no_fixed_action_survives']} of {s['episodes']} episodes"
        )
    if s["give_way_early_rate"] > cfg.max_early_give_way:
        reasons.append(
            f"'give way' collides within {cfg.early_s:g} s in {s['give_way_early_rate']:.1%} "
            f"of the episodes (> {cfg.max_early_give_way:.1%}): starts too close or too fast "
            "to stop"
        )
    return reasons


def _on_off(flags: list[bool]) -> str:
    """'ego and cars', 'ego only', 'cars only' or 'off' (EpisodeConfig / TrafficConfig)."""
    ego, cars = flags
    return {
        (True, True): "ego and cars",
        (True, False): "ego only",
        (False, True): "cars only",
    }.get((ego, cars), "off")


def _where(measured_from: str) -> str:
    return {"crossing": "crossing point", "route_start": "route start"}.get(
        measured_from, measured_from
    )


def report_lines(s: dict) -> list[str]:
    """The summary as a user reads it (printed, and check.md)."""
    sp = s["spawn"]
    t = s["give_way_collision_time_s"]
    bg = s["background_collisions"]
    rates = ", ".join(f"{a} {r:.2f}" for a, r in s["success_rate"].items())
    lines = [
        f"scenario {s['scenario']}: {s['episodes']} episodes, seed {s['seed']}, "
        f"{s['controller']} ego, every fixed action on each",
        f"hindsight ceiling: {s['hindsight_ceiling']:.3f} (no fixed action survives "
        f"{s['no_fixed_action_survives']} of {s['episodes']})",
        f"success per fixed action: {rates}",
        f"'give way' always: {s['give_way_collisions']} collisions "
        f"({s['give_way_collision_rate']:.1%}), {s['give_way_early_collisions']} of them in the "
        f"first {s['early_s']:g} s ({s['give_way_early_rate']:.1%} of the episodes)"
        + (
            f"; at {t['min']:.2f} / {t['median']:.2f} / {t['max']:.2f} s (min/median/max)"
            if t
            else ""
        ),
        "background-background collisions: "
        + (
            f"in {bg['episodes_with']} of {bg['episodes']} episodes "
            f"({1000 * bg['episodes_with'] / bg['episodes']:.1f} per 1,000), "
            f"{bg['episodes_with_different_routes']} between cars of different routes "
            "(SUMO's collision output; different routes: the Python box check)"
            if bg
            else "not measured"
        ),
        f"ego spawn: {sp['ego_speed_mps'][0]:g}-{sp['ego_speed_mps'][1]:g} m/s, "
        f"{sp['ego_distance_m'][0]:g}-{sp['ego_distance_m'][1]:g} m from the "
        f"{_where(sp['ego_measured_from'])} (speed limit "
        f"{', '.join(f'{v:g}' for v in sp['ego_speed_limit_mps'])} m/s; a stop from "
        f"{sp['ego_speed_mps'][1]:g} m/s at {abs(sp['a_min_mps2']):g} m/s^2 needs "
        f"{sp['ego_stop_distance_m']:.1f} m; feasible starts: "
        f"{_on_off(sp.get('feasible_start', [False, False]))}"
        + (
            ", each drawn speed mapped under its road's limit and lowered where no stop is possible"
            if any(sp.get("feasible_start", []))
            else ""
        )
        + ")",
        f"background cars: {sp['cars'][0]}-{sp['cars'][1]}, {sp['car_speed_mps'][0]:g}-"
        f"{sp['car_speed_mps'][1]:g} m/s, {sp['car_distance_m'][0]:g}-"
        f"{sp['car_distance_m'][1]:g} m from the {_where(sp['car_measured_from'])}",
        "conflict zones (ego front position along its route):",
    ]
    for name, zones in s["conflict_zones"].items():
        for z in zones:
            lines.append(
                f"  {name} crossing {z['crossing']}: {z['zone_m'][0]:.2f}-{z['zone_m'][1]:.2f} m "
                f"(crossing point {z['point_m']:.2f} m; route {z['route']})"
            )
    lines.append(
        "degenerate: " + "; ".join(s["degenerate"]) if s["degenerate"] else "ok: not degenerate"
    )
    return lines
