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
from dataclasses import replace

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.env.start_check import unstoppable_start as infeasible
from rlmpc_sumo.presets import env_config
from rlmpc_sumo.rollout.episodes import episode_seed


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
