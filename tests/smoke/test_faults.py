"""Faults a week-long run meets: a rollout worker killed mid-run, Ctrl-C, the disk filling up.
Each is survived or ends in one clear message, and no finished episode is lost."""

import json
import multiprocessing as mp
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from functools import partial

import pandas as pd
import pytest

from rlmpc_sumo.train.trainer import TrainConfig, _truncate_csv, chosen_dqn, chosen_env, train


def small_cfg(episodes=12):
    return TrainConfig(
        episodes=episodes,
        seed=5,
        workers=1,
        episodes_per_worker=2,
        eval_every=6,
        eval_episodes=4,
        checkpoint_every=6,
        eval_fixed_actions=(),
        env=replace(chosen_env(), scenario="single", controller="sm"),
        dqn=replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=8),
    )


def _kill_a_worker_once_rows_appear(csv_path, rows: int, killed: list) -> None:
    deadline = time.time() + 120
    while time.time() < deadline:
        if csv_path.is_file() and len(csv_path.read_text().splitlines()) > rows:
            for child in mp.active_children():
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)
                return
        time.sleep(0.005)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """small_cfg() run uninterrupted: what every faulted run of it must write, byte for byte."""
    out = tmp_path_factory.mktemp("straight") / "run"
    train(small_cfg(), out, show_progress=False)
    return out


def _same_files(run, reference) -> None:
    for name in ("train_episodes.csv", "evals.csv"):
        assert (run / name).read_bytes() == (reference / name).read_bytes(), name


@pytest.mark.xdist_group("faults_straight")  # one `straight` run for both
def test_a_killed_worker_is_replaced_and_the_run_equals_an_uninterrupted_one(tmp_path, straight):
    killed: list = []
    killer = threading.Thread(
        target=_kill_a_worker_once_rows_appear,
        args=(tmp_path / "killed" / "train_episodes.csv", 3, killed),
    )
    killer.start()
    train(small_cfg(), tmp_path / "killed", show_progress=False)
    killer.join()
    assert len(killed) == 1
    _same_files(tmp_path / "killed", straight)
    timing = json.loads((tmp_path / "killed" / "timing.json").read_text())
    assert timing["worker_restarts"] == 1
    assert json.loads((straight / "timing.json").read_text())["worker_restarts"] == 0


def _worker_failing_on(episode: int, log: str, always: bool, *args) -> None:
    """A rollout worker (`_worker_main`, run in the spawned process: the pool pickles this by
    reference) whose training episode `episode` meets a real SUMO error: the first time only,
    or every time (`always`); each failure appends a line to the file `log`."""
    import libsumo

    from rlmpc_sumo.rollout import workers

    real_run_job = workers._run_job

    def run_job(env, agent, job):
        if job.policy_name == "dqn" and job.index == episode:
            if always or not os.path.exists(log):
                with open(log, "a") as f:
                    f.write(f"{os.getpid()}\n")
                env.reset(seed=job.seed)  # SUMO running, then asked about a car it lacks
                libsumo.vehicle.getSpeed("no_such_car")  # raises libsumo.TraCIException
        return real_run_job(env, agent, job)

    workers._run_job = run_job
    workers._worker_main(*args)


def _fail_episode(monkeypatch, episode: int, log, always: bool) -> None:
    from rlmpc_sumo.rollout import workers

    failing = partial(_worker_failing_on, episode, str(log), always)
    monkeypatch.setattr(workers, "_worker_main", failing)  # the pool's start method is spawn


@pytest.mark.xdist_group("faults_straight")
def test_a_sumo_error_in_a_worker_restarts_it_and_the_run_equals_an_uninterrupted_one(
    tmp_path, monkeypatch, straight
):
    _fail_episode(monkeypatch, 7, tmp_path / "failures", always=False)
    train(small_cfg(), tmp_path / "run", show_progress=False)
    assert len((tmp_path / "failures").read_text().splitlines()) == 1  # it did fail, once
    timing = json.loads((tmp_path / "run" / "timing.json").read_text())
    assert timing["worker_restarts"] == 1
    _same_files(tmp_path / "run", straight)


def test_an_episode_that_fails_its_worker_3_times_is_one_message(
    tmp_path, monkeypatch, capfd, rlmpc_main
):
    from rlmpc_sumo.rollout.episodes import episode_seed
    from rlmpc_sumo.rollout.workers import MAX_TRIES_PER_JOB

    _fail_episode(monkeypatch, 1, tmp_path / "failures", always=True)
    args = TRAIN + ["--episodes", "2", "--eval-episodes", "1", "--seed", "5"]
    result = rlmpc_main(*args, "--out", tmp_path / "r")
    err = result.stderr + capfd.readouterr().err  # main's, and the workers' (fd 2)
    tries = (tmp_path / "failures").read_text().splitlines()
    assert MAX_TRIES_PER_JOB == 3 and len(tries) == 3 and len(set(tries)) == 3  # 3 workers
    assert result.returncode == 2, err[-2000:]
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert errors == [
        f"error: episode 1 (seed {episode_seed(5, 1)}) killed its rollout worker 3 times; the "
        "last time: SUMO failed in a rollout worker: Vehicle 'no_such_car' is not known."
    ], err[-2000:]
    assert "Traceback" not in err


