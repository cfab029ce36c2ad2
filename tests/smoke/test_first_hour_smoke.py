"""A new user's first hour (issue 37) end to end, as typed: a short `train` says it will not
learn and what its evaluation costs, and names every file it wrote; Ctrl-C while the workers
start is one line, `--resume` then says to re-run, and re-running works; `simulate`'s Ctrl-C
gives a simulation's advice; bench_train makes no 10k estimate from a run that did not learn."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TRAIN = ["train", "--controller", "sm", "--workers", "1", "--eval-episodes", "2"]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _cli(args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rlmpc_sumo.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=_env(),
    )


def _as_from_a_terminal() -> None:
    """The child's SIGINT before exec as a terminal's job has it: at its default (a background
    parent may hand down SIG_IGN) and unblocked (a launcher may hand down a blocked SIGINT,
    which exec keeps: the Ctrl-C would never arrive and the run end with exit 0)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _interrupt_when(args, cwd: Path, ready, delay_s: float = 0.0) -> tuple[int, str]:
    """Run the CLI as from a terminal (its own process group, `_as_from_a_terminal`), send
    the group a Ctrl-C once `ready()` holds (and `delay_s` later); (exit code, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rlmpc_sumo.cli", *map(str, args)],
        cwd=cwd,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_as_from_a_terminal,
    )
    try:
        deadline = time.time() + 300
        while not ready() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.02)
        time.sleep(delay_s)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, err.replace("\r", "\n")


def test_a_short_train_says_it_will_not_learn_and_names_what_it_wrote(tmp_path):
    args = [*TRAIN, "--episodes", "3", "--eval-fixed-actions", "take_way", "--out", "r"]
    r = _cli(args, tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    err = r.stderr.replace("\r", "\n")
    assert "note: 3 training episodes collect about 45 transitions" in err
    assert "learning starts once the replay holds 5,000 (dqn.learning_starts)" in err
    assert "--learning-starts" in err
    assert "evaluating after 3 training episodes: 2 greedy episodes + 1 x 2 fixed-action" in err
    assert "note: r made no learner update in its 3 episodes" in err
    last = r.stdout.strip().splitlines()[-1]
    for name in ("train_episodes.csv", "evals.csv", "eval_fixed_actions.csv", "timing.json"):
        assert name in last and (tmp_path / "r" / name).is_file()
    for name in ("best.pt", "final.pt", "latest.pt"):
        assert name in last and (tmp_path / "r" / "checkpoints" / name).is_file()


def test_ctrl_c_while_the_workers_start_is_one_line_and_re_running_works(tmp_path):
    args = [*TRAIN, "--workers", "2", "--episodes", "2", "--eval-fixed-actions", "", "--out", "r"]
    started = tmp_path / "r" / "run.json"  # written just before the workers start
    code, err = _interrupt_when(args, tmp_path, started.is_file, delay_s=0.5)
    assert code == 130, err[-3000:]
    for word in ("Traceback", "EOFError", "BrokenPipeError", "KeyboardInterrupt"):
        assert word not in err, err[-3000:]
    lines = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert lines == [
        "interrupted before the run's first checkpoint: there is nothing to continue from; "
        "re-run the same command (without --resume) to start it over"
    ]
    assert not (tmp_path / "r" / "checkpoints" / "latest.pt").exists()
    r = _cli([*args, "--resume"], tmp_path)
    assert r.returncode == 2 and "re-run the command without --resume" in r.stderr
    assert "does not exist" not in r.stderr
    r = _cli(args, tmp_path)  # as advised
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "r" / "checkpoints" / "final.pt").is_file()


def test_simulate_ctrl_c_gives_a_simulations_advice(tmp_path):
    episodes = tmp_path / "s" / "episodes.csv"

    def some_rows() -> bool:
        return episodes.is_file() and len(episodes.read_text().splitlines()) > 2

    args = ["simulate", "--episodes", "10000", "--out", "s"]
    code, err = _interrupt_when(args, tmp_path, some_rows)
    assert code == 130 and "Traceback" not in err
    (line,) = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert "--resume" not in line and "train" not in line
    assert "s/episodes.csv" in line and "re-run the command with a new --out" in line


def test_bench_train_makes_no_estimate_from_a_run_without_updates(tmp_path):
    config = tmp_path / "lag0.toml"  # a reproduce TOML's [train] table over the default preset
    config.write_text("[train]\npolicy_lag = 0\n")
    r = subprocess.run(
        [sys.executable, ROOT / "scripts" / "bench" / "bench_train.py", "--controller", "sm",
         "--episodes", "2", "--workers", "1", "--updates", "0", "--config", config],
        capture_output=True, text=True, cwd=tmp_path, env=_env(),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    # the file's policy lag (not the default 1) and the default worker niceness
    assert "2 episodes, 1 workers, policy lag 0, worker niceness 19, 0 updates" in r.stdout
    assert "no 10k-episode estimate: the run made no learner update" in r.stdout
    assert "extrapolated" not in r.stdout
