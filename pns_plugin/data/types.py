"""Batch containers shared by every dataset, backbone and adapter (pure torch, no PyG)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import torch
from torch import Tensor

__all__ = ["SceneBatch", "VehicleBatch", "AGENT_TYPES"]

#: Integer codes used in ``VehicleBatch.agent_type``.
AGENT_TYPES = {"vehicle": 0, "pedestrian": 1, "cyclist": 2, "other": 3}


def _move(obj, device):
    changes = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, Tensor):
            changes[f.name] = value.to(device)
    return replace(obj, **changes)


@dataclass
class SceneBatch:
    """A batch of pedestrian scenes with every agent of every scene flattened along one axis.

    One scene is one observation window (ETH/UCY, or a generated world). Every agent has the full
    ``obs_len + pred_len`` steps (the GATraj protocol keeps only complete tracks).

    Attributes:
        positions: ``[N, T, 2]`` absolute positions in metres, ``T = obs_len + pred_len``.
        batch: ``[N]`` long, the scene index of each agent, non-decreasing.
        num_scenes: number of scenes ``B`` in the batch.
        obs_len: number of observed steps (8 for ETH/UCY); the last observed step is ``obs_len - 1``.
        scene_ids: optional names of the scenes, ``len == B``.
        predecessor_ids: optional ``[N, pred_len]`` long, the index (into ``N``) of the agent that a
            generated world says this agent follows at each future step, ``-1`` when none. Real
            data has no such field; generated worlds use it to score predecessor-tracing accuracy.
    """

    positions: Tensor
    batch: Tensor
    num_scenes: int
    obs_len: int = 8
    scene_ids: list[str] | None = None
    predecessor_ids: Tensor | None = None

    @property
    def num_agents(self) -> int:
        return self.positions.shape[0]

    @property
    def pred_len(self) -> int:
        return self.positions.shape[1] - self.obs_len

    @property
    def obs(self) -> Tensor:
        """``[N, obs_len, 2]`` observed positions."""
        return self.positions[:, : self.obs_len]

    @property
    def future(self) -> Tensor:
        """``[N, pred_len, 2]`` ground-truth future positions."""
        return self.positions[:, self.obs_len :]

    @property
    def current(self) -> Tensor:
        """``[N, 2]`` position at the last observed step."""
        return self.positions[:, self.obs_len - 1]

    @property
    def ptr(self) -> Tensor:
        """``[B + 1]`` offsets of the scenes along ``N``."""
        counts = torch.bincount(self.batch, minlength=self.num_scenes)
        return torch.cat([counts.new_zeros(1), counts.cumsum(0)])

    def to(self, device) -> SceneBatch:
        return _move(self, device)


@dataclass
class VehicleBatch:
    """A padded batch of target-centric vehicle samples (Argoverse 1/2, nuScenes).

    Sample ``b`` has one target agent (row 0 of ``agents``) and ``A - 1`` padded neighbour rows. All
    coordinates are in the target-centric frame: origin at the target's current position, rotated
    so that the target's (circular-mean) heading points along ``+y``. ``p_local = R(rotation) @
    (p_global - origin)`` with ``R(a) = [[cos a, -sin a], [sin a, cos a]]``.

    Attributes:
        agents: ``[B, A, T_h, 2]`` observed positions; index 0 is the target; the last step is "now".
        agent_mask: ``[B, A, T_h]`` bool, valid observations (padding and missing steps are False).
        agent_type: ``[B, A]`` long, codes of :data:`AGENT_TYPES`.
        future: ``[B, T_f, 2]`` target ground-truth future (zeros where unknown).
        future_mask: ``[B, T_f]`` bool, valid future steps.
        origin: ``[B, 2]`` target's current global position.
        rotation: ``[B]`` rotation angle of the frame transform (radians).
        lanes: ``[B, M, P, 2]`` lane-segment centre-line points, or ``None`` (map-free data).
        lane_mask: ``[B, M, P]`` bool valid lane points, or ``None``.
        lane_attrs: ``[B, M, F_l]`` per-segment attributes (intersection, turn, traffic control), or ``None``.
        sample_ids: names of the samples, ``len == B``.
        dt: seconds between steps.
        predecessor_ids: ``[B, T_f]`` long, generated data only (``world_targets``): the target's true
            predecessor per future step as an index into ``agents.reshape(B * A, T_h, 2)`` (the pool
            a target-centric adapter flattens), ``-1`` for none; ``None`` for recorded data.
    """

    agents: Tensor
    agent_mask: Tensor
    agent_type: Tensor
    future: Tensor
    future_mask: Tensor
    origin: Tensor
    rotation: Tensor
    lanes: Tensor | None = None
    lane_mask: Tensor | None = None
    lane_attrs: Tensor | None = None
    sample_ids: list[str] = field(default_factory=list)
    dt: float = 0.1
    predecessor_ids: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.agents.shape[0]

    @property
    def has_map(self) -> bool:
        return self.lanes is not None

    def to(self, device) -> VehicleBatch:
        return _move(self, device)
