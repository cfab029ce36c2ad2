"""Batch simulation: CSV columns and plausible values, byte-identical with the same seed,
finished episodes survive an interruption, and bad input gets one clear message."""

import subprocess
import sys

import pandas as pd
import pytest

import rlmpc_sumo.rollout.simulate as simulate_mod
from rlmpc_sumo.record.records import EPISODE_COLUMNS, TRIP_COLUMNS
from rlmpc_sumo.rollout.simulate import SimulateConfig, simulate


def run(tmp_path, name="run", **kw):
    cfg = SimulateConfig(**{"scenario": "double_d8", "episodes": 30, "seed": 1, **kw})
    simulate(cfg, tmp_path / name, show_progress=False)
    return tmp_path / name


def test_csv_columns_and_plausible_values(tmp_path):
    out = run(tmp_path)
    ep = pd.read_csv(out / "episodes.csv")
    trips = pd.read_csv(out / "trips.csv")
    assert list(ep.columns) == EPISODE_COLUMNS and list(trips.columns) == TRIP_COLUMNS
    assert len(ep) == 30 and ep["episode"].tolist() == list(range(30))
    assert set(ep["outcome"]) <= {"success", "collision", "timeout"}
    assert ep["n_cars"].between(1, 4).all()
    assert (ep["intentions"].str.split(";").str.len() == ep["n_cars"]).all()
    assert (ep["episode_time_s"] <= 25.0 + 0.034).all()
    done = ep[ep.outcome == "success"]
    assert (done["time_to_cross_s"] <= done["episode_time_s"]).all()
    assert (ep.loc[ep.outcome == "collision", "min_gap_m"] < 0).all()
    assert (ep.loc[ep.outcome == "success", "min_gap_m"] > 0).all()
    assert (ep["collision_python"] >= ep["collision_sumo"]).all()
    # one ego row per crossing and one row per background car
    assert len(trips) == 30 * 2 + ep["n_cars"].sum()
    bg = trips[trips.role == "background"]
    # the default env's starts: 45-90 m before the crossing point, the paper's 10-30 m/s capped
    # where a stop before the stop line needs it (sim/starts.py)
    assert bg["spawn_speed_mps"].between(0, 30).all()
    assert bg["spawn_distance_m"].between(45, 90).all()
    stoppable = (2 * 5.0 * (bg["spawn_distance_m"] - 1.6 - 0.5)) ** 0.5  # d - W/2 - margin
    assert (bg["spawn_speed_mps"] <= stoppable + 1e-3).all()  # the CSV's rounding
    both = bg.dropna(subset=["enter_s", "leave_s"])
    assert (both["leave_s"] > both["enter_s"]).all()
    assert (out / "config.json").exists() and (out / "run.json").exists()


def test_same_seed_gives_byte_identical_csvs(tmp_path):
    a, b = run(tmp_path, "a"), run(tmp_path, "b")
    c = run(tmp_path, "c", seed=2)
    for name in ("episodes.csv", "trips.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
        assert (a / name).read_bytes() != (c / name).read_bytes()


def test_interrupted_batch_keeps_finished_episodes(tmp_path, monkeypatch):
    real = simulate_mod.run_scripted_episode

    def interrupt_at_5(sim, scenarios, cfg, episode):
        if episode == 5:
            raise KeyboardInterrupt
        return real(sim, scenarios, cfg, episode)

    monkeypatch.setattr(simulate_mod, "run_scripted_episode", interrupt_at_5)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path)
    ep = pd.read_csv(tmp_path / "run" / "episodes.csv")
    assert ep["episode"].tolist() == [0, 1, 2, 3, 4]


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "rlmpc_sumo.cli", *args], capture_output=True, text=True
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--scenario", "nope", "--out", "{tmp}/x"], "unknown scenario 'nope'"),
        (["simulate", "--seed", "x", "--out", "{tmp}/x"], "not a valid integer"),
        (["simulate", "--ego", "fly", "--out", "{tmp}/x"], "unknown ego policy"),
        (["simulate", "--out", "/proc/forbidden"], "cannot write to output folder"),
        (["scenarios", "generate", "{tmp}/bad.toml"], "expected a number"),
    ],
)
def test_bad_input_gives_one_clear_message(tmp_path, args, message):
    (tmp_path / "bad.toml").write_text("name = 'bad'\n[ego]\nexit_m = 'x'\n")
    result = cli(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x" / "episodes.csv").exists()
    assert not (tmp_path / "bad").exists()


def test_simulate_cli_writes_csvs(tmp_path):
    result = cli(
        "simulate", "--scenario", "single", "--episodes", "3", "--out", str(tmp_path / "o")
    )
    assert result.returncode == 0, result.stderr
    assert len(pd.read_csv(tmp_path / "o" / "episodes.csv")) == 3
