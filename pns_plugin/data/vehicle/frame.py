"""Target-frame maths (circular-mean heading, rotation), the neighbour extent filter and resampling."""

from __future__ import annotations

import math

import numpy as np

from pns_plugin.core.errors import InputError

__all__ = [
    "rotation_matrix", "wrap_angle", "circular_mean", "target_heading", "target_frame", "to_target_frame",
    "from_target_frame", "DEFAULT_MIN_DISPLACEMENT",
]

#: Displacements shorter than this (metres) are ignored when the heading is estimated from motion.
DEFAULT_MIN_DISPLACEMENT = 0.1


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
        raise InputError("the target's current ('now', last) observation must be valid")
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
