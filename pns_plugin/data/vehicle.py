"""Shared vehicle-sample format for Argoverse 1/2 and nuScenes, and the rules every loader applies.

Pipeline of one sample (every vehicle loader goes through :func:`build_sample`):

1. **Target frame.** ``origin`` = the target's current ("now") global position. The heading is the
   *circular* mean (``atan2(mean sin, mean cos)``) of the target's headings over its valid observed
   steps: the given yaw values (Argoverse 2, nuScenes) or, when there are none (Argoverse 1), the
   directions of the displacements between consecutive valid observations, skipping displacements
   shorter than ``min_displacement`` (0.1 m by default; GPS jitter of a parked car). If every step is
   shorter (a slow creeper) the direction of the net first→last displacement is used when that is at
   least ``min_displacement``; a target that never moves more than that (static) gets
   ``fallback_heading = 0`` rad (the global +x axis), i.e. ``rotation = π/2``.
   LAformer averages yaw arithmetically, which is wrong near ±π (+3.1 and −3.1 average to 0); the
   circular mean gives ±π there.
2. **Rotation** (LAformer convention): the mean heading is turned onto ``+y`` (``+x`` is the
   target's right). ``rotation = π/2 − heading`` wrapped to ``[-π, π)`` and
   ``p_local = R(rotation) @ (p_global − origin)`` with ``R(a) = [[cos a, −sin a], [sin a, cos a]]``;
   the inverse is ``p_global = R(−rotation) @ p_local + origin`` (:func:`from_target_frame`).
3. **Neighbour extent filter** (LAformer's ``discard_poses_outside_extent``): a neighbour is kept if
   *any* of its valid observed points lies in the box ``x ∈ [-50, 50]``, ``y ∈ [-20, 80]`` m of the
   target frame (:class:`Extent`, configurable). The target (row 0) is always kept. The number of
   dropped neighbours is returned. Neighbour order is the loader's input order otherwise.
4. **Lanes** (:func:`lane_segments`): centre lines are transformed to the target frame, resampled
   at ``spacing`` metres (1 m) along their arc length, clipped to the same extent box (a lane that
   leaves and re-enters the box becomes several pieces; pieces with < 2 points are dropped) and cut
   into segments of ``points_per_segment`` points. Consecutive segments of a piece **share their
   end point** (stride ``P − 1``) so no gap is left between them (LAformer cuts non-overlapping
   5-point chunks, which leaves a ~1 m gap); a remainder of ≥ 2 points is its own, padded segment.
   Per-segment attributes (``LANE_ATTRS``), each in ``{-1, 0, +1}``:
   ``is_intersection`` (+1 yes, −1 no, 0 unknown), ``turn`` (−1 left, 0 straight, +1 right, from the
   full lane's geometry, see :func:`lane_turn_direction`), ``has_traffic_control`` (+1/−1, 0 unknown).

All positions that are not valid (missing steps, padding) are set to 0 and masked False.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from .errors import DataFormatError
from .types import AGENT_TYPES, VehicleBatch

__all__ = [
    "LANE_ATTRS",
    "MAX_ABS_COORDINATE",
    "DEFAULT_EXTENT",
    "Extent",
    "UnusableSampleError",
    "VehicleSample",
    "LoadReport",
    "VehicleDataset",
    "rotation_matrix",
    "wrap_angle",
    "circular_mean",
    "target_heading",
    "target_frame",
    "to_target_frame",
    "from_target_frame",
    "extent_keep_mask",
    "filter_neighbours",
    "resample_indices",
    "gather_steps",
    "downsample_sample",
    "resample_polyline",
    "lane_turn_direction",
    "lane_segments",
    "build_sample",
    "collate_vehicle",
    "save_samples",
    "load_samples",
    "resolve_cache_dir",
    "settings_digest",
]

#: Names of the columns of ``VehicleSample.lane_attrs`` / ``VehicleBatch.lane_attrs``.
LANE_ATTRS = ("is_intersection", "turn", "has_traffic_control")

#: Displacements shorter than this (metres) are ignored when the heading is estimated from motion.
DEFAULT_MIN_DISPLACEMENT = 0.1

#: Largest accepted ``|x|`` / ``|y|`` of a global position (metres). Samples are computed in float64
#: and moved to the target frame, so city-scale or UTM coordinates (1e7 m) keep sub-micrometre
#: precision; beyond 1e9 m (25 times the Earth's circumference) a value is corrupt, not a place.
MAX_ABS_COORDINATE = 1e9


class UnusableSampleError(DataFormatError):
    """A well-formed input that cannot give a sample (no target, target too short, …).

    ``reason`` is a short machine-readable tag (``"no_agent"``, ``"incomplete_agent"``, …) under
    which dataset loaders count the skip in :class:`LoadReport`.
    """

    def __init__(self, path, detail: str, reason: str, **kwargs) -> None:
        self.reason = reason
        super().__init__(path, detail, **kwargs)


@dataclass(frozen=True)
class Extent:
    """Axis-aligned box in the target frame (metres). LAformer: x ∈ [-50, 50], y ∈ [-20, 80]."""

    x_min: float = -50.0
    x_max: float = 50.0
    y_min: float = -20.0
    y_max: float = 80.0

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(f"Extent needs x_min < x_max and y_min < y_max, got {self}")

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``[...]`` bool: which of the ``[..., 2]`` points lie inside the box (borders included)."""
        x, y = points[..., 0], points[..., 1]
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)


