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


def test_a_killed_worker_is_replaced_and_the_run_equals_an_uninterrupted_one(tmp_path):
    train(small_cfg(), tmp_path / "straight", show_progress=False)
    killed: list = []
    killer = threading.Thread(
        target=_kill_a_worker_once_rows_appear,
        args=(tmp_path / "killed" / "train_episodes.csv", 3, killed),
    )
    killer.start()
    train(small_cfg(), tmp_path / "killed", show_progress=False)
    killer.join()
    assert len(killed) == 1
    for name in ("train_episodes.csv", "evals.csv"):
        assert (tmp_path / "killed" / name).read_bytes() == (
            tmp_path / "straight" / name
        ).read_bytes(), name
    timing = json.loads((tmp_path / "killed" / "timing.json").read_text())
    assert timing["worker_restarts"] == 1
    assert json.loads((tmp_path / "straight" / "timing.json").read_text())["worker_restarts"] == 0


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


def test_ctrl_c_is_one_clean_line_and_the_run_resumes(tmp_path):
    args = TRAIN + ["--episodes", "5000", "--eval-every", "5000", "--eval-episodes", "2"]
    # as from a terminal: SIGINT at its default (a parent that ignores it, as an earlier test
    # or a background shell job may, would hand SIG_IGN down) and a process group of its own
    restore = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = _cli([*args, "--out", "r"], tmp_path, start_new_session=True, preexec_fn=restore)
    ckpt = tmp_path / "r" / "checkpoints" / "latest.pt"
    deadline = time.time() + 300
    while not ckpt.is_file() and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted: finished episodes are on disk" in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err  # workers too
    rows = len(pd.read_csv(tmp_path / "r" / "train_episodes.csv"))
    assert rows >= 100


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
