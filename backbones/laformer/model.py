"""``LAformer``: the full predictor (encoder → global graph → [lane-aware] → Laplace GRU decoder), plus losses.

The four configurations of the PnS paper's Table 2:

==========================  =====================================================================
LAformer                    ``LAformer(use_map=False)`` — observed trajectories only
LAformer + PnS              ``pns_plugin.attach(LAformer(use_map=False))``
LAformer + HD               ``LAformer(use_map=True)`` — lane subgraph, A2L/L2A, lane-aware module
LAformer + HD + PnS         ``pns_plugin.attach(LAformer(use_map=True))``
==========================  =====================================================================

PnS enters at the decoder: the adapter (``pns_adapters.laformer``) replaces the target's global embedding
``g`` (``decoder(local_embed, global_embed, lane_embed)``) by ``fuse(g, context)`` of the same width; with
the map the lane context ``g_att`` is still concatenated after it (the paper's "simply concatenate").

Parameter counts (:func:`count_parameters`; ``python -m pns_adapters.laformer`` prints all four
configurations) at the nuScenes setting ``D = 64``, 5 modes, ``T_h = 5``, ``T_f = 12``, top-2 lanes:

======================  ==========  ============================  ==========
block                   official    here                          note
======================  ==========  ============================  ==========
agent subgraph          62,880      55,040                        a
lane subgraph           62,880      54,912                        a
point-level cross-att   12,480      —                             dead
A2L + L2A               83,968      83,968
global graph            12,480      12,416                        b
lane-aware module       103,884     103,884
decoder (5 modes)       92,869      92,869 (72,389 map-free)      c
refinement (stage two)  50,562      50,562 (off by default)
**total**               482,003     403,089 / 453,651 with refinement
======================  ==========  ============================  ==========

a. The official subgraphs hold 3 × MLP(D → D/2) that are never called (6,432 each) and take 32-wide
   input rows; the feature vectors here are 10 (agents) and 8 (lanes) wide: 1,408 + 1,536 fewer
   input weights. b. The official key projection's bias is never used (64). c. ``Linear(2D → F·D)``
   mode projection; map-free it is ``Linear(D → F·D)`` (−20,480).

So LAformer+HD with refinement is 482,003 − 25,408 (all dead weights) − 2,944 (narrower inputs) = 453,651
here, and 403,089 for the stage-one model that is built by default. Map-free LAformer is 139,845 (190,407
with refinement). The PnS module of the core adds 73,356 (``T_f = 12``, 4 heads, step embedding,
relative-trace encoder 4,928; 68,428 with ``relative_trace=False``): LAformer+PnS = 213,201 (263,763 with
refinement), LAformer+HD+PnS = 476,445 (527,007). The paper's 377K for LAformer+PnS is reproduced exactly
by *one* plausible reading of the official code: remove the map-specific encoder parts (lane subgraph +
A2L + L2A = 146,848) from the 482,003-parameter checkpoint, keep everything else (dead weights,
refinement, the 2D-wide mode projection) with the lane-aware module re-used as the predecessor tracer
(same shapes with agents in place of lanes), and add one 41,984-parameter transformer layer (agent self-
attention, the paper's ``h = h + SelfAtt(h)``): 482,003 − 146,848 + 41,984 = 377,139. That is an
inference from the numbers, not something the paper states. Term by term, from this package's
LAformer+PnS with refinement and ``relative_trace=False`` (258,835): + 18,976 official dead weights
(6,432 agent-subgraph MLPs + 12,480 point-level cross-attention + 64 key biases) + 1,408 (32-wide agent
rows) + 35,456 (a lane-aware-shaped tracer, 103,884, instead of the core's 68,428-parameter PnS module) +
20,480 (2D-wide mode projection instead of D, if the PnS context is concatenated like ``g_att``; the core
fuses it into ``g`` instead) + 41,984 (the agent self-attention layer) = 377,139.
"""

from __future__ import annotations

import torch
from pns_backbones.common import best_mode, mdn_loss
from pns_backbones.laformer.decoder import LaplaceGRUDecoder
from pns_backbones.laformer.encoder import LAformerEncoder
from pns_backbones.laformer.global_graph import GlobalGraph
from pns_backbones.laformer.lane_aware import LaneAwareModule, lane_labels, lane_nll
from pns_backbones.laformer.refinement import TrajectoryRefinement, refinement_losses
from torch import Tensor, nn

