"""The paper's recurrent Q-network with per-car shared weights, and Q-masking.

Structure (Tram et al. 2019, section "Deep Q-Network"; Tram et al. 2018)::

    h1_i = tanh(W1 xi_i + b1)              per car slot i, W1 shared by all slots
    h2_i = tanh(W2 h1_i + b2)              per car slot i, W2 shared by all slots
    h3   = tanh(sum_i W3i h2_i + b3)       per-slot weights W3i
    h4_t = LSTM(h3_t | h4_{t-1})
    Q    = WQ h4 + b4                      then masked, see `masked_q`

With ``dueling`` (beyond the paper; Wang et al. 2016) the head is split into a state value
and advantages, ``Q = V(h4) + A(h4) - mean_a A(h4)``, which learns the shared value of all
actions from every transition and leaves the head only the differences between them.

``sum_i W3i h2_i`` is computed as one ``Linear(n_slots * hidden_2, hidden_3)`` on the
concatenated slot outputs: its weight matrix is ``[W31 | W32 | W33 | W34]``, so the
product with ``[h2_1; h2_2; h2_3; h2_4]`` is exactly the sum (see `QNetwork.slot_weight`).

Q-masking: the paper writes ``Q = (WQ h4 + b4) o Q_mask`` with a 0/1 mask. A pointwise
product puts a masked action at Q = 0, which still wins ``argmax`` whenever every allowed
action has a negative Q-value (common here: collisions give -1 and most shaping terms are
negative). We therefore *fill* masked entries with ``-inf`` (`masked_q`), which excludes
them from every argmax / max, both when acting and in the bootstrap target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from rlmpc_sumo.errors import ConfigError

LSTMState = tuple[torch.Tensor, torch.Tensor]
"""``(h, c)``, each of shape ``(1, B, lstm_size)`` (PyTorch's LSTM layout)."""

_ACTIVATIONS = {"tanh": torch.tanh, "relu": torch.relu}


@dataclass(frozen=True)
class QNetConfig:
    """Shape of the Q-network (paper, Fig. "Network"; widths are stand-ins, docs/design.md)."""

    n_slots: int = 4
    """Number of observed-car slots (paper: up to four cars)."""
    n_features: int = 8
    """Features per slot: [p_e, v_e, a_e, delta_e, p_n, v_n, a_n, delta_n] (paper)."""
    hidden_1: int = 64
    """Width of the first shared per-slot layer h1 (stand-in, docs/design.md)."""
    hidden_2: int = 64
    """Width of the second shared per-slot layer h2 (stand-in, docs/design.md)."""
    hidden_3: int = 64
    """Width of the merging layer h3 = act(sum_i W3i h2_i + b3) (stand-in, docs/design.md)."""
    lstm_size: int = 64
    """Hidden size of the LSTM layer h4 (stand-in, docs/design.md)."""
    n_actions: int = 6
    """Q-values: take way, give way, follow car slot 1..4 (paper)."""
    activation: str = "tanh"
    """Activation of h1, h2, h3: "tanh" (paper) or "relu"."""
    dueling: bool = False
    """Dueling head Q = V + A - mean(A) (beyond the paper, Wang et al. 2016); False = WQ h4."""
    ensemble_size: int = 1
    """Independent Q-networks trained on the same replay, acting on their mean Q (beyond the
    paper, `QEnsemble`); 1 = the paper's single network."""

    # configs saved before these fields existed ran with these values (config.from_dict); each
    # entry is kept for the committed runs whose saved config lacks the key
    LEGACY_VALUES: ClassVar[dict] = {
        "dueling": False,  # the first results (full_e10000, reduced_s123_e1500, crossing_reading)
        # one network: every run without an ensemble (protocol_v2, mpc_exact_e10000,
        # confirm_mpc_single, the learner ablations without "ensemble3" in their name)
        "ensemble_size": 1,
    }

    def __post_init__(self) -> None:
        for name in ("n_slots", "n_features", "hidden_1", "hidden_2", "hidden_3"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"QNetConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lstm_size < 1 or self.n_actions < 1 or self.ensemble_size < 1:
            raise ConfigError("QNetConfig.lstm_size, n_actions and ensemble_size must be >= 1")
        if self.activation not in _ACTIVATIONS:
            raise ConfigError(
                f"QNetConfig.activation must be one of {sorted(_ACTIVATIONS)}, "
                f"got {self.activation!r}"
            )


def masked_q(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Return ``q`` with ``-inf`` wherever ``mask`` is False (broadcasting over leading dims).

    Filling (instead of the paper's multiplication by a 0/1 mask) guarantees a masked action
    never wins an argmax, even when all allowed Q-values are negative. A row with no allowed
    action becomes all ``-inf``; callers that take a max must guard against that
    (`rlmpc_sumo.agent.dqn.td_targets` does).
    """
    mask = torch.as_tensor(mask, dtype=torch.bool, device=q.device)
    return q.masked_fill(~mask, float("-inf"))


class QNetwork(nn.Module):
    """Recurrent Q-network: shared per-slot MLP, per-slot merge, LSTM, linear Q head."""

    def __init__(self, cfg: QNetConfig | None = None, generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg or QNetConfig()
        c = self.cfg
        self._act = _ACTIVATIONS[c.activation]
        self.slot_1 = nn.Linear(c.n_features, c.hidden_1)  # W1, b1 (shared)
        self.slot_2 = nn.Linear(c.hidden_1, c.hidden_2)  # W2, b2 (shared)
        self.merge = nn.Linear(c.n_slots * c.hidden_2, c.hidden_3)  # [W31..W34], b3
        self.lstm = nn.LSTM(c.hidden_3, c.lstm_size, batch_first=True)
        self.head = nn.Linear(c.lstm_size, c.n_actions)  # WQ, b4 (advantages if dueling)
        self.value = nn.Linear(c.lstm_size, 1) if c.dueling else None
        self.reset_parameters(generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """PyTorch's default init (U(-1/sqrt(fan_in), +1/sqrt(fan_in))), drawn from ``generator``.

        Drawing from an explicit generator keeps initialisation independent of the global
        torch RNG, so an agent's weights depend only on its seed.
        """
        layers = (self.slot_1, self.slot_2, self.merge, self.head)
        for lin in layers + ((self.value,) if self.value is not None else ()):
            bound = 1.0 / math.sqrt(lin.in_features)
            nn.init.uniform_(lin.weight, -bound, bound, generator=generator)
            nn.init.uniform_(lin.bias, -bound, bound, generator=generator)
        bound = 1.0 / math.sqrt(self.cfg.lstm_size)
        for p in self.lstm.parameters():
            nn.init.uniform_(p, -bound, bound, generator=generator)

    def slot_weight(self, i: int) -> torch.Tensor:
        """W3i, the ``(hidden_3, hidden_2)`` block of the merge weight acting on slot ``i``."""
        h2 = self.cfg.hidden_2
        return self.merge.weight[:, i * h2 : (i + 1) * h2]

    def slot_features(self, obs: torch.Tensor) -> torch.Tensor:
        """h2 of every slot: ``(..., n_slots, n_features) -> (..., n_slots, hidden_2)``."""
        return self._act(self.slot_2(self._act(self.slot_1(obs))))

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """h3: ``(..., n_slots, n_features) -> (..., hidden_3)``."""
        h2 = self.slot_features(obs)
        return self._act(self.merge(h2.flatten(start_dim=-2)))

    def initial_state(self, batch_size: int) -> LSTMState:
        """A zero LSTM state for ``batch_size`` sequences."""
        z = torch.zeros(1, batch_size, self.cfg.lstm_size, device=self.head.weight.device)
        return (z, z.clone())

    def forward(
        self,
        obs: torch.Tensor,
        state: LSTMState | None = None,
        resets: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """Q-values for sequences of observations.

        Args:
            obs: ``(B, T, n_slots, n_features)`` float32.
            state: LSTM state entering step 0, or None for a zero state.
            resets: optional ``(B, T)`` bool; where True the LSTM state of that sequence is
                zeroed *before* step t is processed (an episode starts at step t). Used by
                replay windows that begin with padding before the episode's first step.

        Returns:
            ``q`` of shape ``(B, T, n_actions)`` (unmasked) and the LSTM state after step T-1.
        """
        if obs.dim() != 4:
            raise ValueError(f"obs must be (B, T, n_slots, n_features), got {tuple(obs.shape)}")
        b, t = obs.shape[:2]
        x = self.features(obs)  # (B, T, hidden_3)
        if state is None:
            state = self.initial_state(b)
        if resets is None or t == 0:
            out, state = self.lstm(x, state)
            return self.q_head(out), state
        resets = resets.to(torch.bool)
        # Split the sequence at every step where some sequence resets; run the fused LSTM on
        # each segment, zeroing the state of the resetting sequences at the boundaries.
        cut_steps = torch.nonzero(resets.any(dim=0)).flatten().tolist()
        bounds = sorted({0, *cut_steps, t})
        outs = []
        h, c = state
        for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
            keep = (~resets[:, start]).to(h.dtype).view(1, b, 1)
            h, c = h * keep, c * keep
            out, (h, c) = self.lstm(x[:, start:stop], (h, c))
            outs.append(out)
        return self.q_head(torch.cat(outs, dim=1)), (h, c)

    def member_q(
        self,
        obs: torch.Tensor,
        state: LSTMState | None = None,
        resets: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """`forward` with a member axis of size 1: ``(B, T, 1, n_actions)`` (see `QEnsemble`)."""
        q, state = self(obs, state, resets)
        return q.unsqueeze(-2), state

    def clip_member_grad_norms(self, max_norm: float) -> None:
        """Clip the gradient norm of all parameters (one member; see `QEnsemble`)."""
        torch.nn.utils.clip_grad_norm_(self.parameters(), max_norm)

    def q_head(self, h4: torch.Tensor) -> torch.Tensor:
        """Q from the LSTM output: WQ h4 + b4, or V + A - mean(A) with the dueling head."""
        q = self.head(h4)
        if self.value is None:
            return q
        return self.value(h4) + q - q.mean(dim=-1, keepdim=True)


class StackedLinear(nn.Module):
    """``K`` independent ``nn.Linear`` layers as one: weight ``(K, out, in)``, bias ``(K, out)``.

    One batched matrix product (``baddbmm``) serves all members, where K separate layers made
    K calls: for the acting step (one observation) the calls' overhead was the whole cost.
    """

    def __init__(self, layers: list[nn.Linear]):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([lin.weight.detach() for lin in layers]))
        self.bias = nn.Parameter(torch.stack([lin.bias.detach() for lin in layers]))

    def forward(self, x: torch.Tensor, gain: float = 1.0) -> torch.Tensor:
        """``(K, N, in) -> (K, N, out)``: member k's layer on member k's rows, times ``gain``
        (a power of two: the product's scaling is exact, so it equals the scaled weights')."""
        b = self.bias.unsqueeze(1)
        return torch.baddbmm(b, x, self.weight.transpose(1, 2), beta=gain, alpha=gain)

    def shared(self, x: torch.Tensor, gain: float = 1.0) -> torch.Tensor:
        """``(N, in) -> (K, N, out)``: every member's layer on the same rows (one product)."""
        k, n_out, n_in = self.weight.shape
        w, b = self.weight.reshape(k * n_out, n_in), self.bias.reshape(k * n_out)
        y = torch.addmm(b, x, w.t(), beta=gain, alpha=gain)
        return y.view(-1, k, n_out).transpose(0, 1)


class StackedLSTM(nn.Module):
    """``K`` independent one-layer LSTMs with PyTorch's parameters, stacked, and their cell
    written out: ``weight_ih_l0`` ``(K, 4H, in)``, ``weight_hh_l0`` ``(K, 4H, H)``, biases
    ``(K, 4H)``, gates in PyTorch's order (input, forget, cell, output).

    The cell runs step by step with one batched product per step for all members; a reset
    zeroes a sequence's state before its step, so a batch needs no splitting at resets.
    """

    def __init__(self, lstms: list[nn.LSTM]):
        super().__init__()
        for name in ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0"):
            stacked = torch.stack([getattr(lstm, name).detach() for lstm in lstms])
            self.register_parameter(name, nn.Parameter(stacked))

    def forward(
        self,
        x: torch.Tensor,
        state: LSTMState,
        resets: torch.Tensor | None,
        saved: dict | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """``x`` ``(K, T, B, in)`` (step-major: a step's rows are contiguous), state ``(K, B,
        H)`` each, resets ``(B, T)`` or None -> the outputs ``(K, T, B, H)`` and the state
        after step T-1 (`input_gates`, then `run`)."""
        keep, cut = reset_steps(resets, x.shape[1], x.dtype)
        outs: list[torch.Tensor] = []
        state = self.run(self.input_gates(x), state, keep, cut, outs, saved)
        return torch.stack(outs, dim=1), state

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """The input's part of the gates with both biases: ``(K, T, B, in) -> (K, T, B, 4H)``."""
        k, t, b, n_in = x.shape
        bias = (self.bias_ih_l0 + self.bias_hh_l0).unsqueeze(1)
        x_gates = torch.baddbmm(bias, x.reshape(k, t * b, n_in), self.weight_ih_l0.transpose(1, 2))
        return x_gates.view(k, t, b, -1)

    def run(
        self,
        x_gates: torch.Tensor,
        state: LSTMState,
        keep: torch.Tensor | None,
        cut: list[bool],
        outs: list[torch.Tensor],
        saved: dict | None = None,
    ) -> LSTMState:
        """The cell over the steps of ``x_gates`` (`input_gates`), from ``state``; each step's
        output is appended to ``outs``, the state after the last step returned. ``keep``
        ``(T, B, 1)`` and ``cut`` (`reset_steps`) zero a sequence's state before its step.
        With ``saved`` (a dict) each step's entering state, gates and tanh(c) are appended
        to its lists for a hand-written backward (ensemble_grad.py); the values are the same."""
        keys = ("h_prev", "c_prev", "sig", "g", "tanh_c")
        steps = None if saved is None else [saved.setdefault(key, []) for key in keys]
        w_hh = self.weight_hh_l0.transpose(1, 2)
        h, c = state
        n_h = self.weight_hh_l0.shape[-1]
        for step, x_step in enumerate(x_gates.unbind(1)):
            if cut[step]:
                h, c = h * keep[step], c * keep[step]
            gates = torch.baddbmm(x_step, h, w_hh)
            sig = torch.sigmoid(gates)  # one call for three gates
            i, f, _, o = sig.chunk(4, dim=-1)
            g = torch.tanh(gates[..., 2 * n_h : 3 * n_h])
            h_prev, c_prev = h, c
            c = f * c + i * g
            tanh_c = torch.tanh(c)
            h = o * tanh_c
            outs.append(h)
            if steps is not None:
                for kept, value in zip(steps, (h_prev, c_prev, sig, g, tanh_c), strict=True):
                    kept.append(value)
        return h, c


def reset_steps(
    resets: torch.Tensor | None, t: int, dtype: torch.dtype
) -> tuple[torch.Tensor | None, list[bool]]:
    """``keep`` ``(T, B, 1)``, 0 where a sequence's state is zeroed before the step, and
    ``cut``, the steps where some sequence is (elsewhere ``keep`` is all ones)."""
    if resets is None:
        return None, [False] * t
    resets = resets.to(torch.bool)
    return (~resets).to(dtype).t()[..., None], resets.any(dim=0).tolist()


class QEnsemble(nn.Module):
    """``ensemble_size`` independent `QNetwork` members; Q is their mean (beyond the paper).

    Members share nothing but the data: each has its own initial weights (drawn one after
    the other from the same generator) and, in the learner, its own TD targets from its own
    target member (dqn.py). Acting on the mean Q of independently trained networks removed
    most of the seed-to-seed failures in results/protocol_v2/ensemble; this trains the
    members inside one run, on one replay (Osband et al. 2016, Bootstrapped DQN, found random
    initialisation alone diverse enough; Anschel et al. 2017 average Q-networks likewise).

    The members are built as `QNetwork`s (the same draws as separate networks), then their
    parameters are stacked along a leading member axis, so that one batched product runs
    every member (`StackedLinear`, `StackedLSTM`): the same model as K networks run one after
    the other, to float rounding. A state-dict key is a `QNetwork` key whose tensor has the
    member axis first; checkpoints of the earlier layout (``members.k.<key>``) still load.

    The LSTM state stacks the members' states: ``(h, c)`` each ``(ensemble_size, B, lstm)``.
    """

    def __init__(self, cfg: QNetConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        self._act = _ACTIVATIONS[cfg.activation]
        members = [QNetwork(cfg, generator) for _ in range(cfg.ensemble_size)]
        # registered in QNetwork's parameter order: the earlier layout's optimizer state maps
        # onto these parameters (`stacked_optimizer_state`)
        self.slot_1 = StackedLinear([m.slot_1 for m in members])
        self.slot_2 = StackedLinear([m.slot_2 for m in members])
        self.merge = StackedLinear([m.merge for m in members])
        self.lstm = StackedLSTM([m.lstm for m in members])
        self.head = StackedLinear([m.head for m in members])
        self.value = StackedLinear([m.value for m in members]) if cfg.dueling else None
        self.hand_backward = True  # False: autograd's backward (the tests' reference)
        self.register_load_state_dict_pre_hook(_stack_member_keys)

    def member_q(
        self,
        obs: torch.Tensor,
        state: LSTMState | None = None,
        resets: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """Every member's Q: ``(B, T, ensemble_size, n_actions)`` and the stacked state.

        With gradients on (the learner's pass), the gradients come from a hand-written
        backward (`ensemble_grad.EnsemblePass`): the same Q, at a fraction of autograd's
        time over the step-by-step cell; its final state then carries no gradient."""
        if obs.dim() != 4:
            raise ValueError(f"obs must be (B, T, n_slots, n_features), got {tuple(obs.shape)}")
        c, k = self.cfg, self.cfg.ensemble_size
        b = obs.shape[0]
        if state is None:
            z = obs.new_zeros(k, b, c.lstm_size)
            state = (z, z.clone())
        if self._hand_backward(state):
            q, state = self._ensemble_pass(obs, state, resets, 0)
        else:
            q, state = self.member_q_stacked(obs, state, resets)
        return q.permute(2, 1, 0, 3), state

    def learner_q(self, obs: torch.Tensor, resets: torch.Tensor, burn_in: int) -> torch.Tensor:
        """The learner's online Q ``(B, T - burn_in, K, n_actions)`` of windows whose first
        ``burn_in`` steps only warm up the LSTM state (no Q, no gradient through them): one
        pass over the whole window, the values of a no-grad `member_q` over the burn-in
        followed by `member_q` from its state (dqn.py `DQNAgent.compute_td`)."""
        k, b = self.cfg.ensemble_size, obs.shape[0]
        z = obs.new_zeros(k, b, self.cfg.lstm_size)
        state = (z, z.clone())
        if not self._hand_backward(state):
            if burn_in > 0:
                with torch.no_grad():
                    _, state = self.member_q(obs[:, :burn_in], resets=resets[:, :burn_in])
            return self.member_q(obs[:, burn_in:], state, resets[:, burn_in:])[0]
        q, _ = self._ensemble_pass(obs, state, resets, burn_in)
        return q.permute(2, 1, 0, 3)

    def _ensemble_pass(self, obs, state, resets, burn_in: int):
        from rlmpc_sumo.agent.ensemble_grad import EnsemblePass

        params = self.parameters()
        q, h, c = EnsemblePass.apply(self, obs, state, resets, burn_in, *params)
        return q, (h, c)

    def _hand_backward(self, state: LSTMState) -> bool:
        """Whether this pass takes the hand-written backward: gradients on, the paper's tanh
        (its derivative is written out), no gradient wanted into the entering state."""
        return (
            self.hand_backward
            and torch.is_grad_enabled()
            and self.cfg.activation == "tanh"
            and not (state[0].requires_grad or state[1].requires_grad)
            and self.head.weight.requires_grad
        )

    def member_q_stacked(
        self,
        obs: torch.Tensor,
        state: LSTMState,
        resets: torch.Tensor | None,
        saved: dict | None = None,
        burn_in: int = 0,
    ) -> tuple[torch.Tensor, LSTMState]:
        """`member_q`'s values, step-major, ``(K, T - burn_in, B, n_actions)`` (no Q for the
        first ``burn_in`` steps); with ``saved`` (a dict) the layers' outputs are kept there
        for the backward. Every layer's rows are in (step, sequence, slot) order, so that a
        step's rows (the LSTM's) and the rows after the burn-in (the backward's) are
        contiguous blocks; a row's values do not depend on its place."""
        c, k = self.cfg, self.cfg.ensemble_size
        b, t = obs.shape[:2]
        x_steps = obs.transpose(0, 1).reshape(t, b * c.n_slots, c.n_features)
        keep, cut = reset_steps(resets, t, obs.dtype)
        outs: list[torch.Tensor] = []
        layers = None if saved is None else {key: [] for key in ("x0", "h1", "h2", "h3")}
        for start, stop in step_chunks(t, burn_in, b * c.n_slots):
            n = stop - start
            x0 = x_steps[start:stop].reshape(-1, c.n_features)  # (n*B*S, F)
            h1 = self._layer(self.slot_1.shared, x0)  # (K, n*B*S, H1)
            h2 = self._layer(self.slot_2, h1)  # (K, n*B*S, H2)
            h3 = self._layer(self.merge, h2.reshape(k, n * b, -1))  # (K, n*B, H3)
            x_gates = self.lstm.input_gates(h3.view(k, n, b, -1))
            state = self.lstm.run(
                x_gates,
                state,
                keep[start:stop] if keep is not None else None,
                cut[start:stop],
                outs,
                saved,
            )
            if layers is not None:
                for key, value in zip(layers, (x0, h1, h2, h3), strict=True):
                    layers[key].append((start, value))
        h4 = torch.stack(outs[burn_in:], dim=1).view(k, (t - burn_in) * b, -1)  # (K, T'*B, H)
        q = self.head(h4)
        if self.value is not None:
            q = self.value(h4) + q - q.mean(dim=-1, keepdim=True)
        if saved is not None:
            saved.update(layers, h4=h4, burn_in=burn_in, keep=keep, cut=cut)
        return q.view(k, t - burn_in, b, -1), state

    def _layer(self, layer, x: torch.Tensor) -> torch.Tensor:
        """act(layer(x)); tanh as 2 sigmoid(2 z) - 1: the same function to float rounding
        (1e-7), at a third of the time of torch.tanh on this CPU (a quarter of the learner's
        time was tanh), with the 2 z from weights scaled by 2 (exact)."""
        if self.cfg.activation != "tanh":
            return self._act(layer(x))
        return torch.sigmoid(layer(x, gain=2.0)).mul(2.0).sub_(1.0)

    def forward(
        self,
        obs: torch.Tensor,
        state: LSTMState | None = None,
        resets: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """The members' mean Q ``(B, T, n_actions)`` (what the agent acts on) and the state."""
        q, state = self.member_q(obs, state, resets)
        return q.mean(dim=-2), state

    @torch.no_grad()
    def clip_member_grad_norms(self, max_norm: float) -> None:
        """Clip each member's gradient norm on its own, as
        ``torch.nn.utils.clip_grad_norm_`` does for one `QNetwork`."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        k = self.cfg.ensemble_size
        norms = torch.stack([torch.linalg.vector_norm(g.reshape(k, -1), dim=1) for g in grads])
        total = torch.linalg.vector_norm(norms, dim=0)  # (K,)
        coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
        if bool((coef == 1.0).all()):  # no member over the norm: x 1 changes nothing
            return
        for g in grads:
            g.mul_(coef.view(k, *[1] * (g.dim() - 1)))

    def member_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member ``k``'s weights as a `QNetwork` state dict (a copy)."""
        return {name: w[k].clone() for name, w in self.state_dict().items()}


def _stack_member_keys(_module, state_dict, prefix, *_args) -> None:
    """Load hook: the earlier layout's ``members.k.<key>`` tensors, stacked into ``<key>``."""
    old = sorted(
        (key for key in state_dict if key.startswith(prefix + "members.")),
        key=lambda key: int(key[len(prefix + "members.") :].split(".")[0]),
    )
    by_name: dict[str, list[torch.Tensor]] = {}
    for key in old:
        name = key[len(prefix + "members.") :].split(".", 1)[1]
        by_name.setdefault(name, []).append(state_dict.pop(key))
    for name, tensors in by_name.items():
        state_dict[prefix + name] = torch.stack(tensors)


def stacked_optimizer_state(state: dict, n_members: int) -> dict:
    """An optimizer state dict of the earlier ensemble layout (one entry per member and
    parameter, member by member) for the stacked parameters: each per-element state tensor
    stacked along the member axis; the per-parameter scalars (Adam's step) are the members'
    (all equal: every member steps at every update)."""
    (group,) = state["param_groups"]
    per_member = len(group["params"]) // n_members
    stacked = {}
    for j in range(per_member):
        entries = [state["state"][group["params"][k * per_member + j]] for k in range(n_members)]
        stacked[j] = {
            key: torch.stack([e[key] for e in entries]) if _is_array(value) else value
            for key, value in entries[0].items()
        }
    return {"state": stacked, "param_groups": [{**group, "params": list(range(per_member))}]}


def _is_array(value) -> bool:
    return isinstance(value, torch.Tensor) and value.dim() > 0


CHUNK_ROWS = 512
"""[rows] per member of the slot layers' batched products, in whole steps: on this CPU the
layers' tensors then stay in the core's cache (a 10-step window of 32 sequences in one
product took 1.7x the time of the same rows in chunks). A row's values do not depend on
the chunk it is computed in."""


def step_chunks(t: int, burn_in: int, rows_per_step: int) -> list[tuple[int, int]]:
    """``(start, stop)`` step ranges covering ``0..t`` of at most `CHUNK_ROWS` rows (at
    least one step each), none across the end of the burn-in."""
    size = max(1, CHUNK_ROWS // rows_per_step)
    chunks = []
    for first, last in ((0, burn_in), (burn_in, t)):
        chunks += [(a, min(a + size, last)) for a in range(first, last, size)]
    return chunks


def build_q_network(cfg: QNetConfig, generator: torch.Generator | None = None) -> nn.Module:
    """A `QNetwork`, or a `QEnsemble` when ``cfg.ensemble_size > 1``; both offer `member_q`."""
    return QEnsemble(cfg, generator) if cfg.ensemble_size > 1 else QNetwork(cfg, generator)
