"""Benchmark: the learner's time per update (one network against the Q-ensemble), and a short
real training run with evaluations at the protocol's ratio, extrapolated to the protocol's
10,000-episode run (300 evaluation episodes every 500, the fixed actions once).

    python scripts/bench/bench_train.py                       # learner + a 200-episode MPC run
    python scripts/bench/bench_train.py --episodes 300 --workers 1 2 3 --policy-lag 0 1
    python scripts/bench/bench_train.py --episodes 400 --worker-niceness 0 19
    python scripts/bench/bench_train.py --updates 400 --episodes 0   # the learner only
    python scripts/bench/bench_train.py --updates 300 --episodes 0 --repeat 3   # 3 x 300 each
    python scripts/bench/bench_train.py --config results/configs/protocol_v3_lag1.toml

`--config` takes a reproduce TOML's ``[train]`` table (env, learner, network, policy lag) over
the default preset, for the learner and the run alike: the protocol's episodes (Frenet spawns)
are about twice as long as the default preset's, so only then is the estimate the protocol's.

Learner: the default preset's learner (`train_config()`: 3-step targets, batch 32, windows of
3 + 4 + 2 steps) on a replay of random episodes with the default observation; updates of one
network and of the ensemble alternate, so both see the same machine load; each time is a
replay draw plus one update, as in the trainer. Medians and p99 of the wall time and of the
thread's CPU time (what the update costs without the other processes on the machine);
``--repeat`` runs the learner part again with new agents, printing each and the pooled times.

Run: the default preset on the single crossing (`--controller`), learning from 2,000 stored
transitions on, evaluations every episodes/2 with 0.6 x that many greedy episodes (the
protocol: 300 every 500), no fixed actions. The trainer's timing.json splits the wall time;
per-round wall times give the medians and p99. Extrapolation: the training part per episode
x 10,000, plus the evaluation part per evaluation episode x (20 x 300 + 6 x 300 fixed-action
episodes, which cost about as much as a greedy one).
"""

import argparse
import itertools
import json
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent
from rlmpc_sumo.config import load_toml, with_overrides
from rlmpc_sumo.train.trainer import TrainConfig, resolved, train, train_config

LEARNING_STARTS = 2000  # [transitions] learning from ~130 episodes on
PROTOCOL_EPISODES = 10_000  # training episodes of a protocol run
PROTOCOL_EVAL_EPISODES = 20 * 300 + 6 * 300  # 20 evaluations of 300 + six fixed actions once


def _ms(values: list[float]) -> str:
    median, p99 = 1e3 * statistics.median(values), 1e3 * np.percentile(values, 99)
    return f"median {median:7.2f} ms, p99 {p99:7.2f} ms"


def _replay(cfg: TrainConfig, rng: np.random.Generator) -> EpisodeReplay:
    net = cfg.net
    replay = EpisodeReplay(2000, (net.n_slots, net.n_features), net.n_actions)
    for e in range(400):
        t = int(rng.integers(5, 40))
        masks = np.ones((t + 1, net.n_actions), dtype=bool)
        masks[:, 4:] = rng.random((t + 1, 2)) < 0.5
        obs = rng.uniform(-1, 1, (t + 1, net.n_slots, net.n_features))
        replay.add_episode(obs, masks, rng.integers(0, 4, t), rng.normal(size=t), bool(e % 2))
    return replay


def base_config(config_file: Path | None) -> TrainConfig:
    """The default preset, with the ``[train]`` table of a reproduce TOML over it."""
    cfg = train_config()
    if config_file is None:
        return cfg
    return with_overrides(cfg, load_toml(config_file).get("train", {}), str(config_file))


def bench_learner(
    updates: int, threads: int, base: TrainConfig
) -> dict[int, dict[str, list[float]]]:
    """Wall and CPU time of `updates` updates for 1 and 3 networks, alternating."""
    torch.set_num_threads(threads)
    cfg = resolved(base)
    replay, dqn = _replay(cfg, np.random.default_rng(0)), cfg.dqn
    agents = {k: DQNAgent(dqn, replace(cfg.net, ensemble_size=k), seed=1) for k in (1, 3)}
    rngs = {k: np.random.default_rng(2) for k in agents}
    times = {k: {"wall": [], "cpu": []} for k in agents}
    for i in range(updates + 10):
        for k, agent in agents.items():
            t0, c0 = time.perf_counter(), time.thread_time()
            batch = replay.sample(
                dqn.batch_size, dqn.seq_len, dqn.burn_in, rngs[k], lookahead=dqn.n_step - 1
            )
            agent.update(batch)
            if i >= 10:  # the first updates warm up allocators and caches
                times[k]["wall"].append(time.perf_counter() - t0)
                times[k]["cpu"].append(time.thread_time() - c0)
    return times


def bench_acting(calls: int, base: TrainConfig) -> dict[int, list[float]]:
    """Wall time of one acting step (`DQNAgent.q_values`) for 1 and 3 networks, alternating;
    a new episode (zero LSTM state) every 20 decisions."""
    cfg = resolved(base)
    agents = {k: DQNAgent(cfg.dqn, replace(cfg.net, ensemble_size=k), seed=1) for k in (1, 3)}
    obs = np.random.default_rng(3).uniform(-1, 1, (cfg.net.n_slots, cfg.net.n_features))
    times = {k: [] for k in agents}
    for i in range(calls):
        for k, agent in agents.items():
            if i % 20 == 0:
                agent.reset_episode()
            t0 = time.perf_counter()
            agent.q_values(obs)
            times[k].append(time.perf_counter() - t0)
    return times


