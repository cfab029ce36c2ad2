"""Double DQN with a recurrent Q-network, Q-masking and sequence replay.

The paper (Tram et al. 2019) defers training details to Tram et al. 2018; the values here
are stand-ins (docs/design.md, "Stand-in values and their sources") unless marked "paper".
The learner update is:

1. run the target network over the whole window (no grad);
2. run the online network over the ``burn_in`` warm-up steps (no grad), then over the
   learning steps plus one next-observation, starting from the detached warm-up state;
3. Double DQN target ``r + gamma * (1 - done) * Q_target(s', argmax_a' masked Q_online(s', a'))``
   (`td_targets`), where masked actions never win the argmax;
4. Huber (or squared) loss over valid learning steps, weighted by the replay's importance
   weights when it samples by priority, Adam, gradient-norm clipping, target sync;
5. the window priorities for a prioritized replay (R2D2): eta * max |TD| + (1 - eta) * mean
   |TD| over the window's valid learning steps (`window_priorities`).

Options beyond the 2018 learner, each a field below with its source: the loss, a discount
given as a time constant (`gamma_horizon_s`, so that another decision period keeps the same
horizon), prioritized and outcome-balanced sequence replay (replay.py), a dueling head
(network.py), an ensemble of Q-networks acting on their mean Q (network.py `QEnsemble`;
the learner trains each member on its own TD targets). Defaults: see each field.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import math
import os
import re
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from rlmpc_sumo.agent.buffer import SequenceBatch
from rlmpc_sumo.agent.network import (
    LSTMState,
    QEnsemble,
    QNetConfig,
    build_q_network,
    masked_q,
    stacked_optimizer_state,
)
from rlmpc_sumo.agent.uncertainty import GATE_MEASURES, action_uncertainty, gated_action
from rlmpc_sumo.config import from_dict
from rlmpc_sumo.errors import CheckpointError, ConfigError

CHECKPOINT_FORMAT = "rlmpc_sumo.dqn_agent"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class DQNConfig:
    """Learner hyper-parameters (sources: "paper", "Tram 2018", "stand-in": docs/design.md,
    "Stand-in values and their sources")."""

    lr: float = 5e-4
    """Adam learning rate (stand-in, docs/design.md); the start of the decay below."""
    lr_end: float = 5e-5
    """Adam learning rate after `lr_decay_episodes` (linear in episodes; beyond the paper)."""
    lr_decay_episodes: int = 0
    """Training episodes of the linear lr decay from `lr` to `lr_end`; 0 = a constant `lr`
    (stand-in). A decaying rate lets the final policy settle instead of moving with the
    latest batches."""
    gamma: float = 0.99
    """Discount factor per decision step (stand-in, docs/design.md); ignored when
    `gamma_horizon_s` is set."""
    gamma_horizon_s: float = 0.0
    """[s] if > 0, the discount as a time constant: gamma = exp(-decision period / horizon),
    so a different decision period keeps the same horizon (0.99 per 0.198 s = 19.7 s).
    0 = use `gamma` as given."""
    batch_size: int = 32
    """Windows per learner update (stand-in, docs/design.md)."""
    seq_len: int = 4
    """Learning steps per window, trained with backpropagation through time (stand-in:
    Tram 2018 trained 1 step after 3 warm-up steps; 4 lets the LSTM learn to store cues)."""
    burn_in: int = 3
    """Leading window steps that only warm up the LSTM state, no loss, no grad (Tram 2018)."""
    n_step: int = 1
    """Steps of real rewards in each TD target before bootstrapping (1 = one-step Q-learning;
    R2D2 used 5). Longer targets carry terminal rewards back faster with a hard target net."""
    double_dqn: bool = True
    """Double DQN: online net picks the next action, target net rates it (stand-in,
    docs/design.md)."""
    loss: str = "huber"
    """TD loss: "huber" (stand-in, docs/design.md) or "mse" (squared error: a collision's large TD
    error is not capped at huber_delta)."""
    huber_delta: float = 1.0
    """Huber loss threshold; rewards are scaled to [-2, 1] per episode (stand-in,
    docs/design.md)."""
    grad_clip_norm: float = 10.0
    """Clip the global gradient norm to this value; <= 0 disables (stand-in, docs/design.md)."""
    target_update_every: int = 5000
    """Learner updates between target syncs; 5000 updates = 2e4 decisions at the default
    updates_per_decision (stand-in: the starting value "~2e4 steps", docs/design.md)."""
    tau: float = 1.0
    """Target sync target <- tau*online + (1-tau)*target; 1 = hard copy (stand-in,
    docs/design.md)."""
    epsilon_start: float = 1.0
    """Exploration rate at episode 0 (stand-in, docs/design.md)."""
    epsilon_end: float = 0.05
    """Exploration rate after the decay (stand-in, docs/design.md)."""
    epsilon_decay_episodes: int = 5000
    """Training episodes of the linear epsilon decay: half of a 1e4-episode run; the paper's
    MPC agent converged after ~1e4 episodes (stand-in)."""
    replay_capacity_episodes: int = 2000
    """Episodes kept in replay (~1e5-2e5 decisions) (stand-in)."""
    learning_starts: int = 5000
    """Stored transitions before the first learner update (stand-in)."""
    replay: str = "uniform"
    """How windows are drawn: "uniform" (stand-in) or "prioritized" (R2D2's prioritized
    sequence replay, Kapturowski et al. 2019; Schaul et al. 2016)."""
    priority_alpha: float = 0.9
    """Prioritized replay: sampling probability ~ priority^alpha (R2D2: 0.9)."""
    priority_beta: float = 0.6
    """Prioritized replay: importance weight (N P)^-beta, normalised by the batch max (R2D2)."""
    priority_eta: float = 0.9
    """Prioritized replay: priority = eta max|TD| + (1 - eta) mean|TD| of a window (R2D2)."""
    terminal_share: float = 0.0
    """Share of each batch drawn as windows that end an episode, outcome-balanced (the same
    number from collisions, successes and timeouts present in the replay); 0 = off (beyond
    the paper: terminal windows are ~3 % of uniform draws, collisions ~0.6 %)."""
    updates_per_decision: float = 0.25
    """Learner updates per new decision step stored; each update trains batch_size*seq_len
    = 128 steps, so each transition is replayed ~32 times (stand-in: keeps 1e4 episodes
    under an hour, docs/design.md "Performance budget")."""
    switch_margin: float = 0.0
    """Acting only (beyond the paper): keep the previous action while its Q is within this
    margin of the best allowed Q (hysteresis against dithering on tiny action gaps); 0 = the
    plain greedy policy. Applies to greedy steps, in training and evaluation."""
    gate_threshold: float = 0.0
    """Acting only (beyond the paper, after Hoel et al. 2020): the uncertainty gate. A greedy
    action on which the ensemble's members disagree more than this (`gate_measure`) is
    replaced by the best allowed action within it or, if there is none, by the least uncertain
    allowed action; 0 = off. Chosen on validation episodes, never on the test set."""
    gate_measure: str = "std"
    """The members' disagreement on an action's Q: "std" (their standard deviation, in Q
    units) or "cv" (std / |mean Q|, Hoel et al. 2020's coefficient of variation)."""

    # configs saved before these fields existed ran with these values (config.from_dict); each
    # entry is kept for the committed runs whose saved config lacks the key
    LEGACY_VALUES: ClassVar[dict] = {
        # gamma per decision, Huber loss, uniform replay, no terminal share: the first results
        # (full_e10000, reduced_s123_e1500, crossing_reading_e10000)
        "gamma_horizon_s": 0.0,
        "loss": "huber",
        "replay": "uniform",
        "terminal_share": 0.0,
        # a constant lr: those, mpc_exact_e10000, confirm_mpc_single and the learner ablations
        # without "lrdecay" in their name
        "lr_decay_episodes": 0,
        # plain greedy acting: the first results and ablations base, combined, horizon60,
        # prioritized, ttc
        "switch_margin": 0.0,
    }

    def __post_init__(self) -> None:
        checks = {
            "lr": self.lr > 0,
            "lr_end": self.lr_end > 0,
            "lr_decay_episodes": self.lr_decay_episodes >= 0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "batch_size": self.batch_size >= 1,
            "seq_len": self.seq_len >= 1,
            "burn_in": self.burn_in >= 0,
            "n_step": self.n_step >= 1,
            "gamma_horizon_s": self.gamma_horizon_s >= 0,
            "loss": self.loss in LOSSES,
            "huber_delta": self.huber_delta > 0,
            "replay": self.replay in REPLAYS,
            "priority_alpha": 0.0 <= self.priority_alpha <= 1.0,
            "priority_beta": 0.0 <= self.priority_beta <= 1.0,
            "priority_eta": 0.0 <= self.priority_eta <= 1.0,
            "terminal_share": 0.0 <= self.terminal_share <= 1.0,
            "switch_margin": self.switch_margin >= 0,
            "gate_threshold": self.gate_threshold >= 0,
            "gate_measure": self.gate_measure in GATE_MEASURES,
            "target_update_every": self.target_update_every >= 1,
            "tau": 0.0 < self.tau <= 1.0,
            "epsilon_start": 0.0 <= self.epsilon_start <= 1.0,
            "epsilon_end": 0.0 <= self.epsilon_end <= 1.0,
            "epsilon_decay_episodes": self.epsilon_decay_episodes >= 0,
            "replay_capacity_episodes": self.replay_capacity_episodes >= 1,
            "learning_starts": self.learning_starts >= 0,
            "updates_per_decision": self.updates_per_decision >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ConfigError(
                "invalid DQNConfig value(s): "
                + ", ".join(f"{k}={getattr(self, k)!r}" for k in bad)
                + f" (loss: {'|'.join(LOSSES)}; replay: {'|'.join(REPLAYS)}; gate_measure: "
                + f"{'|'.join(GATE_MEASURES)}; rates in [0, 1])"
            )

    def discount(self, decision_period_s: float) -> float:
        """gamma per decision: from `gamma_horizon_s` if set, else `gamma`."""
        if self.gamma_horizon_s > 0:
            return math.exp(-decision_period_s / self.gamma_horizon_s)
        return self.gamma


LOSSES = ("huber", "mse")
REPLAYS = ("uniform", "prioritized")


def _linear(episode: int, start: float, end: float, episodes: int) -> float:
    """``start`` at episode 0, linearly to ``end`` at ``episodes``, then ``end``."""
    frac = min(max(episode, 0) / episodes, 1.0)
    return float(start + frac * (end - start))


def epsilon_at(episode: int, cfg: DQNConfig) -> float:
    """Linear decay: epsilon_start at episode 0 to epsilon_end at epsilon_decay_episodes."""
    if cfg.epsilon_decay_episodes <= 0:
        return float(cfg.epsilon_end)
    return _linear(episode, cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_decay_episodes)


def lr_at(episode: int, cfg: DQNConfig) -> float:
    """Linear decay: lr at episode 0 to lr_end at lr_decay_episodes (constant lr if 0)."""
    if cfg.lr_decay_episodes <= 0:
        return float(cfg.lr)
    return _linear(episode, cfg.lr, cfg.lr_end, cfg.lr_decay_episodes)


def n_step_targets(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    ends: torch.Tensor,
    v_next: torch.Tensor,
    gamma: float,
    n: int,
) -> torch.Tensor:
    """n-step targets ``sum_{i<m} gamma^i r_{k+i} + gamma^m (1 - done) V(s_{k+m})``.

    Args:
        rewards, dones, ends: ``(B, L + n - 1)`` per transition; ``ends`` marks an episode's
            last transition (terminal or timeout), ``dones`` the terminal ones.
        v_next: ``(B, L + n - 1)``, V of the observation after each transition.
    Returns ``(B, L)``: for each of the first L transitions, m = n, or fewer where the
    episode ends earlier (a timeout then bootstraps from its last observation, a terminal
    state does not).
    """
    length = rewards.shape[1] - (n - 1)
    target = torch.zeros_like(rewards[:, :length])
    running = torch.ones_like(target)  # 1 while the episode has not ended before step k+i
    discount = 1.0
    for i in range(n):
        sl = slice(i, i + length)
        target = target + running * discount * rewards[:, sl]
        stop = ends[:, sl] if i < n - 1 else torch.ones_like(target)
        target = target + running * stop * discount * gamma * (1.0 - dones[:, sl]) * v_next[:, sl]
        running = running * (1.0 - ends[:, sl])
        discount *= gamma
    return target


def bootstrap_values(
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    next_masks: torch.Tensor,
    double_dqn: bool = True,
) -> torch.Tensor:
    """V(s'): Q_target(s', argmax masked Q_online(s')) (Double DQN) or max masked Q_target;
    0 where s' allows no action (padding, a terminal observation without a mask)."""
    next_masks = next_masks.to(torch.bool)
    any_allowed = next_masks.any(dim=-1)
    if double_dqn:
        a_star = masked_q(next_q_online, next_masks).argmax(dim=-1, keepdim=True)
        v_next = next_q_target.gather(-1, a_star).squeeze(-1)
    else:
        v_next = masked_q(next_q_target, next_masks).max(dim=-1).values
    return torch.where(any_allowed, v_next, torch.zeros_like(v_next))


def td_targets(
    rewards: torch.Tensor,
    dones: torch.Tensor,
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    next_masks: torch.Tensor,
    gamma: float,
    double_dqn: bool = True,
) -> torch.Tensor:
    """Bootstrap targets ``r + gamma * (1 - done) * V(s')``, finite everywhere.

    Args:
        rewards, dones: ``(...,)``; ``dones`` is 1 for transitions into a terminal state
            (collision, success). A timeout is *not* done: it bootstraps.
        next_q_online, next_q_target: ``(..., A)`` Q-values of the next observation.
        next_masks: ``(..., A)`` bool, allowed actions in the next observation.
        double_dqn: V(s') = Q_target(s', argmax masked Q_online(s')) if True, else
            max masked Q_target(s').

    Where the next observation allows no action (padding, or a terminal observation
    without a mask) V(s') is 0, never -inf / nan.
    """
    v_next = bootstrap_values(next_q_online, next_q_target, next_masks, double_dqn)
    not_done = 1.0 - dones.to(v_next.dtype)
    return rewards.to(v_next.dtype) + gamma * not_done * v_next


def window_priorities(td_abs: torch.Tensor, valid: torch.Tensor, eta: float) -> np.ndarray:
    """R2D2 priority per window: eta * max + (1 - eta) * mean of |TD| over valid steps."""
    n = valid.sum(dim=-1).clamp(min=1.0)
    masked = td_abs * valid
    prio = eta * masked.max(dim=-1).values + (1.0 - eta) * masked.sum(dim=-1) / n
    return prio.numpy().astype(np.float64)


# numpy objects allowed in a checkpoint's ``extra`` (e.g. an EpisodeReplay state_dict)
# while still loading with ``weights_only=True`` (no arbitrary code execution).
def _numpy_safe_globals() -> list:
    core = getattr(np, "_core", None) or np.core
    return [np.ndarray, np.dtype, core.multiarray._reconstruct, core.multiarray.scalar] + [
        type(np.dtype(t)) for t in ("f2", "f4", "f8", "i1", "i2", "i4", "i8", "u1", "u8", "?")
    ]


# what to do about a checkpoint that does not load (torch's own messages advise loading it
# with weights_only=False, which would run whatever code the file holds)
_ANOTHER = "use another checkpoint of the run (checkpoints/latest.pt, best.pt, final.pt)"
_OURS = "give a checkpoint `rlmpc-sumo train` wrote (RUN/checkpoints/*.pt)"


def _damage(path: Path) -> str | None:
    """What is wrong with the file as a torch checkpoint (a whole zip archive with data.pkl
    inside), in words; None when it is one. The checksums are read too: torch does not, and
    would load a damaged file's weights."""
    size = path.stat().st_size
    if size == 0:
        return f"the file is empty (0 bytes): a write or copy that never finished; {_ANOTHER}"
    with open(path, "rb") as f:
        head = f.read(64)
    if not head.startswith(b"PK\x03\x04"):
        if head.lstrip().lower().startswith((b"<!doctype html", b"<html")):
            what = "it is an HTML page (a download that saved the web page, not the file?)"
        else:
            what = f"it is no zip archive, as torch saves them (it begins {head[:12]!r})"
        return f"not a torch checkpoint file: {what}, corrupt or another kind of file; {_OURS}"
    try:
        with zipfile.ZipFile(path) as archive:
            names, broken = archive.namelist(), archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return (
            f"the file is cut short or corrupt ({size:,} bytes; its zip archive has no end): a "
            f"copy or write that did not finish? Copy it again, or {_ANOTHER}"
        )
    if broken is not None:
        return (
            f"the file is corrupt: its part {broken} fails its checksum (damaged on disk or "
            f"in a copy); copy it again, or {_ANOTHER}"
        )
    if not any(name.endswith("data.pkl") for name in names):
        return f"a zip archive, but not a torch checkpoint (no data.pkl inside); {_OURS}"
    return None


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Load and validate a checkpoint written by `DQNAgent.save`; else raise CheckpointError
    saying what is wrong with the file (`_damage`) or its contents."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: file not found")
    problem = _damage(path)
    if problem:
        raise CheckpointError(f"checkpoint {path}: {problem}")
    try:
        with torch.serialization.safe_globals(_numpy_safe_globals()):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a whole torch file with objects no checkpoint holds
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        what = found.group(1) if found else f"what torch cannot read ({type(exc).__name__})"
        raise CheckpointError(
            f"checkpoint {path}: a torch file, but not an rlmpc-sumo checkpoint: it holds "
            f"{what}, which a checkpoint never holds (only tensors, numbers and text); {_OURS}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path}: a torch file, but not an rlmpc-sumo checkpoint (not a DQN agent "
            f"checkpoint: its format tag is missing); {_OURS}"
        )
    if data.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: format version {data.get('version')!r}, "
            f"this code reads version {CHECKPOINT_VERSION}"
        )
    for key in ("dqn_config", "net_config", "agent", "extra"):
        if key not in data:
            raise CheckpointError(f"checkpoint {path}: missing entry {key!r}")
    try:
        data["dqn_config"] = from_dict(DQNConfig, data["dqn_config"], f"{path} dqn_config")
        data["net_config"] = from_dict(QNetConfig, data["net_config"], f"{path} net_config")
    except (TypeError, ConfigError) as exc:
        raise CheckpointError(f"checkpoint {path}: invalid stored config ({exc})") from None
    return data


