"""Many runs as independent tasks, on local processes (default) or on a Ray cluster.

A reproduction (`reproduce.py`) is a list of tasks: one per training run (train, then score
its final and best checkpoints on the test episodes) and one per fixed-action baseline. A
sweep is the same for every variant of a sweep file (`ablation.variant_configs`: `[common]`,
`[variants.NAME]` tables and/or a `[grid]` of dotted keys to lists), each variant in its own
reproduction folder, then one table and curves across the variants.

Backends (`--backend`):
- `local`: `parallel` tasks side by side, each in its own process (its rollout workers are
  processes of that process, one SUMO each); `parallel = 1` runs them in this process.
- `ray` (optional extra `pip install -e ".[ray]"`): one Ray task per run, asking for as many
  CPUs as the run has rollout workers (`num_cpus`), so Ray packs the runs onto the cluster's
  cores. Run folders are written by the tasks themselves, so every node must see OUT at
  the same path (a shared file system, or a single machine). A task whose worker or node
  dies is retried by Ray (`max_retries`) and continues from the run's last checkpoint
  (`checkpoints/latest.pt`, every `checkpoint_every` episodes; resuming is exact), so the
  result equals an uninterrupted run (tested by killing a task's process).
Every task is idempotent: finished runs, evaluations and baselines are skipped, so the same
command resumes a sweep after any interruption. Both backends give identical files for the
same seeds (tested).
"""

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from rlmpc_sumo.errors import ConfigError, RlmpcError

BACKENDS = ("local", "ray")
RAY_MAX_RETRIES = 3  # re-runs of a task whose worker process or node died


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
    from rlmpc_sumo.experiment.reproduce import _baseline_one, _evaluate_one, _train_one

    cfg, out = task.cfg, task.folder
    if task.seed is None:
        _baseline_one(cfg, out, task.controller, task.scenario, task.action, show_progress)
        return task.name
    _train_one(cfg, out, task.controller, task.scenario, task.seed, show_progress)
    for which in ("final", "best"):
        _evaluate_one(cfg, out, task.controller, task.scenario, task.seed, which, show_progress)
    return task.name


def run_tasks(
    tasks: list[Task],
    backend: str = "local",
    parallel: int = 1,
    address: str | None = None,
    show_progress: bool = True,
) -> None:
    """Execute every task; the first failure is raised once the others have stopped."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if parallel < 1:
        raise ConfigError(f"--parallel must be >= 1, got {parallel}")
    if backend == "ray":
        _run_ray(tasks, address)
    elif parallel == 1:
        for task in tasks:
            execute(task, show_progress)
    else:
        with ProcessPoolExecutor(parallel) as pool:
            for done in [pool.submit(execute, t) for t in tasks]:
                print(f"finished {done.result()}", flush=True)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError('--backend ray needs the ray extra: pip install -e ".[ray]"') from None
    return ray


def _run_ray(tasks: list[Task], address: str | None) -> None:
    ray = _import_ray()
    if not ray.is_initialized():
        # a local cluster by default; the driver's code (this checkout) goes to the workers
        kwargs = {"address": address} if address else {"num_cpus": os.cpu_count()}
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(execute)
    refs = {
        remote.options(num_cpus=t.cpus, max_retries=RAY_MAX_RETRIES, name=t.name).remote(t): t
        for t in tasks
    }
    failures = []
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        try:
            print(f"finished {ray.get(done[0])}", flush=True)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(exc.cause, RlmpcError) else exc
            failures.append(f"{refs[done[0]].name}: {cause}")
        except ray.exceptions.RayError as exc:  # worker or node lost beyond the retries
            failures.append(f"{refs[done[0]].name}: {type(exc).__name__}: {exc}")
    if failures:
        raise RlmpcError(
            f"{len(failures)} of {len(tasks)} tasks failed (finished ones are on disk; the "
            "same command continues): " + "; ".join(failures[:3])
        )


def select_variants(configs: dict, names: str, path: Path) -> dict:
    """The comma-separated subset `names` of a sweep file's variants, in that order (all if
    empty); an unknown name is a ConfigError."""
    chosen = [v.strip() for v in names.split(",") if v.strip()] or list(configs)
    missing = sorted(set(chosen) - set(configs))
    if missing:
        raise ConfigError(f"unknown variant(s) {missing}; {path} has {list(configs)}")
    return {n: configs[n] for n in chosen}


def summarise_sweep(configs: dict, out: Path):
    """Each started variant's tables and curves, then table.md / table.csv / curves.png across
    the variants (rebuilt from the files alone: `--summary-only`)."""
    from rlmpc_sumo.experiment.ablation import write_summary
    from rlmpc_sumo.experiment.reproduce import summarise

    out = Path(out)
    for name, cfg in configs.items():
        if (out / name).is_dir():
            summarise(cfg, out / name)
    return write_summary(configs, out)


def sweep(
    configs: dict,
    out: Path,
    backend: str = "local",
    parallel: int = 1,
    address: str | None = None,
    show_progress: bool = True,
):
    """Every variant's reproduction as tasks, then each variant's tables and one across them."""
    from rlmpc_sumo.experiment.reproduce import prepare_reproduction

    out = Path(out)
    tasks = []
    for name, cfg in configs.items():
        prepare_reproduction(cfg, out / name)
        tasks += reproduction_tasks(cfg, out / name)
    run_tasks(tasks, backend, parallel, address, show_progress and parallel == 1)
    return summarise_sweep(configs, out)
