"""QNetwork structure, Q-masking in acting and in targets, TD targets, checkpoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig, n_step_targets, td_targets
from rlmpc_sumo.agent.network import QNetConfig, QNetwork, masked_q
from rlmpc_sumo.errors import CheckpointError, ConfigError

torch.set_num_threads(1)


def _obs(*shape, seed=0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(*shape, 4, 8, generator=g) * 2 - 1


# ------------------------------------------------------------------ network


def test_forward_shapes_and_state_carry():
    net = QNetwork(QNetConfig(), generator=torch.Generator().manual_seed(0))
    x = _obs(3, 7)
    q, (h, c) = net(x)
    assert q.shape == (3, 7, 6) and q.dtype == torch.float32
    assert h.shape == c.shape == (1, 3, 64)
    # running in two chunks with the carried state gives the same Q-values
    q1, s1 = net(x[:, :4])
    q2, _ = net(x[:, 4:], s1)
    torch.testing.assert_close(torch.cat([q1, q2], dim=1), q, rtol=0, atol=1e-6)
    # the LSTM makes Q depend on history: a fresh state at step 4 gives different values
    q2_fresh, _ = net(x[:, 4:])
    assert (q2_fresh - q2).abs().max() > 1e-4
    with pytest.raises(ValueError):
        net(x[0])
    with pytest.raises(ConfigError):
        QNetConfig(activation="sigmoid")


def test_resets_zero_the_state_where_the_episode_starts():
    net = QNetwork(generator=torch.Generator().manual_seed(1))
    x = _obs(2, 6, seed=1)
    padded = x.clone()
    padded[0, :2] = 0.0  # sequence 0: two padding steps, episode starts at step 2
    resets = torch.zeros(2, 6, dtype=torch.bool)
    resets[0, 2] = True
    q, _ = net(padded, resets=resets)
    q_episode, _ = net(x[:1, 2:])  # the episode on its own, from a zero state
    torch.testing.assert_close(q[0, 2:], q_episode[0], rtol=0, atol=1e-6)
    q_ref, _ = net(x[1:])  # sequence 1 is unaffected by sequence 0's reset
    torch.testing.assert_close(q[1], q_ref[0], rtol=0, atol=1e-6)
    q_noreset, _ = net(padded)
    assert (q_noreset[0, 2:] - q_episode[0]).abs().max() > 1e-4  # padding would leak


def test_first_two_layers_are_shared_across_slots():
    net = QNetwork(generator=torch.Generator().manual_seed(2))
    x = _obs(5, 3, seed=2)
    perm = torch.tensor([2, 0, 3, 1])
    h2 = net.slot_features(x)
    assert h2.shape == (5, 3, 4, 64)
    torch.testing.assert_close(net.slot_features(x[..., perm, :]), h2[..., perm, :])
    # a slot's h2 depends on that slot's input only
    x2 = x.clone()
    x2[..., 1, :] += 0.5
    h2b = net.slot_features(x2)
    assert torch.equal(h2b[..., [0, 2, 3], :], h2[..., [0, 2, 3], :])
    assert (h2b[..., 1, :] - h2[..., 1, :]).abs().max() > 1e-3


def test_merge_weight_of_slot_3_acts_only_through_slot_3():
    net = QNetwork(generator=torch.Generator().manual_seed(3))
    x = _obs(4, 2, seed=3)
    h2 = net.slot_features(x)
    pre = torch.atanh(net.features(x).clamp(-0.999999, 0.999999))
    delta = torch.randn(64, 64, generator=torch.Generator().manual_seed(4)) * 0.01
    with torch.no_grad():
        net.slot_weight(3).add_(delta)
    pre_after = torch.atanh(net.features(x).clamp(-0.999999, 0.999999))
    # h3 pre-activation changes by exactly W3_3-delta @ h2_3
    torch.testing.assert_close(pre_after - pre, h2[..., 3, :] @ delta.T, rtol=1e-3, atol=1e-4)
    # W3_3 is the slice of the merge weight that multiplies slot 3 (columns 192..255)
    assert torch.equal(net.slot_weight(3), net.merge.weight[:, 192:256])
    # and if W3_3 is zero, slot 3's input cannot change the output at all
    with torch.no_grad():
        net.slot_weight(3).zero_()
    x2 = x.clone()
    x2[..., 3, :] = -x2[..., 3, :]
    q, _ = net(x)
    q2, _ = net(x2)
    assert torch.equal(q, q2)
    x2[..., 2, :] = -x2[..., 2, :]
    assert (net(x2)[0] - q).abs().max() > 1e-4


# ------------------------------------------------------------------ masking


def test_masked_q_fills_instead_of_multiplying():
    q = torch.tensor([-0.5, -0.2, -0.9, -0.1, -0.3, -0.7])
    mask = torch.tensor([True, True, False, False, True, False])
    assert int(masked_q(q, mask).argmax()) == 1
    assert int((q * mask).argmax()) == 2  # the paper's 0/1 product picks a masked action
    assert torch.isinf(masked_q(q, mask)[~mask]).all()


def _agent_preferring(action: int, seed: int = 0) -> DQNAgent:
    agent = DQNAgent(DQNConfig(), seed=seed)
    with torch.no_grad():
        agent.online.head.bias[action] += 100.0
        agent.target.head.bias[action] += 100.0
    return agent


def test_act_never_picks_masked_actions():
    agent = _agent_preferring(5)
    rng = np.random.default_rng(0)
    obs = _obs(seed=5).numpy()
    agent.reset_episode()
    assert agent.act(obs, np.ones(6, dtype=bool), 0.0, rng) == 5  # it really prefers 5
    mask = np.array([True, False, True, False, True, False])
    greedy = {agent.act(obs, mask, 0.0, rng) for _ in range(50)}
    assert greedy <= {0, 2, 4} and len(greedy) == 1
    explored = [agent.act(obs, mask, 1.0, rng) for _ in range(600)]
    counts = np.bincount(explored, minlength=6)
    assert counts[[1, 3, 5]].sum() == 0
    assert all(abs(c - 200) < 50 for c in counts[[0, 2, 4]])  # uniform over allowed
    with pytest.raises(ValueError):
        agent.act(obs, np.zeros(6, dtype=bool), 0.0, rng)


def test_lstm_state_advances_on_random_actions():
    a, b = DQNAgent(seed=7), DQNAgent(seed=7)
    xs = [_obs(seed=s).numpy() for s in range(3)]
    mask = np.ones(6, dtype=bool)
    rng = np.random.default_rng(0)
    a.reset_episode()
    b.reset_episode()
    for x in xs[:2]:
        a.act(x, mask, 1.0, rng)  # random
        b.act(x, mask, 0.0, rng)  # greedy
    qa, qb = a.q_values(xs[2]), b.q_values(xs[2])
    np.testing.assert_array_equal(qa, qb)
    a.reset_episode()
    assert np.abs(a.q_values(xs[2]) - qa).max() > 1e-4


def test_td_targets_ignore_masked_actions_and_bootstrap_only_if_not_terminal():
    online = torch.tensor([[0.1, 0.5, 0.2, 0.0, 0.0, 9.0]])  # masked action 5 is largest
    target = torch.tensor([[0.3, 0.4, 0.7, 0.0, 0.0, 5.0]])
    mask = torch.tensor([[True, True, True, False, False, False]])
    r = torch.tensor([0.25])
    gamma = 0.9
    # double DQN: online picks action 1 (best allowed), the target net rates it: 0.4
    y = td_targets(r, torch.tensor([0.0]), online, target, mask, gamma, double_dqn=True)
    assert y.item() == pytest.approx(0.25 + 0.9 * 0.4)
    # plain DQN: max over allowed target values: 0.7
    y = td_targets(r, torch.tensor([0.0]), online, target, mask, gamma, double_dqn=False)
    assert y.item() == pytest.approx(0.25 + 0.9 * 0.7)
    # terminal: no bootstrap at all
    y = td_targets(r, torch.tensor([1.0]), online, target, mask, gamma)
    assert y.item() == pytest.approx(0.25)
    # no allowed action (padding): finite, no bootstrap
    y = td_targets(r, torch.tensor([0.0]), online, target, torch.zeros_like(mask), gamma)
    assert y.item() == pytest.approx(0.25)


def _one_step_replay(terminated: bool, next_mask: np.ndarray) -> EpisodeReplay:
    replay = EpisodeReplay(4)
    obs = np.stack([_obs(seed=10).numpy(), _obs(seed=11).numpy()])
    masks = np.stack([np.ones(6, dtype=bool), next_mask])
    replay.add_episode(obs, masks, np.array([0]), np.array([0.5]), terminated)
    return replay


@pytest.mark.parametrize("terminated", [False, True])
def test_agent_target_for_timeout_and_terminal_last_transition(terminated):
    agent = _agent_preferring(5)
    next_mask = np.array([True, True, False, False, False, False])  # 5 masked at s'
    replay = _one_step_replay(terminated, next_mask)
    batch = replay.sample(1, 1, 0, np.random.default_rng(0))
    assert batch.dones.item() == float(terminated)
    _, targets, valid = agent.compute_td(batch)
    assert valid.item() == 1.0
    with torch.no_grad():
        obs = batch.obs  # (1, 2, 4, 8)
        q_on, _ = agent.online(obs)
        q_tg, _ = agent.target(obs)
    assert int(q_tg[0, 1].argmax()) == 5  # raw max is the masked action
    best = int(q_on[0, 1, :2].argmax())
    expected = 0.5 if terminated else 0.5 + agent.cfg.gamma * float(q_tg[0, 1, best])
    assert targets.item() == pytest.approx(expected, abs=1e-6)
    assert abs(targets.item() - 0.5) < 90.0  # the +100 of action 5 never enters


def test_update_returns_finite_stats_and_syncs_target():
    cfg = DQNConfig(target_update_every=3)
    agent = DQNAgent(cfg, seed=0)
    replay = _one_step_replay(False, np.ones(6, dtype=bool))
    rng = np.random.default_rng(0)
    before = agent.target.head.weight.clone()
    for i in range(3):
        stats = agent.update(replay.sample(4, cfg.seq_len, cfg.burn_in, rng))
        assert np.isfinite(stats["loss"]) and np.isfinite(stats["q_mean"])
        if i < 2:
            assert torch.equal(agent.target.head.weight, before)
    assert torch.equal(agent.target.head.weight, agent.online.head.weight)
    soft = DQNAgent(dataclasses.replace(cfg, target_update_every=1, tau=0.5), seed=0)
    t0, o0 = soft.target.head.weight.clone(), soft.online.head.weight.clone()
    soft.update(replay.sample(4, 1, 0, rng))
    expected = 0.5 * t0 + 0.5 * soft.online.head.weight
    torch.testing.assert_close(soft.target.head.weight, expected)
    assert not torch.equal(soft.online.head.weight, o0)


# ------------------------------------------------------------------ checkpoints


def test_save_load_roundtrip_and_weight_transfer(tmp_path):
    agent = DQNAgent(DQNConfig(), seed=1)
    x = _obs(2, 5, seed=8)
    q_ref, _ = agent.online(x)
    path = tmp_path / "agent.pt"
    agent.save(path, extra={"episode": 3, "rng": np.arange(4)})
    other = DQNAgent(DQNConfig(), seed=2)
    assert (other.online(x)[0] - q_ref).abs().max() > 1e-4
    extra = other.load(path)
    assert extra["episode"] == 3 and np.array_equal(extra["rng"], np.arange(4))
    assert torch.equal(other.online(x)[0], q_ref)
    worker = DQNAgent(seed=5)
    worker.set_weights(agent.get_weights())
    assert torch.equal(worker.online(x)[0], q_ref)
    assert all(v.device.type == "cpu" for v in agent.get_weights().values())


def test_bad_checkpoints_raise_checkpoint_error_naming_the_file(tmp_path):
    agent = DQNAgent(seed=0)
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="not found") as err:
        agent.load(missing)
    assert str(missing) in str(err.value)

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(CheckpointError, match="corrupt") as err:
        agent.load(corrupt)
    assert str(corrupt) in str(err.value)

    truncated = tmp_path / "truncated.pt"
    agent.save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:400])
    with pytest.raises(CheckpointError, match="corrupt") as err:
        agent.load(truncated)
    assert str(truncated) in str(err.value)

    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a DQN agent checkpoint") as err:
        agent.load(foreign)
    assert str(foreign) in str(err.value)

    narrow = tmp_path / "narrow.pt"
    DQNAgent(net_cfg=QNetConfig(hidden_1=32), seed=0).save(narrow)
    with pytest.raises(CheckpointError, match="hidden_1: checkpoint 32 != current 64") as err:
        agent.load(narrow)
    assert str(narrow) in str(err.value)

    other_lr = tmp_path / "lr.pt"
    DQNAgent(DQNConfig(lr=1e-3), seed=0).save(other_lr)
    with pytest.raises(CheckpointError, match="lr"):
        agent.load(other_lr)
    agent.load(other_lr, strict_config=False)  # allowed on request; current lr kept
    assert agent.optimizer.param_groups[0]["lr"] == agent.cfg.lr


def test_n_step_targets_by_hand():
    gamma = 0.5
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0]])
    v = torch.full((1, 5), 10.0)
    ends = torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.0]])
    terminal = n_step_targets(r, ends.clone(), ends, v, gamma, 3)
    # k=0: 1 + .5*2 + .25*3 + .125*V; k=2 reaches the terminal step 4: no bootstrap
    assert terminal.tolist() == [[4.0, 5.75, 6.25]]
    timeout = n_step_targets(r, torch.zeros_like(ends), ends, v, gamma, 3)
    assert timeout.tolist() == [[4.0, 5.75, 7.5]]  # a timeout bootstraps from its last obs
    early = torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0]])  # episode ends after step 1 (timeout)
    y = n_step_targets(r, torch.zeros_like(early), early, v, gamma, 3)
    assert y[0, 0].item() == 1 + 0.5 * 2 + 0.25 * 10  # m = 2 steps, then bootstrap
    assert y[0, 1].item() == 2 + 0.5 * 10


def test_n_step_one_equals_one_step_td_targets():
    torch.manual_seed(0)
    r, d = torch.randn(3, 4), (torch.rand(3, 4) > 0.7).float()
    q_on, q_tgt = torch.randn(3, 4, 6), torch.randn(3, 4, 6)
    mask = torch.rand(3, 4, 6) > 0.3
    from rlmpc_sumo.agent.dqn import bootstrap_values

    v = bootstrap_values(q_on, q_tgt, mask)
    y1 = n_step_targets(r, d, d, v, 0.9, 1)
    assert torch.allclose(y1, td_targets(r, d, q_on, q_tgt, mask, 0.9))