def _config_diff(saved: Any, current: Any) -> list[str]:
    return [
        f"{f.name}: checkpoint {getattr(saved, f.name)!r} != current {getattr(current, f.name)!r}"
        for f in dataclasses.fields(current)
        if getattr(saved, f.name) != getattr(current, f.name)
    ]


class DQNAgent:
    """Online and target Q-networks, Adam, acting state and the update counters."""

    def __init__(
        self,
        cfg: DQNConfig | None = None,
        net_cfg: QNetConfig | None = None,
        seed: int = 0,
        decision_period_s: float = 0.198,
    ):
        self.cfg = cfg or DQNConfig()
        self.net_cfg = net_cfg or QNetConfig()
        self.gamma = self.cfg.discount(decision_period_s)  # per decision (targets only)
        self.last_q: np.ndarray | None = None  # raw Q of the last `act` call (diagnostics)
        self.last_member_q: np.ndarray | None = None  # (n_members, n_actions) of that call
        self.last_gated = False  # whether the uncertainty gate fired on the last action
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.online = build_q_network(self.net_cfg, generator=self.generator)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self._optimizer: torch.optim.Adam | None = None  # made on first use (`optimizer`)
        self.n_updates = 0
        self._update_credit = 0.0
        self._act_state: LSTMState | None = None
        self._previous_action: int | None = None

    @property
    def optimizer(self) -> torch.optim.Adam:
        """Adam over the online network, made on first use: an agent that only acts (a rollout
        worker) never pays its first construction (torch imports its compiler then, ~2.5 s)."""
        if self._optimizer is None:
            params = self.online.parameters()
            self._optimizer = torch.optim.Adam(params, lr=self.cfg.lr, **self._adam_kernel())
        return self._optimizer

    def _adam_kernel(self) -> dict[str, bool]:
        """One network: foreach, one multi-tensor step for all parameters, bitwise the
        per-parameter loop's result at 0.66x its time. The ensemble: fused, at 0.4x
        foreach's time (-0.4 ms an update); it rounds apart from foreach (1 ulp), as the
        ensemble's hand-written backward already does from autograd (ensemble_grad.py)."""
        fused = isinstance(self.online, QEnsemble)
        return {"fused": fused, "foreach": not fused}

    # ----------------------------------------------------------------- acting
    def reset_episode(self) -> None:
        """Forget the acting LSTM state and the previous action (call at every episode start)."""
        self._act_state = None
        self._previous_action = None

    @torch.inference_mode()  # as no_grad, without autograd's version counting: 15 % faster
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Advance the acting LSTM state by one observation ``(n_slots, n_features)``; raw Q
        (the members' mean, as `forward` computes it); each member's in `last_member_q`."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).view(
            1, 1, self.net_cfg.n_slots, self.net_cfg.n_features
        )
        member_q, self._act_state = self.online.member_q(x, self._act_state)
        self.last_member_q = member_q.view(-1, self.net_cfg.n_actions).numpy()
        return member_q.mean(dim=-2).view(-1).numpy()

    def act(
        self, obs: np.ndarray, mask: np.ndarray, epsilon: float, rng: np.random.Generator
    ) -> int:
        """Epsilon-greedy over the allowed actions; the LSTM state advances on every call."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.net_cfg.n_actions,) or not mask.any():
            raise ValueError(f"mask must be ({self.net_cfg.n_actions},) with one True, got {mask}")
        q = self.q_values(obs)  # always, so the recurrent state follows the episode
        self.last_q = q
        self.last_gated = False
        if rng.random() < epsilon:
            action = int(rng.choice(np.flatnonzero(mask)))
        else:
            action = int(np.argmax(np.where(mask, q, -np.inf)))
            keep = self._previous_action
            margin = self.cfg.switch_margin
            if margin > 0 and keep is not None and mask[keep] and q[keep] >= q[action] - margin:
                action = keep
            action = self._gate(action, q, mask)
        self._previous_action = action
        return action

    def _gate(self, action: int, q: np.ndarray, mask: np.ndarray) -> int:
        """The uncertainty gate (`DQNConfig.gate_threshold`) on a greedy choice."""
        if self.cfg.gate_threshold <= 0:
            return action
        u = action_uncertainty(self.last_member_q, self.cfg.gate_measure)
        self.last_gated = bool(u[action] > self.cfg.gate_threshold)  # fired (may keep it)
        return gated_action(action, q, u, mask, self.cfg.gate_threshold)

    # --------------------------------------------------------------- learning
    def set_lr(self, lr: float) -> None:
        """Set Adam's learning rate (the trainer follows `lr_at` once per rollout round)."""
        for group in self.optimizer.param_groups:
            group["lr"] = float(lr)

    def updates_due(self, new_transitions: int, replay_size: int) -> int:
        """Learner updates to run after storing ``new_transitions`` (``updates_per_decision``
        ratio with fractional carry-over; 0 until the replay holds ``learning_starts``)."""
        if replay_size < max(self.cfg.learning_starts, 1):
            return 0
        self._update_credit += self.cfg.updates_per_decision * new_transitions
        n = int(self._update_credit)
        self._update_credit -= n
        return n

    def compute_td(self, batch: SequenceBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Q(s, a) of the learning steps (with grad), their TD targets and the valid mask.

        ``q_sa`` and the targets have shape ``(B, seq_len, K)``, one column per ensemble
        member (K = ``ensemble_size``, 1 for the paper's network): each member's target
        comes from its own online (Double DQN argmax) and target members. The valid mask is
        ``(B, seq_len)``. Burn-in steps run under ``no_grad`` and only provide the LSTM
        state; the target net runs over the whole window.
        """
        bi, n, length = batch.burn_in, batch.lookahead + 1, batch.seq_len
        obs, resets = batch.obs, batch.resets
        with torch.no_grad():
            q_tgt, _ = self.target.member_q(obs, resets=resets)  # (B, W+1, K, A)
        q_on = self._online_q(obs, resets, bi)  # (B, L+n, K, A)
        actions = batch.actions[:, bi : bi + length, None, None].expand(-1, -1, q_on.shape[2], 1)
        q_sa = q_on[:, :length].gather(-1, actions).squeeze(-1)  # (B, L, K)
        with torch.no_grad():
            v_next = bootstrap_values(
                q_on[:, 1:].detach(),
                q_tgt[:, bi + 1 :],
                batch.masks[:, bi + 1 :, None],  # the same mask for every member
                self.cfg.double_dqn,
            )  # (B, L+n-1, K)
            targets = n_step_targets(  # per-transition terms broadcast over the members
                batch.rewards[:, bi:, None],
                batch.dones[:, bi:, None],
                batch.ends[:, bi:, None],
                v_next,
                self.gamma,
                n,
            )
        return q_sa, targets, batch.valid[:, bi : bi + length]

    def _online_q(self, obs: torch.Tensor, resets: torch.Tensor, bi: int) -> torch.Tensor:
        """The online Q after the ``bi`` burn-in steps, with grad, from the state the burn-in
        leaves (run under ``no_grad``); an ensemble does both in one pass (`learner_q`)."""
        if isinstance(self.online, QEnsemble):
            return self.online.learner_q(obs, resets, bi)
        state = None
        if bi > 0:
            with torch.no_grad():
                _, state = self.online.member_q(obs[:, :bi], resets=resets[:, :bi])
        return self.online.member_q(obs[:, bi:], state, resets=resets[:, bi:])[0]

    def update(self, batch: SequenceBatch) -> dict[str, Any]:
        """One Double-DQN step on a batch of windows; returns ``loss`` and ``q_mean`` (means
        over the ensemble members) and the windows' new ``priorities`` (numpy, for a
        prioritized replay; from the members' mean |TD|).

        An ensemble's loss is the sum of its members' losses: a member's gradient comes from
        its own loss only, and is clipped on its own, so members train as separate runs on
        the same batches would.
        """
        q_sa, targets, valid = self.compute_td(batch)
        n_valid = valid.sum().clamp(min=1.0)
        if self.cfg.loss == "mse":
            per_step = 0.5 * (q_sa - targets) ** 2
        else:
            per_step = F.huber_loss(q_sa, targets, reduction="none", delta=self.cfg.huber_delta)
        weights = valid if batch.weights is None else valid * batch.weights.unsqueeze(-1)
        member_loss = (per_step * weights.unsqueeze(-1)).sum(dim=(0, 1)) / n_valid  # (K,)
        self.optimizer.zero_grad(set_to_none=True)
        member_loss.sum().backward()
        if self.cfg.grad_clip_norm > 0:
            self.online.clip_member_grad_norms(self.cfg.grad_clip_norm)
        self.optimizer.step()
        self.n_updates += 1
        if self.n_updates % self.cfg.target_update_every == 0:
            self.sync_target()
        td = (q_sa.detach() - targets).abs().mean(dim=-1)
        return {
            "loss": float(member_loss.detach().mean()),
            "q_mean": float((q_sa.detach().mean(dim=-1) * valid).sum() / n_valid),
            "priorities": window_priorities(td, valid, self.cfg.priority_eta),
        }

    @torch.no_grad()
    def sync_target(self) -> None:
        """target <- tau * online + (1 - tau) * target (a hard copy when tau = 1)."""
        if self.cfg.tau >= 1.0:
            self.target.load_state_dict(self.online.state_dict())
            return
        for pt, po in zip(self.target.parameters(), self.online.parameters(), strict=True):
            pt.lerp_(po, self.cfg.tau)

    # ------------------------------------------------------------ persistence
    def get_weights(self) -> dict[str, torch.Tensor]:
        """A CPU copy of the online network's state dict (for rollout workers)."""
        return {k: v.detach().cpu().clone() for k, v in self.online.state_dict().items()}

    def set_weights(self, weights: dict[str, torch.Tensor]) -> None:
        """Load online weights from `get_weights` (the target net is left unchanged)."""
        self.online.load_state_dict(weights)

    def state_dict(self) -> dict:
        """Networks, optimizer and counters."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "n_updates": self.n_updates,
            "update_credit": self._update_credit,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore from `state_dict` (an ensemble's also from the earlier per-member layout)."""
        optimizer = state["optimizer"]
        if any(key.startswith("members.") for key in state["online"]):
            optimizer = stacked_optimizer_state(optimizer, self.net_cfg.ensemble_size)
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(optimizer)
        for group in self.optimizer.param_groups:  # a checkpoint saved with another kernel
            group.update(self._adam_kernel())
        self.set_lr(self.cfg.lr)  # the current config's lr wins (the trainer then follows lr_at)
        self.n_updates = int(state["n_updates"])
        self._update_credit = float(state["update_credit"])
        self.generator.set_state(state["generator"])
        self._act_state = None

    def save(
        self, path: str | os.PathLike, extra: dict | None = None, state: dict | None = None
    ) -> None:
        """Write a checkpoint (format version, both configs, agent state, ``extra``) atomically;
        ``state``: an earlier `state_dict` of this agent to write instead of the current one.

        ``extra`` may hold tensors, numpy arrays and plain Python containers/scalars (e.g. an
        `EpisodeReplay.state_dict`, the episode counter, RNG states as arrays).
        """
        path = Path(path)
        data = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "dqn_config": asdict(self.cfg),
            "net_config": asdict(self.net_cfg),
            "seed": self.seed,
            "agent": self.state_dict() if state is None else state,
            "extra": dict(extra or {}),
        }
        tmp = path.with_name(path.name + ".tmp")
        buffer = io.BytesIO()  # serialise first: a failed write then raises OSError (disk
        torch.save(data, buffer)  # full), where torch's own file writer raises RuntimeError
        try:
            tmp.write_bytes(buffer.getbuffer())
            os.replace(tmp, path)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        finally:  # a failed write (disk full) leaves the previous checkpoint, and no .tmp
            tmp.unlink(missing_ok=True)

    def load(self, path: str | os.PathLike, strict_config: bool = True) -> dict:
        """Restore a checkpoint into this agent and return its ``extra`` dict.

        Raises CheckpointError (naming ``path``) if the file is missing, corrupt, not an agent
        checkpoint, or its network config differs from this agent's; with ``strict_config``
        a differing DQNConfig is an error too (otherwise the current DQNConfig is kept).
        """
        data = read_checkpoint(path)
        diff = _config_diff(data["net_config"], self.net_cfg)
        if diff:
            raise CheckpointError(f"checkpoint {path}: network config mismatch: " + "; ".join(diff))
        diff = _config_diff(data["dqn_config"], self.cfg)
        if strict_config and diff:
            raise CheckpointError(f"checkpoint {path}: DQN config mismatch: " + "; ".join(diff))
        try:
            self.load_state_dict(data["agent"])
        except (KeyError, RuntimeError, ValueError) as exc:
            msg = str(exc).splitlines()[0][:200]
            raise CheckpointError(f"checkpoint {path}: agent state does not load ({msg})") from None
        return data["extra"]

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike) -> tuple[DQNAgent, dict]:
        """Build an agent with the checkpoint's own configs; returns ``(agent, extra)``."""
        data = read_checkpoint(path)
        agent = cls(data["dqn_config"], data["net_config"], seed=int(data.get("seed", 0)))
        return agent, agent.load(path)
