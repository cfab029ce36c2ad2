"""Benchmark: env control steps/s with the MPC ego and with the SM ego, in one run.

    python scripts/bench/bench_env.py [--episodes 40] [--scenario double]

Two action policies: uniformly random over the allowed actions (many infeasible MPC problems)
and always take way. Reports the median over episodes of control steps per wall second, and the
MPC's solve-time median/p99 and the share of its control steps solved more than once. The egos:
SM; the MPC with the paper's give way (`mpc`); the MPC of `train` / `reproduce` (`mpc-safe`: the
safe give way, whose braking terminal condition puts the bound at N on a tangent plane of the
shortest stop, braking rule "tangent"; docs/design.md, "MPC give way"; the egos of the braking
rules before it, retired, run at 71f6c18); and `mpc-safe-mask`, `mpc-safe` with
`infeasible_mask` (its what-if solves of every allowed action at each decision count in steps/s,
not in the solve times, which are the driving solves; the fallback "all" reads no violation) and
`mpc-safe-layer` (the mask with the least-violation fallback: the default evaluation layer).
`--egos` picks a subset (the SM ego always runs: the ratio needs it), `--policies` the policies.
`mpc-mask` is `mpc` with `infeasible_mask`; `--full-solve-mask` decides the masks as before
feasibility certificates (one full solve per allowed action, `IntersectionEnv.full_solve_mask`),
and the mask egos' "certified" column says which share of the allowed actions a certificate
decided without a solve (control/feasibility.py), "no solve" the share answered without any
(certified, refuted, or the same bounds as one solved). Run it from this checkout against
another one with PYTHONPATH=<that checkout> (columns the other lacks read nan); steps/s per
episode: median and the 10 % quantile (slow episodes), per wall second or with `--cpu-time` per
CPU second of the process (on a shared machine)."""

import argparse
import statistics
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from rlmpc_sumo.env import EnvConfig, IntersectionEnv
from rlmpc_sumo.train.trainer import chosen_env

EGOS = ("sm", "mpc", "mpc-mask", "mpc-safe", "mpc-safe-mask", "mpc-safe-layer")
POLICIES = ("random", "take_way")


def env_config(ego: str, scenario: str) -> EnvConfig:
    """sm, mpc: the paper's env; mpc-safe: the MPC with the train/reproduce defaults;
    mpc-safe-mask: the same with `infeasible_mask`; mpc-safe-layer: with the default
    evaluation layer (the mask and the least-violation fallback, `SafetyConfig`)."""
    if ego == "mpc-safe-layer":  # the default evaluation layer: the mask, least violation
        cfg = replace(chosen_env(), scenario=scenario, controller="mpc")
        return replace(cfg, infeasible_mask=True, infeasible_fallback="least_violation")
    if ego.startswith("mpc-safe"):
        cfg = replace(chosen_env(), scenario=scenario, controller="mpc")
        return replace(cfg, infeasible_mask=ego == "mpc-safe-mask")
    return EnvConfig(scenario=scenario, controller=ego[:3], infeasible_mask=ego == "mpc-mask")


def episode_rate(env: IntersectionEnv, seed: int, rng, policy: str, clock) -> float:
    """Control steps per `clock` second of one episode from `seed`: random allowed actions
    drawn from `rng`, or always take way."""
    _, info = env.reset(seed=seed)
    t0 = clock()
    while True:
        mask = info["action_mask"]
        action = int(rng.choice(np.flatnonzero(mask))) if policy == "random" else 0
        _, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    return env.sim.step_count / (clock() - t0)


def run(
    ego: str,
    scenario: str,
    episodes: int,
    policy: str,
    full_solve_mask=False,
    clock=time.perf_counter,
) -> dict:
    env = IntersectionEnv(env_config(ego, scenario))
    env.full_solve_mask = full_solve_mask
    rng = np.random.default_rng(0)
    rates, solves, counts = [], [], []
    try:
        for ep in range(episodes):
            rates.append(episode_rate(env, ep, rng, policy, clock))
            solves.extend(env.stats.solve_times_s)
            counts.extend(env.stats.solves)
    finally:
        env.close()
    how = sum((getattr(c, "mask_counts", Counter()) for c in env._controllers.values()), Counter())
    out = {
        "steps_per_s": statistics.median(rates),
        "steps_per_s_p10": float(np.quantile(rates, 0.1)),
    }
    if sum(how.values()):  # the mask's answers: certified, repeated, refuted, decided, solved
        out["certified_share"] = how["certified"] / sum(how.values())
        out["no_solve_share"] = (how["certified"] + how["repeated"] + how["refuted"]) / sum(
            how.values()
        )
    if solves:
        ms = np.asarray(solves) * 1e3
        out.update(solve_median_ms=float(np.median(ms)), solve_p99_ms=float(np.percentile(ms, 99)))
        out["resolved_share"] = float(np.mean(np.asarray(counts) > 1))  # steps solved > once
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--scenario", default="double")
    ap.add_argument("--egos", default=",".join(EGOS), help=f"comma-separated subset of {EGOS}")
    ap.add_argument("--policies", default=",".join(POLICIES), help=f"subset of {POLICIES}")
    ap.add_argument(
        "--full-solve-mask", action="store_true", help="the masks as before certificates"
    )
    ap.add_argument(
        "--cpu-time",
        action="store_true",
        help="steps per CPU second of this process (SUMO runs in it): less moved by other load",
    )
    args = ap.parse_args()
    policies = [p for p in POLICIES if p in args.policies.split(",")]
    egos = ["sm"] + [e for e in EGOS[1:] if e in args.egos.split(",")]
    unknown = set(args.egos.split(",")) - set(EGOS)
    if unknown:
        ap.error(f"unknown ego(s) {sorted(unknown)}; choose from {EGOS}")
    mask = "full solves" if args.full_solve_mask else "certificates"
    per = "CPU" if args.cpu_time else "wall"
    print(
        f"scenario {args.scenario}, {args.episodes} episodes per row, 1 process, masks by {mask}, "
        f"steps per {per} second"
    )
    print(
        f"{'controller':>13} {'policy':>9} {'ctrl steps/s':>13} {'p10 steps/s':>12} "
        f"{'solve med ms':>13} {'solve p99 ms':>13} {'re-solved':>10} {'certified':>10} "
        f"{'no solve':>9}"
    )
    results = {}
    nan = float("nan")
    for policy in policies:
        for controller in egos:
            clock = time.process_time if args.cpu_time else time.perf_counter
            r = run(controller, args.scenario, args.episodes, policy, args.full_solve_mask, clock)
            results[(controller, policy)] = r
            print(
                f"{controller:>13} {policy:>9} {r['steps_per_s']:13,.0f} "
                f"{r['steps_per_s_p10']:12,.0f} {r.get('solve_median_ms', nan):13.3f} "
                f"{r.get('solve_p99_ms', nan):13.2f} {r.get('resolved_share', nan):10.1%} "
                f"{r.get('certified_share', nan):10.1%} {r.get('no_solve_share', nan):9.1%}"
            )
    for policy in policies:
        for mpc in egos[1:]:
            ratio = results[("sm", policy)]["steps_per_s"] / results[(mpc, policy)]["steps_per_s"]
            print(f"SM/{mpc} steps/s ratio ({policy}): {ratio:.1f}x")


if __name__ == "__main__":
    main()
