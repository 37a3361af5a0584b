"""Lane centre lines to LAformer's lane segments: resampling, clipping, turn direction, attributes."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.vehicle.frame import to_target_frame, wrap_angle
from pns_plugin.data.vehicle.sample import DEFAULT_EXTENT, LANE_ATTRS, Extent

__all__ = ["resample_polyline", "lane_turn_direction", "lane_segments"]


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
        raise InputError(f"points_per_segment must be >= 2, got {p}")
    attrs = np.asarray(attrs, dtype=np.float32)
    if attrs.size == 0:
        n_attr = attrs.shape[1] if attrs.ndim == 2 else len(LANE_ATTRS)
        attrs = attrs.reshape(0, n_attr)
    else:
        attrs = attrs.reshape(len(polylines), -1)
        n_attr = attrs.shape[1]
    if len(attrs) != len(polylines):
        raise InputError(f"{len(polylines)} lane polylines but {len(attrs)} attribute rows")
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




