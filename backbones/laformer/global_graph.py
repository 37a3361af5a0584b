"""LAformer's global interaction graph: two single-head ``D/2`` self-attention blocks, concatenated, masked.

Official ``GlobalGraphRes`` (``research/laformer.md`` §2.3) with two fixes:

- **Masking.** The official code builds its attention mask with ``mask[i][:L][:L].fill_(1)`` (rows
  sliced twice, ``L`` = the padded length), so the mask is all ones and padded slots — non-zero after
  L2A — are attended to: a sample's prediction depends on what else is in the batch. Here padded
  agents / lanes are masked out as keys (``-inf`` before the softmax) and their output rows are zero.
- **Key bias.** The official key projection is called as ``F.linear(x, key.weight)``, so its bias
  (``D/2`` per block, 64 parameters at ``D = 64``) is stored but never used; the key projection here
  has no bias (the parameter count drops by those 64 dead weights).

Like the official block there is no residual connection, feed-forward network or LayerNorm; the
scores are scaled by ``1/sqrt(D/2)``.
"""

from __future__ import annotations

import math

import torch
from pns_backbones.common import init_weights
from torch import Tensor, nn

from pns_plugin.core.errors import InputError

__all__ = ["SingleHeadSelfAttention", "GlobalGraph"]


class SingleHeadSelfAttention(nn.Module):
    """One masked single-head self-attention ``softmax(QKᵀ/√d) V`` with ``Q, K, V ∈ R^{N×d}``.

    Args:
        in_dim: token width ``D``.
        head_dim: ``d`` (``D/2`` in LAformer).
    """

    def __init__(self, in_dim: int, head_dim: int) -> None:
        super().__init__()
        self.in_dim, self.head_dim = in_dim, head_dim
        self.query = nn.Linear(in_dim, head_dim)
        self.key = nn.Linear(in_dim, head_dim, bias=False)
        self.value = nn.Linear(in_dim, head_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for layer in (self.query, self.key, self.value):
            init_weights(layer)

    def forward(self, x: Tensor, valid: Tensor) -> Tensor:
        """``x [B, N, D]``, ``valid [B, N]`` bool (at least one True per row) → ``[B, N, d]``."""
        q, k, v = self.query(x), self.key(x), self.value(x)
        scores = torch.einsum("bnd,bmd->bnm", q, k) / math.sqrt(self.head_dim)
        scores = scores.masked_fill(~valid[:, None, :], float("-inf"))
        return torch.einsum("bnm,bmd->bnd", scores.softmax(dim=-1), v)

    def extra_repr(self) -> str:
        return f"{self.in_dim} -> {self.head_dim}"


class GlobalGraph(nn.Module):
    """Concatenation of ``num_blocks`` single-head self-attentions of width ``D / num_blocks``.

    Args:
        hidden_dim: ``D``.
        num_blocks: independent single-head blocks (2 in LAformer).
    """

    def __init__(self, hidden_dim: int = 64, num_blocks: int = 2) -> None:
        super().__init__()
        if hidden_dim % num_blocks:
            raise InputError(f"GlobalGraph: hidden_dim {hidden_dim} must be divisible by num_blocks {num_blocks}")
        self.hidden_dim = hidden_dim
        self.blocks = nn.ModuleList(
            SingleHeadSelfAttention(hidden_dim, hidden_dim // num_blocks) for _ in range(num_blocks)
        )

    def reset_parameters(self) -> None:
        for block in self.blocks:
            block.reset_parameters()

    def forward(self, tokens: Tensor, valid: Tensor) -> Tensor:
        """Interaction among the tokens of each sample.

        Args:
            tokens: ``[B, N, D]`` (agents, then lanes with the map); token 0 is the target.
            valid: ``[B, N]`` bool; token 0 must be valid.

        Returns:
            ``[B, N, D]``; padded rows are zero.
        """
        out = torch.cat([block(tokens, valid) for block in self.blocks], dim=-1)
        return torch.where(valid.unsqueeze(-1), out, torch.zeros_like(out))
