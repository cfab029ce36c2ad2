"""The Q-ensemble's hand-written backward (agent/ensemble_grad.py) against autograd through
the same forward: the same Q-values and LSTM states bit for bit, and the same gradients to
float rounding (random weights and batches, dueling, resets inside windows, a burn-in
state), through the learner's whole update too."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig
from rlmpc_sumo.agent.network import QEnsemble, QNetConfig

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
CFG = QNetConfig(n_features=12, ensemble_size=3)
GRAD_RTOL = 2e-6  # of each gradient's largest entry; measured: below 6e-7


def _reference_member_q(net: QEnsemble, obs, state, resets):
    """`QEnsemble.member_q`'s forward as it was before the hand-written backward (at
    532e5eb: rows in (sequence, step) order, the cell step by step), for the bitwise check."""
    c, k = net.cfg, net.cfg.ensemble_size
    b, t = obs.shape[:2]
    h1 = net._layer(net.slot_1.shared, obs.reshape(-1, c.n_features))
    h2 = net._layer(net.slot_2, h1)
    h3 = net._layer(net.merge, h2.reshape(k, b * t, c.n_slots * c.hidden_2))
    lstm = net.lstm
    bias = (lstm.bias_ih_l0 + lstm.bias_hh_l0).unsqueeze(1)
    x_gates = torch.baddbmm(bias, h3, lstm.weight_ih_l0.transpose(1, 2)).view(k, b, t, -1)
    keep = (~resets).to(obs.dtype).t()[..., None]
    cut = resets.any(dim=0).tolist()
    h, cell = state
    outs = []
    for step in range(t):
        if cut[step]:
            h, cell = h * keep[step], cell * keep[step]
        gates = torch.baddbmm(x_gates[:, :, step], h, lstm.weight_hh_l0.transpose(1, 2))
        i, f, _, o = torch.sigmoid(gates).chunk(4, dim=-1)
        g = torch.tanh(gates.chunk(4, dim=-1)[2])
        cell = f * cell + i * g
        h = o * torch.tanh(cell)
        outs.append(h)
    h4 = torch.stack(outs, dim=2).reshape(k, b * t, -1)
    q = net.head(h4)
    if net.value is not None:
        q = net.value(h4) + q - q.mean(dim=-1, keepdim=True)
    return q.view(k, b, t, -1).permute(1, 2, 0, 3), (h, cell)


@pytest.mark.parametrize("dueling", [False, True])
@pytest.mark.parametrize("shape", [(32, 10), (1, 1), (5, 7)])
def test_q_and_states_are_bitwise_the_earlier_forward(dueling, shape):
    """With and without gradients (learner, target pass, acting): the same bits as before."""
    net = QEnsemble(replace(CFG, dueling=dueling), torch.Generator().manual_seed(11))
    gen = torch.Generator().manual_seed(12)
    b, t = shape
    obs = torch.rand(b, t, 4, 12, generator=gen) * 2 - 1
    resets = torch.rand(b, t, generator=gen) < 0.2
    state = tuple(torch.rand(3, b, 64, generator=gen) - 0.5 for _ in range(2))
    with torch.no_grad():
        q_ref, (h_ref, c_ref) = _reference_member_q(net, obs, state, resets)
        got = [net.member_q(obs, state, resets)]
    got.append(net.member_q(obs, state, resets))  # the hand-written backward's pass
    for q, (h, c) in got:
        assert torch.equal(q.detach(), q_ref) and torch.equal(h, h_ref) and torch.equal(c, c_ref)


def _pass(net: QEnsemble, hand: bool, obs, state, resets, weights):
    """Q, final state and every parameter's gradient of sum(weights * Q)."""
    net.hand_backward = hand
    net.zero_grad(set_to_none=True)
    q, (h, c) = net.member_q(obs, state, resets)
    (q * weights).sum().backward()
    return q.detach(), h.detach(), c.detach(), {n: p.grad for n, p in net.named_parameters()}


