"""Replay of whole episodes, sampled as fixed-length windows for a recurrent Q-network.

A sample is drawn by picking one stored transition uniformly at random (so long episodes
are sampled in proportion to their length) and taking it as the first *learning* step of
a window of ``burn_in + seq_len`` transitions::

    window position  0 ... burn_in-1 | burn_in ... burn_in+seq_len-1 | lookahead | (+1 obs)
                     burn-in         | learning steps (in the loss)   | n-step    |

Burn-in steps only warm up the LSTM state (R2D2, Kapturowski et al. 2019; Tram 2018 used
windows of 4 with the first 3 for warm-up). A window may start before the episode's first
step (zero padding, ``resets`` marks where the episode really starts, so the network
zeroes its LSTM state there exactly as when acting) and may run past its last step (zero
padding, ``valid`` = 0). ``valid`` is 1 only for real transitions in the learning part.
``lookahead`` = n - 1 extra transitions after the learning part carry the rewards and the
bootstrap observation of n-step targets; they are never in the loss themselves.

Two sampling options beyond the uniform draw (both off by default, see `DQNConfig`):
- prioritized sequence replay (R2D2): a window's first learning transition is drawn with
  probability ~ priority^alpha; new transitions get the largest priority seen so far, and the
  learner writes each sampled window's priority back (`update_priorities`). The batch carries
  importance weights (N P)^-beta / max, which the loss multiplies in;
- outcome-balanced terminal windows: a share of each batch is drawn from windows whose learning
  part contains an episode's last transition, with the same number per outcome (collision,
  success, timeout) present in the replay; their importance weight is 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class SequenceBatch:
    """A batch of replay windows; ``W = burn_in + seq_len`` transitions per window."""

    obs: torch.Tensor
    """(B, W+1, n_slots, n_features) float32: observation before each transition, plus the
    next-observation of the last one (zeros on padding)."""
    masks: torch.Tensor
    """(B, W+1, n_actions) bool: action mask of each observation (all False on padding)."""
    actions: torch.Tensor
    """(B, W) int64: action taken at each transition (0 on padding)."""
    rewards: torch.Tensor
    """(B, W) float32: reward of each transition (0 on padding)."""
    dones: torch.Tensor
    """(B, W) float32: 1 where the transition ends the episode in a terminal state (no bootstrap)
    (a timeout / truncation is 0: it bootstraps)."""
    ends: torch.Tensor
    """(B, W) float32: 1 where the transition is the episode's last (terminal or timeout)."""
    valid: torch.Tensor
    """(B, W) float32: 1 for real transitions in the learning part (burn-in, lookahead and
    padding are 0)."""
    resets: torch.Tensor
    """(B, W+1) bool: True at the window position of the episode's first observation."""
    burn_in: int
    """Number of leading window positions that only warm up the LSTM state."""
    lookahead: int = 0
    """Number of trailing transitions that only feed n-step targets (n - 1)."""
    weights: torch.Tensor | None = None
    """(B,) float32 importance weights of a prioritized draw (None: all 1)."""
    slots: np.ndarray | None = None
    """(B, 2) int64: (ring slot, first learning step) of each window, for `update_priorities`."""

    @property
    def seq_len(self) -> int:
        """Number of learning steps per window."""
        return self.actions.shape[1] - self.burn_in - self.lookahead


