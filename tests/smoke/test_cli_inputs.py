"""Bad command-line input ends in one clear message and exit code 2, never a traceback. The
entry point runs as a subprocess (`rlmpc`) where the process is what is checked, else in this
process (the `rlmpc_main` fixture, tests/conftest.py)."""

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
def test_bad_values_are_one_message_and_leave_nothing(tmp_path, args, message, rlmpc_main):
    r = rlmpc_main(*args, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()  # nothing that would block the corrected command


def test_version_and_plot_messages(tmp_path):
    r = rlmpc("--version")
    assert r.returncode == 0 and r.stdout.startswith("rlmpc-sumo, version ")
    r = rlmpc("plot", "intentions", "--out", tmp_path / "d")
    # the name given is kept, and the format said (issue 50: d.png was written instead of d)
    assert r.returncode == 0 and f"wrote {tmp_path / 'd'} (PNG: " in r.stdout
    assert (tmp_path / "d").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "d.png").exists()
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


@pytest.mark.parametrize(
    "toml, message",
    [
        ('[dqn]\nlr = "fast"\n', "dqn.lr: expected a number, got 'fast'"),
        ("[dqn]\nbatch_size = 3.5\n", "dqn.batch_size: expected an integer, got 3.5"),
        ('[env]\ndecision_steps = "six"\n', "env.decision_steps: expected an integer"),
        ('[env.observation]\ntime_to_cross = "yes"\n', "time_to_cross: expected true or false"),
        ("[env]\nscenario = 3\n", "env.scenario: expected a string, got 3"),
    ],
)
def test_wrong_value_types_in_a_config_name_the_key(tmp_path, toml, message, rlmpc_main):
    (tmp_path / "c.toml").write_text(toml)
    r = rlmpc_main("train", "--config", "c.toml", "--episodes", "2", "--out", "x", cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_type_check_rules():
    from rlmpc_sumo.config import check_type
    from rlmpc_sumo.errors import ConfigError

    for hint, value in [
        (float, 3),
        (float, 0.5),
        (int, 2),
        (str | None, None),
        (tuple[str, ...], ["a", "b"]),
        (tuple[float, float], [1, 2.5]),
    ]:
        check_type(hint, value, "k")  # accepted
    for hint, value in [
        (float, True),
        (float, float("nan")),
        (int, 2.0),
        (bool, 1),
        (tuple[float, float], [1.0]),
        (tuple[str, ...], "ab"),
    ]:
        with pytest.raises(ConfigError, match="^k: expected"):
            check_type(hint, value, "k")


def test_resume_refuses_changed_options_and_accepts_more_episodes(tmp_path, rlmpc_main):
    first = ["train", "--controller", "sm", "--episodes", "2", "--workers", "1"]
    first += ["--eval-every", "2", "--eval-episodes", "1", "--eval-fixed-actions", "", "--out", "r"]
    assert rlmpc_main(*first, cwd=tmp_path).returncode == 0
    r = rlmpc_main("train", "--out", "r", "--resume", "--controller", "mpc", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "only --episodes may change" in r.stderr and "env.controller: 'sm' -> 'mpc'" in r.stderr
    rows = (tmp_path / "r" / "train_episodes.csv").read_text().splitlines()
    assert len(rows) == 3  # header + 2 episodes: the refused command changed nothing
    more = ["--controller", "sm", "--episodes", "3"]  # the same controller, more episodes
    r = rlmpc_main("train", "--out", "r", "--resume", *more, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert len((tmp_path / "r" / "train_episodes.csv").read_text().splitlines()) == 4


def test_action_needs_a_controller_ego(tmp_path, rlmpc_main):
    r = rlmpc_main("simulate", "--ego", "stop", "--action", "take_way", "--out", "x", cwd=tmp_path)
    assert r.returncode == 2 and "--action take_way needs --ego mpc or --ego sm" in r.stderr
    assert not (tmp_path / "x").exists()


def test_following_an_absent_car_is_announced(tmp_path, rlmpc_main):
    r = rlmpc_main("simulate", "--ego", "sm", "--action", "follow_4", "--scenario", "single",
              "--episodes", "2", "--out", "x", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "note: follow_4: masked at" in r.stderr and "(the followed car was absent)" in r.stderr
    import pandas as pd

    seq = pd.read_csv(tmp_path / "x" / "episodes.csv")["action_sequence"].str.cat()
    n_absent = int(r.stderr.split("masked at ")[1].split(" of")[0])
    assert seq.count("G") == n_absent > 0  # each substituted decision is a recorded give way
