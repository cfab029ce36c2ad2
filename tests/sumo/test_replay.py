"""render() and `rlmpc-sumo replay`: frames, determinism, and a replay that reproduces a
committed evaluation episode exactly."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.episode_replay import replay
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.view.trace import TRACE_COLUMNS

REPO = Path(__file__).resolve().parents[2]
RUN = REPO / "results/ablations/ttc3"
CHECKPOINT = RUN / "runs/sm_single_s1/checkpoints/final.pt"
EVALUATION = RUN / "evals/sm_single_s1_final/episodes.csv"  # test set: seed 7


def _frames(controller: str, seed: int) -> list[np.ndarray]:
    env = IntersectionEnv(scenario="double_d8", controller=controller, render_mode="rgb_array")
    try:
        env.reset(seed=seed)
        frames = [env.render()]
        for _ in range(3):
            env.step(1)
            frames.append(env.render())
        return frames
    finally:
        env.close()


def test_frames_have_the_documented_shape_and_repeat_with_the_seed():
    a, b = _frames("mpc", 4), _frames("mpc", 4)
    assert all(f.shape == (600, 800, 3) and f.dtype == np.uint8 for f in a)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], a[-1])  # the picture moves with the episode


def test_render_needs_a_mode_and_human_needs_a_display(monkeypatch):
    env = IntersectionEnv(scenario="single", controller="sm")
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="render mode"):
        env.render()
    env.close()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="needs a display"):
        IntersectionEnv(scenario="single", controller="sm", render_mode="human")


def test_replay_reproduces_a_committed_evaluation_episode(tmp_path):
    recorded = pd.read_csv(EVALUATION).set_index("episode")
    episode = 2  # a collision of the committed final checkpoint
    a = replay(tmp_path / "a", seed=7, episode=episode, checkpoint=CHECKPOINT)
    assert a["outcome"] == recorded.loc[episode, "outcome"] == "collision"
    assert a["action_sequence"] == recorded.loc[episode, "action_sequence"]
    assert a["episode_time_s"] == pytest.approx(recorded.loc[episode, "episode_time_s"])

    trace = pd.read_csv(tmp_path / "a" / "episode.csv")
    assert list(trace.columns) == TRACE_COLUMNS
    assert trace.decision.nunique() == a["n_decisions"] == len(a["action_sequence"])
    assert (np.diff(trace.ego_position_m) >= 0).all()  # the ego never reverses
    gif = Image.open(tmp_path / "a" / "episode.gif")
    assert gif.n_frames == a["n_decisions"] + 1  # one per decision and the end state
    assert (tmp_path / "a" / "space_time.png").stat().st_size > 10_000

    replay(tmp_path / "b", seed=7, episode=episode, checkpoint=CHECKPOINT)
    for name in ("episode.csv", "episode.gif", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_replay_of_a_fixed_action_with_the_mpc_traces_its_bounds(tmp_path):
    row = replay(
        tmp_path / "r",
        seed=3,
        episode=3,
        scenario="double_d25",
        controller="mpc",
        action="give_way",
    )
    trace = pd.read_csv(tmp_path / "r" / "episode.csv")
    assert row["ego_policy"] == "mpc:give_way" and set(trace.action) <= {1}
    assert row["outcome"] == "success"
    # give way holds the ego behind an upper bound while a car's window lasts
    assert trace.upper_next_m.notna().sum() > 5 and trace.upper_min_m.notna().sum() > 20
    held = trace.upper_min_m.notna()
    assert (trace.upper_min_m[held] <= trace.upper_next_m[held].fillna(np.inf)).all()
    assert (trace.p_crash[~held] == 0).all()  # no bound, nothing to violate
    assert json.loads((tmp_path / "r" / "run.json").read_text())["seed"] == 3


def test_replay_errors_are_one_clear_message(tmp_path):
    cli = [sys.executable, "-m", "rlmpc_sumo.cli", "replay", "--out", str(tmp_path / "x")]
    no_policy = subprocess.run(cli, capture_output=True, text=True)
    assert no_policy.returncode == 2 and "--checkpoint, or --ego" in no_policy.stderr
    env = {"PATH": "/usr/bin:/bin"}  # no DISPLAY
    gui = subprocess.run(
        cli + ["--ego", "sm", "--action", "take_way", "--gui"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert gui.returncode == 2 and "needs a display" in gui.stderr
    assert "Traceback" not in no_policy.stderr + gui.stderr