@pytest.mark.parametrize("dueling", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_hand_backward_keeps_q_bitwise_and_gradients_to_rounding(dueling, seed):
    net = QEnsemble(replace(CFG, dueling=dueling), torch.Generator().manual_seed(seed))
    gen = torch.Generator().manual_seed(10 + seed)
    with torch.no_grad():  # weights larger than the init: saturated gates too
        for p in net.parameters():
            p.mul_(1.0 + 2.0 * torch.rand(p.shape, generator=gen))
    b, t = 16, 9
    obs = torch.rand(b, t, 4, 12, generator=gen) * 4 - 2
    resets = torch.rand(b, t, generator=gen) < 0.1
    resets[3, 0] = resets[4, 5] = True  # an episode starting at the first step and inside
    state = tuple(torch.rand(3, b, 64, generator=gen) - 0.5 for _ in range(2))  # burn-in's
    weights = torch.rand(b, t, 3, 6, generator=gen) * 2 - 1
    q_ref, h_ref, c_ref, g_ref = _pass(net, False, obs, state, resets, weights)
    q, h, c, grads = _pass(net, True, obs, state, resets, weights)
    assert torch.equal(q, q_ref) and torch.equal(h, h_ref) and torch.equal(c, c_ref)
    assert set(grads) == set(g_ref)
    for name, g in grads.items():
        scale = g_ref[name].abs().max()
        assert scale > 0, name
        assert (g - g_ref[name]).abs().max() <= GRAD_RTOL * scale, name


@pytest.mark.parametrize("burn_in", [0, 3])
def test_the_learner_pass_is_the_burn_in_then_the_online_pass(burn_in):
    """`QEnsemble.learner_q` (one pass over the window) against the no-grad burn-in pass
    followed by the online pass from its state, under autograd: Q bitwise, gradients to
    float rounding; no gradient reaches the burn-in steps' inputs."""
    net = QEnsemble(CFG, torch.Generator().manual_seed(7))
    gen = torch.Generator().manual_seed(8)
    b, t = 32, 10
    obs = torch.rand(b, t, 4, 12, generator=gen) * 2 - 1
    resets = torch.zeros(b, t, dtype=torch.bool)  # a few steps: the others keep the state
    resets[0, burn_in] = resets[1, 1] = True  # at the first learning step, in the burn-in
    resets[2, burn_in + 2] = resets[3, burn_in + 2] = resets[4, t - 1] = True  # after it
    weights = torch.rand(b, t - burn_in, 3, 6, generator=gen)
    q = net.learner_q(obs, resets, burn_in)
    (q * weights).sum().backward()
    grads = {n: p.grad for n, p in net.named_parameters()}
    net.hand_backward = False
    net.zero_grad(set_to_none=True)
    q_ref = net.learner_q(obs, resets, burn_in)  # the two passes, autograd's backward
    (q_ref * weights).sum().backward()
    assert q.shape == (b, t - burn_in, 3, 6) and torch.equal(q.detach(), q_ref.detach())
    for name, p in net.named_parameters():
        assert (grads[name] - p.grad).abs().max() <= GRAD_RTOL * p.grad.abs().max(), name


def test_the_hand_backward_is_taken_only_where_it_applies():
    net = QEnsemble(CFG, torch.Generator().manual_seed(2))
    obs = torch.rand(2, 3, 4, 12)
    assert net.member_q(obs)[0].grad_fn.name().startswith("Permute")  # of EnsemblePass's q
    assert "EnsemblePass" in net.member_q(obs)[0].grad_fn.next_functions[0][0].name()
    state = tuple(torch.zeros(3, 2, 64, requires_grad=True) for _ in range(2))
    q, _ = net.member_q(obs, state)  # a gradient wanted into the state: autograd
    assert "EnsemblePass" not in q.grad_fn.next_functions[0][0].name()
    with torch.no_grad():
        assert net.member_q(obs)[0].grad_fn is None


def _replay() -> EpisodeReplay:
    rng = np.random.default_rng(5)
    replay = EpisodeReplay(40, (4, 12), 6)
    for e in range(16):
        t = int(rng.integers(2, 12))
        masks = np.ones((t + 1, 6), dtype=bool)
        masks[:, 4:] = rng.random((t + 1, 2)) < 0.5
        rewards = rng.normal(size=t) * 3.0  # large TD errors: the gradient clip is active
        obs = rng.uniform(-1, 1, (t + 1, 4, 12))
        replay.add_episode(obs, masks, rng.integers(0, 4, t), rewards, bool(e % 2))
    return replay


@pytest.mark.parametrize("dueling", [False, True])
def test_learner_updates_match_autograd_to_rounding(dueling):
    """Five updates (burn-in, n-step targets, resets in windows, clipping, Adam) with the
    hand-written backward and with autograd: the same losses, and weights apart by at most
    1 % of the learning rate an update (Adam divides each gradient entry by its own size,
    so an entry near zero turns a rounding difference into a step difference; measured:
    0.4 % of lr, all in the first update)."""
    dqn = DQNConfig(batch_size=16, seq_len=4, burn_in=3, n_step=3, grad_clip_norm=1.0)
    agents = [DQNAgent(dqn, replace(CFG, dueling=dueling), seed=3) for _ in range(2)]
    agents[1].online.hand_backward = False
    replay, rng = _replay(), np.random.default_rng(6)
    n_updates = 5
    for _ in range(n_updates):
        batch = replay.sample(16, 4, 3, rng, lookahead=2)
        losses = [agent.update(batch)["loss"] for agent in agents]
        assert losses[0] == pytest.approx(losses[1], rel=1e-5)
    ours, ref = (dict(agent.online.named_parameters()) for agent in agents)
    apart = max(float((w - ref[name]).detach().abs().max()) for name, w in ours.items())
    assert 0 < apart <= 0.01 * dqn.lr * n_updates  # > 0: not the same path twice


def test_the_ensemble_steps_fused_adam_and_one_network_foreach_also_after_loading():
    """One network keeps foreach (its runs bitwise as before); the ensemble takes fused, also
    when its checkpoint was saved without (the committed protocol-v3 agent)."""
    one = DQNAgent(DQNConfig(), replace(CFG, ensemble_size=1))
    assert one.optimizer.param_groups[0]["foreach"] is True
    assert not one.optimizer.param_groups[0]["fused"]
    committed = "results/protocol_v3/runs/mpc_single_s1/checkpoints/final.pt"
    raw = torch.load(ROOT / committed, map_location="cpu", weights_only=False)
    assert not raw["agent"]["optimizer"]["param_groups"][0].get("fused")  # saved unfused
    agent, _ = DQNAgent.from_checkpoint(ROOT / committed)
    group = agent.optimizer.param_groups[0]
    assert group["fused"] is True and group["foreach"] is False
