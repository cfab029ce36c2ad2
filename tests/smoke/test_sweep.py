"""Sweeps and reproductions as independent tasks: the grid, the local and Ray backends give
the same files, and a Ray task whose process is killed continues from its checkpoint."""

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from conftest import require_extra

from rlmpc_sumo.agent.dqn import DQNConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig
from rlmpc_sumo.experiment.runners import reproduce as run_all
from rlmpc_sumo.experiment.runners import run_tasks
from rlmpc_sumo.experiment.tasks import reproduction_tasks
from rlmpc_sumo.experiment.variants import grid_variants, variant_configs
from rlmpc_sumo.train.trainer import TrainConfig


def tiny(episodes: int = 8, seeds=(1, 2)) -> ReproduceConfig:
    train = TrainConfig(
        eval_every=4,
        eval_episodes=3,
        checkpoint_every=4,
        eval_fixed_actions=("take_way",),  # the hindsight diagnostics: one fixed action
        dqn=DQNConfig(learning_starts=20, epsilon_decay_episodes=4),
    )
    return ReproduceConfig(
        seeds=seeds,
        episodes=episodes,
        eval_episodes=3,
        workers=1,
        controllers=("sm",),
        scenarios=("single",),
        train=train,
        bootstrap_samples=200,
        baseline_actions=("take_way",),
    )


MEASURED = {"memory.csv": ["learner_rss_mb", "worker_rss_mb_max"]}  # RSS: measured, not computed


def csv_bytes(folder: Path) -> dict[str, bytes]:
    """Every CSV of a results folder, as its bytes; in a file of MEASURED, those columns cut
    out of each line (when a row was measured is computed; what it measured is not)."""
    out = {}
    for path in sorted(folder.rglob("*.csv")):
        data, measured = path.read_bytes(), MEASURED.get(path.name)
        if measured is not None:
            lines = [line.split(b",") for line in data.splitlines()]
            keep = [i for i, col in enumerate(lines[0]) if col.decode() not in measured]
            assert len(keep) == len(lines[0]) - len(measured), f"{path}: {lines[0]}"
            data = b"\n".join(b",".join(line[i] for i in keep) for line in lines)
        out[str(path.relative_to(folder))] = data
    return out


def assert_same_results(a: Path, b: Path) -> None:
    """The same CSV files, byte for byte (the promise: local and Ray give the same files)."""
    fa, fb = csv_bytes(a), csv_bytes(b)
    assert fa.keys() == fb.keys() and len(fa) > 5
    assert any(name.endswith("memory.csv") for name in fa)  # the exclusion is used, not stale
    for name in fa:
        assert fa[name] == fb[name], f"{name} differs between {a.name} and {b.name}"


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """tiny(seeds=(1,)) reproduced serially: what the parallel, Ray and killed-and-retried
    runs of the `sweep_serial` xdist group must equal (they only read it)."""
    out = tmp_path_factory.mktemp("sweep") / "serial"
    run_all(tiny(seeds=(1,)), out, show_progress=False)
    return out


def test_grid_makes_one_variant_per_combination(tmp_path):
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        '[common]\nseeds = [1]\ncontrollers = ["sm"]\n\n[grid]\n'
        '"train.dqn.n_step" = [1, 3]\n"train.dqn.lr" = [0.0001, 0.0005]\n\n'
        "[variants.base]\n"
    )
    configs = variant_configs(spec)
    assert set(configs) == {
        "base",
        "n_step=1,lr=0.0001",
        "n_step=1,lr=0.0005",
        "n_step=3,lr=0.0001",
        "n_step=3,lr=0.0005",
    }
    picked = configs["n_step=3,lr=0.0001"].train.dqn
    assert picked.n_step == 3 and picked.lr == 0.0001 and configs["base"].seeds == (1,)
    with pytest.raises(ConfigError, match="non-empty list"):
        grid_variants({"train.dqn.lr": 0.1}, spec)
    assert grid_variants({}, spec) == {}  # no grid: only the [variants] tables
    ablation = Path(__file__).resolve().parents[2] / "results/configs/ablation_sm_single.toml"
    assert "" not in variant_configs(ablation) and "base" in variant_configs(ablation)
    example = variant_configs(ablation.parent / "sweep_example.toml")
    assert len(example) == 4 and all(c.seeds == (1, 2) for c in example.values())


