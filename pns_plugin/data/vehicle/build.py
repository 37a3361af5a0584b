"""``build_sample``: the one pipeline every vehicle loader goes through (see the package docstring)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pns_plugin.data.vehicle.frame import DEFAULT_MIN_DISPLACEMENT, target_frame, to_target_frame
from pns_plugin.data.vehicle.lanes import lane_segments
from pns_plugin.data.vehicle.resample import filter_neighbours
from pns_plugin.data.vehicle.sample import DEFAULT_EXTENT, LANE_ATTRS, Extent, VehicleSample

__all__ = ["build_sample"]


def build_sample(
    history: np.ndarray,
    history_mask: np.ndarray,
    agent_type: np.ndarray,
    future: np.ndarray,
    future_mask: np.ndarray,
    *,
    target_headings: np.ndarray | None = None,
    extent: Extent | None = DEFAULT_EXTENT,
    min_displacement: float = DEFAULT_MIN_DISPLACEMENT,
    fallback_heading: float = 0.0,
    lane_polylines: Sequence[np.ndarray] | None = None,
    lane_attrs: np.ndarray | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
    sample_id: str = "",
    dt: float = 0.1,
) -> tuple[VehicleSample, int]:
    """Assemble a :class:`VehicleSample` from *global* arrays; returns ``(sample, n_dropped_neighbours)``.

    Args:
        history: ``[A, T_h, 2]`` global observed positions, row 0 the target, last step "now".
        history_mask: ``[A, T_h]`` valid steps; the target's last step must be valid.
        agent_type: ``[A]`` codes of ``AGENT_TYPES``.
        future: ``[T_f, 2]`` global target future; ``future_mask`` ``[T_f]``.
        target_headings: optional ``[T_h]`` target yaw (rad) for the circular-mean heading.
        extent: neighbour filter and lane clip box (``None``: no filter / no clipping).
        lane_polylines, lane_attrs: optional global lane centre lines and their ``[L, F_l]``
            attributes; ``lane_polylines=None`` gives a map-free sample (``lanes is None``).
    """
    history = np.asarray(history, dtype=np.float64)
    history_mask = np.asarray(history_mask, dtype=bool)
    agent_type = np.asarray(agent_type, dtype=np.int64)
    origin, rotation = target_frame(
        history[0], history_mask[0], target_headings, min_displacement, fallback_heading
    )
    local = to_target_frame(history, origin, rotation)
    local[~history_mask] = 0.0
    local[0, -1] = 0.0  # exactly the origin
    agents, amask, atype, dropped = filter_neighbours(local, history_mask, agent_type, extent)
    fut = to_target_frame(np.asarray(future, dtype=np.float64), origin, rotation)
    future_mask = np.asarray(future_mask, dtype=bool)
    fut[~future_mask] = 0.0
    lanes = lmask = lattrs = None
    if lane_polylines is not None:
        attrs = (
            np.zeros((len(lane_polylines), len(LANE_ATTRS)), dtype=np.float32)
            if lane_attrs is None
            else lane_attrs
        )
        lanes, lmask, lattrs = lane_segments(
            lane_polylines, attrs, origin, rotation, extent, lane_spacing, points_per_segment
        )
    sample = VehicleSample(
        agents=agents,
        agent_mask=amask,
        agent_type=atype,
        future=fut,
        future_mask=future_mask,
        origin=origin,
        rotation=rotation,
        lanes=lanes,
        lane_mask=lmask,
        lane_attrs=lattrs,
        sample_id=sample_id,
        dt=dt,
    )
    return sample, dropped




