"""Fast recurrences for the backbones: LSTM / GRU roll-outs with constant input and a GRU with a hand-written backward.

GATraj's and LAformer's decoders feed every mode's embedding unchanged at each of the ``T_f`` steps, so
the input projection ``W_ih x + b`` is the same at every step: it is computed once per sequence here
instead of ``T_f`` times (``nn.LSTM`` / ``nn.GRU`` project the expanded ``[R, T_f, D]`` input), and the
recurrence only multiplies the state. The weights are the ``nn.LSTM`` / ``nn.GRU`` module's own
(layer 0, PyTorch's gate order: LSTM ``i, f, g, o``; GRU ``r, z, n``), so state dicts are unchanged.

LSTM (GATraj's decoder), two forms of the same maths:

- :func:`lstm_rollout`: autograd-friendly (out-of-place ops), for the rows whose gradient is needed;
- :func:`lstm_rollout_` (trailing underscore): in place, for ``torch.no_grad`` / inference only (fewer
  temporaries, contiguous transposed weights; refuses to run when autograd would record it).

GRU (LAformer's subgraphs, decoder and refinement): :func:`gru_recurrence`, any per-step or constant
input gates, with a hand-written backward in eager mode; :func:`gru_layers` runs a whole multi-layer
``nn.GRU`` through it.

All return the hidden states **time-major**, ``[T, R, D]`` (contiguous), so per-step heads run on
one contiguous block. They agree with ``nn.LSTM`` / ``nn.GRU`` on the expanded input to float rounding
(``≈ 1e-6``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pns_plugin.core.errors import InputError, StateError

__all__ = [
    "LSTM", "lstm_weights", "lstm_input_gates", "lstm_rollout", "lstm_rollout_", "gru_input_gates",
    "gru_recurrence", "gru_layers",
]


def _no_autograd(*tensors: Tensor) -> None:
    if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
        raise StateError("the in-place roll-out is for no_grad / inference; use the out-of-place one")


# --------------------------------------------------------------------------------------------- LSTM
def lstm_weights(lstm: nn.Module) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Layer 0 of ``lstm`` as ``(weight_ih [4D, D_in], weight_hh [4D, D], bias_ih [4D], bias_hh [4D])``.

    The roll-outs take tensors rather than the module, so ``torch.compile`` can trace them (Dynamo does
    not trace ``nn.LSTM`` itself).
    """
    return lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0


def lstm_input_gates(weights: tuple[Tensor, Tensor, Tensor, Tensor], x: Tensor) -> Tensor:
    """``[..., 4D]`` = ``x W_ih^T + b_ih + b_hh`` for a constant input ``x [..., D_in]`` (``weights``:
    :func:`lstm_weights`).

    The two biases are added one after the other, not summed first: under ``torch.compile`` the
    gradients of ``b_ih + b_hh`` come back as one tensor shared by both parameters, and an in-place
    gradient clip then scales it twice.
    """
    return torch.nn.functional.linear(x, weights[0], weights[2]) + weights[3]