def _cli(args, cwd, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "rlmpc_sumo.cli", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


TRAIN = ["train", "--controller", "sm", "--workers", "1", "--eval-fixed-actions", ""]


# the MPC ego, 2 workers, learning from episode ~2 and greedy from 8 on (the weights choose
# the actions), a checkpoint every 4 episodes and an evaluation after 8 and 16
MPC_TRAIN = ["train", "--controller", "mpc", "--workers", "2", "--episodes", "16"]
MPC_TRAIN += ["--eval-every", "8", "--eval-episodes", "2", "--eval-fixed-actions", ""]
MPC_TRAIN += ["--learning-starts", "20", "--epsilon-decay-episodes", "8"]
MPC_TRAIN += ["--set", "checkpoint_every=4"]


def test_ctrl_c_is_one_clean_line_and_the_resumed_run_equals_an_uninterrupted_one(
    tmp_path, rlmpc_main
):
    """A real Ctrl-C (SIGINT to the process group) of the command after its first evaluation:
    exit 130 and one line, then `train --out r --resume` writes the bytes of a run never
    interrupted (the exact-resume tests elsewhere interrupt in-process, past the workers and
    the command's handler)."""
    # as from a terminal: SIGINT at its default (a parent that ignores it, as an earlier test
    # or a background shell job may, would hand SIG_IGN down) and a process group of its own
    restore = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = _cli([*MPC_TRAIN, "--out", "r"], tmp_path, start_new_session=True, preexec_fn=restore)
    evals = tmp_path / "r" / "evals.csv"  # its first row: after 8 episodes, 8 to go
    deadline = time.time() + 300
    while not (evals.is_file() and len(evals.read_text().splitlines()) > 1):
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            raise AssertionError(f"no evaluation before the run ended: {proc.communicate()}")
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err[-2000:]
    assert err.splitlines()[-1] == (
        "interrupted: finished episodes are on disk; continue the run with "
        "`rlmpc-sumo train --out r --resume` (and the same options)"
    )
    assert "Traceback" not in err and "KeyboardInterrupt" not in err  # workers too
    cut_at = len(pd.read_csv(tmp_path / "r" / "train_episodes.csv"))
    assert cut_at < 16  # cut short
    resumed = rlmpc_main("train", "--out", "r", "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    straight = rlmpc_main(*MPC_TRAIN, "--out", "straight", cwd=tmp_path)
    assert straight.returncode == 0, straight.stderr[-2000:]
    for name in ("train_episodes.csv", "evals.csv"):
        got, want = ((tmp_path / run / name).read_bytes() for run in ("r", "straight"))
        assert got == want, f"{name} (interrupted after {cut_at} episodes)"
    rows = pd.read_csv(tmp_path / "r" / "train_episodes.csv")
    assert rows["episode"].tolist() == list(range(16)) and rows["updates"].iloc[7] > 0


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))  # [bytes] per file
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past it fails with EFBIG


def test_a_full_disk_is_one_message_and_keeps_every_finished_episode(tmp_path):
    args = TRAIN + ["--episodes", "300", "--eval-every", "300", "--eval-episodes", "2"]
    proc = _cli([*args, "--out", "r"], tmp_path, preexec_fn=_limit_file_size)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert "error: cannot write r/checkpoints/latest.pt: File too large" in err
    rows = pd.read_csv(tmp_path / "r" / "train_episodes.csv")  # the checkpoint (with the replay)
    assert rows["episode"].tolist() == list(range(100))  # was too large; the rows are intact
    assert not list((tmp_path / "r" / "checkpoints").glob("*.tmp"))


