"""Benchmark: simulated seconds per wall second of this env beside highway-env's intersection,
in one run, alternating, so both see the same machine load.

    python scripts/bench/bench_highway.py [--episodes 10] [--rounds 3] [--scenario double]

Rows: highway-env's ``intersection-v0`` (its default config, random actions; skipped with a
note when highway-env is not installed: ``pip install -e '.[bench]'``), and this env as
`train` builds it (the default preset, MPC ego) without and with the infeasible mask (the
default evaluation layer: the mask with the least-violation fallback), random actions among the
allowed ones. Each round runs every row for
``--episodes`` episodes; reported: the median over all episodes of simulated time / wall time
(highway-env: 1 / policy_frequency s per step; here: the control steps times dt), the wall
time per simulated second (median and p99) and each row's median over highway-env's.
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_env beside this script
from bench_env import env_config, episode_rate  # noqa: E402

from rlmpc_sumo.env import IntersectionEnv  # noqa: E402

ROWS = ("highway-env", "mpc", "mpc-mask")
clock = time.perf_counter  # [s] the episodes' wall clock (a test replaces it)


def highway_env():
    """highway-env's intersection-v0, or None when highway-env is not installed."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers its envs)
    except ImportError:
        return None
    return gym.make("intersection-v0")


def _highway_episode(env, seed: int) -> float:
    """Simulated seconds per wall second of one random-action episode of highway-env."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    dt = 1.0 / env.unwrapped.config["policy_frequency"]
    t0, steps, done = clock(), 0, False
    while not done:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps, done = steps + 1, term or trunc
    return steps * dt / (clock() - t0)


def _own_episode(env: IntersectionEnv, seed: int, rng: np.random.Generator) -> float:
    """Simulated seconds per wall second of one episode of this env, random allowed actions."""
    return episode_rate(env, seed, rng, "random", clock) * env.sim.dt_s


def measure(episodes: int, rounds: int, scenario: str) -> dict[str, list[float]]:
    """Per row, the simulated s / wall s of every episode (rows alternate round by round)."""
    envs = {
        "highway-env": highway_env(),
        "mpc": IntersectionEnv(env_config("mpc-safe", scenario)),
        "mpc-mask": IntersectionEnv(env_config("mpc-safe-layer", scenario)),
    }
    rates = {row: [] for row, env in envs.items() if env is not None}
    rng = np.random.default_rng(0)
    try:
        for _ in range(episodes):  # warm-up: JIT caches, SUMO start, first allocations
            for row in rates:
                _run_one(row, envs[row], 10_000, rng)
        for r in range(rounds):
            for row in rates:
                for ep in range(episodes):
                    rates[row].append(_run_one(row, envs[row], r * episodes + ep, rng))
    finally:
        for env in envs.values():
            if env is not None:
                env.close()
    return rates


def _run_one(row: str, env, seed: int, rng) -> float:
    if row == "highway-env":
        return _highway_episode(env, seed)
    return _own_episode(env, seed, rng)


def report(rates: dict[str, list[float]]) -> list[str]:
    """The table's lines: per row the median of simulated s / wall s, the wall time per
    simulated second (median, p99 over episodes) and the median over highway-env's."""
    base = statistics.median(rates["highway-env"]) if "highway-env" in rates else None
    lines = [
        f"{'env':>12} {'episodes':>9} {'sim s / wall s':>15} {'wall ms / sim s':>16} "
        f"{'p99':>8} {'x highway':>10}"
    ]
    for row, values in rates.items():
        median = statistics.median(values)
        wall_ms = 1e3 / np.asarray(values)
        ratio = f"{median / base:10.2f}" if base else f"{'-':>10}"
        lines.append(
            f"{row:>12} {len(values):>9} {median:15.1f} {np.median(wall_ms):16.1f} "
            f"{np.percentile(wall_ms, 99):8.1f} {ratio}"
        )
    if base is None:
        lines.append("highway-env is not installed (pip install -e '.[bench]'): its row is skipped")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per row and round")
    ap.add_argument("--rounds", type=int, default=3, help="rounds; rows alternate in each")
    ap.add_argument("--scenario", default="double")
    args = ap.parse_args()
    if args.episodes < 1 or args.rounds < 1:
        ap.error("--episodes and --rounds must be >= 1")
    print(f"scenario {args.scenario}, {args.rounds} rounds x {args.episodes} episodes per row")
    print("\n".join(report(measure(args.episodes, args.rounds, args.scenario))))


if __name__ == "__main__":
    main()
