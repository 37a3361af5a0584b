"""``VehicleDataset`` and ``collate_vehicle``: vehicle samples to padded ``VehicleBatch`` tensors."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from pns_plugin.core.errors import InputError
from pns_plugin.data.types import AGENT_TYPES, VehicleBatch
from pns_plugin.data.vehicle.sample import VehicleSample

__all__ = ["VehicleDataset", "collate_vehicle"]


class VehicleDataset(Dataset):
    """A torch ``Dataset`` over a list of :class:`VehicleSample`; batch it with :func:`collate_vehicle`.

    ``DataLoader(VehicleDataset(samples), batch_size=32, collate_fn=collate_vehicle)``.
    """

    def __init__(self, samples: Sequence[VehicleSample]):
        self.samples = list(samples)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> VehicleSample:
        return self.samples[index]


def collate_vehicle(samples: Sequence[VehicleSample]) -> VehicleBatch:
    """Pad samples into a :class:`VehicleBatch` (``A`` and ``M`` padded to the batch maxima).

    Padding rows are zeros with masks False and agent type ``other``. All samples must share
    ``T_h``, ``T_f``, ``dt`` and (when they have lanes) ``P`` and ``F_l``. If some samples have lanes
    and others do not, the map-free ones get ``M = 0`` (all-False lane mask); if none has lanes the
    batch's lane fields are ``None``.
    """
    samples = list(samples)
    if not samples:
        raise InputError("collate_vehicle needs at least one sample")
    t_h = {s.history_len for s in samples}
    t_f = {s.future_len for s in samples}
    dts = {round(s.dt, 9) for s in samples}
    if len(t_h) > 1 or len(t_f) > 1 or len(dts) > 1:
        raise InputError(
            f"samples disagree on T_h {sorted(t_h)}, T_f {sorted(t_f)} or dt {sorted(dts)}: "
            "load them with the same settings"
        )
    b = len(samples)
    (t_h,), (t_f,) = t_h, t_f
    a_max = max(s.num_agents for s in samples)
    agents = np.zeros((b, a_max, t_h, 2), dtype=np.float32)
    agent_mask = np.zeros((b, a_max, t_h), dtype=bool)
    agent_type = np.full((b, a_max), AGENT_TYPES["other"], dtype=np.int64)
    for i, s in enumerate(samples):
        n = s.num_agents
        agents[i, :n] = s.agents
        agent_mask[i, :n] = s.agent_mask
        agent_type[i, :n] = s.agent_type
    future = np.stack([s.future for s in samples])
    future_mask = np.stack([s.future_mask for s in samples])
    origin = np.stack([s.origin for s in samples])
    rotation = np.array([s.rotation for s in samples], dtype=np.float64)

    lanes = lane_mask = lane_attrs = None
    with_map = [s for s in samples if s.lanes is not None]
    if with_map:
        ps = {s.lanes.shape[1] for s in with_map}
        fs = {s.lane_attrs.shape[1] for s in with_map}
        if len(ps) > 1 or len(fs) > 1:
            raise InputError(f"samples disagree on lane points P {sorted(ps)} or attributes F_l {sorted(fs)}")
        (p,), (f,) = ps, fs
        m_max = max(s.num_lanes for s in samples)
        lanes_np = np.zeros((b, m_max, p, 2), dtype=np.float32)
        lane_mask_np = np.zeros((b, m_max, p), dtype=bool)
        lane_attrs_np = np.zeros((b, m_max, f), dtype=np.float32)
        for i, s in enumerate(samples):
            if s.lanes is None or s.num_lanes == 0:
                continue
            m = s.num_lanes
            lanes_np[i, :m] = s.lanes
            lane_mask_np[i, :m] = s.lane_mask
            lane_attrs_np[i, :m] = s.lane_attrs
        lanes = torch.from_numpy(lanes_np)
        lane_mask = torch.from_numpy(lane_mask_np)
        lane_attrs = torch.from_numpy(lane_attrs_np)

    return VehicleBatch(
        agents=torch.from_numpy(agents),
        agent_mask=torch.from_numpy(agent_mask),
        agent_type=torch.from_numpy(agent_type),
        future=torch.from_numpy(future.astype(np.float32)),
        future_mask=torch.from_numpy(future_mask),
        origin=torch.from_numpy(origin.astype(np.float32)),
        rotation=torch.from_numpy(rotation.astype(np.float32)),
        lanes=lanes,
        lane_mask=lane_mask,
        lane_attrs=lane_attrs,
        sample_ids=[s.sample_id for s in samples],
        dt=float(samples[0].dt),
        predecessor_ids=_pool_predecessors(samples, a_max),
    )


def _pool_predecessors(samples: Sequence[VehicleSample], a_max: int) -> torch.Tensor | None:
    """``[B, T_f]`` ``b * A + row`` of each sample's ``predecessor_rows`` (``None`` unless all have them)."""
    if not samples or any(s.predecessor_rows is None for s in samples):
        return None
    rows = np.stack([np.asarray(s.predecessor_rows, dtype=np.int64) for s in samples])
    pool = rows + (np.arange(len(samples), dtype=np.int64) * a_max)[:, None]
    return torch.from_numpy(np.where(rows >= 0, pool, -1))



