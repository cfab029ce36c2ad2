"""Headless DQN training: rollout workers feed one learner; the paper's evaluation protocol;
checkpoints and exact resume.

The loop, top to bottom, one round at a time:
  1. at every `eval_every` episodes: `eval_episodes` greedy episodes on a fixed seed set ->
     evals.csv with the learning diagnostics (rollout/diagnostics.py; the fixed actions are run
     once on the same episodes, eval_fixed_actions.csv) (+ best checkpoint by success rate);
  2. send the current weights and the next episodes (index k has seed episode_seed(seed, k)
     and epsilon epsilon_at(k)) to the workers; results come back in index order;
  3. store each episode in the replay, write its row to train_episodes.csv, and run the
     learner updates it is due (DQNConfig.updates_per_decision);
  4. every `checkpoint_every` episodes: checkpoints/latest.pt with agent, replay, counters
     and RNG states.
Rounds never straddle an evaluation or checkpoint, so for a fixed worker count a run is
deterministic, and a resumed run (CSV rows after the checkpoint are dropped and re-run)
continues exactly where the checkpoint left it.

That is `policy_lag` = 0. With 1 (the default) steps 2 and 3 overlap: while the learner
updates on round r, the workers roll out round r + 1 with the weights after round r - 1 (one
round older than with lag 0), and an evaluation (of the weights after its episode count, as
with lag 0; the first one with the fixed actions in the same pool run) runs on the workers
while the learner updates on the round after it; the checkpoint at that episode count waits
for the evaluation's record. Which weights roll out which round is fixed, so the run stays
deterministic for a fixed worker count; latest.pt also keeps the weights of the next round's
rollouts, so a resumed run goes on exactly.
"""

import contextlib
import copy
import csv
import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig, epsilon_at, lr_at, read_checkpoint
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.config import from_dict, to_dict
from rlmpc_sumo.env.intersection_env import ACTION_NAMES, EnvConfig, validate_config
from rlmpc_sumo.env.observation import n_features
from rlmpc_sumo.env.safety import SafetyConfig
from rlmpc_sumo.errors import CheckpointError, ConfigError, announce
from rlmpc_sumo.presets import (  # noqa: F401 (chosen_*: their old home, for older imports)
    DEFAULT_PRESET,
    chosen_dqn,
    chosen_env,
    chosen_net,
    dqn_config,
    env_config,
    net_config,
    safety_config,
)
from rlmpc_sumo.record.records import CsvAppender
from rlmpc_sumo.record.scalars import ScalarLog, episode_scalars, require_tensorboard
from rlmpc_sumo.rollout.diagnostics import (
    DIAGNOSTIC_COLUMNS,
    evaluation_diagnostics,
    fixed_action_wins,
)
from rlmpc_sumo.rollout.episodes import EpisodeResult, episode_seed
from rlmpc_sumo.rollout.workers import Job, WorkerPool
from rlmpc_sumo.rundir import prepare_run_dir, write_run_info
from rlmpc_sumo.scenario.catalog import load_scenarios
from rlmpc_sumo.train.memory import MEMORY_COLUMNS, memory_row
from rlmpc_sumo.train.metrics import outcome_summary

TRAIN_COLUMNS = [
    "episode",
    "seed",
    "scenario",
    "d_cross_m",
    "outcome",
    "reward",
    "n_decisions",
    "epsilon",
    "n_cars",
    "episode_time_s",
    "p_crash_decisions",
    "mpc_fallbacks",
    "updates",
    "loss",
]
EVAL_COLUMNS = [
    "after_episodes",
    "n_episodes",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "ctr",
    "success_rate_lo",
    "success_rate_hi",
    "mean_reward",
    "best",
    *DIAGNOSTIC_COLUMNS,
]


