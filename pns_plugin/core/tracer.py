"""``PredecessorTracer``: per-step predecessor probabilities over each successor's candidates (Eq. 1–3)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.segment import CHUNK_CELLS, SegmentChunk, SegmentLayout, _assemble, segment_log_softmax

__all__ = ["PredecessorTracer", "mlp", "reset_mlp"]


def mlp(in_dim: int, hidden_dim: int, out_dim: int, dropout: float = 0.0) -> nn.Sequential:
    """``Linear → LayerNorm → ReLU → Dropout → Linear`` (the paper's MLPs use ReLU)."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.ReLU(inplace=True), nn.Dropout(dropout),
        nn.Linear(hidden_dim, out_dim),
    )


def reset_mlp(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every Linear, unit LayerNorms (used by all PnS MLPs)."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
        elif isinstance(layer, nn.LayerNorm):
            layer.reset_parameters()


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
            raise InputError(f"PredecessorTracer: dim {dim} must be divisible by num_heads {num_heads}")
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
        reset_mlp(self.score)

    def successor_keys(self, successor_tokens: Tensor, token_mask: Tensor | None = None) -> tuple:
        """Per-successor keys and values of Eq. 1, computed once for all of its edges.

        Returns ``(keys [S, H, L, d], values [S, H, d, L], bias [S, 1, L, 1] or None)``: the keys are
        pre-scaled by ``1/sqrt(d)`` (and zeroed for a successor without any valid token, which then
        attends uniformly instead of producing NaN, as before), ``bias`` is ``-inf`` on masked tokens.
        """
        heads, head_dim = self.num_heads, self.dim // self.num_heads
        s, l = successor_tokens.shape[:2]
        k = self.key(successor_tokens).view(s, l, heads, head_dim)
        v = self.value(successor_tokens).view(s, l, heads, head_dim)
        scale = 1.0 / math.sqrt(head_dim)
        bias = None
        if token_mask is None:
            k = k * scale
        else:
            any_valid = token_mask.any(-1)
            k = k * (any_valid.to(k.dtype) * scale)[:, None, None, None]
            # a successor without any valid token attends to nothing in particular: uniform, not NaN
            hidden = ~token_mask & any_valid[:, None]
            bias = k.new_zeros(s, 1, l, 1).masked_fill(hidden[:, None, :, None], float("-inf"))
        return k.transpose(1, 2).contiguous(), v.permute(0, 2, 3, 1).contiguous(), bias

    def _attention_weights(self, chunk: SegmentChunk, edge_candidates: Tensor, keys: tuple) -> Tensor:
        """Eq. 1's attention weights of one chunk's edges, ``[segments, H, L, width]``.

        The queries of a successor's edges are laid out densely (``[segments, H, d, width]``, a view of
        the chunk's ``[segments, width, D]`` dense layout), so the scores against its ``L`` tokens are
        one batched matmul and the softmax runs over ``L`` along a non-innermost axis (vectorised over
        the edges); no per-edge copy of the keys is made.
        """
        heads, head_dim = self.num_heads, self.dim // self.num_heads
        k_all, _, bias = keys
        q = chunk.dense(self.query(edge_candidates), 0.0)  # [s, width, D]
        dense_q = q.view(chunk.num_segments, chunk.width, heads, head_dim).permute(0, 2, 3, 1)  # [s, H, d, width]
        sl = slice(chunk.s0, chunk.s1)
        logits = torch.matmul(k_all[sl], dense_q)  # [s, H, L, width]
        if bias is not None:
            logits = logits + bias[sl]
        return logits.softmax(dim=2)

    def _attend(self, chunk: SegmentChunk, edge_candidates: Tensor, keys: tuple) -> Tensor:
        """Eq. 1 for the edges of one chunk: ``h^p [n, D]`` → ``s [n, D]``."""
        weights = self._attention_weights(chunk, edge_candidates, keys)
        context = torch.matmul(keys[1][chunk.s0 : chunk.s1], weights)  # [s, H, d, width]
        return self.out(chunk.sparse(context.permute(0, 3, 1, 2).reshape(chunk.num_segments, chunk.width, self.dim)))

    def attention(
        self,
        successor_tokens: Tensor,
        edge_candidates: Tensor,
        edges: CandidateEdges,
        token_mask: Tensor | None = None,
        layout: SegmentLayout | None = None,
    ) -> Tensor:
        """Eq. 1 for every edge: ``[S, L, D]``, ``h^p`` per edge ``[E, D]`` → ``s [E, D]``."""
        layout = layout or SegmentLayout(edges.successor_index, edges.num_successors)
        keys = self.successor_keys(successor_tokens, token_mask)
        parts = [(ch, self._attend(ch, ch.take(edge_candidates), keys)) for ch in layout.chunks(CHUNK_CELLS)]
        if not parts:
            return self.out(self.query(edge_candidates))
        return _assemble(parts, edge_candidates, (edges.num_edges, self.dim))

    def chunk_logits(
        self,
        chunk: SegmentChunk,
        successor: Tensor,
        candidates: Tensor,
        edges: CandidateEdges,
        keys: tuple,
        edge_features: Tensor | None = None,
    ) -> Tensor:
        """Eq. 2 logits ``[n, T_f]`` of one chunk's edges (``edge_features``: the chunk's rows only;
        ``keys``: :meth:`successor_keys`)."""
        succ = chunk.take(edges.successor_index)
        h_p = candidates[chunk.take(edges.candidate_index)]
        if edge_features is not None:
            h_p = h_p + edge_features
        s = self._attend(chunk, h_p, keys)
        return self.score(torch.cat([successor[succ], h_p, s], dim=-1))

    def edge_logits(
        self,
        successor: Tensor,
        candidates: Tensor,
        edges: CandidateEdges,
        successor_tokens: Tensor | None = None,
        token_mask: Tensor | None = None,
        edge_features: Tensor | None = None,
        layout: SegmentLayout | None = None,
    ) -> Tensor:
        """The logits ``[E, T_f]`` of Eq. 2, chunk by chunk (memory bounded for any scene size)."""
        if successor_tokens is None:
            successor_tokens = successor[:, None]
        layout = layout or SegmentLayout(edges.successor_index, edges.num_successors)
        keys = self.successor_keys(successor_tokens, token_mask)
        parts = []
        for ch in layout.chunks(CHUNK_CELLS):
            ef = None if edge_features is None else ch.take(edge_features)
            parts.append((ch, self.chunk_logits(ch, successor, candidates, edges, keys, ef)))
        if not parts:  # no pair at all: an empty [0, T_f], still attached to the parameters
            none = edges.successor_index[:0]
            h_p = candidates[none] if edge_features is None else candidates[none] + edge_features
            return self.score(torch.cat([successor[none], h_p, self.out(self.query(h_p))], dim=-1))
        return _assemble(parts, successor, (edges.num_edges, self.num_steps))

    def forward(
        self,
        successor: Tensor,
        candidates: Tensor,
        edges: CandidateEdges,
        successor_tokens: Tensor | None = None,
        token_mask: Tensor | None = None,
        edge_features: Tensor | None = None,
        layout: SegmentLayout | None = None,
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
            layout: the :class:`~pns_plugin.core.segment.SegmentLayout` of ``edges.successor_index``
                (built here when not given; pass it to share it with the other segment ops).

        Returns:
            ``(logits [E, T_f], log_probs [E, T_f])``; ``log_probs.exp()`` sums to 1 over the edges of
            each successor at every step.
        """
        layout = layout or SegmentLayout(edges.successor_index, edges.num_successors)
        logits = self.edge_logits(successor, candidates, edges, successor_tokens, token_mask, edge_features, layout)
        return logits, segment_log_softmax(logits, edges.successor_index, edges.num_successors, layout)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.dim}, steps={self.num_steps}, heads={self.num_heads})"