from pns_plugin.core.errors import InputError
from pns_plugin.data.types import VehicleBatch

__all__ = ["LAformer", "count_parameters"]


class LAformer(nn.Module):
    """LAformer (Liu et al., 2023) for target-centric vehicle batches, map-free or with lane segments.

    Args:
        hidden_dim: ``D`` (64 on nuScenes, 128 on Argoverse).
        num_modes: ``F`` (5 or 10 on nuScenes).
        obs_len: observed steps ``T_h`` (Argoverse 1 at 10 Hz: 20; nuScenes at 2 Hz: 5).
        pred_len: future steps ``T_f`` (Argoverse 1: 30; nuScenes: 12).
        use_map: +HD: lane subgraph, A2L / L2A and the lane-aware module (batches must carry lanes).
        lane_top_k: lanes kept per future step (2 for 5 modes, 4 for 10 modes).
        lane_loss_weight: ``λ_lane`` (0.9 on nuScenes, 10 on Argoverse).
        refinement: add the stage-two :class:`TrajectoryRefinement` and its loss terms.
        num_heads: heads of A2L / L2A (8).
        dropout: transformer dropout (0.1).
        lane_attr_dim: ``F_l`` lane attributes per segment (3 = ``pns_plugin.data.vehicle.LANE_ATTRS``).
        map_layers: layers of each of A2L and L2A (1 on nuScenes, 3 on Argoverse).
        lane_heads: heads of the lane-aware module's two transformer layers (32 in the official code).
        eval_noise: decoder noise in eval mode, ``"fixed"`` (seeded) or ``"zeros"``.
        noise_seed: seed of the fixed evaluation noise.
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        num_modes: int = 5,
        obs_len: int = 20,
        pred_len: int = 30,
        use_map: bool = False,
        lane_top_k: int = 2,
        lane_loss_weight: float = 0.9,
        refinement: bool = False,
        num_heads: int = 8,
        dropout: float = 0.1,
        lane_attr_dim: int = 3,
        map_layers: int = 1,
        lane_heads: int = 32,
        eval_noise: str = "fixed",
        noise_seed: int = 0,
    ) -> None:
        super().__init__()
        if use_map and hidden_dim % lane_heads:
            raise InputError(f"LAformer: hidden_dim {hidden_dim} must be divisible by lane_heads {lane_heads}")
        self.hidden_dim, self.num_modes = hidden_dim, num_modes
        self.obs_len, self.pred_len = obs_len, pred_len
        self.use_map, self.lane_top_k, self.lane_loss_weight = use_map, lane_top_k, lane_loss_weight
        self.encoder = LAformerEncoder(hidden_dim, use_map, lane_attr_dim, num_heads, map_layers, dropout)
        self.global_graph = GlobalGraph(hidden_dim, 2)
        self.lane_aware = LaneAwareModule(hidden_dim, pred_len, lane_top_k, lane_heads, dropout) if use_map else None
        self.decoder = LaplaceGRUDecoder(
            hidden_dim, num_modes, pred_len, (2 if use_map else 1) * hidden_dim, eval_noise=eval_noise,
            noise_seed=noise_seed,
        )
        self.refinement = TrajectoryRefinement(hidden_dim) if refinement else None

    def reset_parameters(self) -> None:
        for module in (self.encoder, self.global_graph, self.lane_aware, self.decoder, self.refinement):
            if module is not None:
                module.reset_parameters()

    def _check(self, batch: VehicleBatch) -> None:
        t_h, t_f = batch.agents.shape[2], batch.future.shape[1]
        if t_f != self.pred_len:
            raise InputError(f"LAformer was built for pred_len={self.pred_len}, the batch has {t_f} future steps")
        if t_h != self.obs_len:
            raise InputError(f"LAformer was built for obs_len={self.obs_len}, the batch has {t_h} observed steps")

    def forward(self, batch: VehicleBatch) -> dict[str, Tensor]:
        """Predict the target's future and compute the training loss.

        Args:
            batch: a :class:`VehicleBatch` (``lanes`` required when ``use_map``).

        Returns:
            dict with ``loc [B, F, T_f, 2]`` (target frame; refined when ``refinement``),
            ``scale [B, F, T_f, 2]``, ``pi [B, F]`` mode logits, ``target [B, T_f, 2]`` (= ``batch.future``),
            ``target_mask [B, T_f]``, ``scene [B]`` (= ``arange(B)``), and the losses ``reg``, ``cls``,
            ``loss``; with the map also ``lane_loss`` (= ``λ_lane · Σ_t NLL``, already weighted, included in
            ``loss``), ``lane_log_probs [B, M, T_f]`` and ``lane_labels [B, T_f]``; with refinement also
            ``loc_stage_one``, ``refine_loss`` and ``heading_loss`` (weighted, included in ``loss``).
        """
        self._check(batch)
        enc = self.encoder(batch)
        b = enc.agents.shape[0]
        if self.use_map:
            tokens = torch.cat([enc.agents, enc.lanes], dim=1)
            valid = torch.cat([enc.agent_valid, enc.lane_valid], dim=1)
        else:
            tokens, valid = enc.agents, enc.agent_valid
        interacted = self.global_graph(tokens, valid)  # [B, A (+ M), D]
        local_embed, global_embed = enc.agents[:, 0], interacted[:, 0]
        # the lane-aware module scores the post-A2L lane states, as in the official code
        lane = self.lane_aware(enc.lanes, enc.lane_valid, local_embed, global_embed) if self.use_map else None
        dec = self.decoder(
            local_embed=local_embed, global_embed=global_embed, lane_embed=None if lane is None else lane.lane_embed
        )
        loc = dec.loc
        target, target_mask = batch.future, batch.future_mask.bool()
        out: dict[str, Tensor] = {}
        if self.refinement is not None:
            delta = self.refinement(batch.agents[:, 0], enc.agent_step_mask[:, 0], dec.loc, dec.hidden,
                                    dec.mode_input, local_embed)
            loc = dec.loc + delta
            out["loc_stage_one"] = dec.loc
        losses = mdn_loss(loc, dec.scale, dec.pi, target, target_mask, step_reduction="sum")
        out.update(
            loc=loc, scale=dec.scale, pi=dec.pi, target=target, target_mask=target_mask,
            scene=torch.arange(b, device=loc.device), **losses,
        )
        if lane is not None:
            labels = lane_labels(batch.lanes, batch.lane_mask if batch.lane_mask is not None else
                                 torch.ones(batch.lanes.shape[:3], dtype=torch.bool, device=loc.device),
                                 enc.lane_valid, target, target_mask)
            out["lane_loss"] = self.lane_loss_weight * lane_nll(lane.log_probs, labels)
            out["lane_log_probs"], out["lane_labels"] = lane.log_probs, labels
            out["loss"] = out["loss"] + out["lane_loss"]
        if self.refinement is not None:
            best = best_mode(loc.detach(), target, target_mask)
            extra = refinement_losses(delta, dec.loc, loc, target, target_mask, best)
            out.update(extra)
            out["loss"] = out["loss"] + extra["refine_loss"] + extra["heading_loss"]
        return out

    def extra_repr(self) -> str:
        return (
            f"hidden_dim={self.hidden_dim}, modes={self.num_modes}, obs_len={self.obs_len}, "
            f"pred_len={self.pred_len}, use_map={self.use_map}"
        )


def _numel(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def count_parameters(model: nn.Module) -> dict[str, int]:
    """Per-block parameter counts of a :class:`LAformer` (PnS included when attached).

    Keys are ``"<block>.<part>"`` for every child of every top-level block (``encoder.agent_subgraph``,
    ``lane_aware.lane_scorer``, ``decoder.mode_proj``, ``pns.tracer`` …), one ``"<block>"`` total per
    top-level block, and ``"total"``. Blocks that the configuration does not build are absent.
    """
    counts: dict[str, int] = {}
    for name, block in model.named_children():
        if block is None:
            continue
        counts[name] = _numel(block)
        if name == "encoder" and getattr(block, "map_interaction", None) is not None:
            for part, child in block.named_children():
                if part != "map_interaction" and child is not None:
                    counts[f"{name}.{part}"] = _numel(child)
            counts["encoder.a2l"] = _numel(block.map_interaction.a2l)
            counts["encoder.l2a"] = _numel(block.map_interaction.l2a)
            continue
        for part, child in block.named_children():
            if child is not None:
                counts[f"{name}.{part}"] = _numel(child)
        direct = sum(p.numel() for p in block.parameters(recurse=False))
        if direct:
            counts[f"{name}.(own)"] = direct
    counts["total"] = _numel(model)
    return counts
