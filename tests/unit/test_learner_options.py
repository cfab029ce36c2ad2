"""The learner fixes and options: each pinned with numbers (timeout target, discount time
constant, loss, prioritized and outcome-balanced replay, dueling head, diagnostics)."""

import numpy as np
import pytest
import torch

from rlmpc_sumo.agent.buffer import EpisodeReplay
from rlmpc_sumo.agent.dqn import DQNAgent, DQNConfig
from rlmpc_sumo.agent.network import QNetConfig, QNetwork
from rlmpc_sumo.env.intersection_env import EnvConfig
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.rollout.diagnostics import episode_diagnostics, evaluation_diagnostics
from rlmpc_sumo.rollout.episodes import EpisodeResult

torch.set_num_threads(1)
SMALL_NET = QNetConfig(hidden_1=16, hidden_2=16, hidden_3=16, lstm_size=16)


def _episode(t: int, reward: float = 1.0):
    obs = np.random.default_rng(t).uniform(-1, 1, (t + 1, 4, 8)).astype(np.float32)
    masks = np.ones((t + 1, 6), dtype=bool)
    rewards = np.zeros(t, dtype=np.float32)
    rewards[-1] = reward
    return obs, masks, np.zeros(t, dtype=np.int64), rewards


def _with_q(agent: DQNAgent, value: float) -> DQNAgent:
    """Every Q-value of both networks = value (zero weights, head bias = value)."""
    for net in (agent.online, agent.target):
        with torch.no_grad():
            for p in net.parameters():
                p.zero_()
            net.head.bias.fill_(value)
    return agent


def test_discount_as_a_time_constant_keeps_the_horizon_across_decision_periods():
    cfg = DQNConfig(gamma_horizon_s=19.7)
    assert cfg.discount(0.198) == pytest.approx(0.99, abs=1e-4)
    assert cfg.discount(0.495) ** (1 / 0.495) == pytest.approx(cfg.discount(0.198) ** (1 / 0.198))
    assert DQNConfig(gamma=0.95).discount(0.5) == 0.95  # 0 = the per-decision gamma as given
    assert DQNAgent(DQNConfig(gamma_horizon_s=60.0), SMALL_NET, 0, 0.198).gamma == pytest.approx(
        np.exp(-0.198 / 60.0)
    )


@pytest.mark.parametrize("loss, expected", [("huber", 2.5), ("mse", 4.5)])
def test_loss_choice_on_a_td_error_of_three(loss, expected):
    replay = EpisodeReplay(2)
    replay.add_episode(*_episode(1, reward=3.0), terminated=True, outcome="success")
    agent = _with_q(DQNAgent(DQNConfig(loss=loss, lr=1e-12), QNetConfig()), 0.0)
    stats = agent.update(replay.sample(4, 1, 0, np.random.default_rng(0)))
    assert stats["loss"] == pytest.approx(expected, rel=1e-5)  # huber delta 1: 3 - 0.5
    assert np.allclose(stats["priorities"], 3.0)


def test_bad_learner_options_are_named():
    with pytest.raises(ConfigError, match="loss='l1'"):
        DQNConfig(loss="l1")
    with pytest.raises(ConfigError, match="replay='per'"):
        DQNConfig(replay="per")
    with pytest.raises(ConfigError, match="terminal_share=1.5"):
        DQNConfig(terminal_share=1.5)


def test_prioritized_replay_samples_by_priority_with_importance_weights():
    replay = EpisodeReplay(10, priority_alpha=1.0, priority_beta=1.0)
    for _ in range(4):
        replay.add_episode(*_episode(5), terminated=True, outcome="success")
    rng = np.random.default_rng(1)
    first = replay.sample(8, 1, 0, rng)
    assert torch.allclose(first.weights, torch.ones(8))  # new transitions: the max priority
    replay.update_priorities(np.array([[2, 3]]), np.array([39.0]))  # the other 19 keep 1
    counts, weights = 0, []
    for _ in range(200):
        b = replay.sample(16, 1, 0, rng)
        hit = (b.slots[:, 0] == 2) & (b.slots[:, 1] == 3)
        counts += hit.sum()
        weights += b.weights[torch.from_numpy(hit)].tolist()
    assert counts / 3200 == pytest.approx(39 / 58, abs=0.03)  # P = 39 / (39 + 19)
    # weight (N P)^-1 normalised by the batch max, the max being a priority-1 transition
    assert np.allclose(weights, 1.0 / 39.0, rtol=1e-4)
    state = replay.state_dict()
    other = EpisodeReplay(10, priority_alpha=1.0, priority_beta=1.0)
    other.load_state_dict(state)
    a = replay.sample(32, 2, 1, np.random.default_rng(4))
    b = other.sample(32, 2, 1, np.random.default_rng(4))
    assert np.array_equal(a.slots, b.slots) and torch.equal(a.weights, b.weights)


