"""LAformer encoder: per-step agent / lane features, the GRU subgraphs and the A2L / L2A transformer layers.

Re-implemented from the description of the official LAformer code (``research/laformer.md`` §2.2) with
these deliberate differences, each a fix or a consequence of the shared :class:`VehicleBatch` format:

- **Agent feature vector** (:func:`agent_features`, width :data:`AGENT_FEATURES` = 10 per observed step):
  ``[x, y, dx, dy, τ, vehicle, pedestrian, cyclist, other, is_target]`` in the target-centric frame
  (metres), where ``(dx, dy)`` is the displacement from the agent's previous *valid* observation (0 at
  its first one), ``τ = (t − (T_h − 1)) / (T_h − 1) ∈ [−1, 0]`` is the normalised time index (0 = now)
  and the four type flags are the one-hot of :data:`pns_plugin.data.types.AGENT_TYPES`. It replaces the
  official 32-wide row ``[x, y, v, a, yaw-rate, 1, is_vehicle, is_target, is_pedestrian, agent id,
  time id, 0 × 21]``: speed/acceleration/yaw-rate are scalars the loaders do not provide (the
  displacement carries the same motion information), and the raw integer agent id and time index went
  into the MLP un-normalised (the id is arbitrary; it is dropped, the time index is normalised).
- **Lane feature vector** (:func:`lane_features`, ``4 + F_l + 1`` per vector): each pair of consecutive
  valid centre-line points of a segment is one vector ``[x_start, y_start, x_end, y_end, attrs…, τ]``
  with the segment's attributes (``lane_attrs``: intersection, turn, traffic control) and the
  normalised vector index ``τ = j / (P − 2)``. The official row also holds the point before the start
  ("prev-prev", extrapolated for the first vector), stop-line / pedestrian-crossing flags per point, a
  constant 1 and the raw integer point and polyline ids.
- **Padding is masked, not encoded.** The official subgraphs run zero rows through the GRU and never
  mask padded agents or lanes. Here the GRUs skip invalid steps (:func:`masked_gru`: valid steps are
  moved to the front and packed), padded agents / lanes get a zero embedding, and they are key-padding
  masked in every attention. A sample's outputs therefore do not depend on how much padding the batch
  adds.
- **Dead weights dropped.** The official subgraphs each hold a ``layers`` ModuleList of 3 × MLP(D → D/2)
  (3 × 2,144 = 6,432 parameters at D = 64) and the encoder a ``point_level_cross_attention`` (12,480)
  that are never called: 25,344 parameters, not built here (the 64 unused key biases of the global
  graph, the rest of the official 25,408 dead parameters, are dropped in
  :mod:`pns_backbones.laformer.global_graph`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from pns_backbones.common import MLP, init_weights
from pns_backbones.common.recurrent import gru_layers
from torch import Tensor, nn

from pns_plugin.core.errors import InputError
from pns_plugin.data.types import AGENT_TYPES, VehicleBatch

__all__ = [
    "AGENT_FEATURES",
    "agent_features",
    "lane_features",
    "masked_gru",
    "safe_key_padding_mask",
    "reset_transformer",
    "transformer_decoder",
    "AgentSubgraph",
    "LaneSubgraph",
    "MapInteraction",
    "EncoderOutput",
    "LAformerEncoder",
]

#: Width of the per-step agent feature vector of :func:`agent_features`.
AGENT_FEATURES = 5 + len(AGENT_TYPES) + 1


# ---------------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------------


def _previous_valid(points: Tensor, mask: Tensor) -> Tensor:
    """``[..., T, 2]`` position of the last valid step strictly before each step (itself if none)."""
    steps = points.shape[-2]
    idx = torch.arange(steps, device=points.device).expand(mask.shape)
    last_valid = torch.where(mask, idx, torch.full_like(idx, -1)).cummax(dim=-1).values  # [..., T]
    prev = torch.cat([torch.full_like(last_valid[..., :1], -1), last_valid[..., :-1]], dim=-1)
    prev = torch.where(prev >= 0, prev, idx)  # no earlier valid step: displacement 0
    return torch.gather(points, -2, prev.unsqueeze(-1).expand(*prev.shape, 2))


def agent_features(batch: VehicleBatch) -> tuple[Tensor, Tensor]:
    """Per-step agent feature rows (see the module docstring for the layout).

    Args:
        batch: a :class:`VehicleBatch` (``agents [B, A, T_h, 2]``, ``agent_mask``, ``agent_type``).

    Returns:
        ``(features [B, A, T_h, AGENT_FEATURES], step_mask [B, A, T_h])``; invalid steps are zero.
        Row 0 (the target) is always marked valid at its last step, so that every sample has a target.
    """
    pos, mask = batch.agents, batch.agent_mask.bool()
    b, a, t, _ = pos.shape
    mask = mask.clone()
    mask[:, 0, -1] = True  # the target is observed "now" by definition
    pos = torch.where(mask.unsqueeze(-1), pos, torch.zeros_like(pos))
    disp = torch.where(mask.unsqueeze(-1), pos - _previous_valid(pos, mask), torch.zeros_like(pos))
    tau = (torch.arange(t, device=pos.device, dtype=pos.dtype) - (t - 1)) / max(t - 1, 1)
    tau = tau.expand(b, a, t).unsqueeze(-1)
    types = nn.functional.one_hot(batch.agent_type.long().clamp(0, len(AGENT_TYPES) - 1), len(AGENT_TYPES))
    types = types.to(pos.dtype)[:, :, None, :].expand(b, a, t, len(AGENT_TYPES))
    is_target = torch.zeros(b, a, t, 1, dtype=pos.dtype, device=pos.device)
    is_target[:, 0] = 1.0
    feats = torch.cat([pos, disp, tau, types, is_target], dim=-1)
    return torch.where(mask.unsqueeze(-1), feats, torch.zeros_like(feats)), mask


def lane_features(batch: VehicleBatch, attr_dim: int) -> tuple[Tensor, Tensor]:
    """Per-vector lane feature rows (see the module docstring for the layout).

    Args:
        batch: a :class:`VehicleBatch` with ``lanes [B, M, P, 2]`` and ``lane_mask [B, M, P]``
            (``lane_attrs [B, M, F_l]`` optional: zeros when absent).
        attr_dim: ``F_l`` the model was built for.

    Returns:
        ``(features [B, M, P − 1, 4 + F_l + 1], vector_mask [B, M, P − 1])``; a vector is valid when
        both of its end points are. Invalid vectors are zero.
    """
    if batch.lanes is None:
        raise InputError("lane_features: the batch has no lanes (VehicleBatch.lanes is None)")
    lanes = batch.lanes
    b, m, p, _ = lanes.shape
    point_mask = batch.lane_mask.bool() if batch.lane_mask is not None else torch.ones(
        b, m, p, dtype=torch.bool, device=lanes.device)
    lanes = torch.where(point_mask.unsqueeze(-1), lanes, torch.zeros_like(lanes))
    attrs = batch.lane_attrs
    if attrs is None:
        attrs = lanes.new_zeros(b, m, attr_dim)
    if attrs.shape[-1] != attr_dim:
        raise InputError(
            f"lane_features: the model was built for {attr_dim} lane attributes (lane_attr_dim), the batch has "
            f"{attrs.shape[-1]}"
        )
    n_vec = max(p - 1, 0)
    vec_mask = point_mask[:, :, :-1] & point_mask[:, :, 1:]
    tau = torch.arange(n_vec, device=lanes.device, dtype=lanes.dtype) / max(n_vec - 1, 1)
    feats = torch.cat(
        [
            lanes[:, :, :-1],
            lanes[:, :, 1:],
            attrs.to(lanes.dtype)[:, :, None, :].expand(b, m, n_vec, attr_dim),
            tau.expand(b, m, n_vec).unsqueeze(-1),
        ],
        dim=-1,
    )
    return torch.where(vec_mask.unsqueeze(-1), feats, torch.zeros_like(feats)), vec_mask


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def masked_gru(gru: nn.GRU, x: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Run a batch-first ``nn.GRU`` over the valid steps of each sequence only.

    A missing step is skipped (the hidden state carries over it) and padding never enters the GRU: a
    row with ``L`` valid steps is the GRU run for ``L`` steps on its valid inputs, in order.

    Computed as one recurrence over the rows that have any valid step, every layer carrying its state
    over the invalid steps (:func:`pns_backbones.common.recurrent.gru_layers` with a step mask: the
    input products of all steps at once, a hand-written backward); rows without any valid step never
    run. The same maths as packing the valid steps (``pack_padded_sequence``), whose backward
    allocated a full-size gradient per step and was most of LAformer's training step.

    Args:
        gru: a ``batch_first`` GRU.
        x: ``[N, T, F]`` inputs.
        mask: ``[N, T]`` bool valid steps.

    Returns:
        ``(outputs [N, T, H], last [N, H])``: top-layer outputs at the original step positions (zero
        at invalid steps) and the top layer's final hidden state (zero for a row with no valid step).
    """
    n, t, _ = x.shape
    hidden = gru.hidden_size
    if n == 0 or t == 0:
        return x.new_zeros(n, t, hidden), x.new_zeros(n, hidden)
    mask = mask.bool()
    rows = mask.any(dim=1).nonzero().squeeze(1)  # host sync: the shapes below depend on the data
    r = rows.numel()
    if r == 0:
        return x.new_zeros(n, t, hidden), x.new_zeros(n, hidden)
    if r < n:
        x, mask = x[rows], mask[rows]
    out = gru_layers(gru, x.transpose(0, 1), mask=mask.t()).transpose(0, 1)  # [r, T, H], state carried
    last = out[:, -1]
    out = torch.where(mask.unsqueeze(-1), out, torch.zeros_like(out))
    if r == n:
        return out, last
    return (out.new_zeros(n, t, hidden).index_copy(0, rows, out), last.new_zeros(n, hidden).index_copy(0, rows, last))


