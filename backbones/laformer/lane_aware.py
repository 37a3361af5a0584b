"""LAformer's lane-aware module: per-future-step lane scoring, top-k lanes per step, aggregation (+HD only).

Official ``GRUDecoder.dense_lane_aware`` (``research/laformer.md`` §2.4 and §3.1), with one fix:

- **Padded lanes are not scored.** In the official code every ``lane_states_length`` equals the padded
  ``M`` (``merge_tensors`` applied to an already padded tensor), so padded lane slots take part in the
  log-softmax over lanes and can be picked by the top-k. Here the log-softmax is masked (padded lanes
  get ``-inf``, probability 0), they are never selected, and the self-attention among lanes masks them
  as keys. A sample without any valid lane has no lane distribution (all ``-inf``), no lane loss and
  ``g_att = g`` (no lane context).

The steps, for lane states ``L [B, M, D]`` after A2L, the target's local embedding ``l`` and global
embedding ``g``:

1. ``L_att = L + TD(tgt = L, memory = l)`` (lanes attend to the target token; 1 layer, 32 heads);
2. ``logits = DecoderResCat(cat[g, L, L_att]) → [B, M, T_f]``, masked log-softmax over the lanes;
3. top-``k`` lanes per future step on the *predicted* log-probabilities (in training as well; no
   teacher forcing), tokens ``[L_j, log p_t(j)] → MLP(D + 1 → D)`` (``T_f · k`` tokens, the same lane
   can appear at several steps, no step embedding);
4. ``g_att = g + TD(tgt = g, memory = tokens)`` (1 layer, 32 heads); the decoder gets ``cat[g, g_att]``.

Loss (:func:`lane_nll`): ``Σ_t −log p_t(lane*_t)`` with ``lane*_t`` = the segment whose *vertex* is nearest
to the ground-truth position ``y_t`` (:func:`lane_labels`, no distance threshold); the model weights it
by ``λ_lane`` (0.9 on nuScenes).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from pns_backbones.common import MLP, init_weights
from pns_backbones.laformer.encoder import reset_transformer, safe_key_padding_mask, transformer_decoder
from torch import Tensor, nn

from pns_plugin.core.errors import InputError

__all__ = ["DecoderResCat", "LaneAwareOutput", "LaneAwareModule", "lane_labels", "lane_nll"]


class DecoderResCat(nn.Module):
    """``Linear(in + hidden → out)(cat[x, MLP(in → hidden)(x)])`` (official ``DecoderResCat``).

    Args:
        hidden_dim: width of the inner MLP.
        in_dim: input width.
        out_dim: output width.
    """

    def __init__(self, hidden_dim: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.mlp = MLP(in_dim, hidden_dim)
        self.fc = nn.Linear(in_dim + hidden_dim, out_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.mlp.reset_parameters()
        init_weights(self.fc)

    def forward(self, x: Tensor) -> Tensor:
        """``[..., in_dim]`` → ``[..., out_dim]``."""
        return self.fc(torch.cat([x, self.mlp(x)], dim=-1))


@dataclass
class LaneAwareOutput:
    """What :class:`LaneAwareModule` returns.

    Attributes:
        lane_embed: ``[B, D]`` ``g_att``, the lane context of the target.
        log_probs: ``[B, M, T_f]`` log-probability of each lane at each future step (``-inf`` on padding).
        top_lanes: ``[B, T_f, k]`` selected lane indices (``-1`` = none).
    """

    lane_embed: Tensor
    log_probs: Tensor
    top_lanes: Tensor


class LaneAwareModule(nn.Module):
    """Temporally dense lane scoring and top-k lane aggregation (see the module docstring).

    Args:
        hidden_dim: ``D``.
        pred_len: ``T_f``.
        top_k: lanes kept per future step (2 for 5 modes, 4 for 10 modes).
        num_heads: heads of both transformer layers (32 in the official code, head width 2 at ``D = 64``).
        dropout: transformer dropout (0.1).
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        pred_len: int = 12,
        top_k: int = 2,
        num_heads: int = 32,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        if top_k < 1:
            raise InputError(f"LaneAwareModule: top_k must be >= 1, got {top_k}")
        self.hidden_dim, self.pred_len, self.top_k = hidden_dim, pred_len, top_k
        self.lane_attention = transformer_decoder(hidden_dim, num_heads, 1, dropout)
        self.lane_scorer = DecoderResCat(hidden_dim, 3 * hidden_dim, pred_len)
        self.token_proj = MLP(hidden_dim + 1, hidden_dim)
        self.aggregation = transformer_decoder(hidden_dim, num_heads, 1, dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_transformer(self.lane_attention)
        self.lane_scorer.reset_parameters()
        self.token_proj.reset_parameters()
        reset_transformer(self.aggregation)

    def score(self, lanes: Tensor, lane_valid: Tensor, local_embed: Tensor, global_embed: Tensor) -> Tensor:
        """Steps 1–2: ``[B, M, T_f]`` masked log-probabilities over lanes (``-inf`` on padded lanes)."""
        b, m, d = lanes.shape
        lane_pad, has_lane = safe_key_padding_mask(lane_valid)
        lanes_att = lanes + self.lane_attention(lanes, local_embed[:, None], tgt_key_padding_mask=lane_pad)
        logits = self.lane_scorer(torch.cat([global_embed[:, None].expand(b, m, d), lanes, lanes_att], dim=-1))
        invalid = ~lane_valid.unsqueeze(-1)
        logits = logits.masked_fill(invalid, float("-inf"))
        logits = torch.where(has_lane[:, None, None], logits, torch.zeros_like(logits))  # no lane: no NaN
        log_probs = torch.log_softmax(logits, dim=1)
        return log_probs.masked_fill(invalid, float("-inf"))

    def forward(self, lanes: Tensor, lane_valid: Tensor, local_embed: Tensor, global_embed: Tensor) -> LaneAwareOutput:
        """Lane context of the target.

        Args:
            lanes: ``[B, M, D]`` lane states after A2L (padded rows are ignored).
            lane_valid: ``[B, M]`` bool.
            local_embed: ``[B, D]`` target after the encoder.
            global_embed: ``[B, D]`` target after the global graph (``g``).

        Returns:
            :class:`LaneAwareOutput`.
        """
        b, m, d = lanes.shape
        if m == 0:
            empty = global_embed.new_zeros(b, 0, self.pred_len)
            none = torch.full((b, self.pred_len, 1), -1, dtype=torch.long, device=lanes.device)
            return LaneAwareOutput(global_embed, empty, none)
        log_probs = self.score(lanes, lane_valid, local_embed, global_embed)  # [B, M, T_f]
        k = min(self.top_k, m)
        top_lp, top_idx = log_probs.topk(k, dim=1)  # [B, k, T_f]
        top_lp, top_idx = top_lp.transpose(1, 2), top_idx.transpose(1, 2)  # [B, T_f, k]
        chosen = torch.isfinite(top_lp)
        states = torch.gather(lanes, 1, top_idx.reshape(b, -1, 1).expand(b, self.pred_len * k, d))
        score = torch.where(chosen, top_lp, torch.zeros_like(top_lp)).reshape(b, -1, 1)
        tokens = self.token_proj(torch.cat([states, score], dim=-1))  # [B, T_f·k, D]
        token_pad, has_token = safe_key_padding_mask(chosen.reshape(b, -1))
        attended = self.aggregation(global_embed[:, None], tokens, memory_key_padding_mask=token_pad)[:, 0]
        lane_embed = torch.where(has_token[:, None], global_embed + attended, global_embed)
        top_lanes = torch.where(chosen, top_idx, torch.full_like(top_idx, -1))
        return LaneAwareOutput(lane_embed, log_probs, top_lanes)


@torch.no_grad()
def lane_labels(
    lanes: Tensor,
    lane_mask: Tensor,
    lane_valid: Tensor,
    future: Tensor,
    future_mask: Tensor | None = None,
) -> Tensor:
    """Ground-truth lane per future step: the segment whose vertex is nearest to ``y_t`` (official rule).

    Args:
        lanes: ``[B, M, P, 2]`` lane points (target frame).
        lane_mask: ``[B, M, P]`` bool valid points.
        lane_valid: ``[B, M]`` bool lanes the model scores.
        future: ``[B, T_f, 2]`` ground truth.
        future_mask: ``[B, T_f]`` bool, or ``None``.

    Returns:
        ``[B, T_f]`` long lane index, ``-1`` where the sample has no valid lane or the step is invalid.
    """
    b, t = future.shape[:2]
    if lanes.shape[1] == 0:
        return torch.full((b, t), -1, dtype=torch.long, device=future.device)
    d = (future[:, :, None, None, :] - lanes[:, None]).norm(dim=-1)  # [B, T_f, M, P]
    usable = lane_mask.bool() & lane_valid[:, :, None]
    d = d.masked_fill(~usable[:, None], float("inf")).amin(dim=-1)  # [B, T_f, M]
    best, labels = d.min(dim=-1)
    labels = labels.masked_fill(~torch.isfinite(best), -1)
    if future_mask is not None:
        labels = labels.masked_fill(~future_mask.bool(), -1)
    return labels


def lane_nll(log_probs: Tensor, labels: Tensor) -> Tensor:
    """``Σ_t −log p_t(lane*_t)`` averaged over the samples with at least one labelled step.

    Args:
        log_probs: ``[B, M, T_f]``.
        labels: ``[B, T_f]`` long, ``-1`` masked.

    Returns:
        A scalar, zero (still attached to the graph) when nothing is labelled.
    """
    valid = labels >= 0
    if log_probs.shape[1] == 0 or not bool(valid.any()):
        return log_probs.sum() * 0.0 if log_probs.numel() else log_probs.new_zeros(())
    picked = torch.gather(log_probs, 1, labels.clamp(min=0)[:, None, :]).squeeze(1)  # [B, T_f]
    picked = torch.where(valid, picked, torch.zeros_like(picked))
    per_sample = -picked.sum(dim=1)
    has = valid.any(dim=1)
    return per_sample[has].sum() / has.sum()