def lstm_rollout(gates_in: Tensor, h0: Tensor, c0: Tensor, weight_hh: Tensor, steps: int | None = None,
                 final_cell: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """``T`` LSTM steps (autograd-friendly) given the input gates.

    Args:
        gates_in: ``[R, 4D]`` a constant input's gates (:func:`lstm_input_gates`; both biases included)
            or ``[T, R, 4D]`` one per step.
        h0, c0: ``[R, D]`` initial state.
        weight_hh: ``[4D, D]`` the recurrent weight (``weight_hh_l0``).
        steps: ``T`` (required for a constant input).
        final_cell: also return the last cell state ``c_T [R, D]``.

    Returns:
        ``[T, R, D]`` hidden states (the LSTM's output sequence, time-major), and ``c_T`` when asked.
    """
    steps = gates_in.shape[0] if gates_in.dim() == 3 else int(steps)
    d = h0.shape[-1]
    w = weight_hh.t().contiguous()
    h, c, out = h0, c0, []
    for t in range(steps):
        g = torch.addmm(gates_in if gates_in.dim() == 2 else gates_in[t], h, w)
        i, f = torch.sigmoid(g[:, :d]), torch.sigmoid(g[:, d : 2 * d])
        c = f * c + i * torch.tanh(g[:, 2 * d : 3 * d])
        h = torch.sigmoid(g[:, 3 * d :]) * torch.tanh(c)
        out.append(h)
    out = torch.stack(out, dim=0)
    return (out, c) if final_cell else out


def _ifog(x: Tensor, d: int) -> Tensor:
    """Rows of an LSTM weight / bias reordered from PyTorch's ``i, f, g, o`` to ``i, f, o, g``."""
    return torch.cat([x[: 2 * d], x[3 * d :], x[2 * d : 3 * d]])


def lstm_rollout_(weights: tuple[Tensor, Tensor, Tensor], x: Tensor, h0: Tensor, c0: Tensor, steps: int,
                  group: int = 1, step_input: Tensor | None = None) -> Tensor:
    """In-place LSTM roll-out with a constant input (no autograd), with shared initial states.

    The gates are reordered to ``i, f, o, g`` (one sigmoid over three gates, one tanh) and the
    recurrent weight is transposed once, so each step is one ``addmm`` on contiguous operands and four
    in-place element-wise passes.

    Args:
        weights: :func:`lstm_weights`.
        x: ``[R, D_in]`` the constant input of each row.
        h0, c0: ``[R / group, D]``: row ``r`` of the roll-out starts from state ``r // group`` (GATraj's
            20 modes of one agent share its state), so the first step's recurrent product is computed
            once per state, not once per row.
        steps: ``T``.
        group: rows per initial state.
        step_input: ``[T, R / group, D_in]`` optional, added to the input of every row of its group at
            step ``t`` (the input is then ``x_r + step_input[t, r // group]``; its projection is computed
            once per group and step).

    Returns:
        ``[T, R, D]``.
    """
    weight_ih, weight_hh, bias_ih, bias_hh = weights
    _no_autograd(x, h0, c0, weight_hh)
    r, d = x.shape[0], h0.shape[-1]
    out = x.new_empty(steps, r, d)
    if steps == 0 or r == 0:
        return out
    w = _ifog(weight_hh, d).t().contiguous()  # [D, 4D]
    gates_in = torch.addmm(_ifog(bias_ih + bias_hh, d), x, _ifog(weight_ih, d).t())
    step_gates = None
    if step_input is not None:
        _no_autograd(step_input)
        step_gates = torch.matmul(step_input, _ifog(weight_ih, d).t())  # [T, R / group, 4D], no bias
    g = (gates_in.view(-1, group, 4 * d) + (h0 @ w)[:, None]).view(r, 4 * d)
    c = c0.repeat_interleave(group, dim=0) if group > 1 else c0.clone()  # always a copy (updated in place)
    tanh_c = torch.empty_like(c)
    for t in range(steps):
        if t:  # into the same buffers: a fresh multi-MB tensor per step costs page faults
            torch.addmm(gates_in, out[t - 1], w, out=g)
        if step_gates is not None:
            g.view(-1, group, 4 * d).add_(step_gates[t][:, None])
        g[:, : 3 * d].sigmoid_()  # i, f, o
        g[:, 3 * d :].tanh_()  # g
        c.mul_(g[:, d : 2 * d]).addcmul_(g[:, :d], g[:, 3 * d :])
        torch.mul(g[:, 2 * d : 3 * d], torch.tanh(c, out=tanh_c), out=out[t])
    return out


class LSTM(nn.Module):
    """A one-layer, batch-first LSTM that ``torch.compile`` can trace; otherwise exactly ``nn.LSTM``.

    Dynamo does not trace ``nn.LSTM`` (every access to one is a graph break). This module has the same
    parameters (``weight_ih_l0 [4H, D_in]``, ``weight_hh_l0 [4H, H]``, ``bias_ih_l0``, ``bias_hh_l0``
    ``[4H]``: same names, order and default initialisation, so state dicts and seeded models are
    unchanged), the same call (``lstm(x [B, T, D_in], (h0, c0) [1, B, H]) → (out [B, T, H], (h_n, c_n))``)
    and in eager mode the same kernel (``torch.lstm``, as ``nn.LSTM``); under ``torch.compile`` it runs
    the step loop of :func:`lstm_rollout` instead.

    Args:
        input_size: ``D_in``.
        hidden_size: ``H``.
    """

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.input_size, self.hidden_size = input_size, hidden_size
        self.weight_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size))
        self.bias_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """``nn.LSTM``'s default: every parameter ``U(−1/√H, 1/√H)``, in parameter order."""
        bound = 1.0 / self.hidden_size**0.5 if self.hidden_size > 0 else 0.0
        for weight in self.parameters():
            nn.init.uniform_(weight, -bound, bound)

    def forward(self, x: Tensor, state: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        b, h_size = x.shape[0], self.hidden_size
        if state is None:
            zeros = x.new_zeros(1, b, h_size)
            state = (zeros, zeros)
        if torch.compiler.is_compiling():
            gates = lstm_input_gates(lstm_weights(self), x.transpose(0, 1))  # [T, B, 4H]
            out, c_n = lstm_rollout(gates, state[0][0], state[1][0], self.weight_hh_l0, final_cell=True)  # [T, B, H]
            return out.transpose(0, 1), (out[-1][None], c_n[None])
        weights = (self.weight_ih_l0, self.weight_hh_l0, self.bias_ih_l0, self.bias_hh_l0)
        out, h_n, c_n = torch.lstm(x, state, weights, True, 1, 0.0, self.training, False, True)
        return out, (h_n, c_n)

    def extra_repr(self) -> str:
        return f"{self.input_size}, {self.hidden_size}, batch_first=True"


# --------------------------------------------------------------------------------------------- GRU
def gru_input_gates(gru: nn.GRU, x: Tensor) -> Tensor:
    """``[..., 3D]`` = ``x W_ih^T + b_ih`` of layer 0 for a constant input ``x [..., D_in]``."""
    return torch.nn.functional.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)


