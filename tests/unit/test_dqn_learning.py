"""EpisodeReplay windows, Double-DQN learning on small known problems, determinism, resume.

Training here goes through EpisodeReplay.add_episode / sample and DQNAgent.act / update
exactly as the trainer does, with (4, 8) observations and (6,) masks.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig, epsilon_at, lr_at
from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.errors import ConfigError

torch.set_num_threads(1)

SMALL_NET = QNetConfig(hidden_1=32, hidden_2=32, hidden_3=32, lstm_size=32)


def _base_obs() -> np.ndarray:
    obs = np.zeros((4, 8), dtype=np.float32)
    obs[1:, 4:] = -1.0  # car slots 1..3 absent
    return obs


class ChainEnv:
    """Positions 0..n-1; action 0 moves forward, action 1 stays (actions 2..5 masked).

    Reaching position n gives reward 1 and terminates; after ``max_steps`` the episode
    times out (truncated, bootstrapped). Optimal Q(start) = gamma ** (n - 1).
    """

    mask = np.array([True, True, False, False, False, False])

    def __init__(self, n: int = 5, max_steps: int = 10):
        self.n, self.max_steps = n, max_steps

    def _obs(self) -> np.ndarray:
        obs = _base_obs()
        obs[:, 0] = 2.0 * self.pos / self.n - 1.0
        return obs

    def reset(self):
        self.pos, self.t = 0, 0
        return self._obs(), self.mask.copy()

    def step(self, a: int):
        self.t += 1
        if a == 0:
            self.pos += 1
        terminated = self.pos == self.n
        truncated = not terminated and self.t >= self.max_steps
        return self._obs(), self.mask.copy(), float(terminated), terminated, truncated


class MemoryEnv:
    """Cue (+-1) shown only at t=0; at t=3 the agent must pick action 2 + cue_index.

    Steps 0..2 allow only action 0 ("wait"); step 3 allows actions 2 and 3. The observation
    after t=0 carries the time but no cue. Reward +1 for the matching action, -1 otherwise.
    """

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def _obs(self) -> np.ndarray:
        obs = _base_obs()
        obs[:, 1] = 2.0 * self.t / 3.0 - 1.0
        if self.t == 0:
            obs[:, 0] = 1.0 if self.cue else -1.0
        return obs

    def _mask(self) -> np.ndarray:
        m = np.zeros(6, dtype=bool)
        if self.t < 3:
            m[0] = True
        else:
            m[2:4] = True
        return m

    def reset(self):
        self.t, self.cue = 0, int(self.rng.integers(2))
        return self._obs(), self._mask()

    def step(self, a: int):
        if self.t < 3:
            self.t += 1
            return self._obs(), self._mask(), 0.0, False, False
        self.last_success = a == 2 + self.cue
        self.t += 1
        obs = _base_obs()
        return obs, np.array([True] + [False] * 5), 1.0 if self.last_success else -1.0, True, False


def run_episode(env, agent, epsilon, rng):
    obs, mask = env.reset()
    agent.reset_episode()
    o, m, a_, r_ = [obs], [mask], [], []
    while True:
        a = agent.act(obs, mask, epsilon, rng)
        obs, mask, r, terminated, truncated = env.step(a)
        o.append(obs)
        m.append(mask)
        a_.append(a)
        r_.append(r)
        if terminated or truncated:
            return np.stack(o), np.stack(m), np.array(a_), np.array(r_), terminated


def train(env, agent: DQNAgent, n_episodes: int, rng: np.random.Generator) -> EpisodeReplay:
    cfg = agent.cfg
    replay = EpisodeReplay(cfg.replay_capacity_episodes)
    for ep in range(n_episodes):
        obs, masks, actions, rewards, terminated = run_episode(env, agent, epsilon_at(ep, cfg), rng)
        replay.add_episode(obs, masks, actions, rewards, terminated)
        for _ in range(agent.updates_due(len(actions), len(replay))):
            batch = replay.sample(cfg.batch_size, cfg.seq_len, cfg.burn_in, rng, cfg.n_step - 1)
            agent.update(batch)
    return replay


# ------------------------------------------------------------------ replay windows


def _episode(t: int, offset: float = 0.0):
    """Episode of t transitions whose obs[k, 0, 0] = offset + k and rewards[k] = k."""
    obs = np.zeros((t + 1, 4, 8), dtype=np.float32)
    obs[:, 0, 0] = offset + np.arange(t + 1)
    masks = np.ones((t + 1, 6), dtype=bool)
    actions = np.arange(t) % 6
    rewards = np.arange(t, dtype=np.float32)
    return obs, masks, actions, rewards


def test_replay_window_alignment_padding_and_flags():
    replay = EpisodeReplay(10)
    replay.add_episode(*_episode(5), terminated=True)
    assert len(replay) == 5
    rng = np.random.default_rng(0)
    burn_in, seq_len = 3, 4
    batch = replay.sample(200, seq_len, burn_in, rng)
    w = burn_in + seq_len
    assert batch.obs.shape == (200, w + 1, 4, 8)
    assert batch.masks.shape == (200, w + 1, 6)
    assert batch.actions.shape == batch.rewards.shape == batch.dones.shape == (200, w)
    assert batch.valid.shape == (200, w) and batch.resets.shape == (200, w + 1)
    seen_first = set()
    for b in range(200):
        # the first learning transition k sits at window position burn_in (rewards[k] = k)
        k = int(batch.rewards[b, burn_in].item())
        seen_first.add(k)
        start = burn_in - k  # window position of episode step 0 (may be negative)
        expected_resets = [start] if start >= 0 else []
        assert torch.nonzero(batch.resets[b]).flatten().tolist() == expected_resets
        for j in range(w + 1):
            step = j - start
            real = 0 <= step <= 5
            assert batch.obs[b, j, 0, 0].item() == (step if real else 0.0)
            assert bool(batch.masks[b, j].all()) == real and bool(batch.masks[b, j].any()) == real
        for j in range(w):
            step = j - start
            real = 0 <= step < 5
            assert batch.rewards[b, j].item() == (step if real else 0.0)
            assert batch.valid[b, j].item() == float(real and j >= burn_in)
            assert batch.dones[b, j].item() == float(step == 4)
    assert seen_first == {0, 1, 2, 3, 4}


def test_replay_lookahead_carries_rewards_and_ends_but_is_not_learned():
    replay = EpisodeReplay(10)
    replay.add_episode(*_episode(6), terminated=False)  # a timeout: ends but no done
    batch = replay.sample(100, 2, 1, np.random.default_rng(0), lookahead=3)
    assert batch.actions.shape == (100, 6) and batch.obs.shape == (100, 7, 4, 8)
    assert batch.seq_len == 2 and batch.lookahead == 3
    for b in range(100):
        k = int(batch.rewards[b, 1].item())  # first learning transition (rewards[k] = k)
        for j in range(6):
            step = j - 1 + k
            real = 0 <= step < 6
            assert batch.rewards[b, j].item() == (step if real else 0.0)
            assert batch.valid[b, j].item() == float(real and 1 <= j < 3)
            assert batch.ends[b, j].item() == float(step == 5)
    assert batch.dones.sum().item() == 0.0


def test_replay_truncated_episode_has_no_done_and_long_episode_no_reset():
    replay = EpisodeReplay(10)
    replay.add_episode(*_episode(3), terminated=False)
    batch = replay.sample(50, 2, 1, np.random.default_rng(1))
    assert batch.dones.sum().item() == 0.0
    replay = EpisodeReplay(10)
    replay.add_episode(*_episode(40), terminated=True)
    batch = replay.sample(300, 2, 3, np.random.default_rng(2))
    starts = batch.obs[:, 0, 0, 0]
    no_reset = ~batch.resets.any(dim=1)
    assert bool(no_reset.any())
    assert bool((starts[no_reset] > 0).all())  # windows inside the episode: no reset
    last = batch.rewards == 39  # only the real last transition has reward 39
    assert bool(last.any()) and torch.equal(batch.dones.bool(), last)


def test_replay_samples_uniform_over_transitions_and_ring_capacity():
    replay = EpisodeReplay(3)
    replay.add_episode(*_episode(1, offset=100.0), terminated=True)
    replay.add_episode(*_episode(9, offset=200.0), terminated=True)
    batch = replay.sample(4000, 1, 0, np.random.default_rng(3))
    share_long = (batch.obs[:, 0, 0, 0] >= 200).float().mean().item()
    assert share_long == pytest.approx(0.9, abs=0.02)  # 9 of 10 transitions
    replay.add_episode(*_episode(2, offset=300.0), terminated=False)
    replay.add_episode(*_episode(4, offset=400.0), terminated=False)  # drops the oldest
    assert replay.n_episodes == 3 and len(replay) == 9 + 2 + 4
    batch = replay.sample(500, 1, 0, np.random.default_rng(4))
    assert not bool(((batch.obs[:, 0, 0, 0] >= 100) & (batch.obs[:, 0, 0, 0] < 200)).any())


def test_replay_state_dict_roundtrip_and_rejects_masked_actions():
    replay = EpisodeReplay(2)
    for i in range(3):
        replay.add_episode(*_episode(3 + i, offset=10.0 * i), terminated=bool(i % 2))
    other = EpisodeReplay(2)
    other.load_state_dict(replay.state_dict())
    assert len(other) == len(replay) and other.episodes_added == 3
    a = replay.sample(64, 2, 1, np.random.default_rng(5))
    b = other.sample(64, 2, 1, np.random.default_rng(5))
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert (x is None and y is None) or torch.equal(torch.as_tensor(x), torch.as_tensor(y))
    obs, masks, actions, rewards = _episode(3)
    masks[1, actions[1]] = False
    with pytest.raises(ValueError, match="masked"):
        replay.add_episode(obs, masks, actions, rewards, terminated=True)


# ------------------------------------------------------------------ learning


def test_chain_learns_known_q_value():
    gamma, n = 0.9, 5
    cfg = DQNConfig(
        lr=1e-3,
        gamma=gamma,
        target_update_every=50,
        epsilon_decay_episodes=150,
        epsilon_end=0.1,
        replay_capacity_episodes=500,
        learning_starts=100,
        updates_per_decision=0.5,
    )
    agent = DQNAgent(cfg, SMALL_NET, seed=0)
    rng = np.random.default_rng(0)
    env = ChainEnv(n=n, max_steps=10)
    t0 = time.perf_counter()
    train(env, agent, 400, rng)
    obs, _ = env.reset()
    agent.reset_episode()
    q = agent.q_values(obs)
    assert q[0] == pytest.approx(gamma ** (n - 1), abs=0.05)  # forward
    assert q[1] == pytest.approx(gamma**n, abs=0.05)  # stay once, then forward
    assert q[0] > q[1]
    print(f"chain: {agent.n_updates} updates in {time.perf_counter() - t0:.1f} s, Q={q[:2]}")


@pytest.mark.parametrize("n_step", [1, 6])
def test_n_step_targets_reach_the_return_with_a_frozen_target_net(n_step):
    # The target net is never synced, so one-step targets bootstrap from its random values
    # forever; 6-step targets cover the whole 5-step chain with real rewards.
    gamma, n = 0.9, 5
    cfg = DQNConfig(
        lr=1e-3,
        gamma=gamma,
        n_step=n_step,
        target_update_every=10**9,
        epsilon_decay_episodes=150,
        epsilon_end=0.05,
        replay_capacity_episodes=100,  # n-step returns are on-policy: drop the random start
        learning_starts=100,
        updates_per_decision=0.5,
    )
    agent = DQNAgent(cfg, SMALL_NET, seed=0)
    env = ChainEnv(n=n, max_steps=10)
    train(env, agent, 300, np.random.default_rng(0))
    obs, _ = env.reset()
    agent.reset_episode()
    error = abs(agent.q_values(obs)[0] - gamma ** (n - 1))
    if n_step == 1:
        assert error > 0.15
    else:
        assert error < 0.08


def _memory_success(agent, rng, n=300, forget_before_answer=False) -> float:
    env = MemoryEnv(rng)
    wins = 0
    for _ in range(n):
        obs, mask = env.reset()
        agent.reset_episode()
        for t in range(4):
            if forget_before_answer and t == 3:
                agent.reset_episode()
            obs, mask, _, _, _ = env.step(agent.act(obs, mask, 0.0, rng))
        wins += env.last_success
    return wins / n


def _train_memory(seq_len: int, seed: int) -> DQNAgent:
    cfg = DQNConfig(
        lr=1e-3,
        gamma=0.9,
        seq_len=seq_len,
        burn_in=3,
        target_update_every=50,
        epsilon_decay_episodes=300,
        replay_capacity_episodes=1000,
        learning_starts=200,
        updates_per_decision=0.5,
    )
    agent = DQNAgent(cfg, SMALL_NET, seed=seed)
    rng = np.random.default_rng(seed)
    train(MemoryEnv(rng), agent, 700, rng)
    return agent


def test_memory_task_needs_and_uses_the_lstm():
    t0 = time.perf_counter()
    agent = _train_memory(seq_len=DQNConfig().seq_len, seed=1)
    success = _memory_success(agent, np.random.default_rng(7))
    forgetful = _memory_success(agent, np.random.default_rng(7), forget_before_answer=True)
    print(f"memory: {agent.n_updates} updates, {time.perf_counter() - t0:.1f} s, {success=}")
    assert success > 0.95
    assert abs(forgetful - 0.5) < 0.15  # the answer comes from the LSTM state alone


def test_memory_task_is_not_learned_with_one_learning_step():
    """With seq_len=1 the cue is written to the LSTM state only in no-grad burn-in steps:
    nothing trains the LSTM to store it (why the default seq_len is 4, not Tram 2018's 1)."""
    agent = _train_memory(seq_len=1, seed=1)
    assert _memory_success(agent, np.random.default_rng(7)) < 0.7


# ------------------------------------------------------------------ determinism, resume


def _random_replay(seed: int) -> EpisodeReplay:
    rng = np.random.default_rng(seed)
    replay = EpisodeReplay(50)
    for e in range(20):
        t = int(rng.integers(1, 15))
        masks = np.ones((t + 1, 6), dtype=bool)
        masks[:, 4:] = rng.random((t + 1, 2)) < 0.5
        obs = rng.uniform(-1, 1, (t + 1, 4, 8))
        replay.add_episode(obs, masks, rng.integers(0, 4, t), rng.normal(size=t), bool(e % 2))
    return replay


def _train_n(agent: DQNAgent, replay: EpisodeReplay, n: int, seed: int) -> list[float]:
    rng = np.random.default_rng(seed)
    c = agent.cfg
    return [
        agent.update(replay.sample(c.batch_size, c.seq_len, c.burn_in, rng))["loss"]
        for _ in range(n)
    ]


def _weights_equal(a: DQNAgent, b: DQNAgent) -> bool:
    wa, wb = a.get_weights(), b.get_weights()
    return all(torch.equal(wa[k], wb[k]) for k in wa)


def test_same_seed_gives_identical_weights():
    cfg = DQNConfig(target_update_every=5)
    replay = _random_replay(0)
    a, b, c = DQNAgent(cfg, seed=3), DQNAgent(cfg, seed=3), DQNAgent(cfg, seed=4)
    torch.manual_seed(123)  # the global RNG must not matter
    la = _train_n(a, replay, 15, seed=9)
    torch.manual_seed(456)
    lb = _train_n(b, replay, 15, seed=9)
    _train_n(c, replay, 15, seed=9)
    assert la == lb
    assert _weights_equal(a, b)
    assert not _weights_equal(a, c)
    assert a.n_updates == 15


def test_resume_from_checkpoint_continues_identically(tmp_path):
    cfg = DQNConfig(target_update_every=4)
    replay = _random_replay(1)
    a = DQNAgent(cfg, seed=0)
    _train_n(a, replay, 6, seed=1)
    path = tmp_path / "ckpt.pt"
    a.save(path, extra={"episode": 17, "replay": replay.state_dict()})
    b, extra = DQNAgent.from_checkpoint(path)
    assert extra["episode"] == 17 and b.n_updates == 6
    replay_b = EpisodeReplay(50)
    replay_b.load_state_dict(extra["replay"])
    assert len(replay_b) == len(replay)
    la = _train_n(a, replay, 6, seed=2)
    lb = _train_n(b, replay_b, 6, seed=2)
    assert la == lb
    assert _weights_equal(a, b)
    ta, tb = a.target.state_dict(), b.target.state_dict()
    assert all(torch.equal(ta[k], tb[k]) for k in ta)


def test_epsilon_schedule_and_updates_due():
    cfg = DQNConfig(epsilon_start=1.0, epsilon_end=0.05, epsilon_decay_episodes=100)
    assert epsilon_at(0, cfg) == 1.0
    assert epsilon_at(50, cfg) == pytest.approx(0.525)
    assert epsilon_at(100, cfg) == pytest.approx(0.05)
    assert epsilon_at(10_000, cfg) == pytest.approx(0.05)
    agent = DQNAgent(DQNConfig(learning_starts=10, updates_per_decision=0.25))
    assert agent.updates_due(7, replay_size=7) == 0
    assert [agent.updates_due(3, replay_size=20) for _ in range(4)] == [0, 1, 1, 1]


def test_lr_schedule_is_linear_in_episodes_and_off_by_default():
    cfg = DQNConfig(lr=1e-3, lr_end=1e-4, lr_decay_episodes=100)
    assert [lr_at(e, cfg) for e in (0, 50, 100, 10_000)] == pytest.approx(
        [1e-3, 5.5e-4, 1e-4, 1e-4]
    )
    assert lr_at(5_000, DQNConfig(lr=3e-4)) == 3e-4  # lr_decay_episodes = 0: constant
    agent = DQNAgent(cfg)
    agent.set_lr(lr_at(50, cfg))
    assert agent.optimizer.param_groups[0]["lr"] == pytest.approx(5.5e-4)
    with pytest.raises(ConfigError, match="lr_end"):
        DQNConfig(lr_end=0.0)
