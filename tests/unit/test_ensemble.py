"""The Q-ensemble (QNetConfig.ensemble_size): its Q is the members' mean, and its members learn
exactly as separate agents on the same batches would (through the training pipeline:
tests/smoke/test_ensemble_pipeline.py)."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig
from rlmpc_sumo.agent.network import QEnsemble, QNetConfig, QNetwork
from rlmpc_sumo.errors import ConfigError

torch.set_num_threads(1)
SMALL = QNetConfig(hidden_1=16, hidden_2=16, hidden_3=16, lstm_size=16)
ENSEMBLE = replace(SMALL, ensemble_size=3)


def test_ensemble_q_is_the_members_mean_and_steps_like_the_whole_sequence():
    net = QEnsemble(ENSEMBLE, torch.Generator().manual_seed(0))
    obs = torch.rand(2, 5, 4, 8) * 2 - 1
    q, (h, c) = net(obs)
    members = [m(obs)[0] for m in net.members]
    assert torch.allclose(q, torch.stack(members).mean(dim=0), atol=1e-6)
    assert (members[0] - members[1]).abs().max() > 1e-2  # different initial weights
    assert h.shape == c.shape == (3, 2, 16)
    state, steps = None, []
    for t in range(5):  # acting: one observation at a time, the stacked state carried over
        q_t, state = net(obs[:, t : t + 1], state)
        steps.append(q_t)
    assert torch.allclose(torch.cat(steps, dim=1), q, atol=1e-6)
    assert torch.allclose(state[0], h, atol=1e-6)


def test_one_member_keeps_the_single_network():
    agent = DQNAgent(DQNConfig(), SMALL)
    assert type(agent.online) is QNetwork  # state-dict keys of older checkpoints unchanged
    with pytest.raises(ConfigError, match="ensemble_size"):
        QNetConfig(ensemble_size=0)


def _replay() -> EpisodeReplay:
    rng = np.random.default_rng(5)
    replay = EpisodeReplay(30)
    for e in range(12):
        t = int(rng.integers(2, 12))
        masks = np.ones((t + 1, 6), dtype=bool)
        masks[:, 4:] = rng.random((t + 1, 2)) < 0.5
        obs = rng.uniform(-1, 1, (t + 1, 4, 8))
        rewards = rng.normal(size=t) * 3.0  # large TD errors: the gradient clip is active
        replay.add_episode(obs, masks, rng.integers(0, 4, t), rewards, bool(e % 2))
    return replay


def test_members_learn_as_separate_agents_on_the_same_batches():
    """Targets, Double-DQN argmax, gradient clipping and target syncs are per member: an
    ensemble of two after 7 updates equals two single agents started from its members."""
    cfg = DQNConfig(lr=1e-2, target_update_every=3, grad_clip_norm=0.01, n_step=2)
    ensemble = DQNAgent(cfg, replace(SMALL, ensemble_size=2), seed=1)
    singles = []
    for member in ensemble.online.members:
        single = DQNAgent(cfg, SMALL, seed=9)
        single.online.load_state_dict(member.state_dict())
        single.target.load_state_dict(member.state_dict())
        singles.append(single)
    replay, rng = _replay(), np.random.default_rng(2)
    for _ in range(7):
        batch = replay.sample(cfg.batch_size, cfg.seq_len, cfg.burn_in, rng, lookahead=1)
        losses = [s.update(batch)["loss"] for s in singles]
        assert ensemble.update(batch)["loss"] == pytest.approx(np.mean(losses), rel=1e-5)
    for member, single in zip(ensemble.online.members, singles, strict=True):
        for name, w in member.state_dict().items():
            assert torch.allclose(w, single.online.state_dict()[name], atol=1e-5), name
    for member, single in zip(ensemble.target.members, singles, strict=True):
        for name, w in member.state_dict().items():  # synced at update 6
            assert torch.allclose(w, single.target.state_dict()[name], atol=1e-5), name
    assert not torch.allclose(
        ensemble.online.members[0].head.weight, ensemble.online.members[1].head.weight
    )