class EpisodeReplay:
    """Ring buffer of the last ``capacity_episodes`` episodes."""

    def __init__(
        self,
        capacity_episodes: int,
        obs_shape: tuple[int, int] = (4, 8),
        n_actions: int = 6,
        priority_alpha: float = 0.0,
        priority_beta: float = 0.0,
    ):
        """``priority_alpha`` > 0 turns on prioritized sampling (0 = uniform)."""
        if capacity_episodes < 1:
            raise ValueError(f"capacity_episodes must be >= 1, got {capacity_episodes}")
        self.capacity = int(capacity_episodes)
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.n_actions = int(n_actions)
        self.alpha, self.beta = float(priority_alpha), float(priority_beta)
        self._episodes: list[dict[str, np.ndarray | bool]] = []
        self._lengths = np.zeros(self.capacity, dtype=np.int64)
        self._outcomes = np.full(self.capacity, "", dtype=object)  # per slot, for balancing
        self._prio = np.zeros((self.capacity, 1))  # [slot, step] priority^alpha; 0 past the end
        self._max_prio = 1.0
        self._next = 0  # slot the next episode overwrites once the buffer is full
        self.episodes_added = 0

    @property
    def prioritized(self) -> bool:
        return self.alpha > 0

    def __len__(self) -> int:
        """Number of stored transitions."""
        return int(self._lengths.sum())

    @property
    def n_episodes(self) -> int:
        """Number of stored episodes."""
        return len(self._episodes)

    def add_episode(
        self,
        obs: np.ndarray,
        masks: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: bool,
        outcome: str = "",
    ) -> None:
        """Store one episode of T >= 1 transitions.

        Args:
            obs: (T+1, *obs_shape); ``obs[T]`` is the observation after the last action.
            masks: (T+1, n_actions) bool action masks of those observations.
            actions: (T,) actions taken.
            rewards: (T,) rewards received.
            terminated: True if the episode ended in a terminal state (collision, success):
                its last transition does not bootstrap. False for a timeout / truncation:
                the last transition bootstraps from ``obs[T]``.
            outcome: "success", "collision" or "timeout" (groups for balanced sampling).
        """
        obs = np.asarray(obs, dtype=np.float32)
        masks = np.asarray(masks, dtype=bool)
        actions = np.asarray(actions, dtype=np.int64)
        rewards = np.asarray(rewards, dtype=np.float32)
        t = actions.shape[0] if actions.ndim == 1 else -1
        if t < 1:
            raise ValueError(f"actions must be a non-empty 1-D array, got shape {actions.shape}")
        if obs.shape != (t + 1, *self.obs_shape):
            raise ValueError(f"obs must have shape {(t + 1, *self.obs_shape)}, got {obs.shape}")
        if masks.shape != (t + 1, self.n_actions):
            raise ValueError(f"masks must have shape {(t + 1, self.n_actions)}, got {masks.shape}")
        if rewards.shape != (t,):
            raise ValueError(f"rewards must have shape {(t,)}, got {rewards.shape}")
        if actions.min() < 0 or actions.max() >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {actions}")
        if not masks[np.arange(t), actions].all():
            bad = int(np.flatnonzero(~masks[np.arange(t), actions])[0])
            raise ValueError(f"action {actions[bad]} at step {bad} is masked off")
        ep = {
            "obs": obs.copy(),
            "masks": masks.copy(),
            "actions": actions.copy(),
            "rewards": rewards.copy(),
            "terminated": bool(terminated),
            "outcome": str(outcome),
        }
        if len(self._episodes) < self.capacity:
            slot = len(self._episodes)
            self._episodes.append(ep)
        else:
            slot = self._next
            self._episodes[slot] = ep
            self._next = (self._next + 1) % self.capacity
        self._lengths[slot] = t
        self._outcomes[slot] = str(outcome)
        if t > self._prio.shape[1]:  # grow the priority table to the longest episode
            self._prio = np.pad(self._prio, ((0, 0), (0, t - self._prio.shape[1])))
        self._prio[slot] = 0.0
        self._prio[slot, :t] = self._max_prio**self.alpha
        self.episodes_added += 1

    def update_priorities(self, slots: np.ndarray, priorities: np.ndarray) -> None:
        """Set the priority of each window's first learning transition (``batch.slots``)."""
        priorities = np.maximum(np.asarray(priorities, dtype=np.float64), 1e-6)
        self._prio[slots[:, 0], slots[:, 1]] = priorities**self.alpha
        self._max_prio = max(self._max_prio, float(priorities.max()))

    def _draw_starts(self, batch_size: int, rng: np.random.Generator):
        """(ring slot, first learning step, importance weight) of each window."""
        n = len(self._episodes)
        if not self.prioritized:
            cum = np.cumsum(self._lengths[:n])
            flat = rng.integers(0, cum[-1], size=batch_size)
            slot = np.searchsorted(cum, flat, side="right")
            first = flat - np.concatenate(([0], cum[:-1]))[slot]
            return slot, first, np.ones(batch_size)
        cum = np.cumsum(self._prio[:n].ravel())
        flat = np.searchsorted(cum, rng.random(batch_size) * cum[-1], side="right")
        flat = np.minimum(flat, cum.size - 1)
        p = self._prio[:n].ravel()[flat] / cum[-1]
        weights = (len(self) * p) ** -self.beta
        slot, first = np.divmod(flat, self._prio.shape[1])
        return slot, first, weights / weights.max()

    def _draw_terminal(self, count: int, seq_len: int, rng: np.random.Generator):
        """Windows whose learning part holds an episode's last transition, outcome-balanced."""
        outcomes = self._outcomes[: len(self._episodes)]
        names = sorted(set(outcomes))
        groups = [np.flatnonzero(outcomes == name) for name in names]
        slot = np.array([rng.choice(groups[i]) for i in rng.integers(len(names), size=count)])
        t = self._lengths[slot]
        lo = np.maximum(t - seq_len, 0)
        first = lo + (rng.random(count) * (t - lo)).astype(np.int64)
        return slot.astype(np.int64), first, np.ones(count)

    def sample(
        self,
        batch_size: int,
        seq_len: int,
        burn_in: int,
        rng: np.random.Generator,
        lookahead: int = 0,
        terminal_share: float = 0.0,
    ) -> SequenceBatch:
        """Sample ``batch_size`` windows: ``round(terminal_share * batch_size)`` of them
        outcome-balanced terminal windows, the rest with their learning part starting at a
        uniform (or, if prioritized, a prioritized) transition."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay")
        if seq_len < 1 or burn_in < 0 or lookahead < 0:
            raise ValueError(
                f"need seq_len >= 1, burn_in >= 0, lookahead >= 0, got "
                f"{seq_len}, {burn_in}, {lookahead}"
            )
        w = burn_in + seq_len + lookahead
        n_terminal = int(round(terminal_share * batch_size))
        starts = [self._draw_starts(batch_size - n_terminal, rng)]
        if n_terminal:
            starts.append(self._draw_terminal(n_terminal, seq_len, rng))
        ep_idx, first, is_weights = (np.concatenate(parts) for parts in zip(*starts, strict=True))

        obs = np.zeros((batch_size, w + 1, *self.obs_shape), dtype=np.float32)
        masks = np.zeros((batch_size, w + 1, self.n_actions), dtype=bool)
        actions = np.zeros((batch_size, w), dtype=np.int64)
        rewards = np.zeros((batch_size, w), dtype=np.float32)
        dones = np.zeros((batch_size, w), dtype=np.float32)
        ends = np.zeros((batch_size, w), dtype=np.float32)
        valid = np.zeros((batch_size, w), dtype=np.float32)
        resets = np.zeros((batch_size, w + 1), dtype=bool)
        for b in range(batch_size):
            ep = self._episodes[ep_idx[b]]
            t = int(self._lengths[ep_idx[b]])
            s = int(first[b]) - burn_in  # episode step at window position 0
            # observations: episode indices [max(s,0), min(s+w, t)] inclusive
            o_lo, o_hi = max(s, 0), min(s + w, t) + 1
            obs[b, o_lo - s : o_hi - s] = ep["obs"][o_lo:o_hi]
            masks[b, o_lo - s : o_hi - s] = ep["masks"][o_lo:o_hi]
            # transitions: episode indices [max(s,0), min(s+w, t))
            a_lo, a_hi = o_lo, min(s + w, t)
            actions[b, a_lo - s : a_hi - s] = ep["actions"][a_lo:a_hi]
            rewards[b, a_lo - s : a_hi - s] = ep["rewards"][a_lo:a_hi]
            valid[b, max(a_lo - s, burn_in) : min(a_hi - s, burn_in + seq_len)] = 1.0
            if a_hi == t:
                ends[b, t - 1 - s] = 1.0
                dones[b, t - 1 - s] = float(ep["terminated"])
            if s <= 0:
                resets[b, -s] = True
        return SequenceBatch(
            obs=torch.from_numpy(obs),
            masks=torch.from_numpy(masks),
            actions=torch.from_numpy(actions),
            rewards=torch.from_numpy(rewards),
            dones=torch.from_numpy(dones),
            ends=torch.from_numpy(ends),
            valid=torch.from_numpy(valid),
            resets=torch.from_numpy(resets),
            burn_in=int(burn_in),
            lookahead=int(lookahead),
            weights=torch.from_numpy(is_weights.astype(np.float32)) if self.prioritized else None,
            slots=np.stack([ep_idx, first], axis=1).astype(np.int64),
        )

    def state_dict(self) -> dict:
        """Everything needed to restore the buffer (numpy arrays and Python scalars; picklable).

        Episodes are kept in their ring slots, so a restored buffer of the same capacity
        samples exactly the same windows from the same ``rng`` state.
        """
        return {
            "capacity": self.capacity,
            "obs_shape": self.obs_shape,
            "n_actions": self.n_actions,
            "episodes_added": self.episodes_added,
            "next": self._next,
            "episodes": [dict(ep) for ep in self._episodes],
            "priorities": self._prio[: len(self._episodes)].copy(),
            "max_priority": self._max_prio,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore from `state_dict` (this buffer's capacity wins if it differs)."""
        if tuple(state["obs_shape"]) != self.obs_shape or state["n_actions"] != self.n_actions:
            raise ValueError(
                f"replay shape mismatch: saved obs_shape={tuple(state['obs_shape'])}, "
                f"n_actions={state['n_actions']}; this buffer {self.obs_shape}, {self.n_actions}"
            )
        episodes = state["episodes"]
        n, nxt = len(episodes), int(state["next"])
        oldest_first = [episodes[(nxt + i) % n] for i in range(n)]
        self._episodes = []
        self._lengths[:] = 0
        self._next = 0
        for ep in oldest_first:
            self.add_episode(
                ep["obs"],
                ep["masks"],
                ep["actions"],
                ep["rewards"],
                bool(ep["terminated"]),
                str(ep.get("outcome", "")),
            )
        if int(state["capacity"]) == self.capacity:  # same ring layout as when saved
            self._episodes = [dict(ep) for ep in episodes]
            self._lengths[:n] = [ep["actions"].shape[0] for ep in episodes]
            self._outcomes[:n] = [str(ep.get("outcome", "")) for ep in episodes]
            self._next = nxt
            if "priorities" in state:  # older checkpoints: every transition at priority 1
                prio = np.asarray(state["priorities"], dtype=np.float64)
                self._prio = np.zeros((self.capacity, max(prio.shape[1], 1)))
                self._prio[:n, : prio.shape[1]] = prio
                self._max_prio = float(state["max_priority"])
        self.episodes_added = int(state["episodes_added"])
