"""How many episodes of an env start where a driver could not stop: the ego before its first
conflict zone (the MPC's braking: jerk ramp to a_min, control/braking.py), a background car
before its stop line (at TrafficConfig.spawn_brake_mps2), or above its road's speed limit.

    python scripts/studies/infeasible_starts.py --config results/configs/protocol_v3.toml \
        --scenario single --seed 7 --episodes 300

`--config` (a reproduce TOML: its [train.env] table) on the default preset, as `reproduce`
builds it; without it, the default preset's env itself. Episode i resets with
episode_seed(seed, i), as an evaluation does (seed 7: a reproduction's test set).
"""

import argparse
import math
from dataclasses import replace

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.control.braking import shortest_stop
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.rollout.episodes import episode_seed


def infeasible(env) -> tuple[bool, bool]:
    """(ego, any background car) of the env's current episode start where no stop is possible."""
    cfg, sim = env.cfg, env.sim
    ego, first = sim.ego.state, sim.geometry.crossings[0]
    room = first.p_cross_ego_m - first.ego_enter_m - ego.position_m
    need = shortest_stop(ego.speed_mps, 0.0, cfg.mpc.j_max_mps3, cfg.mpc.a_min_mps2)[0]
    limit = sim.geometry.ego_speed_limit_mps(cfg.episode.network_speed_limit)
    ego_bad = need > room + 1e-9 or ego.speed_mps > limit + 1e-9
    cars_bad = False
    for car in sim.cars:
        car_room = car.stop_line_m - cfg.traffic.stop_margin_m - car.position_m
        v_max = math.sqrt(2 * cfg.traffic.spawn_brake_mps2 * max(car_room, 0.0))
        cars_bad |= car.speed_mps > min(v_max, car.crossing.speed_limit_mps) + 1e-9
    return ego_bad, cars_bad


def count(cfg, seed: int, episodes: int) -> dict:
    env = IntersectionEnv(replace(cfg, controller="sm"))  # spawning only: no MPC needed
    ego = cars = either = 0
    try:
        for i in range(episodes):
            env.reset(seed=episode_seed(seed, i))
            e, c = infeasible(env)
            ego, cars, either = ego + e, cars + c, either + (e or c)
    finally:
        env.close()
    return {"episodes": episodes, "ego": ego, "cars": cars, "either": either}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="reproduce TOML whose [train.env] to use")
    parser.add_argument("--scenario", default="single")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--episodes", type=int, default=300)
    args = parser.parse_args(argv)
    cfg = env_config()
    if args.config:
        cfg = with_env_of(cfg, args.config)
    cfg = replace(cfg, scenario=args.scenario)
    n = count(cfg, args.seed, args.episodes)
    print(
        f"{args.scenario}, seed {args.seed}, {n['episodes']} episodes: no stop possible for the "
        f"ego in {n['ego']}, for a background car in {n['cars']}, for either in {n['either']} "
        f"({100 * n['either'] / n['episodes']:.1f} %)"
    )


if __name__ == "__main__":
    main()