def report_learner(updates: int, threads: int, base: TrainConfig, repeat: int = 1) -> None:
    acting = bench_acting(20 * updates, base)
    print(f"acting, {20 * updates} decisions each, torch threads {threads}:")
    for k, t in acting.items():
        print(f"  {k} network(s): wall {_ms(t)}")
    pooled = {k: {"wall": [], "cpu": []} for k in (1, 3)}
    for r in range(repeat):
        times = bench_learner(updates, threads, base)
        label = f" (repeat {r + 1} of {repeat})" if repeat > 1 else ""
        print(f"learner, {updates} updates each, torch threads {threads}{label}:")
        _print_learner(times)
        for k, t in times.items():
            for kind in t:
                pooled[k][kind] += t[kind]
    if repeat > 1:
        print(f"learner, all {repeat} repeats pooled ({repeat * updates} updates each):")
        _print_learner(pooled)


def _print_learner(times: dict[int, dict[str, list[float]]]) -> None:
    for k, t in times.items():
        print(f"  {k} network(s): wall {_ms(t['wall'])}; CPU {_ms(t['cpu'])}")
    for kind in ("wall", "cpu"):
        ratio = statistics.median(times[3][kind]) / statistics.median(times[1][kind])
        print(f"  ensemble / one network ({kind}, medians): {ratio:.2f}x")


def run_config(args, episodes: int, workers: int, lag: int, niceness: int | None) -> TrainConfig:
    cfg = base_config(args.config)
    every = max(episodes // 2, 1)
    fields = TrainConfig.__dataclass_fields__  # the code before a setting existed lacks it
    extra = {"policy_lag": lag} if "policy_lag" in fields else {}
    if niceness is not None:
        extra["worker_niceness"] = niceness
    return replace(
        cfg,
        episodes=episodes,
        seed=args.seed,
        workers=workers,
        eval_every=every,
        eval_episodes=max(round(0.6 * every), 1),
        checkpoint_every=every,
        eval_fixed_actions=(),
        env=replace(cfg.env, scenario=args.scenario, controller=args.controller),
        dqn=replace(cfg.dqn, learning_starts=LEARNING_STARTS),
        **extra,
    )


def bench_run(args, workers: int, lag: int, niceness: int | None) -> None:
    cfg = run_config(args, args.episodes, workers, lag, niceness)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        trainer = train(cfg, Path(tmp) / "run", show_progress=False, short_run_options=None)
        wall = time.perf_counter() - t0
        timing = json.loads((Path(tmp) / "run" / "timing.json").read_text())
    rounds = getattr(trainer, "round_walls", [])
    n_eval = 2 * cfg.eval_episodes
    train_s = timing["wall_s"] - timing["eval_s"]
    per_episode = train_s / timing["episodes"]
    per_eval = timing["eval_s"] / n_eval
    hours = (PROTOCOL_EPISODES * per_episode + PROTOCOL_EVAL_EPISODES * per_eval) / 3600
    busy = timing["rollout_s"] + timing["learn_s"]
    print(
        f"run: {cfg.env.controller} ego, {args.scenario}, {cfg.episodes} episodes, "
        f"{cfg.n_workers()} workers, policy lag {lag}, worker niceness "
        f"{getattr(cfg, 'worker_niceness', 0)}, {timing['updates']:,} updates, "
        f"{n_eval} evaluation episodes; wall {wall:.1f} s"
    )
    print(
        f"  training {train_s:.1f} s ({1e3 * per_episode:.0f} ms/episode): rollout wait "
        f"{100 * timing['rollout_s'] / busy:.0f} %, learning {100 * timing['learn_s'] / busy:.0f} %"
        f" of it; evaluations {timing['eval_s']:.1f} s ({1e3 * per_eval:.0f} ms/episode)"
    )
    if rounds:
        print(f"  training round (the learner's wall per round): {_ms(rounds)}")
    if not timing["updates"]:  # without updates the run timed only the rollouts
        print(
            f"  no 10k-episode estimate: the run made no learner update in {cfg.episodes} "
            f"episodes (learning starts at {LEARNING_STARTS:,} stored transitions, ~15 an "
            "episode), so its time leaves the learning out; run more --episodes (200 or more)"
        )
        return
    print(f"  learner: {1e3 * timing['learn_s'] / timing['updates']:.2f} ms per update (mean)")
    print(
        f"  extrapolated: {PROTOCOL_EPISODES:,} episodes + {PROTOCOL_EVAL_EPISODES:,} "
        f"evaluation episodes = {hours:.2f} h ({60 * hours:.0f} min)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--updates", type=int, default=300, help="learner updates per network size")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the learner bench")
    ap.add_argument("--repeat", type=int, default=1, help="learner measurements (new agents)")
    ap.add_argument("--episodes", type=int, default=200, help="training run (0: none)")
    ap.add_argument("--controller", default="mpc", choices=["mpc", "sm"])
    ap.add_argument("--scenario", default="single")
    ap.add_argument("--workers", type=int, nargs="+", default=[2], help="rollout processes")
    ap.add_argument("--policy-lag", type=int, nargs="+", default=[None], help="default: config's")
    ap.add_argument(
        "--worker-niceness", type=int, nargs="+", default=[None], help="default: config's"
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--config", type=Path, help="a reproduce TOML: its [train] table is used")
    args = ap.parse_args()
    base = base_config(args.config)
    if args.updates > 0:
        torch.set_num_threads(args.threads)
        report_learner(args.updates, args.threads, base, max(args.repeat, 1))
    if args.episodes > 0:
        default_lag = getattr(base, "policy_lag", 0)
        runs = itertools.product(args.workers, args.policy_lag, args.worker_niceness)
        for workers, lag, niceness in runs:
            bench_run(args, workers, default_lag if lag is None else lag, niceness)


if __name__ == "__main__":
    main()
