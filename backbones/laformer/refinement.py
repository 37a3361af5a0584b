"""LAformer's optional stage-two motion refinement: a GRU over past + predicted points predicts a correction Δ.

Official ``motion_refinement.py`` (``research/laformer.md`` §2.6, losses §3.1). Per mode:

1. ``full = cat(past positions [T_h], loc [T_f])`` (``loc`` not detached);
2. ``e = MLP(2 → D)(full)``, ``e = e + MLP(D → D)(e)``, a 1-layer ``GRU(D, D)`` (``h0 = 0``) over the
   ``T_h + T_f`` points, keep the outputs at the ``T_f`` predicted points;
3. ``Δ = MLP(4D → D → D → 2)(cat[decoder GRU output, refinement GRU output, E', local_embed])``;
4. refined ``loc = loc + Δ`` (scale and π unchanged).

Difference: missing observed steps of the target (masked in :class:`VehicleBatch`) are skipped by the
GRU instead of being fed in as zeros. The stage-two loss terms are :func:`refinement_losses`.
"""

from __future__ import annotations

import torch
from pns_backbones.common import MLP, init_weights
from pns_backbones.laformer.encoder import masked_gru
from torch import Tensor, nn

__all__ = ["TrajectoryRefinement", "refinement_losses"]


class TrajectoryRefinement(nn.Module):
    """Stage-two refinement of the decoder's trajectories (see the module docstring).

    Args:
        hidden_dim: ``D``.
    """

    def __init__(self, hidden_dim: int = 64) -> None:
        super().__init__()
        d = self.hidden_dim = hidden_dim
        self.point_embed = MLP(2, d)
        self.point_mlp = MLP(d, d)
        self.gru = nn.GRU(d, d, 1, batch_first=True)
        self.delta_head = nn.Sequential(
            nn.Linear(4 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
            nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
            nn.Linear(d, 2),
        )
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.point_embed.reset_parameters()
        self.point_mlp.reset_parameters()
        init_weights(self.gru)
        self.delta_head.apply(init_weights)

    def forward(
        self,
        past: Tensor,
        past_mask: Tensor,
        loc: Tensor,
        decoder_hidden: Tensor,
        mode_input: Tensor,
        local_embed: Tensor,
    ) -> Tensor:
        """The correction ``Δ``.

        Args:
            past: ``[B, T_h, 2]`` target's observed positions.
            past_mask: ``[B, T_h]`` bool.
            loc: ``[B, F, T_f, 2]`` stage-one locations.
            decoder_hidden: ``[B, F, T_f, D]`` decoder GRU outputs.
            mode_input: ``[B, F, D]`` decoder GRU input ``E'``.
            local_embed: ``[B, D]``.

        Returns:
            ``Δ [B, F, T_f, 2]``.
        """
        b, f, t_f, _ = loc.shape
        t_h, d = past.shape[1], self.hidden_dim
        past = torch.where(past_mask.unsqueeze(-1), past, torch.zeros_like(past))
        full = torch.cat([past[:, None].expand(b, f, t_h, 2), loc], dim=2).reshape(b * f, t_h + t_f, 2)
        mask = torch.cat([past_mask[:, None].expand(b, f, t_h), past_mask.new_ones(b, f, t_f)], dim=2)
        e = self.point_embed(full)
        e = e + self.point_mlp(e)
        out, _ = masked_gru(self.gru, e, mask.reshape(b * f, t_h + t_f))
        refined = out[:, t_h:].reshape(b, f, t_f, d)
        features = torch.cat(
            [
                decoder_hidden,
                refined,
                mode_input[:, :, None].expand(b, f, t_f, d),
                local_embed[:, None, None].expand(b, f, t_f, d),
            ],
            dim=-1,
        )
        return self.delta_head(features)


def refinement_losses(
    delta: Tensor,
    loc_stage_one: Tensor,
    loc_refined: Tensor,
    target: Tensor,
    mask: Tensor,
    best: Tensor,
    residual_weight: float = 5.0,
    heading_weight: float = 2.0,
) -> dict[str, Tensor]:
    """Stage-two terms of the official loss, on the best mode ``k*`` (chosen on the refined ``loc``).

    - ``refine_loss = 5 · Σ_t ‖Δ_k*,t − (y_t − loc¹_k*,t)‖₂`` (``loc¹`` not detached, so this equals
      ``5 · Σ_t ‖loc_refined − y‖``);
    - ``heading_loss = 2 · (−mean_t cos(θ^gt_t − θ^pred_t))`` with ``θ`` the direction of each future point
      seen from the current position (the origin of the target frame).

    Args:
        delta: ``[B, F, T_f, 2]``; loc_stage_one, loc_refined: ``[B, F, T_f, 2]``.
        target: ``[B, T_f, 2]``; mask: ``[B, T_f]`` bool; best: ``[B]`` long.

    Returns:
        ``{"refine_loss", "heading_loss"}`` (batch means, weighted).
    """
    idx = torch.arange(delta.shape[0], device=delta.device)
    m = mask.to(delta.dtype)
    residual = (delta[idx, best] - (target - loc_stage_one[idx, best])).norm(dim=-1)  # [B, T_f]
    refine = (residual * m).sum(-1).mean() if delta.shape[0] else delta.sum() * 0
    pred = loc_refined[idx, best]
    dtheta = torch.atan2(target[..., 1], target[..., 0]) - torch.atan2(pred[..., 1], pred[..., 0])
    cos = (torch.cos(dtheta) * m).sum(-1) / m.sum(-1).clamp(min=1)
    heading = -cos.mean() if delta.shape[0] else delta.sum() * 0
    return {"refine_loss": residual_weight * refine, "heading_loss": heading_weight * heading}