#: The LAformer box, shared default of every loader (``Extent`` is frozen, so sharing is safe).
DEFAULT_EXTENT = Extent()


@dataclass
class VehicleSample:
    """One target-centric vehicle sample (numpy arrays, the per-sample form of :class:`VehicleBatch`).

    Attributes:
        agents: ``[A, T_h, 2]`` float32 observed positions in the target frame; row 0 is the target,
            the last step is "now" (so ``agents[0, -1] == (0, 0)``).
        agent_mask: ``[A, T_h]`` bool valid observations.
        agent_type: ``[A]`` int64 codes of :data:`~pns_plugin.data.types.AGENT_TYPES`.
        future: ``[T_f, 2]`` float32 target ground-truth future in the target frame (0 where unknown).
        future_mask: ``[T_f]`` bool valid future steps.
        origin: ``[2]`` float64 target's current global position.
        rotation: angle of the frame transform, ``p_local = R(rotation) @ (p_global - origin)``.
        lanes: optional ``[M, P, 2]`` float32 lane-segment centre-line points (target frame).
        lane_mask: optional ``[M, P]`` bool valid lane points.
        lane_attrs: optional ``[M, F_l]`` float32 per-segment attributes (:data:`LANE_ATTRS`).
        sample_id: name of the sample (file stem, scenario id, ``instance_sample`` token …).
        dt: seconds between steps.
        predecessor_rows: optional ``[T_f]`` int64 row of ``agents`` that is the target's true
            predecessor at each future step, ``-1`` for none (generated data only).
    """

    agents: np.ndarray
    agent_mask: np.ndarray
    agent_type: np.ndarray
    future: np.ndarray
    future_mask: np.ndarray
    origin: np.ndarray
    rotation: float
    lanes: np.ndarray | None = None
    lane_mask: np.ndarray | None = None
    lane_attrs: np.ndarray | None = None
    sample_id: str = ""
    dt: float = 0.1
    predecessor_rows: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.agents = np.asarray(self.agents, dtype=np.float32)
        self.agent_mask = np.asarray(self.agent_mask, dtype=bool)
        self.agent_type = np.asarray(self.agent_type, dtype=np.int64)
        self.future = np.asarray(self.future, dtype=np.float32)
        self.future_mask = np.asarray(self.future_mask, dtype=bool)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(2)
        self.rotation = float(self.rotation)
        self.dt = float(self.dt)
        if self.agents.ndim != 3 or self.agents.shape[2] != 2 or self.agents.shape[0] < 1:
            raise ValueError(f"agents must be [A >= 1, T_h, 2], got {self.agents.shape}")
        a, t_h = self.agents.shape[:2]
        if self.agent_mask.shape != (a, t_h):
            raise ValueError(f"agent_mask must be {(a, t_h)}, got {self.agent_mask.shape}")
        if self.agent_type.shape != (a,):
            raise ValueError(f"agent_type must be ({a},), got {self.agent_type.shape}")
        if self.future.ndim != 2 or self.future.shape[1] != 2:
            raise ValueError(f"future must be [T_f, 2], got {self.future.shape}")
        if self.future_mask.shape != self.future.shape[:1]:
            raise ValueError(f"future_mask must be {self.future.shape[:1]}, got {self.future_mask.shape}")
        lane_parts = (self.lanes, self.lane_mask, self.lane_attrs)
        if any(p is not None for p in lane_parts):
            if any(p is None for p in lane_parts):
                raise ValueError("lanes, lane_mask and lane_attrs must be given together")
            self.lanes = np.asarray(self.lanes, dtype=np.float32)
            self.lane_mask = np.asarray(self.lane_mask, dtype=bool)
            self.lane_attrs = np.asarray(self.lane_attrs, dtype=np.float32)
            if self.lanes.ndim != 3 or self.lanes.shape[2] != 2:
                raise ValueError(f"lanes must be [M, P, 2], got {self.lanes.shape}")
            if self.lane_mask.shape != self.lanes.shape[:2]:
                raise ValueError(f"lane_mask must be {self.lanes.shape[:2]}, got {self.lane_mask.shape}")
            if self.lane_attrs.ndim != 2 or self.lane_attrs.shape[0] != self.lanes.shape[0]:
                raise ValueError(f"lane_attrs must be [M, F_l], got {self.lane_attrs.shape}")

    @property
    def num_agents(self) -> int:
        return self.agents.shape[0]

    @property
    def num_neighbours(self) -> int:
        return self.agents.shape[0] - 1

    @property
    def num_lanes(self) -> int:
        return 0 if self.lanes is None else self.lanes.shape[0]

    @property
    def history_len(self) -> int:
        return self.agents.shape[1]

    @property
    def future_len(self) -> int:
        return self.future.shape[0]

    def to_global(self, local: np.ndarray) -> np.ndarray:
        """Map ``[..., 2]`` target-frame points (e.g. predictions) back to the global frame."""
        return from_target_frame(local, self.origin, self.rotation)


