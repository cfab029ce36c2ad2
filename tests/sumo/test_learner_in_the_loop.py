"""The learner on an episode the env really ran: a timeout is terminal, and its TD target is
the timeout reward (tests/unit/test_learner_options.py has the options on hand-made data)."""

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.env.intersection_env import EnvConfig, IntersectionEnv
from rlmpc_sumo.rollout.episodes import run_episode
from rlmpc_sumo.sim.cosim import EpisodeConfig


def _with_q(agent: DQNAgent, value: float) -> DQNAgent:
    """Every Q-value of both networks = value (zero weights, head bias = value)."""
    for net in (agent.online, agent.target):
        with torch.no_grad():
            for p in net.parameters():
                p.zero_()
            net.head.bias.fill_(value)
    return agent


def test_a_real_timeout_is_terminal_and_its_target_is_the_timeout_reward():
    """The 2018-style truncation bootstrapped a timeout: with every Q = 0.7 its target was
    0.5 + 0.99 * 0.7 = 1.193, above the success reward. The paper's terminal timeout: 0.5."""
    env = IntersectionEnv(
        EnvConfig(scenario="single", controller="sm", episode=EpisodeConfig(timeout_s=3.0))
    )
    try:
        r = run_episode(env, lambda obs, mask: 1, 0, 5, "give_way", 0)  # give way: waits
    finally:
        env.close()
    assert r.outcome == "timeout" and r.terminated
    replay = EpisodeReplay(4)
    replay.add_episode(r.obs, r.masks, r.actions, r.rewards, r.terminated, r.outcome)
    batch = replay.sample(1, 1, 0, np.random.default_rng(0), terminal_share=1.0)
    agent = _with_q(DQNAgent(DQNConfig(), QNetConfig()), 0.7)
    _, targets, valid = agent.compute_td(batch)
    assert valid.item() == 1.0 and batch.ends.item() == 1.0
    assert targets.item() == pytest.approx(0.5, abs=1e-6)
