"""The units of work of a reproduction: one task per training run (train, then score its final
and best checkpoints on the test episodes) and one per fixed-action baseline. Every task is
idempotent: what is finished on disk is skipped, so the same command resumes.
"""

import json
import shutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pandas as pd

from rlmpc_sumo.config import to_dict
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import baseline_name, is_finished, run_name
from rlmpc_sumo.prediction import PredictionConfig
from rlmpc_sumo.rollout.simulate import run_action_batch
from rlmpc_sumo.train.evaluate import evaluate, trained_episodes
from rlmpc_sumo.train.trainer import train


def run_env(env: EnvConfig, scenario: str, controller: str) -> EnvConfig:
    """A reproduction's env for one run or baseline: its scenario and ego controller; the SM
    ego has no MPC to predict for, so a [train.env.prediction] applies to the MPC runs only."""
    env = replace(env, scenario=scenario, controller=controller)
    if controller != "mpc":
        env = replace(env, prediction=PredictionConfig())
    return env


def train_one(cfg, out, controller, scenario, seed, show_progress) -> None:
    run = out / "runs" / run_name(controller, scenario, seed)
    tcfg = replace(
        cfg.train,
        episodes=cfg.episodes,
        seed=seed,
        workers=cfg.workers,
        eval_seed=cfg.eval_seed,
        env=run_env(cfg.train.env, scenario, controller),
    )
    if is_finished(run, cfg.episodes):
        return
    resume = (run / "checkpoints" / "latest.pt").is_file()
    if not resume and (run / "checkpoints" / "final.pt").is_file():
        raise ConfigError(
            f"{run} finished with fewer episodes than {cfg.episodes}; extending it needs its "
            "checkpoints/latest.pt (with the replay), which is not here; choose a new --out"
        )
    if not resume and run.exists():  # started but never checkpointed: start over
        shutil.rmtree(run)
    # the reproduction said up front if its runs are too short to learn (runners.py)
    train(tcfg, run, resume=resume, show_progress=show_progress, short_run_options=None)


def evaluate_one(cfg, out, controller, scenario, seed, which, show_progress) -> None:
    name = run_name(controller, scenario, seed)
    dest = out / "evals" / f"{name}_{which}"
    ckpt = out / "runs" / name / "checkpoints" / f"{which}.pt"
    summary = dest / "summary.json"
    if summary.is_file():  # done, unless the run has trained on since (then score it again)
        if not ckpt.is_file():
            # best.pt is only ever replaced, never removed: a missing one (lost with an
            # uncommitted folder) is the one this evaluation scored, so keep the score
            print(f"note: {ckpt} is missing; keeping its evaluation in {dest}", file=sys.stderr)
            return
        if json.loads(summary.read_text()).get("trained_episodes") == trained_episodes(ckpt):
            return
    if dest.exists():
        shutil.rmtree(dest)
    evaluate(
        ckpt,
        dest,
        scenario,
        cfg.eval_episodes,
        cfg.test_seed,
        cfg.workers,
        show_progress=show_progress,
        tensorboard=cfg.train.tensorboard,
    )


def baseline_one(cfg, out, controller, scenario, action, show_progress) -> None:
    dest = out / "baselines" / baseline_name(controller, scenario, action)
    done = dest / "episodes.csv"
    if done.is_file() and len(pd.read_csv(done)) == cfg.eval_episodes:
        return
    if dest.exists():
        shutil.rmtree(dest)
    env = run_env(cfg.train.env, scenario, controller)
    info = {"env": to_dict(env), "action": action, "episodes": cfg.eval_episodes}
    run_action_batch(env, action, cfg.eval_episodes, cfg.test_seed, dest, info, show_progress)


@dataclass(frozen=True)
class Task:
    """One unit of work inside a reproduction folder."""

    folder: Path  # the reproduction folder it writes into
    cfg: object  # its ReproduceConfig
    controller: str
    scenario: str
    seed: int | None = None  # a training run (train + final/best evaluations) ...
    action: str | None = None  # ... or a fixed-action baseline

    @property
    def name(self) -> str:
        what = f"s{self.seed}" if self.seed is not None else self.action
        return f"{self.folder.name}/{self.controller}_{self.scenario}_{what}"

    @property
    def cpus(self) -> int:
        return max(1, self.cfg.workers) if self.seed is not None else 1


def reproduction_tasks(cfg, folder: Path) -> list[Task]:
    """Seed-major training runs, then the baselines (the order `reproduce` has always used)."""
    runs = [
        Task(folder, cfg, c, s, seed=seed)
        for seed in cfg.seeds
        for c in cfg.controllers
        for s in cfg.scenarios
    ]
    baselines = [
        Task(folder, cfg, c, s, action=a)
        for c in cfg.controllers
        for s in cfg.scenarios
        for a in cfg.baseline_actions
    ]
    return runs + baselines


def execute(task: Task, show_progress: bool = False) -> str:
    """Run one task (idempotent: what is finished on disk is skipped)."""
    cfg, out = task.cfg, task.folder
    if task.seed is None:
        baseline_one(cfg, out, task.controller, task.scenario, task.action, show_progress)
        return task.name
    train_one(cfg, out, task.controller, task.scenario, task.seed, show_progress)
    for which in ("final", "best"):
        evaluate_one(cfg, out, task.controller, task.scenario, task.seed, which, show_progress)
    return task.name