# ------------------------------------------------------------------------------------- GRU, hand-written backward
class _GRURecurrence(torch.autograd.Function):
    """``T`` GRU steps given the input gates; the backward is written out (see :func:`gru_recurrence`)."""

    @staticmethod
    def forward(ctx, gates_in: Tensor, h0: Tensor, weight_hh: Tensor, bias_hh: Tensor, steps: int,
                mask: Tensor | None) -> Tensor:
        r, d = h0.shape
        constant = gates_in.dim() == 2
        w = weight_hh.t().contiguous()
        out = h0.new_empty(steps, r, d)
        gh_all, rz_all, n_all = h0.new_empty(steps, r, 3 * d), h0.new_empty(steps, r, 2 * d), h0.new_empty(steps, r, d)
        h = h0
        for t in range(steps):
            gi = gates_in if constant else gates_in[t]
            gh = torch.addmm(bias_hh, h, w, out=gh_all[t])  # [R, 3D] = W_hh h + b_hh
            rz = torch.add(gi[:, : 2 * d], gh[:, : 2 * d], out=rz_all[t]).sigmoid_()
            n = torch.addcmul(gi[:, 2 * d :], rz[:, :d], gh[:, 2 * d :], out=n_all[t]).tanh_()
            if mask is None:
                h = torch.addcmul(n, rz[:, d:], h - n, out=out[t])
            else:  # a step that is not valid keeps the state
                h = torch.where(mask[t, :, None], torch.addcmul(n, rz[:, d:], h - n), h, out=out[t])
        ctx.save_for_backward(h0, weight_hh, out, gh_all, rz_all, n_all, mask)
        ctx.constant = constant
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: Tensor):
        h0, weight_hh, out, gh_all, rz_all, n_all, mask = ctx.saved_tensors
        steps, r, d = out.shape
        grad_out = grad_out.contiguous() if grad_out is not None else torch.zeros_like(out)
        rr, z = rz_all[..., :d], rz_all[..., d:]
        # the per-step Jacobian factors, for all steps at once:
        #   a = gi_n + r ⊙ gh_n, n = tanh(a), h' = n + z ⊙ (h − n), σ' = σ (1 − σ)
        da_dh = (1 - z) * (1 - n_all * n_all)  # ∂L/∂a = ∂L/∂h' ⊙ da_dh
        dr_da = gh_all[..., 2 * d :] * rr * (1 - rr)  # ∂L/∂pre_r = ∂L/∂a ⊙ dr_da
        dz_dh = torch.empty_like(n_all)  # ∂L/∂pre_z = ∂L/∂h' ⊙ dz_dh, with dz_dh = (h − n) z (1 − z)
        torch.sub(h0, n_all[0], out=dz_dh[0])
        torch.sub(out[:-1], n_all[1:], out=dz_dh[1:])
        dz_dh.mul_(z * (1 - z))
        dgh = out.new_empty(steps, r, 3 * d)  # ∂L/∂(W_hh h + b_hh); its r/z part is that of the input gates
        dgi_n = out.new_empty(steps, r, d)
        keep = None if mask is None else mask[..., None].to(out.dtype)  # [T, R, 1]
        dh = torch.zeros_like(h0)
        for t in range(steps - 1, -1, -1):
            dh = dh + grad_out[t]
            carry = None
            if keep is not None:  # h_t = m h'_t + (1 − m) h_{t−1}
                carry = dh * (1 - keep[t])
                dh = dh * keep[t]
            da = torch.mul(dh, da_dh[t], out=dgi_n[t])
            torch.mul(da, dr_da[t], out=dgh[t, :, :d])
            torch.mul(dh, dz_dh[t], out=dgh[t, :, d : 2 * d])
            torch.mul(da, rr[t], out=dgh[t, :, 2 * d :])
            dh = torch.addmm(dh * z[t], dgh[t], weight_hh)
            if carry is not None:
                dh += carry
        need_gi, need_h0, need_w, need_b = ctx.needs_input_grad[:4]
        flat = dgh.view(steps * r, 3 * d)
        d_w = None
        if need_w:  # Σ_t ∂gh_t^T h_{t−1}, without concatenating h0 and the outputs
            d_w = torch.addmm(dgh[0].t() @ h0, flat[r:].t(), out[:-1].reshape((steps - 1) * r, d)) if steps > 1 \
                else dgh[0].t() @ h0
        d_b = flat.sum(0) if need_b else None
        d_gates = None
        if need_gi:  # the r/z part is dgh's; the n part is ∂L/∂a (dgh is no longer needed: reuse it)
            dgh[..., 2 * d :] = dgi_n
            d_gates = dgh.sum(0) if ctx.constant else dgh
        return d_gates, dh if need_h0 else None, d_w, d_b, None, None