def test_tasks_are_the_runs_then_the_baselines():
    cfg = tiny()
    tasks = reproduction_tasks(cfg, Path("out"))
    assert [t.name for t in tasks] == [
        "out/sm_single_s1",
        "out/sm_single_s2",
        "out/sm_single_take_way",
    ]
    assert [t.cpus for t in tasks] == [1, 1, 1]
    with pytest.raises(ConfigError, match="unknown backend"):
        run_tasks(tasks, backend="slurm")


@pytest.mark.xdist_group("sweep_serial")
def test_local_serial_and_parallel_give_the_same_files(tmp_path, serial):
    # two tasks side by side: the training run and the baseline (no Ray needed)
    run_all(tiny(seeds=(1,)), tmp_path / "parallel", show_progress=False, parallel=2)
    assert_same_results(serial, tmp_path / "parallel")


@pytest.mark.xdist_group("sweep_serial")
def test_the_ray_backend_gives_the_same_files_as_local(tmp_path, serial):
    ray = require_extra("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_all(tiny(seeds=(1,)), tmp_path / "ray", show_progress=False, backend="ray")
    finally:
        ray.shutdown()
    assert_same_results(serial, tmp_path / "ray")


def _ray_task(name: str):
    import psutil

    for proc in psutil.process_iter(["cmdline"]):
        if "ray::" in " ".join(proc.info["cmdline"] or []) and name in str(proc.info["cmdline"]):
            return proc
    return None


def _kill_the_task_after_its_first_checkpoint(run: Path, killed: list) -> None:
    """SIGKILL the task's process within a few ms of its first checkpoint (of 2): it is found
    while it trains, so that the kill does not wait on a scan of every process and land
    after the run ended (its retry would then have nothing to resume)."""
    deadline, task = time.time() + 240, None
    while time.time() < deadline and not (run / "checkpoints" / "latest.pt").is_file():
        if task is None and run.is_dir():
            task = _ray_task(run.name)
        time.sleep(0.005)
    task = task or _ray_task(run.name)
    if task is not None:
        os.kill(task.pid, signal.SIGKILL)
        killed.append(task.pid)


@pytest.mark.xdist_group("sweep_serial")
def test_a_killed_ray_task_is_retried_from_its_checkpoint(tmp_path, serial):
    ray = require_extra("ray")
    cfg = tiny(seeds=(1,))  # 8 episodes, checkpoints at 4 and 8: killed after the first
    killed: list = []
    watcher = threading.Thread(
        target=_kill_the_task_after_its_first_checkpoint,
        args=(tmp_path / "killed" / "runs" / "sm_single_s1", killed),
    )
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        watcher.start()
        run_all(cfg, tmp_path / "killed", show_progress=False, backend="ray")
        watcher.join()
    finally:
        ray.shutdown()
    assert killed, "the task's process was not found"
    run = tmp_path / "killed" / "runs" / "sm_single_s1"
    resumed = [p.name for p in run.glob("run_resumed_at_*.json")]
    # the learner may reach the checkpoint at 8 before the kill lands (the worker rolls out
    # ahead of it); a kill after final.pt would leave a complete run and nothing to resume
    assert resumed in (["run_resumed_at_4.json"], ["run_resumed_at_8.json"]), resumed
    assert_same_results(serial, tmp_path / "killed")


def test_the_committed_ablation_folders_match_their_sweep_file():
    # so that re-running the sweep command resumes them (adds seeds) instead of refusing
    from rlmpc_sumo.experiment.protocol import check_same_config as _check_same_config

    repo = Path(__file__).resolve().parents[2]
    configs = variant_configs(repo / "results/configs/ablation_sm_single.toml")
    folders = [n for n in configs if (repo / "results/ablations" / n).is_dir()]
    assert len(folders) >= 10
    for name in folders:
        _check_same_config(configs[name], repo / "results/ablations" / name)