def safe_key_padding_mask(valid: Tensor) -> tuple[Tensor, Tensor]:
    """Key-padding mask for ``nn.MultiheadAttention`` that never masks a whole row.

    A row without any valid key would give NaN attention; such rows attend to everything (finite
    junk) instead, and the caller must discard their result with the returned ``has_any``.

    Args:
        valid: ``[B, N]`` bool valid keys.

    Returns:
        ``(key_padding_mask [B, N]`` True = ignore, ``has_any [B])``.
    """
    has_any = valid.any(dim=1)
    return ~valid & has_any[:, None], has_any


def reset_transformer(module: nn.Module) -> None:
    """Re-initialise every ``nn.MultiheadAttention``, ``Linear`` and ``LayerNorm`` inside ``module``."""
    for sub in module.modules():
        if isinstance(sub, nn.MultiheadAttention):
            sub._reset_parameters()
        elif isinstance(sub, (nn.Linear, nn.LayerNorm)):  # incl. the attention's out_proj
            init_weights(sub)


def transformer_decoder(dim: int, num_heads: int, num_layers: int, dropout: float) -> nn.TransformerDecoder:
    """``nn.TransformerDecoder`` as LAformer builds it: post-norm, ReLU, feed-forward width ``D``, batch-first."""
    layer = nn.TransformerDecoderLayer(dim, num_heads, dim_feedforward=dim, dropout=dropout, batch_first=True)
    return nn.TransformerDecoder(layer, num_layers)


