"""The Q-ensemble's learner pass with a hand-written backward (`EnsemblePass`).

Autograd through `StackedLSTM`'s step-by-step cell records a dozen small nodes a step, and
its backward runs them one by one; with the tanh layers written as 2 sigmoid(2 z) - 1 it
also multiplies by the gains. Here the forward is `QEnsemble.member_q_stacked` itself (the
same values, bit for bit), which keeps the layers' outputs and each step's gates; the
backward then runs per step only what the recurrence needs (the gate gradients and one
product dh_prev = dgates W_hh) and takes every weight gradient after the loop, one batched
product over all steps. The float order differs from autograd's (sums over steps in one
product, tanh' as 1 - y^2): the gradients agree to float rounding
(tests/unit/test_ensemble_backward.py). No gradient flows into the observations (never
needed) nor through the entering and final LSTM states (`QEnsemble._hand_backward`).
"""

from __future__ import annotations

import torch


class EnsemblePass(torch.autograd.Function):
    """``apply(net, obs, state, resets, burn_in, *net.parameters())`` -> ``q`` ``(K, B,
    T - burn_in, A)`` and the final ``h``, ``c`` (no gradient through them nor through the
    burn-in steps)."""

    @staticmethod
    def forward(ctx, net, obs, state, resets, burn_in, *params):
        saved: dict = {}
        q, (h, c) = net.member_q_stacked(obs, state, resets, saved, burn_in)
        ctx.net, ctx.saved = net, saved
        ctx.save_for_backward(*params)  # the version check: no weight changed before backward
        ctx.mark_non_differentiable(h, c)
        return q, h, c

    @staticmethod
    def backward(ctx, dq, _dh, _dc):
        ctx.saved_tensors  # noqa: B018 (raises if a weight changed in place since forward)
        grads = ensemble_grads(ctx.net, ctx.saved, dq)
        ctx.saved = None
        return (None, None, None, None, None, *grads)


def ensemble_grads(net, saved: dict, dq: torch.Tensor) -> list[torch.Tensor]:
    """The gradients of every parameter of ``net`` (in `parameters()` order) from the
    gradient ``dq`` ``(K, T', B, A)`` of the stacked Q of one `member_q_stacked` pass over
    T = T' + burn_in steps. The layers below the LSTM go back chunk by chunk, as the
    forward ran them (`network.step_chunks`), their weight gradients summed over the chunks."""
    k, t, b, n_actions = dq.shape
    bi = saved["burn_in"]
    head_grads, dh4 = _head_grads(net, dq.reshape(k, t * b, n_actions), saved["h4"])
    d_gates, (d_w_hh, d_bias) = _lstm_grads(net.lstm, saved, dh4.view(k, t, b, -1))
    sums: dict[str, torch.Tensor] = {}
    chunks = zip(*(saved[key] for key in ("x0", "h1", "h2", "h3")), strict=True)
    for (start, x0), (_, h1), (_, h2), (_, h3) in chunks:
        if start < bi:  # a burn-in chunk: no gradient
            continue
        first = (start - bi) * b
        d_chunk = d_gates[:, first : first + h3.shape[1]]  # (K, n*B, 4H)
        _add(sums, "w_ih", torch.bmm(d_chunk.transpose(1, 2), h3))
        d_pre3 = _tanh_grad(torch.bmm(d_chunk, net.lstm.weight_ih_l0), h3)
        _add_linear(sums, "merge", d_pre3, h2.view(k, h3.shape[1], -1))
        d_pre2 = _tanh_grad(torch.bmm(d_pre3, net.merge.weight).view(h2.shape), h2)
        h1 = h1.contiguous()  # slot_1's rows come member-interleaved
        _add_linear(sums, "slot_2", d_pre2, h1)
        d_pre1 = _tanh_grad(torch.bmm(d_pre2, net.slot_2.weight), h1)
        _add_linear(sums, "slot_1", d_pre1, x0.expand(k, *x0.shape))
    layers = [sums[f"{name}.{p}"] for name in ("slot_1", "slot_2", "merge") for p in "wb"]
    lstm_grads = [sums["w_ih"], d_w_hh, d_bias, d_bias.clone()]  # b_ih + b_hh: one sum
    return [*layers, *lstm_grads, *head_grads]


def _add(sums: dict[str, torch.Tensor], key: str, value: torch.Tensor) -> None:
    if key in sums:
        sums[key].add_(value)
    else:
        sums[key] = value


