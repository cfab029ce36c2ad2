"""A new user's first hour (issue 37), the parts that simulate: a short run's notes and the
evaluation's progress (the same files with and without them), the worker pool's per-episode
callback, and the replay's figures and strict summary.json."""

import json
from dataclasses import replace

import matplotlib
import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.agent.dqn import DQNAgent
from rlmpc_sumo.env.intersection_env import IntersectionEnv
from rlmpc_sumo.episode_replay import replay
from rlmpc_sumo.presets import dqn_config, env_config
from rlmpc_sumo.rollout.episodes import episode_seed
from rlmpc_sumo.rollout.workers import Job, WorkerPool
from rlmpc_sumo.train.trainer import TrainConfig, resolved, train
from rlmpc_sumo.view import frame as frame_mod
from rlmpc_sumo.view.frame import INTENTION_COLOURS


def _cfg(learning_starts: int, episodes: int = 4) -> TrainConfig:
    return TrainConfig(
        episodes=episodes,
        seed=2,
        workers=1,
        episodes_per_worker=2,
        eval_every=episodes,
        eval_episodes=2,
        checkpoint_every=episodes,
        eval_fixed_actions=("take_way",),
        env=replace(env_config(), scenario="single", controller="sm"),
        dqn=replace(dqn_config(), learning_starts=learning_starts, epsilon_decay_episodes=4),
    )


def test_a_short_run_says_it_will_not_learn_and_the_evaluation_shows_its_cost(tmp_path, capfd):
    trainer = train(_cfg(5000), tmp_path / "shown", show_progress=True)
    err = capfd.readouterr().err
    assert trainer.agent.n_updates == 0
    before, _, after = err.partition("training:")
    assert "note: 4 training episodes collect about 60 transitions" in before  # up front
    assert "5,000 (dqn.learning_starts)" in before and "--learning-starts" in before
    line = "evaluating after 4 training episodes: 2 greedy episodes + 1 x 2 fixed-action"
    assert line in after
    assert "evaluating (fixed actions)" in after and "evaluating (greedy)" in after  # bars
    assert f"note: {tmp_path / 'shown'} made no learner update in its 4 episodes" in after
    # the bars and notes change no result: the same files as a run without them
    train(_cfg(5000), tmp_path / "quiet", show_progress=False)
    err = capfd.readouterr().err
    assert err.count("note: ") == 2 and "evaluating" not in err  # no bars, the same notes
    for name in ("train_episodes.csv", "evals.csv", "eval_fixed_actions.csv"):
        assert (tmp_path / "shown" / name).read_bytes() == (tmp_path / "quiet" / name).read_bytes()


def test_a_run_that_learns_has_no_such_note(tmp_path, capfd):
    trainer = train(_cfg(20), tmp_path / "r", show_progress=False)
    assert trainer.agent.n_updates > 0
    assert "note:" not in capfd.readouterr().err
    assert pd.read_csv(tmp_path / "r" / "train_episodes.csv")["updates"].iloc[-1] > 0


def test_the_pool_calls_back_once_per_finished_episode():
    cfg = resolved(_cfg(20))
    weights = DQNAgent(cfg.dqn, cfg.net, seed=0).get_weights()
    calls = []
    with WorkerPool(1, cfg.env, cfg.dqn, cfg.net) as pool:
        jobs = [Job(i, episode_seed(5, i), 0.0, "dqn_greedy", 5) for i in range(3)]
        results = pool.run(weights, jobs, on_result=lambda: calls.append(len(calls)))
    assert len(calls) == 3 and [r.index for r in results] == [0, 1, 2]


@pytest.fixture
def drawn(monkeypatch):
    """The matplotlib figures of pyplot closed during the test, kept to be looked at."""
    import matplotlib.pyplot as plt

    figures = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig))
    yield figures
    monkeypatch.undo()
    for fig in figures:
        plt.close(fig)


def test_replay_figures_explain_themselves_and_summary_json_is_strict(tmp_path, drawn):
    row = replay(tmp_path / "r", seed=7, episode=8, scenario="single", controller="sm",
                 action="take_way")  # fmt: skip
    assert row["scenario"] == "single"

    def refuse(name):
        raise ValueError(name)

    summary = json.loads((tmp_path / "r" / "summary.json").read_text(), parse_constant=refuse)
    assert summary["d_cross_m"] is None  # a single crossing has no d_cross: null, not NaN
    (fig,) = [f for f in drawn if isinstance(f, matplotlib.figure.Figure)]
    ax = fig.axes[0]
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert "ego front enters the intersection" in labels
    assert any(label.startswith("its occupancy predicted") for label in labels)
    patches = {
        t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)
    }
    shown = [name for name in INTENTION_COLOURS if f"occupied by a {name.replace('_', ' ')} car"
             in patches]  # fmt: skip
    assert shown, labels
    for name in shown:  # the legend's colour is the bands' colour, not grey
        handle = patches[f"occupied by a {name.replace('_', ' ')} car"]
        want = matplotlib.colors.to_rgb(INTENTION_COLOURS[name])
        assert np.allclose(handle.get_facecolor()[:3], want)


def test_the_frame_says_how_its_cars_are_numbered(monkeypatch):
    texts = []
    real = frame_mod.Figure

    class Kept(real):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            texts.append(self)

    monkeypatch.setattr(frame_mod, "Figure", Kept)
    env = IntersectionEnv(scenario="single", controller="sm", render_mode="rgb_array")
    try:
        env.reset(seed=3)
        env.render()
    finally:
        env.close()
    words = [t.get_text() for t in texts[0].axes[0].texts]
    assert any("car j: the car of 'follow car j'" in w and "not by distance" in w for w in words)
