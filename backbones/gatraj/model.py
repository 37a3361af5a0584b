"""``GATraj``: the full pedestrian predictor (encoder → scene-graph interaction → Laplace MDN decoder)."""

from __future__ import annotations

from typing import Any

from pns_backbones.common import mdn_loss
from pns_backbones.gatraj.decoder import LaplaceMDNDecoder
from pns_backbones.gatraj.encoder import TemporalEncoder
from pns_backbones.gatraj.interaction import GATrajInteraction, SceneGraph
from torch import nn

from pns_plugin.core.errors import ConfigError, InputError
from pns_plugin.data.types import SceneBatch

__all__ = ["GATraj", "count_parameters", "PUBLISHED_NUM_PARAMETERS", "LOSS_REDUCTIONS"]

#: Parameters of the official GATraj (summed over the released checkpoints' tensors).
PUBLISHED_NUM_PARAMETERS = 293_131
#: ``GATraj(loss_reduction=...)`` → :func:`~pns_backbones.common.mdn_loss` ``coord_reduction``.
LOSS_REDUCTIONS = {"sum_xy": "sum", "official": "mean"}


class GATraj(nn.Module):
    """Re-implementation of GATraj (Cheng, Liu et al., ISPRS J. 2023) on PyTorch Geometric.

    Pipeline per batch of scenes (all agents of all scenes flattened along ``N``):

    1. inputs: positions minus each agent's own last observed position; the model sees the
       ``obs_len − 1`` velocity vectors, the target is the ``pred_len`` future positions relative
       to the last observation;
    2. :class:`TemporalEncoder` per agent → ``(tokens, h, c, x_encoded)``;
    3. :class:`SceneGraph`: neighbours within an inclusive L∞ box of ``neighbor_threshold`` metres
       at the last observed step, within each scene; :class:`GATrajInteraction` refines ``(h, c)``
       with ``pass_time`` passes over it, using the absolute positions at that step;
    4. :class:`LaplaceMDNDecoder` ``(h, c, x_encoded) → (loc, scale, pi)``.

    With ``published_attention=True`` the model has exactly the official shapes (293,131
    parameters at the defaults) and reproduces its degenerate uniform ``1/N_scene`` attention; the
    default (``False``) fixes the attention and has 4 parameters fewer (293,127), see
    :class:`~pns_backbones.gatraj.interaction.StateRefinementLayer`.

    Args:
        hidden_dim: width ``D`` (64).
        num_heads: transformer heads (8).
        encoder_layers: transformer layers (3).
        pass_time: interaction passes, separate weights (2).
        num_modes: mixture components ``M`` (20).
        obs_len: observed steps (8).
        pred_len: predicted steps ``T_f`` (12).
        neighbor_threshold: half-width of the neighbour box in metres (10).
        published_attention: reproduce the official attention exactly (see above).
        loss_reduction: ``"sum_xy"`` (default: the Laplace NLL summed over ``x`` and ``y``, then averaged
            over steps and agents, as HiVT) or ``"official"`` (the official ``mdn_loss``: averaged over
            agents × steps × ``(x, y)``, i.e. half the regression weight, so regression : classification
            is 1 : 1 as in the paper's λ experiments).
        dropout: transformer dropout (0.1).

    Forward:
        ``batch``: a :class:`~pns_plugin.data.types.SceneBatch` with ``obs_len`` observed steps
        (and, for the loss, ``pred_len`` future steps). Returns a dict with ``loc, scale
        [N, M, T_f, 2]`` and ``pi [N, M]`` (logits) in the agent-centred frame, ``target
        [N, T_f, 2]`` (future minus last observed position; ``None`` without a future),
        ``target_mask`` (``None``: complete tracks), ``scene [N]``, and — when the batch has a
        future — ``loss = reg + cls`` from :func:`pns_backbones.common.mdn_loss` (Laplace NLL of the
        best-ADE mode, mean over steps, summed or averaged over ``(x, y)`` by ``loss_reduction``,
        plus soft-target cross-entropy, weighted 1:1).
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        num_heads: int = 8,
        encoder_layers: int = 3,
        pass_time: int = 2,
        num_modes: int = 20,
        obs_len: int = 8,
        pred_len: int = 12,
        neighbor_threshold: float = 10.0,
        published_attention: bool = False,
        dropout: float = 0.1,
        loss_reduction: str = "sum_xy",
    ) -> None:
        super().__init__()
        if loss_reduction not in LOSS_REDUCTIONS:
            raise ConfigError(f"GATraj loss_reduction must be one of {sorted(LOSS_REDUCTIONS)}, got {loss_reduction!r}")
        self.loss_reduction = loss_reduction
        if obs_len < 2:
            raise InputError(f"GATraj needs obs_len >= 2 (it encodes velocities), got {obs_len}")
        self.hidden_dim, self.num_modes, self.obs_len, self.pred_len = hidden_dim, num_modes, obs_len, pred_len
        self.published_attention = published_attention
        self.graph = SceneGraph(neighbor_threshold)
        self.encoder = TemporalEncoder(hidden_dim, num_heads, encoder_layers, dropout)
        self.interaction = GATrajInteraction(hidden_dim, pass_time, published_attention)
        self.decoder = LaplaceMDNDecoder(hidden_dim, num_modes, pred_len)

    def reset_parameters(self) -> None:
        self.encoder.reset_parameters()
        self.interaction.reset_parameters()
        self.decoder.reset_parameters()

    def forward(self, batch: SceneBatch) -> dict[str, Any]:
        if batch.obs_len != self.obs_len:
            raise InputError(f"GATraj was built for obs_len={self.obs_len}, the batch has obs_len={batch.obs_len}")
        has_future = batch.pred_len > 0
        if has_future and batch.pred_len != self.pred_len:
            raise InputError(f"GATraj was built for pred_len={self.pred_len}, the batch has {batch.pred_len}")
        current = batch.current  # [N, 2] absolute, last observed step
        local = batch.positions - current[:, None]  # translation-normalised per agent
        obs = local[:, : self.obs_len]
        velocity = obs[:, 1:] - obs[:, :-1]  # [N, obs_len - 1, 2]
        edge_index = self.graph(current, batch.batch)
        _, h, c, x_encoded = self.encoder(velocity)
        h, c = self.interaction(h, c, current, edge_index, batch.batch, batch.num_scenes)
        target = local[:, self.obs_len :] if has_future else None
        # with the target, the decoder records a graph only for the modes the loss differentiates
        loc, scale, pi = self.decoder(h, c, x_encoded, target=target)
        out: dict[str, Any] = {
            "loc": loc, "scale": scale, "pi": pi, "target": target, "target_mask": None, "scene": batch.batch,
        }
        if has_future:
            out.update(mdn_loss(loc, scale, pi, target, None, step_reduction="mean",
                                coord_reduction=LOSS_REDUCTIONS[self.loss_reduction]))
        return out


def count_parameters(model: nn.Module, trainable_only: bool = False) -> dict[str, int]:
    """Parameter counts per top-level block (``encoder``, ``interaction``, ``decoder``, and any
    other child such as an attached ``pns``), plus ``total``.

    Args:
        model: a :class:`GATraj` (any ``nn.Module`` works: its direct children are the blocks).
        trainable_only: count only parameters with ``requires_grad``.

    Returns:
        ``{block: count, ..., "total": count}``; blocks without parameters are left out.
    """
    counts: dict[str, int] = {}
    for name, child in model.named_children():
        n = sum(p.numel() for p in child.parameters() if p.requires_grad or not trainable_only)
        if n:
            counts[name] = n
    counts["total"] = sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
    return counts

