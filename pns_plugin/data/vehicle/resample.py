"""Neighbour extent filter (LAformer's ``discard_poses_outside_extent``) and temporal resampling of samples."""

from __future__ import annotations

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.vehicle.sample import DEFAULT_EXTENT, Extent, VehicleSample

__all__ = ["extent_keep_mask", "filter_neighbours", "resample_indices", "gather_steps", "downsample_sample"]


def extent_keep_mask(agents_local: np.ndarray, agent_mask: np.ndarray, extent: Extent | None) -> np.ndarray:
    """``[A]`` bool: rows with any valid point in ``extent`` (row 0, the target, always kept)."""
    agent_mask = np.asarray(agent_mask, dtype=bool)
    keep = (
        agent_mask.any(axis=1) if extent is None else (extent.contains(agents_local) & agent_mask).any(axis=1)
    )
    if len(keep):
        keep[0] = True
    return keep


def filter_neighbours(
    agents_local: np.ndarray,
    agent_mask: np.ndarray,
    agent_type: np.ndarray,
    extent: Extent | None = DEFAULT_EXTENT,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Apply the neighbour extent rule; returns ``(agents, agent_mask, agent_type, n_dropped)``.

    ``extent=None`` keeps every neighbour that has at least one valid observation.
    """
    keep = extent_keep_mask(agents_local, agent_mask, extent)
    return agents_local[keep], agent_mask[keep], agent_type[keep], int((~keep).sum())


def resample_indices(now: int, n_hist: int, n_fut: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Step indices of a history/future window, every ``stride``-th step, aligned so "now" is kept.

    History: ``now - stride*(n_hist-1), …, now - stride, now``; future: ``now + stride, …, now +
    stride*n_fut``. Indices may fall outside the recorded steps (negative or too large): gather them
    with :func:`gather_steps`, which masks them. 10 Hz → 2 Hz is ``stride=5``.
    """
    if n_hist < 1 or n_fut < 0 or stride < 1:
        raise InputError(f"need n_hist >= 1, n_fut >= 0, stride >= 1; got {n_hist}, {n_fut}, {stride}")
    hist = now - stride * np.arange(n_hist - 1, -1, -1)
    fut = now + stride * np.arange(1, n_fut + 1)
    return hist.astype(np.int64), fut.astype(np.int64)


def gather_steps(values: np.ndarray, mask: np.ndarray, idx: np.ndarray, axis: int = -2):
    """Take steps ``idx`` of ``values [..., T, C]`` / ``mask [..., T]``; out-of-range steps are masked.

    ``axis`` is the time axis of ``values`` (the mask's time axis is its last one).
    """
    values = np.asarray(values)
    mask = np.asarray(mask, dtype=bool)
    n = mask.shape[-1]
    idx = np.asarray(idx, dtype=np.int64)
    inside = (idx >= 0) & (idx < n)
    safe = np.clip(idx, 0, max(n - 1, 0))
    out = np.take(values, safe, axis=axis)
    out_mask = np.take(mask, safe, axis=-1) & inside
    out = np.where(np.expand_dims(out_mask, -1), out, 0)
    return out, out_mask


def downsample_sample(
    sample: VehicleSample, stride: int = 5, n_hist: int | None = None, n_fut: int | None = None
) -> VehicleSample:
    """Resample a sample in time (10 Hz → 2 Hz with ``stride=5``), keeping "now" (the last history step).

    History steps ``now − stride·k`` (``k = n_hist−1 … 0``; default ``n_hist = T_h // stride + 1``, so
    20 steps at 10 Hz give 5 points, the first one masked when it falls before the recording) and
    future steps ``now + stride·k`` (``k = 1 … n_fut``; default ``T_f // stride``). The frame is kept;
    neighbours left with no valid point are removed; lanes are unchanged; ``dt`` is multiplied.
    """
    t_h, t_f = sample.history_len, sample.future_len
    n_hist = t_h // stride + 1 if n_hist is None else n_hist
    n_fut = t_f // stride if n_fut is None else n_fut
    hist_idx, fut_idx = resample_indices(t_h - 1, n_hist, n_fut, stride)
    agents, amask = gather_steps(sample.agents, sample.agent_mask, hist_idx)
    future, fmask = gather_steps(sample.future, sample.future_mask, fut_idx - t_h)
    keep = amask.any(axis=1)
    keep[0] = True
    return VehicleSample(
        agents=agents[keep],
        agent_mask=amask[keep],
        agent_type=sample.agent_type[keep],
        future=future,
        future_mask=fmask,
        origin=sample.origin,
        rotation=sample.rotation,
        lanes=sample.lanes,
        lane_mask=sample.lane_mask,
        lane_attrs=sample.lane_attrs,
        sample_id=sample.sample_id,
        dt=sample.dt * stride,
    )




