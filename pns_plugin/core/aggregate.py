"""Top-K predecessor selection per step (Eq. 6), aggregation into one context, and fusion into the decoder input.

Two of each: the paper's concatenation (:class:`PredecessorConcat`, :class:`ConcatFusion`) and our extension
(:class:`PredecessorAggregator` attention pooling, :class:`PredecessorFusion` residual MLP); ``PnSConfig``
chooses (``aggregation``, ``fusion``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.segment import SegmentLayout, segment_topk
from pns_plugin.core.tracer import mlp, reset_mlp

__all__ = ["select_top_k", "PredecessorConcat", "PredecessorAggregator", "ConcatFusion", "PredecessorFusion",
           "StepFusion"]


def select_top_k(probs: Tensor, edges: CandidateEdges, k: int,
                 layout: SegmentLayout | None = None) -> tuple[Tensor, Tensor]:
    """The ``k`` most probable predecessors of each successor at each future step (Eq. 6's selection).

    Args:
        probs: ``[E, T_f]`` predecessor probabilities.
        edges: the pairs behind ``probs``.
        k: number per step; a successor with fewer candidates gets ``-1`` padding (K is clamped).
        layout: the :class:`~pns_plugin.core.segment.SegmentLayout` of ``edges.successor_index`` (optional).

    Returns:
        ``(edge_index [S, T_f, k], prob [S, T_f, k])`` in descending order; padding has prob 0.
    """
    top_edges, top_probs = segment_topk(probs, edges.successor_index, edges.num_successors, k, layout)
    return top_edges, torch.where(top_edges >= 0, top_probs, torch.zeros_like(top_probs))


class PredecessorConcat(nn.Module):
    r"""The paper's Eq. 6: ``X^K_t = ConCat[(h^p_t, \hat{\mathcal{X}}^p_t)]_{p=1..K}``, for all steps at once.

    No parameters. The context of a successor is the concatenation, in step order ``t = 1..T_f`` and
    within a step by descending probability, of its ``K`` selected tokens ``[h^p (D), prob (1)]``:
    width ``T_f · K · (D + 1)``. A missing predecessor (fewer than ``K`` candidates, or none at all) is
    the zero token ``[0, 0]``, so the context is always defined and never NaN.

    Args:
        dim: encoding width ``D``.
        num_steps: ``T_f``.
        top_k: ``K``.
    """

    def __init__(self, dim: int, num_steps: int, top_k: int = 2) -> None:
        super().__init__()
        self.dim, self.num_steps, self.top_k = dim, num_steps, top_k
        self.out_dim = num_steps * top_k * (dim + 1)

    def reset_parameters(self) -> None:
        """No parameters."""

    def step_tokens(self, successor: Tensor, candidates: Tensor, top_edges: Tensor, top_probs: Tensor,
                    edges: CandidateEdges, edge_features: Tensor | None = None) -> Tensor:
        """``X^K_t`` of every step, ``[S, T_f, K · (D + 1)]`` (arguments as :meth:`forward`)."""
        num_succ, num_steps, k = top_edges.shape
        valid = top_edges >= 0
        if edges.num_edges == 0:
            h_p = successor.new_zeros(num_succ, num_steps, k, self.dim)
        else:
            safe = top_edges.clamp(min=0)
            h_p = candidates[edges.candidate_index[safe]]
            if edge_features is not None:
                h_p = h_p + edge_features[safe]
            h_p = h_p * valid.unsqueeze(-1).to(h_p.dtype)
        probs = torch.where(valid, top_probs, torch.zeros_like(top_probs))
        tokens = torch.cat([h_p, probs.unsqueeze(-1).to(h_p.dtype)], dim=-1)  # [S, T_f, K, D + 1]
        return tokens.reshape(num_succ, num_steps, k * (self.dim + 1))

    def forward(self, successor: Tensor, candidates: Tensor, top_edges: Tensor, top_probs: Tensor,
                edges: CandidateEdges, edge_features: Tensor | None = None) -> Tensor:
        """Context ``[S, T_f · K · (D + 1)]``: :meth:`step_tokens` flattened in step order.

        Args:
            successor: ``[S, D]`` (only its row count and dtype are read).
            candidates: ``[C, D]``.
            top_edges: ``[S, T_f, K]`` selected edge ids (``-1`` = none).
            top_probs: ``[S, T_f, K]`` their probabilities (``0`` for none).
            edges: the pairs the edge ids refer to.
            edge_features: ``[E, D]`` optional per-pair features added to ``h^p`` (the relative-trace
                extension); ``None`` in the paper's form.
        """
        tokens = self.step_tokens(successor, candidates, top_edges, top_probs, edges, edge_features)
        return tokens.reshape(tokens.shape[0], self.out_dim)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}({self.dim}, steps={self.num_steps}, top_k={self.top_k})"


class PredecessorAggregator(nn.Module):
    r"""Extension: turns the selected ``(h^p_t, \hat{\mathcal{X}}^p_t)`` tokens into one context ``[S, D]``.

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
        self.out_dim = dim
        self.token = mlp(dim + 1, hidden_dim or dim, dim, dropout)
        self.step = nn.Embedding(num_steps, dim) if step_embedding else None
        self.empty = nn.Parameter(torch.zeros(1, 1, dim))
        self.attend = nn.MultiheadAttention(dim, num_heads, batch_first=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_mlp(self.token)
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

        The computation is :meth:`reference_forward` rearranged (same parameters, same function up
        to float rounding): the first token layer runs once per *pair* and is gathered per token (the
        same predecessors recur over the steps); the attention's key and value projections and the
        token MLP's output layer are moved to the successor side (``q·W_k·W_2·r`` and
        ``W_v·W_2·Σ a·r``), so each of the ``T_f·K`` tokens costs a LayerNorm and two dot products
        instead of three ``D×D`` products.
        """
        if not self._foldable():
            return self.reference_forward(successor, candidates, top_edges, top_probs, edges, edge_features)
        num_succ, num_steps, k = top_edges.shape
        dim, hid = self.dim, self.token[0].out_features
        valid = top_edges >= 0
        first, out_layer = self.token[0], self.token[4]
        w_h, w_p = first.weight[:, :dim], first.weight[:, dim].contiguous()
        if edges.num_edges == 0:  # no candidate anywhere: h^p = 0 for every (padding) token
            u = first.bias + top_probs.unsqueeze(-1) * w_p
        else:
            safe = top_edges.clamp(min=0)
            if edges.num_edges <= safe.numel():  # project each pair once, gather per token
                h_e = candidates[edges.candidate_index]
                if edge_features is not None:
                    h_e = h_e + edge_features
                u = F.linear(h_e, w_h, first.bias)[safe]
            else:
                h_p = candidates[edges.candidate_index[safe]]
                if edge_features is not None:
                    h_p = h_p + edge_features[safe]
                u = F.linear(h_p, w_h, first.bias)
            u = torch.addcmul(u, top_probs.unsqueeze(-1), w_p)
        r = u
        for layer in self.token[1:4]:  # LayerNorm → ReLU → Dropout (the output layer is folded below)
            r = layer(r)
        m = num_steps * k
        r = r.reshape(num_succ, m, hid)
        mha = self.attend
        heads = mha.num_heads
        head_dim = dim // heads
        w_q, w_k, w_v = mha.in_proj_weight.chunk(3)
        b_q, _, b_v = mha.in_proj_bias.chunk(3) if mha.in_proj_bias is not None else (None, None, None)
        # token_m = W2 r_m + b2 + step_t(m), plus the learned empty token. Per head h the score is
        # q_h · (W_k,h token_m + b_k,h) / √d, where q_h · b_k,h is the same for every token (it cancels).
        q = F.linear(successor, w_q, b_q) * (1.0 / math.sqrt(head_dim))
        qk = torch.bmm(q.view(num_succ, heads, head_dim).transpose(0, 1), w_k.view(heads, head_dim, dim))  # [H,S,D]
        step_bias = out_layer.bias.expand(num_steps, dim)
        if self.step is not None:
            step_bias = self.step.weight[:num_steps] + out_layer.bias  # [T, D]
        qk_r = torch.matmul(qk, out_layer.weight).transpose(0, 1)  # [S, H, hid]
        scores = torch.bmm(r, qk_r.transpose(1, 2)).view(num_succ, num_steps, k, heads)  # [S, T, K, H]
        scores = scores + torch.matmul(qk, step_bias.t()).permute(1, 2, 0)[:, :, None, :]
        empty = self.empty.reshape(dim)
        scores = torch.cat([torch.matmul(qk, empty).t()[:, None, :], scores.view(num_succ, m, heads)], dim=1)
        hidden = torch.cat([valid.new_zeros(num_succ, 1), ~valid.reshape(num_succ, m)], dim=1)
        weights = scores.masked_fill(hidden[:, :, None], float("-inf")).softmax(dim=1)  # [S, 1 + T·K, H]
        w_sel = weights[:, 1:].transpose(1, 2)  # [S, H, T·K]
        # Σ_m a_m token_m = W2 (Σ a r) + Σ_t (Σ_k a)(b2 + step_t) + a_empty · empty
        mean_token = F.linear(torch.bmm(w_sel, r), out_layer.weight)  # [S, H, D]
        mean_token = mean_token + torch.matmul(w_sel.reshape(num_succ, heads, num_steps, k).sum(-1), step_bias)
        mean_token = mean_token + weights[:, 0, :, None] * empty
        context = torch.bmm(mean_token.transpose(0, 1), w_v.view(heads, head_dim, dim).transpose(1, 2))  # [H, S, d]
        if b_v is not None:
            context = context + b_v.view(heads, 1, head_dim)
        return F.linear(context.transpose(0, 1).reshape(num_succ, dim), mha.out_proj.weight, mha.out_proj.bias)

    def _foldable(self) -> bool:
        mha, tok = self.attend, self.token
        plain_mha = (mha._qkv_same_embed_dim and mha.bias_k is None and mha.bias_v is None and not mha.add_zero_attn
                     and mha.batch_first and (mha.dropout == 0.0 or not mha.training))
        plain_mlp = (isinstance(tok, nn.Sequential) and len(tok) == 5 and isinstance(tok[0], nn.Linear)
                     and isinstance(tok[4], nn.Linear) and tok[4].bias is not None and tok[0].bias is not None)
        return plain_mha and plain_mlp

    def reference_forward(self, successor: Tensor, candidates: Tensor, top_edges: Tensor, top_probs: Tensor,
                          edges: CandidateEdges, edge_features: Tensor | None = None) -> Tensor:
        """The aggregation written out directly (token MLP, then ``nn.MultiheadAttention``)."""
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


class ConcatFusion(nn.Module):
    r"""The paper's fusion: the decoder reads ``W [h^i ; X^K] + b``, one linear layer to width ``D``.

    The paper's decoder takes ``h^i`` and ``X^K`` as its input; a backbone decoder reads width ``D``, so
    the concatenation is mapped back to ``D`` by one linear layer (the decoder's first layer widened;
    see :class:`~pns_plugin.core.config.PnSConfig`).

    Args:
        dim: ``D``.
        context_dim: width of ``X^K`` (:attr:`PredecessorConcat.out_dim`).
        zero_init: start at ``W = [I | 0]``, ``b = 0`` (the decoder input equals ``h^i`` until training
            moves it).
    """

    def __init__(self, dim: int, context_dim: int, zero_init: bool = False) -> None:
        super().__init__()
        self.dim, self.context_dim, self.zero_init = dim, context_dim, zero_init
        self.linear = nn.Linear(dim + context_dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.linear.bias)
        if self.zero_init:
            with torch.no_grad():
                self.linear.weight.zero_()
                self.linear.weight[:, : self.dim] = torch.eye(self.dim)
        else:
            nn.init.xavier_uniform_(self.linear.weight)

    def forward(self, successor: Tensor, context: Tensor) -> Tensor:
        """``[S, D]``, ``[S, context_dim]`` → ``[S, D]``."""
        return self.linear(torch.cat([successor, context], dim=-1))


class PredecessorFusion(nn.Module):
    """Extension: ``fused = h^i + MLP([h^i, context])``: same width ``D``, so the backbone's decoder is untouched.

    Args:
        dim: ``D``.
        zero_init: start the output layer at zero (the fused encoding then equals ``h^i`` until
            training moves it), for attaching PnS to an already trained backbone.
        context_dim: width of ``context`` (default ``D``, the attention aggregation's output).
    """

    def __init__(self, dim: int, zero_init: bool = False, context_dim: int | None = None) -> None:
        super().__init__()
        self.zero_init = zero_init
        self.net = mlp(dim + (context_dim or dim), dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_mlp(self.net)
        if self.zero_init:
            nn.init.zeros_(self.net[-1].weight)

    def forward(self, successor: Tensor, context: Tensor) -> Tensor:
        """``[S, D]``, ``[S, context_dim]`` → ``[S, D]``."""
        return successor + self.net(torch.cat([successor, context], dim=-1))


class StepFusion(nn.Module):
    r"""The paper's decoder input at future step ``t``: ``u_t = MLP([h^i ; X^K_t])``, for every step at once.

    "The decoder takes as input the motion encoding ``h^i_t`` of the successor and ``X^K_t`` of the ``K``
    most influencing predecessors"; "a MLP layer followed by a GRU layer". ``u_t`` joins the backbone's
    recurrent decoder input at step ``t`` (the adapter's
    :meth:`~pns_plugin.PnSAdapter.inject_step_context`). The MLP is ``Linear → LayerNorm → ReLU →
    Linear``: the LayerNorm keeps the hidden layer at unit scale whatever the width of ``X^K_t``
    (``K (D + 1)``), and the output layer starts at zero, so ``u_t = 0`` and the attached model's
    outputs equal the plain model's at initialisation; its weights get gradient from the first step
    (the hidden activations are not zero), so training moves it.

    Args:
        dim: width of ``h^i`` (PnS's encoding width ``D``).
        token_dim: width of ``X^K_t``, ``K (D + 1)``.
        out_dim: width of the decoder's per-step input (default ``D``).
        dropout: dropout after the hidden layer.
    """

    def __init__(self, dim: int, token_dim: int, out_dim: int | None = None, dropout: float = 0.0) -> None:
        super().__init__()
        self.dim, self.token_dim, self.out_dim = dim, token_dim, out_dim or dim
        self.net = mlp(dim + token_dim, dim, self.out_dim, dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_mlp(self.net)
        nn.init.zeros_(self.net[-1].weight)  # u_t = 0 at initialisation (the bias is zero already)

    def forward(self, successor: Tensor, step_tokens: Tensor) -> Tensor:
        """``[S, D]``, ``[S, T_f, K (D + 1)]`` → ``[S, T_f, out_dim]``."""
        s, t, _ = step_tokens.shape
        return self.net(torch.cat([successor[:, None].expand(s, t, successor.shape[-1]), step_tokens], dim=-1))