@dataclass
class TrainConfig:
    """A training run."""

    episodes: int = 1000  # training episodes in total
    seed: int = 1  # run seed: network init, episode seeds, replay sampling
    workers: int = 0  # rollout processes; 0 = one per CPU core
    episodes_per_worker: int = 4  # episodes per worker and round (the weights sync period)
    eval_every: int = 300  # training episodes between evaluations (Tram 2018 protocol)
    eval_episodes: int = 300  # greedy episodes per evaluation (Tram 2018 protocol)
    eval_seed: int = 2019  # the fixed evaluation seed set (same for every run)
    checkpoint_every: int = 100  # episodes between latest.pt checkpoints
    policy_lag: int = 1  # [rounds] 1: the workers roll out each round with the weights one
    # round older than the learner's, so that the rollouts (and evaluations) overlap its
    # updates (module docstring; faster on a quiet 2-core machine, docs/results.md); 0: with
    # the weights after the round before, while the learner waits (the loop before issue 33)
    worker_niceness: int = 19  # added to the rollout workers' niceness (os.nice), so that
    # with policy lag 1 the learner, the run's critical path, keeps its core (0.71x the wall
    # time of a 10,000-episode run with workers as nice as the learner, 2 cores,
    # docs/results.md); it changes no result, so a resumed run may set another one
    eval_fixed_actions: tuple[str, ...] = ACTION_NAMES  # fixed actions run once on the
    # evaluation episodes for the hindsight diagnostics (a follow of an absent car gives way)
    tensorboard: bool = False  # also write TensorBoard scalars into the run folder (the
    # [tensorboard] extra); an output setting: a resumed run may switch it
    env: EnvConfig = field(default_factory=env_config)  # scenario, controller, env settings
    dqn: DQNConfig = field(default_factory=dqn_config)  # learning hyperparameters
    net: QNetConfig = field(default_factory=net_config)  # network widths
    safety: SafetyConfig = field(default_factory=safety_config)  # the layer its checkpoints
    # are scored with (`rlmpc-sumo evaluate`, replay), not trained with (env/safety.py)

    # runs saved before `safety` existed are scored without a layer, as they were
    LEGACY_VALUES: ClassVar[dict] = {
        "safety": SafetyConfig(),
        "policy_lag": 0,  # every run saved before the lag existed (protocol_v3 and earlier)
        "worker_niceness": 0,  # every run saved before it existed (its workers ran not niced)
    }
    # what a resumed run (`train --resume`, `reproduce` into a folder) may change: none of
    # them changes a result (`with_free_settings`)
    FREE_ON_RESUME: ClassVar[tuple[str, ...]] = ("episodes", "tensorboard", "worker_niceness")

    def n_workers(self) -> int:
        return self.workers if self.workers > 0 else max(1, os.cpu_count() or 1)

    def decision_period_s(self) -> float:
        """[s] time between two decisions (the discount's time step)."""
        return self.env.decision_steps * self.env.sumo.step_length_s


# [decisions] a training episode's typical length at decision_steps = 6, early in a run
# (epsilon high): 13.6-20.4 over the first 300 episodes of each committed run of
# results/reduced_s123_e1500 (fewer on the single crossing); the longest is the timeout's
TYPICAL_DECISIONS_PER_EPISODE = 15.0
TYPICAL_DECISION_STEPS = 6


def expected_transitions(cfg: TrainConfig, episodes: int) -> tuple[int, int]:
    """(typical, most) transitions `episodes` training episodes store in the replay: at the
    typical episode length, and with every episode running into the timeout."""
    typical = TYPICAL_DECISIONS_PER_EPISODE * TYPICAL_DECISION_STEPS / cfg.env.decision_steps
    most = int(cfg.env.episode.timeout_s / cfg.decision_period_s()) + 1
    return round(episodes * typical), episodes * most


def short_run_note(
    cfg: TrainConfig,
    done: int = 0,
    stored: int = 0,
    options: str = "raise --episodes, or lower --learning-starts",
) -> str | None:
    """One line when the run's episodes after the first `done` will not fill the replay (which
    holds `stored` transitions) to dqn.learning_starts: the run then makes no learner update
    and its checkpoints hold the untrained network; `options` says what to change. None when
    learning will start (or has started)."""
    start = max(cfg.dqn.learning_starts, 1)
    episodes = max(cfg.episodes - done, 0)
    typical, most = expected_transitions(cfg, episodes)
    if stored + typical >= start:
        return None
    per_episode = expected_transitions(cfg, 1000)[0] / 1000
    need = done + int(np.ceil((start - stored) / per_episode))
    likely = "" if stored + most < start else "likely "
    collected = f"{episodes:,} training episodes" + (f" (after {done:,})" if done else "")
    return (
        f"{collected} collect about {typical:,} transitions (~{per_episode:.0f} an episode), "
        f"and learning starts once the replay holds {start:,} (dqn.learning_starts): this run "
        f"will {likely}make no learner update and its checkpoints will hold the untrained "
        f"network; learning needs about {need:,} episodes in all ({options})"
    )


# a run's evaluation episodes this many times its training episodes get a note (the paper's
# protocol, 10,000 episodes evaluated every 300 on 300, has 1.2x; a default `train`, 3x)
EVAL_NOTE_RATIO = 5


def evaluation_note(cfg: TrainConfig, done: int = 0, fixed_done: bool = False) -> str | None:
    """One line when the evaluations of the run's episodes after the first `done` (one every
    eval_every and one at the end, each of eval_episodes greedy episodes; the fixed actions
    on them once, unless `fixed_done`) outnumber those training episodes EVAL_NOTE_RATIO
    times or more: they then take most of the run's time. None otherwise."""
    every, training = cfg.eval_every, cfg.episodes - done
    if training <= 0:
        return None
    evaluations = cfg.episodes // every - done // every + (cfg.episodes % every > 0)
    actions = 0 if fixed_done else len(cfg.eval_fixed_actions)
    total = (evaluations + actions) * cfg.eval_episodes
    if total < EVAL_NOTE_RATIO * training:
        return None
    n = cfg.eval_episodes
    what = f"{evaluations:,} evaluation{'s' * (evaluations != 1)} x {n:,} greedy episodes"
    if actions:
        what += f" + {actions} fixed action{'s' * (actions != 1)} x {n:,} episodes once"
    collected = f"{training:,} training episodes" + (f" (after {done:,})" if done else "")
    return (
        f"{collected} come with {total:,} evaluation episodes ({total / training:.0f}x as "
        f"many): {what}; they take most of the run's time. Fewer: --eval-episodes N (per "
        'evaluation, and for the fixed actions), --eval-fixed-actions "" (none; no hindsight '
        "diagnostics), or a larger --eval-every"
    )


