"""GATraj's Laplace mixture decoder: one LSTM rolled out per mode from the refined agent state."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from pns_backbones.common import MLP, init_weights
from pns_backbones.common.laplace import best_mode
from pns_backbones.common.recurrent import LSTM, lstm_input_gates, lstm_rollout, lstm_rollout_, lstm_weights
from torch import Tensor, nn

from pns_plugin.core.errors import InputError

__all__ = ["LaplaceMDNDecoder", "MDNPrediction", "DECODER_CHUNK_ROWS"]

#: Sequences (agent × mode) rolled out at once when no gradient is recorded: bounds the decoder's
#: temporary memory for any scene size (a 10,000-agent scene is 200,000 sequences).
DECODER_CHUNK_ROWS = 1 << 14


class MDNPrediction(NamedTuple):
    """``loc, scale [N, M, T_f, 2]`` and ``pi [N, M]`` (logits): what :class:`LaplaceMDNDecoder` returns."""

    loc: Tensor
    scale: Tensor
    pi: Tensor


class LaplaceMDNDecoder(nn.Module):
    """The official ``laplace_decoder.GRUDecoder`` (an LSTM despite the name), HiVT-style.

    ``mode = ReLU(LN(Linear(x_encoded)))`` gives ``M`` mode embeddings; a single shared LSTM starts
    from the refined state ``(h, c)`` of each agent and is fed its constant mode embedding for
    ``T_f`` steps; per step, ``loc = MLP(out)`` (the position relative to the last observation,
    not cumulated) and ``scale = ELU(MLP(out)) + 1 + min_scale``; the mode logits are
    ``pi = MLP(MLP([h, mode]))``. The social context enters only through ``(h, c)`` and ``pi``.

    ``step_input [N, T_f, D]`` (optional, ``None`` in the backbone alone) is added to the LSTM's input
    at each step, ``mode + step_input[:, t]``: the paper form of PnS feeds ``MLP([h^i ; X^K_t])`` there.

    This is the PnS fusion site of GATraj: the refined successor encoding is the explicit argument
    ``h``, so an adapter can replace it.

    Initialisation: :func:`pns_backbones.common.init_weights` (xavier Linear, unit LayerNorm,
    xavier/orthogonal LSTM with forget bias 1), as ``self.apply(init_weights)`` in the official code.

    How it is computed (the maths above, unchanged; outputs equal the plain ``nn.LSTM`` form to float
    rounding, ``tests/test_training_equivalence.py``):

    * the input of every step is the same mode embedding, so its LSTM input projection is computed
      once per sequence (:mod:`pns_backbones.common.recurrent`), and the first recurrent product once
      per agent (its 20 modes share ``(h, c)``);
    * without autograd (inference) the ``N · M`` sequences are rolled out in chunks of
      :data:`DECODER_CHUNK_ROWS`, so the memory stays bounded for any scene;
    * in training, given the ``target``, only the modes that the MDN loss differentiates carry a
      graph: the Laplace NLL reads the best mode of each agent (minimum ADE, chosen on detached
      locations) and the classification term reads only ``pi``. So all ``N · M`` sequences are rolled
      out without autograd, the best mode of each agent is chosen with
      :func:`~pns_backbones.common.best_mode` (the rule :func:`~pns_backbones.common.mdn_loss`
      applies), and those ``N`` sequences are rolled out again with autograd; their values enter the
      returned ``loc`` / ``scale`` as ``+ (x − x.detach())``, so the values are exactly the no-grad
      ones (the loss picks the same mode) and the gradient is that of the dense computation (the
      other modes' ``loc`` / ``scale`` would get zero gradient from that loss anyway). A loss that
      differentiates every mode's ``loc`` / ``scale`` must call the decoder without ``target``:
      then every sequence carries a graph (the original ``nn.LSTM`` computation).

    Args:
        hidden_dim: width ``D`` (64).
        num_modes: number of mixture components ``M`` (20).
        pred_len: number of future steps ``T_f`` (12).
        min_scale: added to the Laplace scale (1e-3).

    Shapes:
        ``h, c [N, D]`` refined LSTM state, ``x_encoded [N, D]``, optional ``target [N, T_f, 2]``
        (positions relative to the last observation), ``target_mask [N, T_f]`` and ``step_input
        [N, T_f, D]`` →
        :class:`MDNPrediction` ``(loc [N, M, T_f, 2], scale [N, M, T_f, 2], pi [N, M])``.
    """

    def __init__(self, hidden_dim: int = 64, num_modes: int = 20, pred_len: int = 12, min_scale: float = 1e-3) -> None:
        super().__init__()
        self.hidden_dim, self.num_modes, self.pred_len, self.min_scale = hidden_dim, num_modes, pred_len, min_scale
        self.mode_proj = MLP(hidden_dim, num_modes * hidden_dim)  # multihead_proj_global
        self.lstm = LSTM(hidden_dim, hidden_dim)  # nn.LSTM that torch.compile can trace
        self.loc = MLP(hidden_dim, 2, hidden_dim=hidden_dim)
        self.scale = MLP(hidden_dim, 2, hidden_dim=hidden_dim)
        self.pi = nn.Sequential(MLP(2 * hidden_dim, hidden_dim), MLP(hidden_dim, 1, hidden_dim=hidden_dim))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.apply(init_weights)

    def forward(self, h: Tensor, c: Tensor, x_encoded: Tensor, target: Tensor | None = None,
                target_mask: Tensor | None = None, step_input: Tensor | None = None) -> MDNPrediction:
        n, m, d = h.shape[0], self.num_modes, self.hidden_dim
        if step_input is not None and tuple(step_input.shape) != (n, self.pred_len, d):
            raise InputError(f"LaplaceMDNDecoder: step_input must be [N, T_f, D] = [{n}, {self.pred_len}, {d}], "
                             f"got {list(step_input.shape)}")
        mode = self.mode_proj(x_encoded).view(n, m, d)  # [N, M, D]
        pi = self.pi(torch.cat([h[:, None].expand(n, m, d), mode], dim=-1)).squeeze(-1)  # [N, M]
        tracked = mode.requires_grad or h.requires_grad or c.requires_grad or self.lstm.weight_hh_l0.requires_grad
        tracked = tracked or (step_input is not None and step_input.requires_grad)
        if not (torch.is_grad_enabled() and tracked):
            return MDNPrediction(*self._rollout_no_grad(mode, h, c, step_input), pi)
        if target is None:
            return MDNPrediction(*self._rollout_dense(mode, h, c, step_input), pi)
        with torch.no_grad():
            loc, scale = self._rollout_no_grad(mode, h, c, step_input)
            best = best_mode(loc, target, target_mask)  # [N], the mode the NLL of mdn_loss reads
        idx = torch.arange(n, device=h.device)
        weights = lstm_weights(self.lstm)
        gates = lstm_input_gates(weights, mode[idx, best])  # [N, 4D]
        if step_input is not None:  # the per-step input's projection (no bias: the constant part has both)
            gates = gates + F.linear(step_input, weights[0]).transpose(0, 1)  # [T_f, N, 4D]
        out = lstm_rollout(gates, h, c, weights[1], self.pred_len)  # [T_f, N, D]
        loc_best = self.loc(out).transpose(0, 1)  # [N, T_f, 2]
        scale_best = self._scale(out).transpose(0, 1)
        loc = loc.index_put((idx, best), loc_best - loc_best.detach(), accumulate=True)
        scale = scale.index_put((idx, best), scale_best - scale_best.detach(), accumulate=True)
        return MDNPrediction(loc, scale, pi)

    def _scale(self, out: Tensor) -> Tensor:
        return F.elu(self.scale(out), alpha=1.0) + 1.0 + self.min_scale

    def _rollout_no_grad(self, mode: Tensor, h: Tensor, c: Tensor,
                         step_input: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``loc, scale [N, M, T_f, 2]`` without autograd, :data:`DECODER_CHUNK_ROWS` sequences at a time
        (in one piece under ``torch.compile``: a loop over a data-dependent count would specialise the
        graph on ``N`` and recompile it for every batch)."""
        n, m, d, t = h.shape[0], self.num_modes, self.hidden_dim, self.pred_len
        with torch.no_grad():
            weights = lstm_weights(self.lstm)
            rows = mode.reshape(n * m, d)  # agent-major
            steps = None if step_input is None else step_input.transpose(0, 1)  # [T_f, N, D]
            if torch.compiler.is_compiling():
                out = lstm_rollout_(weights, rows, h, c, t, group=m, step_input=steps)  # [T_f, N·M, D]
                return (self.loc(out).transpose(0, 1).reshape(n, m, t, 2),
                        self._scale(out).transpose(0, 1).reshape(n, m, t, 2))
            loc, scale = h.new_empty(n, m, t, 2), h.new_empty(n, m, t, 2)
            per_chunk = max(DECODER_CHUNK_ROWS // max(m, 1), 1)
            for a0 in range(0, n, per_chunk):
                a1 = min(a0 + per_chunk, n)
                out = lstm_rollout_(weights, rows[a0 * m : a1 * m], h[a0:a1], c[a0:a1], t, group=m,
                                    step_input=None if steps is None else steps[:, a0:a1])  # [T_f, r, D]
                loc[a0:a1] = self.loc(out).transpose(0, 1).reshape(a1 - a0, m, t, 2)
                scale[a0:a1] = self._scale(out).transpose(0, 1).reshape(a1 - a0, m, t, 2)
        return loc, scale

    def _rollout_dense(self, mode: Tensor, h: Tensor, c: Tensor,
                       step_input: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Every sequence with autograd: the original ``nn.LSTM`` over the expanded mode embeddings."""
        n, m, d, t = h.shape[0], self.num_modes, self.hidden_dim, self.pred_len
        if step_input is None:
            steps = mode.reshape(n * m, 1, d).expand(n * m, t, d).contiguous()
        else:
            steps = (mode[:, :, None, :] + step_input[:, None]).reshape(n * m, t, d)
        h0 = h.repeat_interleave(m, dim=0)[None]  # agent-major, same order as ``mode``
        c0 = c.repeat_interleave(m, dim=0)[None]
        out, _ = self.lstm(steps, (h0.contiguous(), c0.contiguous()))  # [N*M, T_f, D]
        return self.loc(out).view(n, m, t, 2), self._scale(out).view(n, m, t, 2)

    def extra_repr(self) -> str:
        return f"hidden_dim={self.hidden_dim}, num_modes={self.num_modes}, pred_len={self.pred_len}"
