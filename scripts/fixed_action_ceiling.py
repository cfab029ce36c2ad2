"""How many evaluation episodes can be solved at all? Runs every fixed action (take way, give
way, follow car 1..4; a follow of an absent car gives way) on the evaluation seed set and
reports each one's success rate and the share of episodes that at least one of them solves:
a rough lower bound on what a switching policy can reach with that controller.

    python scripts/fixed_action_ceiling.py --controller sm --scenario single --episodes 300
    python scripts/fixed_action_ceiling.py --controller sm --scenario single \
        --config results/configs/protocol_e10000.toml      # the env of a reproduction config
    python scripts/fixed_action_ceiling.py --controller mpc --actions give_way --seed 7 \
        --config results/configs/give_way_until_passed.toml  # one action, the test seed set
"""

import argparse
import tempfile
from pathlib import Path

import pandas as pd

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig
from rlmpc_sumo.rollout.simulate import run_action_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--controller", default="sm", choices=["sm", "mpc"])
    ap.add_argument("--scenario", default="single")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2019, help="2019 = the evaluation seed set")
    ap.add_argument("--config", help="a reproduce TOML: its [train.env] settings are used")
    ap.add_argument("--actions", default=",".join(ACTION_NAMES), help="comma-separated")
    args = ap.parse_args()
    actions = [a.strip() for a in args.actions.split(",") if a.strip()]
    unknown = sorted(set(actions) - set(ACTION_NAMES))
    if unknown:
        raise SystemExit(f"unknown action(s) {unknown}; choose from {', '.join(ACTION_NAMES)}")
    env = EnvConfig(scenario=args.scenario, controller=args.controller)
    if args.config:
        env = with_env_of(env, args.config)
    outcomes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for action in actions:
            run_action_batch(
                env, action, args.episodes, args.seed, Path(tmp) / action, {}, show_progress=False
            )
            ep = pd.read_csv(Path(tmp) / action / "episodes.csv").set_index("episode")
            outcomes[action] = ep["outcome"]
    table = pd.DataFrame(outcomes)
    print(
        f"{args.controller} ego, scenario {args.scenario}, {args.episodes} episodes, "
        f"seed set {args.seed}"
    )
    for action in actions:
        col = table[action]
        print(
            f"  {action:9s} success {(col == 'success').mean():.3f}  collision "
            f"{(col == 'collision').mean():.3f}  timeout {(col == 'timeout').mean():.3f}"
        )
    solved = (table == "success").any(axis=1).mean()
    print(f"  solved by at least one of these fixed actions: {solved:.3f}")


if __name__ == "__main__":
    main()