def with_free_settings(cfg: TrainConfig, source: TrainConfig) -> TrainConfig:
    """`cfg` with the settings a resumption may change (`FREE_ON_RESUME`) taken from `source`:
    equal to `source` exactly when the resumption changes nothing else."""
    return replace(cfg, **{name: getattr(source, name) for name in cfg.FREE_ON_RESUME})


def train_config(preset: str = DEFAULT_PRESET) -> TrainConfig:
    """A TrainConfig with the env, learner and network of a named preset (rlmpc_sumo/presets.py);
    `TrainConfig()` is the "default" preset's."""
    return TrainConfig(
        env=env_config(preset),
        dqn=dqn_config(preset),
        net=net_config(preset),
        safety=safety_config(preset),
    )


def resolved(cfg: TrainConfig) -> TrainConfig:
    """The config with the network's input width taken from the observation settings."""
    return replace(cfg, net=replace(cfg.net, n_features=n_features(cfg.env.observation)))


def _check(cfg: TrainConfig) -> None:
    for name in (
        "episodes",
        "eval_every",
        "eval_episodes",
        "checkpoint_every",
        "episodes_per_worker",
    ):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.workers < 0:
        raise ConfigError(f"workers must be >= 0, got {cfg.workers}")
    if cfg.policy_lag not in (0, 1):
        raise ConfigError(f"policy_lag must be 0 or 1 (rounds), got {cfg.policy_lag}")
    if not 0 <= cfg.worker_niceness <= 19:
        raise ConfigError(
            f"worker_niceness must be 0 (as the learner) to 19 (the lowest priority), got "
            f"{cfg.worker_niceness}"
        )
    unknown = sorted(set(cfg.eval_fixed_actions) - set(ACTION_NAMES))
    if unknown:
        raise ConfigError(
            f"eval_fixed_actions: unknown action(s) {unknown}; "
            f"choose from {', '.join(ACTION_NAMES)}"
        )
    validate_config(cfg.env)  # fail fast, before any process starts
    if cfg.env.sumo.outputs:
        raise ConfigError(
            "env.sumo.outputs: SUMO's own output files are written by simulate, evaluate and "
            "replay (one set per episode), not by train; drop the setting"
        )
    load_scenarios(cfg.env.scenario)
    if cfg.tensorboard:
        require_tensorboard()


