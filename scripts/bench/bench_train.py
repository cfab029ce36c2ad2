"""Benchmark: training throughput (control steps/s, learner updates/s) with 1 and 2 rollout
workers, and the wall time of an N-episode run extrapolated to 10,000 episodes.

    python scripts/bench/bench_train.py --controller mpc --episodes 200 --workers 1 2
    python scripts/bench/bench_train.py --controller mpc --episodes 1000 --workers 2   # the 1k run
    python scripts/bench/bench_train.py --controller sm --episodes 300 --workers 1 \
        --ensemble-size 1 3

Evaluation is switched off (eval_every > episodes) so only training is timed. Numbers come
from timing.json, which the trainer writes: rollout time (workers busy, learner waiting) and
learn time (replay sampling + updates) are measured separately.
"""

import argparse
import itertools
import json
import tempfile
import time
from pathlib import Path

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.train.trainer import TrainConfig, train

LEARNING_STARTS = 2000  # [transitions] learning from ~130 episodes on


def bench(
    controller: str, scenario: str, episodes: int, workers: int, seed: int, ensemble: int = 1
) -> dict:
    cfg = TrainConfig(
        episodes=episodes,
        seed=seed,
        workers=workers,
        eval_every=episodes + 1,
        eval_episodes=1,
        checkpoint_every=max(episodes, 100),
        env=EnvConfig(scenario=scenario, controller=controller),
        # the paper-literal learner (0.25 updates per decision, uniform replay), as measured
        # in docs/results.md; the `train` default makes 0.5 updates per decision
        dqn=DQNConfig(learning_starts=LEARNING_STARTS),  # learning early, as in a steady state
        net=QNetConfig(ensemble_size=ensemble),
        eval_fixed_actions=(),
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train(cfg, Path(tmp) / "run", show_progress=False, short_run_options="raise --episodes")
        wall = time.perf_counter() - t0
        timing = json.loads((Path(tmp) / "run" / "timing.json").read_text())
    # timing.json includes the final evaluation's episode in eval_s; it is not counted here
    return {"workers": workers, "ensemble": ensemble, "wall_s": wall, **timing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--controller", default="mpc", choices=["mpc", "sm"])
    ap.add_argument("--scenario", default="single")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--ensemble-size", type=int, nargs="+", default=[1], help="Q-networks (QNetConfig)"
    )
    args = ap.parse_args()
    print(f"{args.controller} agent, scenario {args.scenario}, {args.episodes} episodes")
    print(
        f"{'workers':>7} {'Q-nets':>6} {'wall s':>8} {'ep/s':>6} {'ctrl steps/s':>13} "
        f"{'updates':>8} {'updates/s':>10} {'rollout %':>9} {'learn %':>8} {'10k eps [h]':>11}"
    )
    unlearned = []
    for w, k in itertools.product(args.workers, args.ensemble_size):
        r = bench(args.controller, args.scenario, args.episodes, w, args.seed, k)
        busy = r["rollout_s"] + r["learn_s"]
        learned = r["updates"] > 0  # without updates the run timed only the rollouts
        if not learned:
            unlearned.append(f"{w} worker(s), {k} Q-net(s)")
        print(
            f"{w:>7} {k:>6} {r['wall_s']:8.1f} {r['episodes'] / r['wall_s']:6.2f} "
            f"{r['control_steps'] / r['rollout_s']:13,.0f} {r['updates']:8d} "
            + (f"{r['updates'] / max(r['learn_s'], 1e-9):10.1f} " if learned else f"{'-':>10} ")
            + f"{100 * r['rollout_s'] / busy:9.0f} {100 * r['learn_s'] / busy:8.0f} "
            + (f"{r['wall_s'] / r['episodes'] * 10_000 / 3600:11.2f}" if learned else f"{'-':>11}")
        )
    if unlearned:
        print(
            f"no 10k-episode estimate for {'; '.join(unlearned)}: the run made no learner "
            f"update in {args.episodes} episodes (learning starts at {LEARNING_STARTS:,} stored "
            "transitions, ~15 an episode), so its time leaves the learning out; run more "
            "--episodes (about 200 or more)"
        )


if __name__ == "__main__":
    main()
