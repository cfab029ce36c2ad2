"""Bad command-line input ends in one clear message and exit code 2, never a traceback."""

import subprocess
import sys

import pytest


def rlmpc(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "rlmpc_sumo.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--seed", "-1", "--out", "x"], "x>=0"),
        (["train", "--seed", "-3", "--out", "x"], "x>=0"),
        (["train", "--workers", "1000", "--out", "x"], "0<=x<=64"),
        (["reproduce", "--seeds", ",", "--out", "x"], "at least one seed"),
        (["reproduce", "--seeds", "1,-2", "--out", "x"], "at least one seed"),
    ],
)
def test_bad_values_are_one_message_and_leave_nothing(tmp_path, args, message):
    r = rlmpc(*args, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()  # nothing that would block the corrected command


def test_version_and_plot_messages(tmp_path):
    r = rlmpc("--version")
    assert r.returncode == 0 and r.stdout.startswith("rlmpc-sumo, version ")
    r = rlmpc("plot", "intentions", "--out", tmp_path / "d")
    assert r.returncode == 0 and f"wrote {tmp_path / 'd.png'}" in r.stdout
    assert (tmp_path / "d.png").is_file()
    run = tmp_path / "run"
    run.mkdir()
    (run / "evals.csv").write_text("")
    r = rlmpc("plot", "curve", run, "--out", tmp_path / "c.png")
    assert r.returncode == 2 and "no evaluations yet" in r.stderr and "Traceback" not in r.stderr


def test_one_episode_summary_reads_well():
    from rlmpc_sumo.train.evaluate import format_summary

    s = {
        "n_episodes": 1,
        "scenario": "single",
        "controller": "sm",
        "switches_median": 0,
        "switches_mean": 0.0,
    }
    for key, value in [
        ("success_rate", 1.0),
        ("collision_rate", 0.0),
        ("timeout_rate", 0.0),
        ("ctr", float("nan")),
    ]:
        s |= {key: value, f"{key}_lo": value, f"{key}_hi": value}
    text = format_summary(s)
    assert text.startswith("1 greedy episode,") and "nan" not in text and "n/a" in text