class Trainer:
    """Owns the learner state; `run()` trains until cfg.episodes."""

    def __init__(
        self,
        cfg: TrainConfig,
        out: Path,
        resume: bool = False,
        show_progress: bool = True,
        short_run_options: str | None = "raise --episodes, or lower --learning-starts",
    ):
        """`short_run_options`: what the note of a run too short to start learning tells the
        user to change (`short_run_note`); None: no such note (the caller gave it)."""
        _check(cfg)
        cfg = resolved(cfg)
        self.cfg, self.out, self.show_progress = cfg, Path(out), show_progress
        self.short_run_options = short_run_options
        self.ckpt_dir = self.out / "checkpoints"
        self.agent = DQNAgent(cfg.dqn, cfg.net, cfg.seed, cfg.decision_period_s())
        prioritized = cfg.dqn.replay == "prioritized"
        self.replay = EpisodeReplay(
            cfg.dqn.replay_capacity_episodes,
            (cfg.net.n_slots, cfg.net.n_features),
            cfg.net.n_actions,
            priority_alpha=cfg.dqn.priority_alpha if prioritized else 0.0,
            priority_beta=cfg.dqn.priority_beta,
        )
        self.fixed_wins = None  # bool per evaluation episode: some fixed action solves it
        self.sample_rng = np.random.default_rng([cfg.seed, 99])
        self.next_episode = 0
        self.last_eval_at = -1
        self.best_success = -1.0
        self.recent = deque(maxlen=100)
        self.timing = {
            "wall_s": 0.0,
            "rollout_s": 0.0,
            "learn_s": 0.0,
            "eval_s": 0.0,
            "startup_s": 0.0,  # starting the rollout workers (each imports torch, starts SUMO)
            "checkpoint_s": 0.0,  # writing latest.pt, best.pt and final.pt
            "updates": 0,
            "control_steps": 0,
            "episodes": 0,
            "worker_restarts": 0,  # rollout workers replaced after dying (episode re-run)
        }  # [s] and counts of the whole run, carried across resumptions by latest.pt
        # (work done after the last checkpoint of an interrupted process is not counted)
        self._pool: WorkerPool | None = None  # the rollout workers while `run` runs
        self._rollout_weights: dict | None = None  # policy lag 1: the weights of the next
        # round's rollouts (None: the current weights)
        self.round_walls: list[float] = []  # [s] wall time of each training round of this
        # process (rollouts and learning; scripts/bench/bench_train.py reads it)
        self._memory_at: int | None = None  # episode count of the last memory.csv row
        self.complete = False  # resumed with nothing left to do (`_restore`): run() writes nothing
        if _interrupted_before_first_checkpoint(self.out):
            announce(f"{self.out} was interrupted before its first checkpoint; starting it over")
            _clear_run(self.out)
            resume = False
        if resume:
            self._restore()
            if self.complete:
                return
        else:
            prepare_run_dir(self.out)
            self.ckpt_dir.mkdir(exist_ok=True)
        # a resumed run keeps its original run.json and adds one file per resumption
        name = f"run_resumed_at_{self.next_episode}.json" if resume else "run.json"
        write_run_info(self.out, cfg, cfg.seed, {"start_episode": self.next_episode}, name)
        self.train_csv = CsvAppender(self.out / "train_episodes.csv", TRAIN_COLUMNS)
        self.eval_csv = CsvAppender(self.out / "evals.csv", EVAL_COLUMNS)
        self.memory_csv = CsvAppender(self.out / "memory.csv", MEMORY_COLUMNS)
        # what an interrupted process logged after the checkpoint is dropped (steps > it)
        purge = self.next_episode + 1 if resume else None
        self.scalars = ScalarLog(self.out if cfg.tensorboard else None, purge_step=purge)

    # --- main loop -------------------------------------------------------------------------
    def run(self) -> None:
        cfg = self.cfg
        if self.complete:
            announce(
                f"{self.out} is complete: its {cfg.episodes:,} training episodes and their "
                "evaluation are done; nothing was rewritten (--episodes is the total: raise it "
                "to train on)"
            )
            return
        if self.short_run_options is not None:
            fixed_done = (self.out / "eval_fixed_actions.csv").is_file()
            for note in (
                short_run_note(cfg, self.next_episode, len(self.replay), self.short_run_options),
                evaluation_note(cfg, self.next_episode, fixed_done),
            ):
                if note:
                    announce(note)
        bar = tqdm(
            total=cfg.episodes,
            initial=self.next_episode,
            unit="ep",
            desc="training",
            disable=not self.show_progress,
        )
        self._wall_since = (time.perf_counter(), self.timing["wall_s"])
        self._restarts_since = self.timing["worker_restarts"]
        try:  # the bar ends before any message of an interruption
            self._rounds(bar)
        finally:
            bar.close()
            self.scalars.close()
        self._tick_wall()
        # the final policy without the replay: small enough to commit and share
        with self._timed("checkpoint_s"):
            self.agent.save(self.ckpt_dir / "final.pt", self._checkpoint_extra(with_replay=False))
        self._tick_wall()  # final.pt's write included
        (self.out / "timing.json").write_text(json.dumps(self.timing, indent=2) + "\n")
        if self.agent.n_updates == 0:
            announce(
                f"{self.out} made no learner update in its {cfg.episodes:,} episodes: the replay "
                f"holds {len(self.replay):,} transitions and learning starts at "
                f"{max(cfg.dqn.learning_starts, 1):,} (dqn.learning_starts); its checkpoints "
                "hold the untrained network"
            )

    def _rounds(self, bar: tqdm) -> None:
        """The rounds until cfg.episodes, the evaluations among them and the last one."""
        cfg = self.cfg
        args = (cfg.n_workers(), cfg.env, cfg.dqn, cfg.net, cfg.worker_niceness)
        t0 = time.perf_counter()
        with WorkerPool(*args) as pool:
            self.timing["startup_s"] += time.perf_counter() - t0
            self._pool = pool
            if cfg.policy_lag == 0:
                self._rounds_in_turn(pool, bar)
            else:
                self._rounds_lagged(pool, bar)
            if self.last_eval_at != self.next_episode:
                self._evaluate(pool)

    def _rounds_in_turn(self, pool: WorkerPool, bar: tqdm) -> None:
        """policy_lag = 0: the workers roll out a round with the current weights while the
        learner waits, then the learner learns from it while the workers wait."""
        cfg = self.cfg
        while self.next_episode < cfg.episodes:
            if self._eval_due():
                self._evaluate(pool)
            end = self._round_end()
            lr = lr_at(self.next_episode, cfg.dqn)
            self.agent.set_lr(lr)
            t0 = time.perf_counter()
            results = pool.run(self.agent.get_weights(), self._round_jobs(self.next_episode, end))
            t1 = time.perf_counter()
            updates = self.agent.n_updates
            for result in results:
                self._learn(result)
            self.timing["rollout_s"] += t1 - t0
            self.timing["learn_s"] += time.perf_counter() - t1
            self.round_walls.append(time.perf_counter() - t0)
            self._round_scalars(end, lr, self.agent.n_updates - updates, t1, t0)
            self.next_episode = end
            self._round_done(bar, end)

    def _rounds_lagged(self, pool: WorkerPool, bar: tqdm) -> None:
        """policy_lag = 1: the workers roll out the next round with the weights after the round
        before the one the learner learns meanwhile; an evaluation runs on the workers while
        the learner learns the round after it (module docstring)."""
        cfg = self.cfg
        weights = self._rollout_weights or self.agent.get_weights()
        pending = self._start_round(pool, self.next_episode, weights)
        while pending is not None:
            t0 = time.perf_counter()
            end, results = pending[0], pending[1].result()  # the round [next_episode, end)
            self.timing["rollout_s"] += time.perf_counter() - t0
            following = self.agent.get_weights()  # learned through next_episode: the weights
            # of the round after this one (one round older than the learner's, lag 1)
            evaluation = self._start_evaluation(pool, following) if self._eval_due() else None
            if evaluation is None:
                pending = self._start_round(pool, end, following)
            lr = lr_at(self.next_episode, cfg.dqn)
            self.agent.set_lr(lr)
            t1 = time.perf_counter()
            updates = self.agent.n_updates
            for result in results:
                self._learn(result)
            self.timing["learn_s"] += time.perf_counter() - t1
            self._round_scalars(end, lr, self.agent.n_updates - updates, t1, t0)
            if evaluation is not None:  # the workers were evaluating: the round after, now
                self._finish_evaluation(*evaluation)
                pending = self._start_round(pool, end, following)
            self.round_walls.append(time.perf_counter() - t0)
            self.next_episode, self._rollout_weights = end, following
            self._round_done(bar, end, save=evaluation is not None)

    def _round_scalars(self, end: int, lr: float, updates: int, t_learn: float, t_round: float):
        """The round's learning rate and throughput (updates/s: learner updates over the time
        spent learning since `t_learn`; episodes/s: the round's episodes over the time from
        `t_round` to `t_learn`: the rollouts with lag 0, the wait for them with lag 1)."""
        now = time.perf_counter()
        learn_s = now - t_learn
        self.scalars.add(
            end,
            {
                "train/lr": lr,
                "train/updates_per_s": updates / learn_s if updates and learn_s > 0 else math.nan,
                "train/episodes_per_s": (end - self.next_episode) / max(t_learn - t_round, 1e-9),
            },
        )

    def _start_round(self, pool: WorkerPool, start: int, weights: dict):
        """The rollouts of the round from episode `start` on, going on in the workers: (its
        end, the PendingRun); None once `start` is the run's end."""
        if start >= self.cfg.episodes:
            return None
        end = self._round_end(start)
        return end, pool.start(weights, self._round_jobs(start, end))

    def _round_jobs(self, start: int, end: int) -> list[Job]:
        cfg = self.cfg
        return [
            Job(k, episode_seed(cfg.seed, k), epsilon_at(k, cfg.dqn), "dqn", cfg.seed)
            for k in range(start, end)
        ]

    def _round_done(self, bar: tqdm, end: int, save: bool = False) -> None:
        """The progress bar after a round, and latest.pt at a checkpoint (or when `save`)."""
        cfg = self.cfg
        bar.update(end - bar.n)
        bar.set_postfix(
            success=f"{np.mean(self.recent):.2f}",
            eps=f"{epsilon_at(end, cfg.dqn):.2f}",
            refresh=False,
        )
        at_checkpoint = end % cfg.checkpoint_every == 0 or end == cfg.episodes
        if save or (at_checkpoint and not self._evaluation_follows(end)):
            self._save_latest()

    def _evaluation_follows(self, end: int) -> bool:
        """With policy lag 1 the evaluation due after episode `end` runs during the round after
        it, so latest.pt waits for its record (as with lag 0, where `_evaluate` writes it):
        a resumed run then never repeats an evaluation it has logged already."""
        cfg = self.cfg
        due = end % cfg.eval_every == 0 and self.last_eval_at != end
        return cfg.policy_lag == 1 and due

    def _eval_due(self) -> bool:
        at = self.next_episode
        return at > 0 and at % self.cfg.eval_every == 0 and self.last_eval_at != at

    def _round_end(self, start: int | None = None) -> int:
        cfg = self.cfg
        start = self.next_episode if start is None else start
        end = start + cfg.n_workers() * cfg.episodes_per_worker
        for every in (cfg.eval_every, cfg.checkpoint_every):
            end = min(end, (start // every + 1) * every)
        return min(end, cfg.episodes)

    def _learn(self, r: EpisodeResult) -> None:
        self.replay.add_episode(r.obs, r.masks, r.actions, r.rewards, r.terminated, r.outcome)
        self.timing["episodes"] += 1
        self.timing["control_steps"] += round(
            r.episode_row["episode_time_s"] / self.cfg.env.sumo.step_length_s
        )
        losses = []
        due = self.agent.updates_due(len(r.actions), len(self.replay))
        self.timing["updates"] += due
        dqn = self.cfg.dqn
        for _ in range(due):
            batch = self.replay.sample(
                dqn.batch_size,
                dqn.seq_len,
                dqn.burn_in,
                self.sample_rng,
                lookahead=dqn.n_step - 1,
                terminal_share=dqn.terminal_share,
            )
            stats = self.agent.update(batch)
            if self.replay.prioritized:
                self.replay.update_priorities(batch.slots, stats["priorities"])
            losses.append(stats["loss"])
        self.recent.append(r.outcome == "success")
        row = r.episode_row
        self.train_csv.append(
            [
                {
                    "episode": r.index,
                    "seed": episode_seed(self.cfg.seed, r.index),
                    "scenario": row["scenario"],
                    "d_cross_m": row["d_cross_m"],
                    "outcome": r.outcome,
                    "reward": row["reward"],
                    "n_decisions": row["n_decisions"],
                    "epsilon": epsilon_at(r.index, self.cfg.dqn),
                    "n_cars": row["n_cars"],
                    "episode_time_s": row["episode_time_s"],
                    "p_crash_decisions": row["p_crash_decisions"],
                    "mpc_fallbacks": row["mpc_fallbacks"],
                    "updates": self.agent.n_updates,
                    "loss": float(np.mean(losses)) if losses else np.nan,
                }
            ]
        )
        self.scalars.add(
            r.index + 1,  # training episodes done
            episode_scalars(row["reward"], row["n_decisions"], r.outcome)
            | {
                "train/epsilon": epsilon_at(r.index, self.cfg.dqn),
                "train/loss": float(np.mean(losses)) if losses else math.nan,
                "train/updates": self.agent.n_updates,
                "train/success_rate_100": float(np.mean(self.recent)),  # the bar's rate
            },
        )

    def _progress(self, total: int, desc: str) -> tqdm:
        """A bar under the training bar for `total` evaluation episodes (gone when done)."""
        return tqdm(total=total, desc=desc, unit="ep", leave=False, disable=not self.show_progress)

    def _evaluate(self, pool: WorkerPool) -> None:
        """Evaluate the current weights on the workers, record it, and write latest.pt."""
        t0 = time.perf_counter()
        self._announce_evaluation()
        if self.fixed_wins is None and self.cfg.eval_fixed_actions:
            self.fixed_wins = self._fixed_action_wins(pool)
        jobs = self._eval_jobs()
        with self._progress(len(jobs), "evaluating (greedy)") as bar:
            results = pool.run(self.agent.get_weights(), jobs, on_result=bar.update)
        self.timing["eval_s"] += time.perf_counter() - t0
        self._record_evaluation(results)
        self._save_latest()

    def _start_evaluation(self, pool: WorkerPool, weights: dict):
        """The evaluation of `weights` (the current ones) going on in the workers: (the
        PendingRun, its progress bar, the agent's state for best.pt); the first time, the
        fixed actions' episodes go in the same run (`_fixed_action_jobs`)."""
        t0 = time.perf_counter()
        self._announce_evaluation()
        if self.fixed_wins is None and self.cfg.eval_fixed_actions:
            self.fixed_wins = self._fixed_action_wins_on_file()
        jobs = self._eval_jobs() + (self._fixed_action_jobs() if self.fixed_wins is None else [])
        bar = self._progress(len(jobs), "evaluating")
        run = pool.start(weights, jobs, on_result=bar.update)
        state = copy.deepcopy(self.agent.state_dict())  # the learner goes on meanwhile
        self.timing["eval_s"] += time.perf_counter() - t0
        return run, bar, state

    def _finish_evaluation(self, run, bar: tqdm, state: dict) -> None:
        """Wait for an evaluation `_start_evaluation` started, and record it."""
        t0 = time.perf_counter()
        try:
            results = run.result()
        finally:
            bar.close()
        self.timing["eval_s"] += time.perf_counter() - t0  # the learner's wait only
        n = self.cfg.eval_episodes
        if len(results) > n:  # the fixed actions' episodes came along (indices n, n + 1, ...)
            self.fixed_wins = self._fixed_action_table(results[n:])
        self._record_evaluation(results[:n], state)

    def _eval_jobs(self) -> list[Job]:
        cfg = self.cfg
        return [
            Job(i, episode_seed(cfg.eval_seed, i), 0.0, "dqn_greedy", cfg.eval_seed, diagnose=True)
            for i in range(cfg.eval_episodes)
        ]

    def _announce_evaluation(self) -> None:
        """What the wait is for (these episodes do not train), under the progress bar."""
        cfg = self.cfg
        fixed_due = self.fixed_wins is None and cfg.eval_fixed_actions
        fixed_due = fixed_due and not (self.out / "eval_fixed_actions.csv").is_file()
        if self.show_progress:  # what the wait is for: these episodes do not train
            extra = len(cfg.eval_fixed_actions)
            tqdm.write(
                f"evaluating after {self.next_episode:,} training episodes: "
                f"{cfg.eval_episodes:,} greedy episodes"
                + (
                    f" + {extra} x {cfg.eval_episodes:,} fixed-action episodes (once a run)"
                    if fixed_due
                    else ""
                ),
                file=sys.stderr,
            )

    def _record_evaluation(self, results: list, state: dict | None = None) -> None:
        """evals.csv's row of an evaluation after next_episode episodes, and best.pt (the
        agent's `state` when given, else the current one) when it is the best so far."""
        summary = outcome_summary(pd.Series([r.outcome for r in results]))
        best = summary["success_rate"] > self.best_success
        row = {
            "after_episodes": self.next_episode,
            **{k: summary[k] for k in EVAL_COLUMNS[1:8]},
            "mean_reward": float(np.mean([r.episode_row["reward"] for r in results])),
            "best": int(best),
            **evaluation_diagnostics(results, self.fixed_wins),
        }
        self.eval_csv.append([row])
        skip = ("after_episodes", "n_episodes", "best", "success_rate_lo", "success_rate_hi")
        self.scalars.add(
            self.next_episode, {f"eval/{k}": v for k, v in row.items() if k not in skip}
        )
        self.scalars.flush()
        self.last_eval_at = self.next_episode
        if best:
            self.best_success = summary["success_rate"]
            extra = self._checkpoint_extra(with_replay=False)
            with self._timed("checkpoint_s"):
                self.agent.save(self.ckpt_dir / "best.pt", extra, state)

    def _fixed_action_wins(self, pool: WorkerPool) -> np.ndarray:
        """Run each fixed action once on the evaluation episodes (eval_fixed_actions.csv, kept
        across resumptions); True where at least one of them succeeds."""
        wins = self._fixed_action_wins_on_file()
        if wins is not None:
            return wins
        jobs = self._fixed_action_jobs()
        with self._progress(len(jobs), "evaluating (fixed actions)") as bar:
            results = pool.run(self.agent.get_weights(), jobs, on_result=bar.update)
        return self._fixed_action_table(results)

    def _fixed_action_wins_on_file(self) -> np.ndarray | None:
        """The fixed actions' wins from an earlier process's eval_fixed_actions.csv, if any."""
        path = self.out / "eval_fixed_actions.csv"
        if not path.is_file():
            return None
        return self._wins(pd.read_csv(path))

    def _fixed_action_jobs(self) -> list[Job]:
        """Each fixed action on every evaluation episode, action after action; the indices
        go on after the greedy episodes' (n, n + 1, ...) so one pool run can hold both."""
        cfg, n = self.cfg, self.cfg.eval_episodes
        return [
            Job((1 + k) * n + i, episode_seed(cfg.eval_seed, i), 0.0, action, cfg.eval_seed, action)
            for k, action in enumerate(cfg.eval_fixed_actions)
            for i in range(n)
        ]

    def _fixed_action_table(self, results: list) -> np.ndarray:
        """eval_fixed_actions.csv from the results of `_fixed_action_jobs` (in index order:
        action after action); True where at least one of them succeeds."""
        cfg, n = self.cfg, self.cfg.eval_episodes
        table = pd.DataFrame({"episode": range(n)})
        for k, action in enumerate(cfg.eval_fixed_actions):
            table[action] = [r.outcome for r in results[k * n : (k + 1) * n]]
        table.to_csv(self.out / "eval_fixed_actions.csv", index=False, lineterminator="\n")
        return self._wins(table)

    def _wins(self, table: pd.DataFrame) -> np.ndarray:
        """True for each evaluation episode some fixed action succeeds in."""
        return fixed_action_wins({a: table[a] for a in self.cfg.eval_fixed_actions})

    # --- checkpoints -----------------------------------------------------------------------
    def _checkpoint_extra(self, with_replay: bool) -> dict:
        extra = {
            "train_config": to_dict(self.cfg),
            "next_episode": self.next_episode,
            "last_eval_at": self.last_eval_at,
            "best_success": self.best_success,
        }
        if with_replay:
            if self._rollout_weights is not None:  # policy lag 1: the next round's weights
                extra["rollout_weights"] = self._rollout_weights
            extra["replay"] = self.replay.state_dict()
            extra["sample_rng"] = json.dumps(self.sample_rng.bit_generator.state)
            extra["recent"] = list(self.recent)
            extra["timing"] = dict(self.timing)
        return extra

    def _tick_wall(self) -> None:
        start, before = self._wall_since
        self.timing["wall_s"] = before + time.perf_counter() - start
        if self._pool is not None:
            self.timing["worker_restarts"] = self._restarts_since + self._pool.restarts

    def _save_latest(self) -> None:
        self._tick_wall()
        if self.next_episode != self._memory_at:  # once per episode count
            self._memory_at = self.next_episode
            self.memory_csv.append(
                [memory_row(self.next_episode, self._pool.pids, self.replay.n_episodes)]
            )
        with self._timed("checkpoint_s"):
            self.agent.save(self.ckpt_dir / "latest.pt", self._checkpoint_extra(with_replay=True))

    @contextlib.contextmanager
    def _timed(self, key: str):
        """Add the block's wall time to ``timing[key]``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timing[key] += time.perf_counter() - t0

    def _restore(self) -> None:
        path = self.ckpt_dir / "latest.pt"
        if not path.is_file():
            if (self.out / "config.json").is_file() and not any(self.ckpt_dir.glob("*.pt")):
                raise CheckpointError(
                    f"cannot resume {self.out}: it stopped before its first checkpoint, so "
                    "there is nothing to continue from (and nothing to lose): re-run the "
                    "command without --resume to start it over"
                )
            raise CheckpointError(
                f"cannot resume: {path} does not exist (was the run started with --out {self.out}?)"
            )
        extra = self.agent.load(path)
        saved = from_dict(TrainConfig, extra["train_config"], f"{path} train_config")
        if to_dict(saved) != to_dict(with_free_settings(self.cfg, saved)):
            raise CheckpointError(
                f"checkpoint {path}: the run's configuration differs from "
                "the one given; resume with the same options (only "
                "--episodes, --tensorboard and worker_niceness may change)"
            )
        done = int(extra["next_episode"])
        if self.cfg.episodes < done:  # before anything is rewritten
            raise ConfigError(
                f"{self.out} already has {done:,} training episodes; --episodes is the total, "
                f"not the episodes to add: give more than {done:,} to train on (nothing was "
                "changed)"
            )
        final = self.ckpt_dir / "final.pt"
        if done == self.cfg.episodes == int(extra["last_eval_at"]) and final.is_file():
            self.complete = read_checkpoint(final)["extra"].get("next_episode") == done
            if self.complete:
                self.next_episode = self.last_eval_at = done
                return
        self.replay.load_state_dict(extra["replay"])
        self.sample_rng.bit_generator.state = json.loads(extra["sample_rng"])
        self.next_episode = int(extra["next_episode"])
        self.last_eval_at = int(extra["last_eval_at"])
        self.best_success = float(extra["best_success"])
        self.recent.extend(extra["recent"])
        self._rollout_weights = extra.get("rollout_weights")
        self.timing.update(extra.get("timing", {}))  # older checkpoints: from this resumption
        _truncate_csv(self.out / "train_episodes.csv", "episode", self.next_episode - 1)
        _truncate_csv(self.out / "evals.csv", "after_episodes", self.last_eval_at)
        _truncate_csv(self.out / "memory.csv", "episode", self.next_episode)
        self._memory_at = self.next_episode  # its row was written just before latest.pt


def _truncate_csv(path: Path, column: str, last_kept: int) -> None:
    """Drop rows written after the checkpoint (they will be produced again), and a last line
    cut short by a failed write; the kept lines stay byte for byte."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if not lines:
        return
    names = next(csv.reader([lines[0]]))
    at = names.index(column)
    kept = [lines[0]]
    for line in lines[1:]:
        fields = next(csv.reader([line]), [])
        complete = line.endswith("\n") and len(fields) == len(names)
        if complete and int(float(fields[at])) <= last_kept:
            kept.append(line)
    path.write_text("".join(kept))


def load_run_config(out: Path) -> TrainConfig:
    """The resolved TrainConfig a run folder was started with."""
    path = Path(out) / "config.json"
    if not path.is_file():
        raise ConfigError(f"{path} not found: is {out} a training run folder?")
    return from_dict(TrainConfig, json.loads(path.read_text()), str(path))


RUN_FILES = (
    "train_episodes.csv",
    "memory.csv",
    "evals.csv",
    "eval_fixed_actions.csv",
    "config.json",
    "run.json",
    "timing.json",
)


def _interrupted_before_first_checkpoint(out: Path) -> bool:
    """A run folder with training rows but no checkpoint at all: nothing to resume from."""
    ckpts = Path(out) / "checkpoints"
    has_ckpt = ckpts.is_dir() and any(ckpts.glob("*.pt"))
    return (Path(out) / "train_episodes.csv").is_file() and not has_ckpt


def _clear_run(out: Path) -> None:
    for name in RUN_FILES:
        (Path(out) / name).unlink(missing_ok=True)
    for extra in Path(out).glob("run_resumed_at_*.json"):
        extra.unlink()


def train(
    cfg: TrainConfig,
    out: Path,
    resume: bool = False,
    show_progress: bool = True,
    short_run_options: str | None = "raise --episodes, or lower --learning-starts",
):
    """Train (or, with `resume`, continue) the run in `out`; `short_run_options`: see Trainer."""
    torch.set_num_threads(1)
    trainer = Trainer(cfg, out, resume, show_progress, short_run_options)
    trainer.run()
    return trainer
