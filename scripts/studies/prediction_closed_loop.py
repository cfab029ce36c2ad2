"""Does the MPC with the prediction layer give way safely? Hold "give way" on every decision
(`--policy give_way`; or a random allowed action, `random`) in the default env (the default
preset with the default safety layer, the infeasible mask and least-violation fallback: under
a held action they only count, the action is executed as it is) or protocol v3's (`--env
protocol_v3`, the same mask and fallback) under each prediction, on the same episodes; per
prediction: collisions (and how many of them started where the ego could not stop:
env/start_check.py) and timeouts with Wilson 95 % intervals, and the share of
decisions at which every allowed action was infeasible.

    python scripts/studies/prediction_closed_loop.py --scenario single --episodes 200 --seed 9 \
        --out results/prediction_closed_loop/single

Writes OUT.csv (one row an episode) and OUT.md (the table); --variants picks predictions.
"""

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.config import with_env_of
from rlmpc_sumo.control.constraints import GIVE_WAY
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.env.start_check import unstoppable_start
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.rollout.episodes import episode_rng, episode_seed
from rlmpc_sumo.train.metrics import wilson
from rlmpc_sumo.train.trainer import chosen_env

VARIANTS = {
    "constant_velocity": PredictionConfig(),
    "intention": PredictionConfig(model="intention"),
    "intention_calibrated": PredictionConfig(model="intention", calibrated=True),
}


PROTOCOL_V3 = Path(__file__).resolve().parents[2] / "results/configs/protocol_v3.toml"
ENVS = {
    # the default preset's env with the default safety layer (presets.chosen_safety: how a
    # trained agent is scored; chosen_env() itself has the mask off)
    "default": lambda: replace(
        chosen_env(), infeasible_mask=True, infeasible_fallback="least_violation"
    ),
    # as `reproduce` ran it: the default preset's env with the TOML's [train.env] on top
    "protocol_v3": lambda: replace(
        with_env_of(chosen_env(), PROTOCOL_V3),
        infeasible_mask=True,
        infeasible_fallback="least_violation",
    ),
}
POLICIES = ("give_way", "random")


def episode(env: IntersectionEnv, seed: int, rng) -> dict:
    """One episode; `rng` None: give way at every decision, else a random allowed action."""
    _, info = env.reset(seed=seed)
    ego_cannot_stop = unstoppable_start(env)[0]  # a start no prediction saves
    decisions = 0
    while True:
        mask = info["action_mask"]
        action = GIVE_WAY if rng is None else int(rng.choice(np.flatnonzero(mask)))
        _, _, terminated, truncated, info = env.step(action)
        decisions += 1
        if terminated or truncated:
            break
    s = env.stats
    return {
        "outcome": info["outcome"],
        "time_s": round(info["time_s"], 3),
        "decisions": decisions + 1,  # the reset's mask is a decision's too
        "infeasible_all": s.infeasible_all,
        "infeasible_masked": s.infeasible_masked,
        "p_crash_decisions": s.p_crash_decisions,
        "ego_start_infeasible": ego_cannot_stop,
    }


def run(scenario, variant, episodes, seed, env_name="default", policy="give_way", threshold=None):
    pred = VARIANTS[variant]
    if threshold is not None:
        pred = replace(pred, mode_threshold=threshold)
    cfg = replace(ENVS[env_name](), scenario=scenario, prediction=pred)
    env = IntersectionEnv(cfg)
    t0 = time.perf_counter()
    try:
        rows = []
        for k in range(episodes):
            rng = None if policy == "give_way" else episode_rng(seed, k)
            rows.append(
                {"variant": variant, "episode": k, **episode(env, episode_seed(seed, k), rng)}
            )
    finally:
        env.close()
    out = pd.DataFrame(rows)
    out.attrs["wall_s"] = time.perf_counter() - t0
    return out


def pct(k: int, n: int) -> str:
    p, lo, hi = wilson(k, n)
    return f"{100 * p:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def table(parts, scenario, seed, env_name="default", policy="give_way") -> str:
    """The markdown table of the variants' runs (each part one variant, attrs["wall_s"])."""
    what = "Always give way" if policy == "give_way" else "A random allowed action"
    lines = [
        f"{what}, {env_name} env, {scenario}, seed set {seed} ({len(parts[0])} episodes "
        "per row); % with Wilson 95 %.",
        "",
        "| prediction | collision % | of them from an infeasible ego start | timeout % | "
        "all-infeasible decisions % | all-infeasible vs constant velocity | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    base = None
    for g in parts:
        n, col = len(g), int((g["outcome"] == "collision").sum())
        unsaved = int(((g["outcome"] == "collision") & g["ego_start_infeasible"]).sum())
        to = int((g["outcome"] == "timeout").sum())
        k, dec = int(g["infeasible_all"].sum()), int(g["decisions"].sum())
        rate = k / dec
        base = rate if base is None else base
        ratio = f"{rate / base:.2f}x" if base > 0 else "n/a"
        lines.append(
            f"| {g['variant'].iloc[0]} | {pct(col, n)} | {unsaved} | {pct(to, n)} | {pct(k, dec)} "
            f"({k} of {dec}) | {ratio} | {g.attrs['wall_s']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="single")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--env", default="default", choices=list(ENVS))
    ap.add_argument("--policy", default="give_way", choices=POLICIES)
    ap.add_argument(
        "--mode-threshold", type=float, help="PredictionConfig.mode_threshold (default: its own)"
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {', '.join(VARIANTS)}")
    parts = []
    for v in args.variants.split(","):
        parts.append(
            run(args.scenario, v, args.episodes, args.seed, args.env, args.policy,
                args.mode_threshold)
        )  # fmt: skip
        print(f"{v}: {parts[-1]['outcome'].value_counts().to_dict()}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(parts, ignore_index=True).to_csv(args.out.with_suffix(".csv"), index=False)
    text = table(parts, args.scenario, args.seed, args.env, args.policy)
    if args.mode_threshold is not None:
        text += f"\nmode_threshold = {args.mode_threshold}\n"
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
