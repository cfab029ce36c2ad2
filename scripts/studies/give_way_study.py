"""Is the MPC's give way safe? Always give way on the test episodes, one row per variant.

The variants (docs/design.md, "MPC give way"): the paper's rule, the held give way
(`give_way_until_passed`), its creep prediction (`creep_speed_mps`), the braking terminal
condition (`mpc.terminal_braking`, braking rule "tangent"), and both. In results/give_way_study
the braking rows ran the retired rules "grow" (held_braking, held_creep_braking) and
"fixed_point" (`git checkout 71f6c18` reproduces them); its held_creep_braking_tangent rows are
what held_creep_braking runs now. For each: success, collision and timeout rates
of the fixed give-way action, and the share of collisions whose first decision already had
p_crash = 1 (the hard problem was infeasible from the start: give way was the wrong action).

    python scripts/studies/give_way_study.py --scenario single --episodes 300 --seed 7 \
        --config results/configs/mpc_exact_e10000.toml
"""

import argparse

import pandas as pd
from tqdm import tqdm

from rlmpc_sumo.config import with_env_of, with_overrides
from rlmpc_sumo.control.constraints import GIVE_WAY
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.rollout.episodes import episode_seed
from rlmpc_sumo.train.metrics import wilson

HELD = {"give_way_until_passed": True}
CREEP = {"creep_speed_mps": 3.0, "creep_brake_mps2": 5.0}
# the bound at N on a tangent plane of the shortest stop (mpc.py, `_solve_tangent`); the rule
# is named because a --config may record another (e.g. "fixed_point" with terminal_braking off)
BRAKING = {"terminal_braking": True, "braking_rule": "tangent"}
VARIANTS = {
    "paper": {},
    "held": {"constraints": HELD},
    "held_creep": {"constraints": {**HELD, **CREEP}},
    "held_braking": {"constraints": HELD, "mpc": BRAKING},
    "held_creep_braking": {"constraints": {**HELD, **CREEP}, "mpc": BRAKING},
}


def give_way_episode(env: IntersectionEnv, seed: int) -> tuple[str, bool]:
    """Outcome of one always-give-way episode, and whether its first decision had p_crash."""
    env.reset(seed=seed)
    first_p_crash = None
    while True:
        _, _, terminated, truncated, info = env.step(GIVE_WAY)
        if first_p_crash is None:
            first_p_crash = info["p_crash"] > 0
        if terminated or truncated:
            return info["outcome"], first_p_crash


def study(base: EnvConfig, variants: list[str], episodes: int, seed: int) -> pd.DataFrame:
    rows = []
    for name in variants:
        env = IntersectionEnv(with_overrides(base, VARIANTS[name], f"variant {name}"))
        try:
            runs = [
                give_way_episode(env, episode_seed(seed, k))
                for k in tqdm(range(episodes), desc=name, unit="ep", leave=False)
            ]
        finally:
            env.close()
        outcomes = pd.Series([o for o, _ in runs])
        collided = [first for o, first in runs if o == "collision"]
        rate, lo, hi = wilson(len(collided), episodes)
        rows.append(
            {
                "variant": name,
                "success": (outcomes == "success").mean(),
                "collision": rate,
                "collision_lo": lo,
                "collision_hi": hi,
                "timeout": (outcomes == "timeout").mean(),
                "collisions_infeasible_at_start": (
                    sum(collided) / len(collided) if collided else float("nan")
                ),
            }
        )
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame) -> str:
    lines = [
        "| variant | success | collision [95% CI] | timeout | collisions infeasible at start |",
        "|---|---|---|---|---|",
    ]
    for _, r in table.iterrows():
        lines.append(
            f"| {r.variant} | {r.success:.3f} | {r.collision:.3f} [{r.collision_lo:.3f}, "
            f"{r.collision_hi:.3f}] | {r.timeout:.3f} | {r.collisions_infeasible_at_start:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="single")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7, help="7 = the held-out test seed set")
    ap.add_argument("--config", help="a reproduce TOML: its [train.env] settings are the base")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated")
    args = ap.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; choose from {', '.join(VARIANTS)}")
    base = EnvConfig(scenario=args.scenario, controller="mpc")
    if args.config:
        try:
            base = with_env_of(base, args.config)
        except RlmpcError as err:  # a bad file: say what is wrong, no traceback
            raise SystemExit(f"error: {err}") from None
    table = study(base, variants, args.episodes, args.seed)
    print(
        f"MPC ego, always give way, scenario {args.scenario}, {args.episodes} episodes, "
        f"seed set {args.seed}"
    )
    print(markdown(table))


if __name__ == "__main__":
    main()
