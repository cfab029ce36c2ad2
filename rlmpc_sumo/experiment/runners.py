"""Many runs as independent tasks, on local processes (default) or on a Ray cluster.

A reproduction (`protocol.py`) is a list of tasks (`tasks.py`): one per training run (train,
then score its final and best checkpoints on the test episodes) and one per fixed-action
baseline. A sweep is the same for every variant of a sweep file (`variants.variant_configs`:
`[common]`, `[variants.NAME]` tables and/or a `[grid]` of dotted keys to lists), each variant
in its own reproduction folder, then one table and curves across the variants.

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
import signal
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from rlmpc_sumo.errors import ConfigError, RlmpcError, announce
from rlmpc_sumo.experiment.protocol import ReproduceConfig, prepare_reproduction
from rlmpc_sumo.experiment.summaries import summarise, summarise_sweep
from rlmpc_sumo.experiment.tasks import Task, execute, reproduction_tasks
from rlmpc_sumo.rollout.workers import sigint_ignored_by_children
from rlmpc_sumo.train.trainer import short_run_note

BACKENDS = ("local", "ray")


RAY_MAX_RETRIES = 3  # re-runs of a task whose worker process or node died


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
        pool = ProcessPoolExecutor(parallel, initializer=_leave_ctrl_c_to_the_parent)
        try:
            with sigint_ignored_by_children():  # the task processes start now
                futures = [pool.submit(execute, t) for t in tasks]
            for done in futures:
                print(f"finished {done.result()}", flush=True)
        except KeyboardInterrupt:  # stop now: the queued tasks would otherwise all run
            _stop(pool)
            raise
        finally:
            pool.shutdown()  # after a failure: once the running and queued tasks are done


def _leave_ctrl_c_to_the_parent() -> None:
    """A task process ignores Ctrl-C: `run_tasks` ends it (its finished work is on disk, its
    checkpoints written atomically), and a task that saw it would only fail and let the
    pool start the next one."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued tasks and end the running ones (their rollout workers follow)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown drops them
    manager = getattr(pool, "_executor_manager_thread", None)  # and this
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(timeout=10)
    # the pool's manager thread reaps the ended processes too: a join here can return before
    # that thread has recorded their exit, and they would still count as alive
    if manager is not None:
        manager.join(timeout=10)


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


def announce_short_runs(cfg: ReproduceConfig, options: str, who: str = "") -> None:
    """One line up front when the reproduction's runs are too short to start learning: then
    every run scores its untrained network, and any such --episodes gives the same tables."""
    note = short_run_note(replace(cfg.train, episodes=cfg.episodes), options=options)
    if note:
        announce(
            f"{who}each run: {note}; every run this short gives the same tables, those of "
            "the untrained networks"
        )


def reproduce(
    cfg: ReproduceConfig,
    out: Path,
    show_progress: bool = True,
    backend: str = "local",
    parallel: int = 1,
    address: str | None = None,
) -> dict:
    """Every run and baseline of the protocol (as tasks), then the tables (`reproduce`)."""
    out = Path(out)
    prepare_reproduction(cfg, out)
    announce_short_runs(cfg, "raise --episodes, or lower --set train.dqn.learning_starts=N")
    # seed-major order: an unfinished reproduction already compares every cell on some seeds
    run_tasks(reproduction_tasks(cfg, out), backend, parallel, address, show_progress)
    return summarise(cfg, out)


def sweep(
    configs: dict,
    out: Path,
    backend: str = "local",
    parallel: int = 1,
    address: str | None = None,
    show_progress: bool = True,
):
    """Every variant's reproduction as tasks, then each variant's tables and one across them."""
    out = Path(out)
    tasks = []
    for name, cfg in configs.items():
        prepare_reproduction(cfg, out / name)
        options = "raise its episodes, or lower its train.dqn.learning_starts"
        announce_short_runs(cfg, options, f"variant {name}, ")
        tasks += reproduction_tasks(cfg, out / name)
    run_tasks(tasks, backend, parallel, address, show_progress and parallel == 1)
    return summarise_sweep(configs, out)