def _add_linear(sums: dict, name: str, d_out: torch.Tensor, x: torch.Tensor) -> None:
    """Add a chunk's `_linear_grads` of layer ``name`` to ``sums``."""
    d_w, d_b = _linear_grads(d_out, x)
    _add(sums, f"{name}.w", d_w)
    _add(sums, f"{name}.b", d_b)


def _tanh_grad(dy: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """d pre from d y for y = tanh(pre): dy (1 - y^2)."""
    return torch.addcmul(dy, dy * y, y, value=-1.0)


def _linear_grads(d_out: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weight ``(K, out, in)`` and bias ``(K, out)`` gradients of a `StackedLinear` from the
    gradient of its output ``(K, N, out)`` and its input ``(K, N, in)``."""
    return torch.bmm(d_out.transpose(1, 2), x), d_out.sum(dim=1)


def _head_grads(net, dq: torch.Tensor, h4: torch.Tensor):
    """The head's (and the dueling value's) gradients, and the gradient of h4."""
    if net.value is None:
        return _linear_grads(dq, h4), torch.bmm(dq, net.head.weight)
    d_value = dq.sum(dim=-1, keepdim=True)  # Q = V + A - mean(A)
    d_adv = dq - dq.mean(dim=-1, keepdim=True)
    dh4 = torch.baddbmm(torch.bmm(d_value, net.value.weight), d_adv, net.head.weight)
    return (*_linear_grads(d_adv, h4), *_linear_grads(d_value, h4)), dh4


def _lstm_grads(lstm, saved: dict, dh4: torch.Tensor):
    """Backward through time of `StackedLSTM` over the steps after the burn-in: the gates'
    gradient ``(K, T'*B, 4H)`` (step-major rows) and those of ``weight_hh`` and of the
    biases, from the gradient of its outputs ``(K, T', B, H)``.

    The factors that do not depend on the recurrence (the gates' derivatives) are computed
    for all steps at once; the loop keeps what does: dh, dc and dh_prev = dgates W_hh."""
    k, t, b, n_h = dh4.shape
    bi = saved["burn_in"]  # steps that get no gradient (their state enters detached)

    def steps(key: str) -> torch.Tensor:
        return torch.stack(saved[key][bi:], dim=1)

    sig = steps("sig").view(k, t, b, 4, n_h)
    g, tanh_c = steps("g"), steps("tanh_c")
    d_sig = sig * (1.0 - sig)  # sigmoid' of the gates (the cell slot unused)
    i, f, o = sig[:, :, :, 0], sig[:, :, :, 1], sig[:, :, :, 3]
    to_dc = o * (1.0 - tanh_c * tanh_c)  # dc += dh o tanh'(c)
    to_do = tanh_c * d_sig[:, :, :, 3]  # d o_pre = dh tanh(c) sigmoid'
    to_difg = torch.empty(k, t, b, 3, n_h, dtype=dh4.dtype)  # d [i, f, g]_pre = dc [...]
    torch.mul(g, d_sig[:, :, :, 0], out=to_difg[:, :, :, 0])
    torch.mul(steps("c_prev"), d_sig[:, :, :, 1], out=to_difg[:, :, :, 1])
    torch.mul(i, 1.0 - g * g, out=to_difg[:, :, :, 2])
    d_gates = torch.empty(k, t, b, 4, n_h, dtype=dh4.dtype)
    w_hh, keep, cut = lstm.weight_hh_l0, saved["keep"], saved["cut"]
    per_step = zip(*(x.unbind(1) for x in (dh4, to_dc, to_difg, to_do, f, d_gates)), strict=True)
    dh_next = dc_next = None
    for step, (dh4_t, to_dc_t, to_difg_t, to_do_t, f_t, d_gates_t) in reversed(
        list(enumerate(per_step))
    ):
        dh = dh4_t if dh_next is None else dh4_t + dh_next
        dc = dh * to_dc_t if dc_next is None else torch.addcmul(dc_next, dh, to_dc_t)
        torch.mul(dc.unsqueeze(2), to_difg_t, out=d_gates_t[:, :, :3])
        torch.mul(dh, to_do_t, out=d_gates_t[:, :, 3])
        if step == 0:
            break
        dh_next = torch.bmm(d_gates_t.view(k, b, 4 * n_h), w_hh)
        dc_next = dc * f_t
        if cut[bi + step]:  # the state entering this step was zeroed where a sequence reset
            dh_next.mul_(keep[bi + step])
            dc_next.mul_(keep[bi + step])
    d_gates = d_gates.view(k, t * b, 4 * n_h)
    h_prev = steps("h_prev").view(k, t * b, n_h)
    return d_gates, (torch.bmm(d_gates.transpose(1, 2), h_prev), d_gates.sum(dim=1))