@dataclass
class LoadReport:
    """What a dataset loader did: how many samples it produced and why it skipped the others.

    ``skipped`` counts skipped inputs by reason; ``examples`` keeps the first messages (with the
    file/line) of each reason so that nothing is skipped silently.
    """

    dataset: str = ""
    split: str = ""
    num_inputs: int = 0
    num_samples: int = 0
    skipped: Counter = field(default_factory=Counter)
    examples: dict[str, list[str]] = field(default_factory=dict)
    dropped_neighbours: int = 0
    from_cache: bool = False
    cache_path: str | None = None
    seconds: float = 0.0

    max_examples = 5

    @property
    def num_skipped(self) -> int:
        return int(sum(self.skipped.values()))

    def skip(self, reason: str, message: str) -> None:
        self.skipped[reason] += 1
        bucket = self.examples.setdefault(reason, [])
        if len(bucket) < self.max_examples:
            bucket.append(message)

    def to_dict(self) -> dict:
        return {
            "dataset": self.dataset,
            "split": self.split,
            "num_inputs": self.num_inputs,
            "num_samples": self.num_samples,
            "skipped": dict(self.skipped),
            "examples": self.examples,
            "dropped_neighbours": self.dropped_neighbours,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LoadReport:
        return cls(
            dataset=d.get("dataset", ""),
            split=d.get("split", ""),
            num_inputs=int(d.get("num_inputs", 0)),
            num_samples=int(d.get("num_samples", 0)),
            skipped=Counter(d.get("skipped", {})),
            examples={k: list(v) for k, v in d.get("examples", {}).items()},
            dropped_neighbours=int(d.get("dropped_neighbours", 0)),
        )

    def summary(self) -> str:
        text = (
            f"{self.dataset}/{self.split}: {self.num_samples} samples from {self.num_inputs} inputs, "
            f"{self.num_skipped} skipped"
        )
        if self.skipped:
            text += " (" + ", ".join(f"{k}: {v}" for k, v in sorted(self.skipped.items())) + ")"
        return text + f", {self.dropped_neighbours} neighbours outside the extent dropped"


# ---------------------------------------------------------------------------------------------
# Frame maths
# ---------------------------------------------------------------------------------------------


def rotation_matrix(angle: float) -> np.ndarray:
    """``R(a) = [[cos a, -sin a], [sin a, cos a]]`` (counter-clockwise rotation)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def wrap_angle(angle):
    """Wrap angles to ``[-π, π)``."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def circular_mean(angles: np.ndarray, weights: np.ndarray | None = None) -> float | None:
    """``atan2(Σ w sin θ, Σ w cos θ)``, or ``None`` when there is no angle or they cancel out."""
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    w = np.ones_like(angles) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    ok = np.isfinite(angles) & (w > 0)
    if not ok.any():
        return None
    s = float(np.sum(w[ok] * np.sin(angles[ok])))
    c = float(np.sum(w[ok] * np.cos(angles[ok])))
    if math.hypot(s, c) < 1e-9 * float(np.sum(w[ok])):
        return None
    return math.atan2(s, c)


def target_heading(
    positions: np.ndarray,
    mask: np.ndarray | None = None,
    headings: np.ndarray | None = None,
    min_displacement: float = DEFAULT_MIN_DISPLACEMENT,
    fallback_heading: float = 0.0,
) -> float:
    """Circular-mean heading of a target over its valid observed steps (see the module docstring).

    Args:
        positions: ``[T, 2]`` global observed positions.
        mask: ``[T]`` valid steps (all valid if ``None``).
        headings: optional ``[T]`` yaw angles (rad); when given they are averaged directly.
        min_displacement: displacements shorter than this are skipped (heading from motion).
        fallback_heading: heading of a target that never moves (or whose headings cancel out).
    """
    positions = np.asarray(positions, dtype=np.float64)
    mask = np.ones(len(positions), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if headings is not None:
        h = np.asarray(headings, dtype=np.float64)[mask]
        mean = circular_mean(h)
        if mean is not None:
            return mean
    pts = positions[mask]
    if len(pts) >= 2:
        d = np.diff(pts, axis=0)
        moving = np.hypot(d[:, 0], d[:, 1]) >= min_displacement
        if moving.any():
            mean = circular_mean(np.arctan2(d[moving, 1], d[moving, 0]))
            if mean is not None:
                return mean
        net = pts[-1] - pts[0]  # a slow mover: every step is short, but it went somewhere
        if math.hypot(net[0], net[1]) >= min_displacement:
            return math.atan2(net[1], net[0])
    return float(fallback_heading)


def target_frame(
    positions: np.ndarray,
    mask: np.ndarray | None = None,
    headings: np.ndarray | None = None,
    min_displacement: float = DEFAULT_MIN_DISPLACEMENT,
    fallback_heading: float = 0.0,
) -> tuple[np.ndarray, float]:
    """``(origin, rotation)`` of the target frame from the target's observed track.

    ``origin`` is the last valid observed position ("now"); ``rotation = π/2 − heading`` (wrapped), so
    that :func:`to_target_frame` turns the heading onto ``+y``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    mask = np.ones(len(positions), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if not mask[-1]:
        raise ValueError("the target's current ('now', last) observation must be valid")
    heading = target_heading(positions, mask, headings, min_displacement, fallback_heading)
    return positions[-1].copy(), float(wrap_angle(math.pi / 2 - heading))


def to_target_frame(points: np.ndarray, origin: np.ndarray, rotation: float) -> np.ndarray:
    """``p_local = R(rotation) @ (p - origin)`` for ``[..., 2]`` points (float64 result)."""
    r = rotation_matrix(rotation)
    return (np.asarray(points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) @ r.T


def from_target_frame(points: np.ndarray, origin: np.ndarray, rotation: float) -> np.ndarray:
    """Inverse of :func:`to_target_frame`: ``p = R(-rotation) @ p_local + origin``."""
    r = rotation_matrix(rotation)
    return np.asarray(points, dtype=np.float64) @ r + np.asarray(origin, dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Neighbours and resampling
# ---------------------------------------------------------------------------------------------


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
        raise ValueError(f"need n_hist >= 1, n_fut >= 0, stride >= 1; got {n_hist}, {n_fut}, {stride}")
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


# ---------------------------------------------------------------------------------------------
# Lanes
# ---------------------------------------------------------------------------------------------


def resample_polyline(points: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Resample a ``[N, 2]`` polyline at (about) ``spacing`` metres along its arc length.

    Keeps both end points; the actual spacing is ``length / round(length / spacing)``. Repeated
    points are removed first; a polyline of zero length gives its single point.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return pts.reshape(0, 2)
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    keep = np.concatenate([[True], seg > 1e-9])
    pts, seg = pts[keep], seg[keep[1:]]
    if len(pts) < 2:
        return pts[:1]
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(round(s[-1] / spacing)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)


def lane_turn_direction(points: np.ndarray, threshold: float = math.pi / 6) -> int:
    """Turn of a lane from its centre line: −1 left, 0 straight, +1 right.

    The signed heading change along the polyline (sum of wrapped changes between consecutive
    segments; counter-clockwise positive) is compared with ``threshold`` (30°). Rigid transforms do
    not change it, so the global or the target-frame centre line give the same answer.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return 0
    d = np.diff(pts, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-6]
    if len(d) < 2:
        return 0
    h = np.arctan2(d[:, 1], d[:, 0])
    total = float(np.sum(wrap_angle(np.diff(h))))
    if total > threshold:
        return -1
    if total < -threshold:
        return 1
    return 0


def _contiguous_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), …]`` of the runs of True in a 1-D bool array."""
    if not flags.any():
        return []
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))


def lane_segments(
    polylines: Sequence[np.ndarray],
    attrs: np.ndarray | Sequence[Sequence[float]],
    origin: np.ndarray,
    rotation: float,
    extent: Extent | None = DEFAULT_EXTENT,
    spacing: float = 1.0,
    points_per_segment: int = 10,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut global lane centre lines into target-frame segments (rules in the module docstring).

    Args:
        polylines: ``L`` global centre lines, each ``[N_i, 2]`` (or ``[N_i, >=2]``; extra columns
            such as z or yaw are ignored).
        attrs: ``[L, F_l]`` attributes of each lane, copied to each of its segments.
        origin, rotation: the target frame.
        extent: clip box (``None`` keeps every point).
        spacing: resampling step along the centre line (metres).
        points_per_segment: ``P``.

    Returns:
        ``lanes [M, P, 2]`` float32, ``lane_mask [M, P]`` bool, ``lane_attrs [M, F_l]`` float32; ``M``
        may be 0 (no lane in the box) — an empty, valid map.
    """
    p = int(points_per_segment)
    if p < 2:
        raise ValueError(f"points_per_segment must be >= 2, got {p}")
    attrs = np.asarray(attrs, dtype=np.float32)
    if attrs.size == 0:
        n_attr = attrs.shape[1] if attrs.ndim == 2 else len(LANE_ATTRS)
        attrs = attrs.reshape(0, n_attr)
    else:
        attrs = attrs.reshape(len(polylines), -1)
        n_attr = attrs.shape[1]
    if len(attrs) != len(polylines):
        raise ValueError(f"{len(polylines)} lane polylines but {len(attrs)} attribute rows")
    segs: list[np.ndarray] = []
    seg_attrs: list[np.ndarray] = []
    stride = p - 1
    for line, attr in zip(polylines, attrs, strict=True):
        pts = np.asarray(line, dtype=np.float64)
        if pts.ndim != 2 or len(pts) < 2:
            continue
        local = resample_polyline(to_target_frame(pts[:, :2], origin, rotation), spacing)
        inside = np.ones(len(local), dtype=bool) if extent is None else extent.contains(local)
        for start, stop in _contiguous_runs(inside):
            piece = local[start:stop]
            if len(piece) < 2:
                continue
            for s in range(0, len(piece) - 1, stride):
                chunk = piece[s : s + p]
                if len(chunk) < 2:
                    break
                segs.append(chunk)
                seg_attrs.append(attr)
    m = len(segs)
    lanes = np.zeros((m, p, 2), dtype=np.float32)
    mask = np.zeros((m, p), dtype=bool)
    for i, chunk in enumerate(segs):
        lanes[i, : len(chunk)] = chunk
        mask[i, : len(chunk)] = True
    lane_attrs = np.stack(seg_attrs).astype(np.float32) if m else np.zeros((0, n_attr), dtype=np.float32)
    return lanes, mask, lane_attrs