def test_resume_drops_a_row_cut_short_by_a_failed_write(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("episode,x\n0,1.5\n1,2.5\n2,3.5\n3,4")  # the last write was cut short
    _truncate_csv(path, "episode", 2)
    assert path.read_text() == "episode,x\n0,1.5\n1,2.5\n2,3.5\n"
    _truncate_csv(path, "episode", 0)
    assert path.read_text() == "episode,x\n0,1.5\n"


def _memory_growth(out, episodes: int, every: int, capacity: int) -> dict:
    """Train `episodes` SM episodes with a `capacity`-episode replay (one network: the replay
    grows, not the nets), a checkpoint (and RSS record, memory.csv) every `every` episodes; the
    growth after warm-up (twice the capacity) in MB per 1,000 episodes."""
    from rlmpc_sumo.train.memory import MEMORY_COLUMNS, growth_after_warmup

    cfg = replace(
        small_cfg(episodes=episodes),
        eval_every=episodes,
        eval_episodes=2,
        checkpoint_every=every,
        episodes_per_worker=10,
    )
    dqn = replace(cfg.dqn, learning_starts=500, replay_capacity_episodes=capacity)
    cfg = replace(cfg, dqn=dqn, net=replace(cfg.net, ensemble_size=1))
    train(cfg, out, show_progress=False)
    memory = pd.read_csv(out / "memory.csv")
    assert list(memory.columns) == MEMORY_COLUMNS
    assert memory["episode"].tolist() == list(range(every, episodes + 1, every))  # per checkpoint
    assert (memory["learner_rss_mb"] > 50).all() and (memory["worker_rss_mb_max"] > 50).all()
    assert memory["replay_episodes"].iloc[-1] == capacity  # full, and rotating since
    updates = pd.read_csv(out / "train_episodes.csv")["updates"]
    assert updates.iloc[-1] > updates.iloc[2 * capacity]  # the learner learns while measured
    return growth_after_warmup(memory, warmup_episodes=2 * capacity)


def test_memory_stays_flat_once_a_small_replay_is_full(tmp_path):
    """CI's small guard of the leak rate: 300 SM episodes with a 50-episode replay (full after
    50), RSS at every 20th episode, the slope over episodes 100-300 (11 records). Measured
    (2 cores, 2026-12-18): learner 0.4-1.0 and worker 0.1-0.6 MB per 1,000 episodes (of ~510
    MB), each record within 0.2 MB of the others; a leak of 10 kB per episode in the learner
    (one episode's arrays, injected by hand) read 11.6. So it catches a leak of about 5 kB
    (learner) or 3 kB (worker) per episode and more, with 5x the measured noise to spare; the
    800-episode version below (`-m slow`) resolves leaks about 3x smaller."""
    g = _memory_growth(tmp_path / "r", episodes=300, every=20, capacity=50)
    assert g["learner_rss_mb_mb_per_1000_episodes"] < 5.0, g
    assert g["worker_rss_mb_max_mb_per_1000_episodes"] < 3.0, g


@pytest.mark.slow
def test_memory_stays_flat_once_the_replay_is_full(tmp_path):
    """The long guard of the long measurement in the README: 800 SM episodes with a 100-episode
    replay (full after 100); RSS is recorded at every checkpoint (memory.csv)."""
    g = _memory_growth(tmp_path / "r", episodes=800, every=50, capacity=100)
    # measured 3.0 and 0.6 MB per 1,000 episodes (of ~470 MB); a leak of 10 kB per episode
    # (one episode's arrays) would read 10
    assert g["learner_rss_mb_mb_per_1000_episodes"] < 8.0, g
    assert g["worker_rss_mb_max_mb_per_1000_episodes"] < 4.0, g


def test_a_sumo_error_in_a_worker_counts_as_a_dead_worker():
    import libsumo

    from rlmpc_sumo.errors import SimulationError
    from rlmpc_sumo.rollout.workers import WorkerDied, WorkerPool, error_kind

    assert error_kind(libsumo.TraCIException("vehicle 'x' is not known")) == "sumo"
    assert error_kind(SimulationError("bad spec")) == "user"
    assert error_kind(ZeroDivisionError()) == "bug"

    class Conn:
        def recv(self):
            return "error", ("sumo", "vehicle 'x' is not known", "trace")

    pool = WorkerPool.__new__(WorkerPool)
    try:
        pool._receive(Conn())
    except WorkerDied as died:  # run() restarts the worker and runs the episode again
        assert "SUMO failed in a rollout worker: vehicle 'x' is not known" in str(died)
    else:
        raise AssertionError("expected WorkerDied")


def test_a_job_whose_worker_was_found_dead_is_sent_again_not_waited_on():
    """The only worker is found dead when its job is sent (it is replaced): the pool sends the
    job again instead of waiting on no running worker (it waited forever before)."""
    from types import SimpleNamespace

    from rlmpc_sumo.rollout.workers import Job, WorkerPool

    parent, child = mp.Pipe()
    child.send(("done", [SimpleNamespace(index=0)]))  # what the fresh worker will answer
    sent = []

    def send(conn, message, weights):
        sent.append(message[0])
        return sent.count("run") > 1  # the first job sent finds the worker dead

    pool = WorkerPool.__new__(WorkerPool)
    pool._conns, pool._send = [parent], send
    out = []
    runner = threading.Thread(target=lambda: out.extend(pool.run({}, [Job(0, 1, 0.0, "x", 1)])))
    runner.daemon = True
    runner.start()
    runner.join(timeout=10)
    assert not runner.is_alive(), "the pool waited on no running worker"
    assert [r.index for r in out] == [0] and sent == ["weights", "run", "run"]
