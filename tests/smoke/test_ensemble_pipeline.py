"""The Q-ensemble through the normal pipeline: it trains, saves and evaluates
(tests/unit/test_ensemble.py has its Q and its learning on hand-made batches)."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.agent.dqn import DQNAgent
from rlmpc_sumo.agent.network import QEnsemble, QNetConfig
from rlmpc_sumo.env.intersection_env import ACTION_NAMES
from rlmpc_sumo.errors import CheckpointError
from rlmpc_sumo.train.evaluate import evaluate
from rlmpc_sumo.train.trainer import TrainConfig, chosen_dqn, chosen_env, train

SMALL = QNetConfig(hidden_1=16, hidden_2=16, hidden_3=16, lstm_size=16)


def test_an_ensemble_trains_saves_and_evaluates_through_the_pipeline(tmp_path):
    cfg = TrainConfig(
        episodes=8,
        seed=3,
        workers=1,
        episodes_per_worker=2,
        eval_every=8,
        eval_episodes=2,
        checkpoint_every=4,
        env=replace(chosen_env(), scenario="single", controller="sm"),
        dqn=replace(chosen_dqn(), learning_starts=20, epsilon_decay_episodes=6),
        net=replace(SMALL, ensemble_size=2),
        eval_fixed_actions=(),  # the hindsight diagnostics: tests/smoke/test_training.py
    )
    trainer = train(cfg, tmp_path / "run", show_progress=False)
    assert trainer.agent.n_updates > 0
    agent, _ = DQNAgent.from_checkpoint(tmp_path / "run" / "checkpoints" / "final.pt")
    assert isinstance(agent.online, QEnsemble) and agent.online.head.weight.shape[0] == 2
    with pytest.raises(CheckpointError, match="ensemble_size"):
        DQNAgent(cfg.dqn, SMALL).load(tmp_path / "run" / "checkpoints" / "final.pt")
    summary = evaluate(
        tmp_path / "run" / "checkpoints" / "final.pt",
        tmp_path / "eval",
        episodes=3,
        show_progress=False,
        decisions=True,
    )
    rows = pd.read_csv(tmp_path / "eval" / "episodes.csv")
    assert len(rows) == 3 and summary["n_episodes"] == 3
    # the summary's rates are the episodes' outcome shares, and every episode has one outcome
    for k in ("success", "collision", "timeout"):
        assert summary[f"n_{k}"] == (rows["outcome"] == k).sum()
        assert summary[f"{k}_rate"] == summary[f"n_{k}"] / 3
    assert sum(summary[f"n_{k}"] for k in ("success", "collision", "timeout")) == 3
    # two members that disagree: a positive spread on every episode (one network has none)
    assert (rows["q_std_max"] > 0).all() and (rows["q_std_mean"] <= rows["q_std_max"]).all()
    # greedy (no gate, no margin) on the members' mean Q over the allowed actions
    dec = pd.read_csv(tmp_path / "eval" / "decisions.csv")
    assert len(dec) == rows["n_decisions"].sum() and (dec["gate_fired"] == 0).all()
    q = dec[[f"q_{a}" for a in ACTION_NAMES]].to_numpy()
    allowed = dec[[f"allowed_{a}" for a in ACTION_NAMES]].to_numpy().astype(bool)
    best = np.asarray(ACTION_NAMES)[np.argmax(np.where(allowed, q, -np.inf), axis=1)]
    assert (dec["action"] == best).all()