def gru_recurrence(gates_in: Tensor, h0: Tensor, weight_hh: Tensor, bias_hh: Tensor,
                   steps: int | None = None, mask: Tensor | None = None) -> Tensor:
    """``T`` steps of PyTorch's GRU recurrence given the input gates, with autograd.

    Eager mode uses a hand-written backward (per step: element-wise terms and one ``[R, 3D] × [3D, D]``
    product; the weight gradient is one product over all steps) instead of recording ~10 autograd
    nodes per step; under ``torch.compile`` the plain step loop is traced instead.

    Args:
        gates_in: ``[T, R, 3D]`` (``x_t W_ih^T + b_ih`` per step) or ``[R, 3D]`` (a constant input).
        h0: ``[R, D]``.
        weight_hh: ``[3D, D]``; bias_hh: ``[3D]``.
        steps: ``T`` (required for a constant input).
        mask: ``[T, R]`` bool, optional: at a ``False`` step the state is carried over unchanged (the
            step is skipped, as if the sequence had been packed without it).

    Returns:
        ``[T, R, D]`` hidden states (at a skipped step: the carried state).
    """
    steps = gates_in.shape[0] if gates_in.dim() == 3 else int(steps)
    if torch.compiler.is_compiling():
        return _gru_steps(gates_in, h0, weight_hh, bias_hh, steps, mask)
    return _GRURecurrence.apply(gates_in, h0, weight_hh, bias_hh, steps, mask)


def _gru_steps(gates_in: Tensor, h0: Tensor, weight_hh: Tensor, bias_hh: Tensor, steps: int,
               mask: Tensor | None = None) -> Tensor:
    d = h0.shape[-1]
    w = weight_hh.t()
    h, out = h0, []
    for t in range(steps):
        gi = gates_in if gates_in.dim() == 2 else gates_in[t]
        gh = torch.addmm(bias_hh, h, w)
        rz = torch.sigmoid(gi[:, : 2 * d] + gh[:, : 2 * d])
        n = torch.tanh(gi[:, 2 * d :] + rz[:, :d] * gh[:, 2 * d :])
        new = n + rz[:, d:] * (h - n)
        h = new if mask is None else torch.where(mask[t, :, None], new, h)
        out.append(h)
    return torch.stack(out, dim=0)


def gru_layers(gru: nn.GRU, x: Tensor, h0: Tensor | None = None, mask: Tensor | None = None) -> Tensor:
    """Every layer of a (unidirectional, batch-first, dropout-free) ``nn.GRU`` via :func:`gru_recurrence`.

    Args:
        gru: the module (its weights are used).
        x: ``[T, R, D_in]`` **time-major** input.
        h0: ``[layers, R, D]`` or ``None`` (zeros).
        mask: ``[T, R]`` bool valid steps, optional (every layer skips the invalid ones).

    Returns:
        ``[T, R, D]`` the top layer's hidden states (``nn.GRU``'s output sequence, time-major).
    """
    if gru.bidirectional or (gru.dropout and gru.training and gru.num_layers > 1):
        raise InputError("gru_layers: unidirectional GRUs without inter-layer dropout only")
    steps, r = x.shape[:2]
    d = gru.hidden_size
    for layer in range(gru.num_layers):
        w_ih, w_hh = getattr(gru, f"weight_ih_l{layer}"), getattr(gru, f"weight_hh_l{layer}")
        b_ih, b_hh = getattr(gru, f"bias_ih_l{layer}"), getattr(gru, f"bias_hh_l{layer}")
        gates = torch.nn.functional.linear(x, w_ih, b_ih)  # [T, R, 3D], one product for all steps
        start = x.new_zeros(r, d) if h0 is None else h0[layer]
        x = gru_recurrence(gates, start, w_hh, b_hh, mask=mask)
    return x
