"""``PredecessorTracer``: per-step predecessor probabilities over each successor's candidates (Eq. 1–3)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .edges import CandidateEdges
from .segment import segment_log_softmax

__all__ = ["PredecessorTracer", "mlp"]


def mlp(in_dim: int, hidden_dim: int, out_dim: int, dropout: float = 0.0) -> nn.Sequential:
    """``Linear → LayerNorm → ReLU → Dropout → Linear`` (the paper's MLPs use ReLU)."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.ReLU(inplace=True), nn.Dropout(dropout),
        nn.Linear(hidden_dim, out_dim),
    )


class PredecessorTracer(nn.Module):
    r"""Scores every successor→candidate pair at every future step.

    .. math::
        s^{i,p} = \mathrm{Softmax}\!\left(\frac{Q K^\top}{\sqrt{d_k}}\right) V,\quad
        Q = W_Q h^p,\; K = W_K h^i,\; V = W_V h^i                          \qquad \text{(Eq. 1)}

        \pi_t(h^i, h^p) = \mathrm{MLP}(h^i, h^p, s^{i,p})_t                \qquad \text{(Eq. 2)}

        \hat{\mathcal{X}}^p_t = \frac{\exp \pi_t(h^i, h^p)}{\sum_{n \in N \setminus i} \exp \pi_t(h^i, h^n)}
                                                                           \qquad \text{(Eq. 3)}

    The successor provides ``L`` key/value tokens (for example its per-step motion encodings over
    the observed horizon); with ``L = 1`` the attention reduces to ``W_V h^i``. The MLP emits one
    logit per future step (``T_f`` outputs), and the softmax runs over the candidates of the same
    successor only, so padding and the successor itself never count (they are simply not edges).

    Args:
        dim: width ``D`` of the backbone's encodings.
        num_steps: number of future steps ``T_f``.
        num_heads: attention heads (``D`` must be divisible by it).
        hidden_dim: MLP width (default ``D``).
        dropout: dropout in the MLP.
    """

    def __init__(
        self,
        dim: int,
        num_steps: int,
        num_heads: int = 4,
        hidden_dim: int | None = None,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"PredecessorTracer: dim {dim} must be divisible by num_heads {num_heads}")
        self.dim, self.num_steps, self.num_heads = dim, num_steps, num_heads
        hidden_dim = hidden_dim or dim
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)
        self.score = mlp(3 * dim, hidden_dim, num_steps, dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for layer in (self.query, self.key, self.value, self.out):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
        for module in self.score.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                module.reset_parameters()

    def attention(
        self,
        successor_tokens: Tensor,
        edge_candidates: Tensor,
        edges: CandidateEdges,
        token_mask: Tensor | None = None,
    ) -> Tensor:
        """Eq. 1 for every edge: ``[S, L, D]``, ``h^p`` per edge ``[E, D]`` → ``s [E, D]``."""
        heads, head_dim = self.num_heads, self.dim // self.num_heads
        q = self.query(edge_candidates).view(-1, heads, head_dim)  # [E, H, d]
        k = self.key(successor_tokens).view(*successor_tokens.shape[:2], heads, head_dim)  # [S, L, H, d]
        v = self.value(successor_tokens).view(*successor_tokens.shape[:2], heads, head_dim)
        k, v = k[edges.successor_index], v[edges.successor_index]  # [E, L, H, d]
        logits = torch.einsum("ehd,elhd->ehl", q, k) / math.sqrt(head_dim)  # [E, H, L]
        if token_mask is not None:
            mask = token_mask[edges.successor_index][:, None, :]  # [E, 1, L]
            logits = logits.masked_fill(~mask, float("-inf"))
            # a successor without any valid token attends to nothing: zero context, not NaN
            logits = torch.where(mask.any(-1, keepdim=True), logits, torch.zeros_like(logits))
        weights = logits.softmax(dim=-1)
        s = torch.einsum("ehl,elhd->ehd", weights, v).reshape(-1, self.dim)
        return self.out(s)

    def forward(
        self,
        successor: Tensor,
        candidates: Tensor,
        edges: CandidateEdges,
        successor_tokens: Tensor | None = None,
        token_mask: Tensor | None = None,
        edge_features: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Predecessor logits and log-probabilities.

        Args:
            successor: ``[S, D]`` successor encodings ``h^i``.
            candidates: ``[C, D]`` candidate encodings ``h^p``.
            edges: successor→candidate pairs (``E`` of them).
            successor_tokens: ``[S, L, D]`` key/value tokens of each successor (default ``successor``
                as a single token).
            token_mask: ``[S, L]`` bool valid tokens, or ``None``.
            edge_features: ``[E, D]`` optional per-pair features added to ``h^p`` (for example the
                candidate's trace seen from the successor, see :class:`RelativeTraceEncoder`).

        Returns:
            ``(logits [E, T_f], log_probs [E, T_f])``; ``log_probs.exp()`` sums to 1 over the edges of
            each successor at every step.
        """
        if successor_tokens is None:
            successor_tokens = successor[:, None]
        h_p = candidates[edges.candidate_index]
        if edge_features is not None:
            h_p = h_p + edge_features
        s = self.attention(successor_tokens, h_p, edges, token_mask)
        pair = torch.cat([successor[edges.successor_index], h_p, s], dim=-1)
        logits = self.score(pair)  # [E, T_f]
        return logits, segment_log_softmax(logits, edges.successor_index, edges.num_successors)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.dim}, steps={self.num_steps}, heads={self.num_heads})"
