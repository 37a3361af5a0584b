"""GATraj's Laplace mixture decoder: one LSTM rolled out per mode from the refined agent state."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pns_backbones.common import MLP, init_weights
from torch import Tensor, nn

__all__ = ["LaplaceMDNDecoder"]


class LaplaceMDNDecoder(nn.Module):
    """The official ``laplace_decoder.GRUDecoder`` (an LSTM despite the name), HiVT-style.

    ``mode = ReLU(LN(Linear(x_encoded)))`` gives ``M`` mode embeddings; a single shared LSTM starts
    from the refined state ``(h, c)`` of each agent and is fed its constant mode embedding for
    ``T_f`` steps; per step, ``loc = MLP(out)`` (the position relative to the last observation,
    not cumulated) and ``scale = ELU(MLP(out)) + 1 + min_scale``; the mode logits are
    ``pi = MLP(MLP([h, mode]))``. The social context enters only through ``(h, c)`` and ``pi``.

    This is the PnS fusion site of GATraj: the refined successor encoding is the explicit argument
    ``h``, so an adapter can replace it.

    Initialisation: :func:`pns_backbones.common.init_weights` (xavier Linear, unit LayerNorm,
    xavier/orthogonal LSTM with forget bias 1), as ``self.apply(init_weights)`` in the official code.

    Args:
        hidden_dim: width ``D`` (64).
        num_modes: number of mixture components ``M`` (20).
        pred_len: number of future steps ``T_f`` (12).
        min_scale: added to the Laplace scale (1e-3).

    Shapes:
        ``h, c [N, D]`` refined LSTM state, ``x_encoded [N, D]`` → ``loc [N, M, T_f, 2]``,
        ``scale [N, M, T_f, 2]``, ``pi [N, M]`` (logits).
    """

    def __init__(self, hidden_dim: int = 64, num_modes: int = 20, pred_len: int = 12, min_scale: float = 1e-3) -> None:
        super().__init__()
        self.hidden_dim, self.num_modes, self.pred_len, self.min_scale = hidden_dim, num_modes, pred_len, min_scale
        self.mode_proj = MLP(hidden_dim, num_modes * hidden_dim)  # multihead_proj_global
        self.lstm = nn.LSTM(hidden_dim, hidden_dim, batch_first=True)
        self.loc = MLP(hidden_dim, 2, hidden_dim=hidden_dim)
        self.scale = MLP(hidden_dim, 2, hidden_dim=hidden_dim)
        self.pi = nn.Sequential(MLP(2 * hidden_dim, hidden_dim), MLP(hidden_dim, 1, hidden_dim=hidden_dim))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.apply(init_weights)

    def forward(self, h: Tensor, c: Tensor, x_encoded: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        n, m, d, t = h.shape[0], self.num_modes, self.hidden_dim, self.pred_len
        mode = self.mode_proj(x_encoded).view(n, m, d)  # [N, M, D]
        pi = self.pi(torch.cat([h[:, None].expand(n, m, d), mode], dim=-1)).squeeze(-1)  # [N, M]
        steps = mode.reshape(n * m, 1, d).expand(n * m, t, d).contiguous()
        h0 = h.repeat_interleave(m, dim=0)[None]  # agent-major, same order as ``mode``
        c0 = c.repeat_interleave(m, dim=0)[None]
        out, _ = self.lstm(steps, (h0.contiguous(), c0.contiguous()))  # [N*M, T_f, D]
        loc = self.loc(out).view(n, m, t, 2)
        scale = (F.elu(self.scale(out), alpha=1.0) + 1.0 + self.min_scale).view(n, m, t, 2)
        return loc, scale, pi

    def extra_repr(self) -> str:
        return f"hidden_dim={self.hidden_dim}, num_modes={self.num_modes}, pred_len={self.pred_len}"