# ---------------------------------------------------------------------------------------------
# Subgraphs
# ---------------------------------------------------------------------------------------------


class AgentSubgraph(nn.Module):
    """Agent polyline encoder: ``MLP → residual MLP → 2-layer GRU`` over the observed steps.

    ``h = MLP(in → D)(x); h = h + MLP(D → D)(h); out, h_n = GRU₂(h)``; the embedding is the final hidden
    state of the top GRU layer (``h_n[-1]``). ``MLP`` is ``Linear → LayerNorm → ReLU``.

    Args:
        in_dim: per-step feature width (:data:`AGENT_FEATURES`).
        hidden_dim: ``D``.
        num_layers: GRU layers (2 in LAformer).
    """

    #: ``h = h + MLP(h)`` (agents) or ``h = MLP(h)`` (lanes).
    residual: bool = True

    def __init__(self, in_dim: int, hidden_dim: int, num_layers: int = 2) -> None:
        super().__init__()
        self.in_dim, self.hidden_dim = in_dim, hidden_dim
        self.input_mlp = MLP(in_dim, hidden_dim)
        self.point_mlp = MLP(hidden_dim, hidden_dim)
        self.gru = nn.GRU(hidden_dim, hidden_dim, num_layers, batch_first=True)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.input_mlp.reset_parameters()
        self.point_mlp.reset_parameters()
        init_weights(self.gru)

    def forward(self, x: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """Encode polylines.

        Args:
            x: ``[N, T, in_dim]`` per-step features.
            mask: ``[N, T]`` bool valid steps.

        Returns:
            ``(embedding [N, D], step_states [N, T, D])``: ``h_n[-1]`` and the top layer's output at every
            step (zero at invalid steps and for rows without any valid step).
        """
        n = x.shape[0]
        rows = mask.any(dim=1).nonzero().squeeze(1)  # padded polylines are not encoded: their outputs are 0
        some = 0 < rows.numel() < n
        if some:
            x, mask = x[rows], mask[rows]
        h = self.input_mlp(x)
        h = h + self.point_mlp(h) if self.residual else self.point_mlp(h)
        steps, last = masked_gru(self.gru, h, mask)
        if some:
            steps = steps.new_zeros(n, *steps.shape[1:]).index_copy(0, rows, steps)
            last = last.new_zeros(n, last.shape[1]).index_copy(0, rows, last)
        return last, steps

    def extra_repr(self) -> str:
        return f"in_dim={self.in_dim}, hidden_dim={self.hidden_dim}, residual={self.residual}"


class LaneSubgraph(AgentSubgraph):
    """Lane-segment encoder: like :class:`AgentSubgraph`, but the second MLP *replaces* ``h``.

    ``h = MLP(D → D)(MLP(in → D)(x))`` then the 2-layer GRU over the segment's vectors (official
    ``PointLevelSubGraph_lane``).

    Args:
        in_dim: per-vector feature width (``4 + F_l + 1``).
        hidden_dim: ``D``.
        num_layers: GRU layers (2).
    """

    residual = False


class MapInteraction(nn.Module):
    """A2L then L2A: ``lanes += TD(lanes ← agents)``; ``agents += TD(agents ← lanes)``.

    Each ``TD`` is an ``nn.TransformerDecoder`` (post-norm, ReLU, feed-forward width ``D``, dropout),
    i.e. self-attention over its own tokens followed by cross-attention to the other set, with
    key-padding masks on both. A sample without any valid lane keeps its agent states unchanged by L2A
    (the official code has no such case: samples without lanes are dropped).

    Args:
        hidden_dim: ``D``.
        num_heads: attention heads (8).
        num_layers: layers of each of A2L and L2A (1 on nuScenes, 3 on Argoverse).
        dropout: dropout (0.1).
    """

    def __init__(self, hidden_dim: int, num_heads: int = 8, num_layers: int = 1, dropout: float = 0.1) -> None:
        super().__init__()
        self.a2l = transformer_decoder(hidden_dim, num_heads, num_layers, dropout)
        self.l2a = transformer_decoder(hidden_dim, num_heads, num_layers, dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_transformer(self.a2l)
        reset_transformer(self.l2a)

    def forward(self, agents: Tensor, agent_valid: Tensor, lanes: Tensor, lane_valid: Tensor) -> tuple[Tensor, Tensor]:
        """Exchange information between agents and lanes.

        Args:
            agents: ``[B, A, D]``; agent_valid: ``[B, A]`` bool (row 0 always valid).
            lanes: ``[B, M, D]``; lane_valid: ``[B, M]`` bool.

        Returns:
            ``(agents [B, A, D], lanes [B, M, D])``, padded rows zero.
        """
        if lanes.shape[1] == 0:
            return agents, lanes
        agent_pad, _ = safe_key_padding_mask(agent_valid)
        lane_pad, has_lane = safe_key_padding_mask(lane_valid)
        lanes = lanes + self.a2l(lanes, agents, tgt_key_padding_mask=lane_pad, memory_key_padding_mask=agent_pad)
        lanes = torch.where(lane_valid.unsqueeze(-1), lanes, torch.zeros_like(lanes))
        update = self.l2a(agents, lanes, tgt_key_padding_mask=agent_pad, memory_key_padding_mask=lane_pad)
        agents = torch.where(has_lane[:, None, None], agents + update, agents)
        agents = torch.where(agent_valid.unsqueeze(-1), agents, torch.zeros_like(agents))
        return agents, lanes


# ---------------------------------------------------------------------------------------------
# Encoder
# ---------------------------------------------------------------------------------------------


@dataclass
class EncoderOutput:
    """What :class:`LAformerEncoder` returns.

    Attributes:
        agents: ``[B, A, D]`` agent encodings (after L2A with the map); row 0 is the target.
        agent_valid: ``[B, A]`` bool, the agent has at least one valid observation.
        agent_steps: ``[B, A, T_h, D]`` top-layer GRU output of every agent at every observed step.
        agent_step_mask: ``[B, A, T_h]`` bool.
        lanes: ``[B, M, D]`` lane encodings after A2L, or ``None`` (map-free).
        lane_valid: ``[B, M]`` bool, or ``None``.
    """

    agents: Tensor
    agent_valid: Tensor
    agent_steps: Tensor
    agent_step_mask: Tensor
    lanes: Tensor | None = None
    lane_valid: Tensor | None = None


class LAformerEncoder(nn.Module):
    """VectorNet-style encoder of LAformer: agent subgraph (+ lane subgraph, A2L, L2A with the map).

    Args:
        hidden_dim: ``D``.
        use_map: build the lane subgraph and the A2L / L2A layers.
        lane_attr_dim: ``F_l`` (3 with :data:`pns_plugin.data.vehicle.LANE_ATTRS`).
        num_heads: heads of A2L / L2A (8).
        map_layers: layers of each of A2L / L2A (1 on nuScenes).
        dropout: transformer dropout (0.1).
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        use_map: bool = False,
        lane_attr_dim: int = 3,
        num_heads: int = 8,
        map_layers: int = 1,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.hidden_dim, self.use_map, self.lane_attr_dim = hidden_dim, use_map, lane_attr_dim
        self.agent_subgraph = AgentSubgraph(AGENT_FEATURES, hidden_dim)
        if use_map:
            self.lane_subgraph = LaneSubgraph(4 + lane_attr_dim + 1, hidden_dim)
            self.map_interaction = MapInteraction(hidden_dim, num_heads, map_layers, dropout)
        else:
            self.lane_subgraph = None
            self.map_interaction = None

    def reset_parameters(self) -> None:
        self.agent_subgraph.reset_parameters()
        if self.use_map:
            self.lane_subgraph.reset_parameters()
            self.map_interaction.reset_parameters()

    def forward(self, batch: VehicleBatch) -> EncoderOutput:
        """Encode the agents (and lanes) of a batch; see :class:`EncoderOutput` for the shapes."""
        feats, step_mask = agent_features(batch)
        b, a, t, f = feats.shape
        embed, steps = self.agent_subgraph(feats.reshape(b * a, t, f), step_mask.reshape(b * a, t))
        agents = embed.reshape(b, a, self.hidden_dim)
        agent_valid = step_mask.any(dim=-1)
        out = EncoderOutput(agents, agent_valid, steps.reshape(b, a, t, self.hidden_dim), step_mask)
        if not self.use_map:
            return out
        if batch.lanes is None:
            raise InputError("LAformer(use_map=True) needs a batch with lanes (VehicleBatch.lanes is None)")
        lane_feats, vec_mask = lane_features(batch, self.lane_attr_dim)
        _, m, v, lf = lane_feats.shape
        lane_embed, _ = self.lane_subgraph(lane_feats.reshape(b * m, v, lf), vec_mask.reshape(b * m, v))
        lanes = lane_embed.reshape(b, m, self.hidden_dim)
        lane_valid = vec_mask.any(dim=-1)
        out.agents, out.lanes = self.map_interaction(agents, agent_valid, lanes, lane_valid)
        out.lane_valid = lane_valid
        return out
