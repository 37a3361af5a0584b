"""Top-K predecessor selection per step (Eq. 5), aggregation into one context, and fusion."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .edges import CandidateEdges
from .segment import segment_topk
from .tracer import mlp

__all__ = ["select_top_k", "PredecessorAggregator", "PredecessorFusion"]


def select_top_k(probs: Tensor, edges: CandidateEdges, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` most probable predecessors of each successor at each future step (Eq. 5).

    Args:
        probs: ``[E, T_f]`` predecessor probabilities.
        edges: the pairs behind ``probs``.
        k: number per step; a successor with fewer candidates gets ``-1`` padding (K is clamped).

    Returns:
        ``(edge_index [S, T_f, k], prob [S, T_f, k])`` in descending order; padding has prob 0.
    """
    top_edges, top_probs = segment_topk(probs, edges.successor_index, edges.num_successors, k)
    return top_edges, torch.where(top_edges >= 0, top_probs, torch.zeros_like(top_probs))


class PredecessorAggregator(nn.Module):
    r"""Turns the selected ``(h^p_t, \hat{\mathcal{X}}^p_t)`` tokens into one context per successor.

    Each selected predecessor becomes a token ``MLP([h^p, prob]) (+ step embedding)`` (LAformer's
    ``proj_topk`` layout, with predecessors in place of lanes); the successor's encoding then
    attends over its ``T_f · K`` tokens plus one learned *empty-predecessor* token. The empty token
    is always present, so a successor with no candidate at all (an empty scene, or every candidate
    filtered out) gets a defined, learned context and never a NaN.

    Args:
        dim: encoding width ``D``.
        num_steps: ``T_f``.
        top_k: ``K``.
        num_heads: heads of the aggregation attention.
        hidden_dim: token-MLP width (default ``D``).
        step_embedding: add a learned embedding of the future step to each token.
        dropout: dropout in the token MLP.
    """

    def __init__(
        self,
        dim: int,
        num_steps: int,
        top_k: int = 2,
        num_heads: int = 4,
        hidden_dim: int | None = None,
        step_embedding: bool = True,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.dim, self.num_steps, self.top_k = dim, num_steps, top_k
        self.token = mlp(dim + 1, hidden_dim or dim, dim, dropout)
        self.step = nn.Embedding(num_steps, dim) if step_embedding else None
        self.empty = nn.Parameter(torch.zeros(1, 1, dim))
        self.attend = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.token.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                module.reset_parameters()
        if self.step is not None:
            nn.init.normal_(self.step.weight, std=0.02)
        nn.init.normal_(self.empty, std=0.02)
        self.attend._reset_parameters()

    def forward(self, successor: Tensor, candidates: Tensor, top_edges: Tensor, top_probs: Tensor,
                edges: CandidateEdges, edge_features: Tensor | None = None) -> Tensor:
        """Context ``[S, D]`` from the selected predecessors.

        Args:
            successor: ``[S, D]``.
            candidates: ``[C, D]``.
            top_edges: ``[S, T_f, K]`` selected edge ids (``-1`` = none).
            top_probs: ``[S, T_f, K]`` their probabilities.
            edges: the pairs the edge ids refer to.
            edge_features: ``[E, D]`` optional per-pair features added to ``h^p`` (as in the tracer).
        """
        num_succ, num_steps, k = top_edges.shape
        valid = top_edges >= 0
        if edges.num_edges == 0:  # no candidate anywhere: every token is padding
            h_p = successor.new_zeros(num_succ, num_steps, k, self.dim)
        else:
            safe = top_edges.clamp(min=0)
            h_p = candidates[edges.candidate_index[safe]]
            if edge_features is not None:
                h_p = h_p + edge_features[safe]
        tokens = self.token(torch.cat([h_p, top_probs.unsqueeze(-1)], dim=-1))  # [S, T_f, K, D]
        if self.step is not None:
            tokens = tokens + self.step.weight[:num_steps, None, :]
        tokens = tokens.reshape(num_succ, num_steps * k, self.dim)
        tokens = torch.cat([self.empty.expand(num_succ, 1, self.dim), tokens], dim=1)
        pad = torch.cat([valid.new_zeros(num_succ, 1), ~valid.reshape(num_succ, -1)], dim=1)
        context, _ = self.attend(successor[:, None], tokens, tokens, key_padding_mask=pad, need_weights=False)
        return context[:, 0]

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.dim}, steps={self.num_steps}, top_k={self.top_k})"


class PredecessorFusion(nn.Module):
    """``fused = h^i + MLP([h^i, context])``: same width ``D``, so the backbone's decoder is untouched.

    Args:
        dim: ``D``.
        zero_init: start the output layer at zero (the fused encoding then equals ``h^i`` until
            training moves it), for attaching PnS to an already trained backbone.
    """

    def __init__(self, dim: int, zero_init: bool = False) -> None:
        super().__init__()
        self.zero_init = zero_init
        self.net = mlp(2 * dim, dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.net.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                module.reset_parameters()
        if self.zero_init:
            nn.init.zeros_(self.net[-1].weight)

    def forward(self, successor: Tensor, context: Tensor) -> Tensor:
        """``[S, D]``, ``[S, D]`` → ``[S, D]``."""
        return successor + self.net(torch.cat([successor, context], dim=-1))