def test_outcome_balanced_terminal_windows():
    replay = EpisodeReplay(20)
    replay.add_episode(*_episode(30, -1.0), terminated=True, outcome="collision")
    for _ in range(9):
        replay.add_episode(*_episode(30), terminated=True, outcome="success")
    b = replay.sample(400, 4, 3, np.random.default_rng(2), lookahead=2, terminal_share=0.5)
    learned_end = (b.ends * b.valid).sum(dim=1)
    assert learned_end[200:].eq(1).all()  # the terminal windows learn the last transition
    assert learned_end[:200].sum() < 40  # uniform windows mostly do not (4 of 30 steps)
    from_collision = (b.slots[200:, 0] == 0).mean()
    assert from_collision == pytest.approx(0.5, abs=0.08)  # 1 of 10 episodes, half the draws


def test_dueling_head_is_value_plus_centred_advantage():
    net = QNetwork(QNetConfig(dueling=True, **{k: 8 for k in ("hidden_1", "hidden_2")}))
    obs = torch.rand(3, 5, 4, 8)
    q, _ = net(obs)
    x = net.features(obs)
    h4, _ = net.lstm(x, net.initial_state(3))
    assert torch.allclose(q.mean(dim=-1), net.value(h4).squeeze(-1), atol=1e-6)
    assert torch.allclose(q - q.mean(-1, keepdim=True), net.head(h4) - net.head(h4).mean(-1, True))


def _result(outcome: str, switches: int, q_last: float, gaps: list[float]) -> EpisodeResult:
    row = {"switches": switches}
    diag = {"q_last": q_last, "gaps": gaps}
    return EpisodeResult(0, None, None, None, None, True, outcome, row, [], diag)


def test_diagnostics_calibration_gap_switches_and_hindsight():
    qs = [np.array([0.1, 0.5, 0.4, 0, 0, 0]), np.array([0.9, 0.2, 0.0, 0, 0, 0])]
    masks = [np.array([1, 1, 1, 0, 0, 0], bool), np.array([1, 0, 0, 0, 0, 0], bool)]
    diag = episode_diagnostics(qs, masks, [1, 0])
    assert diag["q_last"] == pytest.approx(0.9) and diag["gaps"] == [pytest.approx(0.1)]
    results = [
        _result("success", 0, 0.9, [0.1]),
        _result("collision", 4, 0.6, [0.01, 0.02]),
        _result("collision", 2, 0.2, []),
        _result("timeout", 1, 0.4, [0.3]),
    ]
    out = evaluation_diagnostics(results, np.array([True, True, False, True]))
    assert out["q_last_collision"] == pytest.approx(0.4) and out["q_last_timeout"] == 0.4
    assert out["action_gap_median"] == pytest.approx(0.06)
    assert (out["switches_mean"], out["switches_median"]) == (1.75, 1.5)
    assert out["fixed_ceiling"] == 0.75 and out["lost_to_fixed"] == 0.5  # episodes 1 and 3


def test_switch_margin_keeps_the_previous_action_within_the_margin():
    mask = np.array([True, True, False, False, False, False])
    rng = np.random.default_rng(0)
    obs = np.zeros((4, 8), dtype=np.float32)
    for margin, expected in [(0.0, [1, 1]), (0.01, [1, 1]), (0.05, [0, 0])]:
        agent = _with_q(DQNAgent(DQNConfig(switch_margin=margin), QNetConfig()), 0.5)
        agent.reset_episode()
        agent._previous_action = 0  # as if the last decision was take way
        with torch.no_grad():
            agent.online.head.bias[1] = 0.52  # give way 0.02 better
        assert [agent.act(obs, mask, 0.0, rng) for _ in range(2)] == expected
        agent.reset_episode()  # a new episode has no previous action: plain greedy
        assert agent.act(obs, mask, 0.0, rng) == 1


def test_configs_saved_before_the_timeout_field_keep_their_truncated_timeouts():
    from rlmpc_sumo.config import from_dict, to_dict

    saved = to_dict(EnvConfig())
    assert saved.pop("timeout_terminal") is True  # the default now: the paper's terminal state
    assert from_dict(EnvConfig, saved).timeout_terminal is False  # how such runs behaved
    assert from_dict(EnvConfig, to_dict(EnvConfig())).timeout_terminal is True