# ---------------------------------------------------------------------------------------------
# Sample assembly
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# Dataset and collate
# ---------------------------------------------------------------------------------------------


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
        raise ValueError("collate_vehicle needs at least one sample")
    t_h = {s.history_len for s in samples}
    t_f = {s.future_len for s in samples}
    dts = {round(s.dt, 9) for s in samples}
    if len(t_h) > 1 or len(t_f) > 1 or len(dts) > 1:
        raise ValueError(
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
            raise ValueError(f"samples disagree on lane points P {sorted(ps)} or attributes F_l {sorted(fs)}")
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


# ---------------------------------------------------------------------------------------------
# On-disk cache of processed samples
# ---------------------------------------------------------------------------------------------

#: Bump when the processing changes, so that old caches are not reused.
CACHE_FORMAT_VERSION = 1


def resolve_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir``, else ``$PNS_CACHE_DIR``, else ``~/.cache/pns_plugin``."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    env = os.environ.get("PNS_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "pns_plugin"


def settings_digest(settings: dict, inputs: Sequence[tuple[str, str]] = ()) -> str:
    """sha256 of the JSON of ``settings`` (plus the cache format version) and ``(name, digest)`` inputs."""
    h = hashlib.sha256()
    h.update(json.dumps({"_v": CACHE_FORMAT_VERSION, **settings}, sort_keys=True, default=str).encode())
    for name, digest in inputs:
        h.update(f"\0{name}\0{digest}".encode())
    return h.hexdigest()


def save_samples(path: str | os.PathLike, samples: Sequence[VehicleSample], meta: dict | None = None) -> None:
    """Write samples (and a JSON-able ``meta`` dict) to one ``.npz`` atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    samples = list(samples)
    n_agents = np.array([s.num_agents for s in samples], dtype=np.int64)
    has_map = np.array([s.lanes is not None for s in samples], dtype=bool)
    n_lanes = np.array([s.num_lanes for s in samples], dtype=np.int64)
    t_h = samples[0].history_len if samples else 0
    arrays = {
        "n_agents": n_agents,
        "has_map": has_map,
        "n_lanes": n_lanes,
        "agents": np.concatenate([s.agents for s in samples])
        if samples
        else np.zeros((0, t_h, 2), np.float32),
        "agent_mask": np.concatenate([s.agent_mask for s in samples])
        if samples
        else np.zeros((0, t_h), bool),
        "agent_type": np.concatenate([s.agent_type for s in samples]) if samples else np.zeros(0, np.int64),
        "future": np.stack([s.future for s in samples]) if samples else np.zeros((0, 0, 2), np.float32),
        "future_mask": np.stack([s.future_mask for s in samples]) if samples else np.zeros((0, 0), bool),
        "origin": np.stack([s.origin for s in samples]) if samples else np.zeros((0, 2)),
        "rotation": np.array([s.rotation for s in samples], dtype=np.float64),
        "dt": np.array([s.dt for s in samples], dtype=np.float64),
        "sample_id": np.array([s.sample_id for s in samples], dtype=str),
        "meta": np.array(json.dumps(meta or {})),
    }
    mapped = [s for s in samples if s.lanes is not None]
    if mapped:
        arrays["lanes"] = np.concatenate([s.lanes for s in mapped])
        arrays["lane_mask"] = np.concatenate([s.lane_mask for s in mapped])
        arrays["lane_attrs"] = np.concatenate([s.lane_attrs for s in mapped])
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_samples(path: str | os.PathLike) -> tuple[list[VehicleSample], dict]:
    """Read a file written by :func:`save_samples`; returns ``(samples, meta)``."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    meta = json.loads(str(d["meta"]))
    a_off = np.concatenate([[0], np.cumsum(d["n_agents"])])
    m_counts = np.where(d["has_map"], d["n_lanes"], 0)
    m_off = np.concatenate([[0], np.cumsum(m_counts)])
    samples = []
    for i in range(len(d["n_agents"])):
        a0, a1 = a_off[i], a_off[i + 1]
        lanes = lane_mask = lane_attrs = None
        if d["has_map"][i]:
            m0, m1 = m_off[i], m_off[i + 1]
            lanes, lane_mask, lane_attrs = d["lanes"][m0:m1], d["lane_mask"][m0:m1], d["lane_attrs"][m0:m1]
        samples.append(
            VehicleSample(
                agents=d["agents"][a0:a1],
                agent_mask=d["agent_mask"][a0:a1],
                agent_type=d["agent_type"][a0:a1],
                future=d["future"][i],
                future_mask=d["future_mask"][i],
                origin=d["origin"][i],
                rotation=float(d["rotation"][i]),
                lanes=lanes,
                lane_mask=lane_mask,
                lane_attrs=lane_attrs,
                sample_id=str(d["sample_id"][i]),
                dt=float(d["dt"][i]),
            )
        )
    return samples, meta
