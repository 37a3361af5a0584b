"""The vehicle sample (one target and its neighbours in the target frame), its constants and errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.errors import DataFormatError
from pns_plugin.data.vehicle.frame import from_target_frame

__all__ = ["LANE_ATTRS", "MAX_ABS_COORDINATE", "MAX_POLYLINE_LENGTH", "polyline_length", "DEFAULT_EXTENT", "Extent",
           "UnusableSampleError", "VehicleSample"]

#: Names of the columns of ``VehicleSample.lane_attrs`` / ``VehicleBatch.lane_attrs``.
LANE_ATTRS = ("is_intersection", "turn", "has_traffic_control")


#: Largest accepted ``|x|`` / ``|y|`` of a global position (metres). Samples are computed in float64
#: and moved to the target frame, so city-scale or UTM coordinates (1e7 m) keep sub-micrometre
#: precision; beyond 1e9 m (25 times the Earth's circumference) a value is corrupt, not a place.
MAX_ABS_COORDINATE = 1e9
#: Longest accepted lane centre line, lane boundary or road edge (metres, along the polyline). Lanes are
#: resampled at about 1 m before they are clipped to the extent box, so one corrupt point far away would
#: make billions of points; the shipped maps' longest are 114 m (Argoverse 2), 269 m (nuScenes-mini) and
#: 493 m (OpenStreetMap road edges).
MAX_POLYLINE_LENGTH = 10_000.0


def polyline_length(points: np.ndarray) -> float:
    """Length (m) of a ``[N, 2]`` polyline, ``inf`` when its coordinates overflow (no warning)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.hypot(*np.diff(pts[:, :2], axis=0).T).sum())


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
            raise InputError(f"Extent needs x_min < x_max and y_min < y_max, got {self}")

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
            raise InputError(f"agents must be [A >= 1, T_h, 2], got {self.agents.shape}")
        a, t_h = self.agents.shape[:2]
        if self.agent_mask.shape != (a, t_h):
            raise InputError(f"agent_mask must be {(a, t_h)}, got {self.agent_mask.shape}")
        if self.agent_type.shape != (a,):
            raise InputError(f"agent_type must be ({a},), got {self.agent_type.shape}")
        if self.future.ndim != 2 or self.future.shape[1] != 2:
            raise InputError(f"future must be [T_f, 2], got {self.future.shape}")
        if self.future_mask.shape != self.future.shape[:1]:
            raise InputError(f"future_mask must be {self.future.shape[:1]}, got {self.future_mask.shape}")
        lane_parts = (self.lanes, self.lane_mask, self.lane_attrs)
        if any(p is not None for p in lane_parts):
            if any(p is None for p in lane_parts):
                raise InputError("lanes, lane_mask and lane_attrs must be given together")
            self.lanes = np.asarray(self.lanes, dtype=np.float32)
            self.lane_mask = np.asarray(self.lane_mask, dtype=bool)
            self.lane_attrs = np.asarray(self.lane_attrs, dtype=np.float32)
            if self.lanes.ndim != 3 or self.lanes.shape[2] != 2:
                raise InputError(f"lanes must be [M, P, 2], got {self.lanes.shape}")
            if self.lane_mask.shape != self.lanes.shape[:2]:
                raise InputError(f"lane_mask must be {self.lanes.shape[:2]}, got {self.lane_mask.shape}")
            if self.lane_attrs.ndim != 2 or self.lane_attrs.shape[0] != self.lanes.shape[0]:
                raise InputError(f"lane_attrs must be [M, F_l], got {self.lane_attrs.shape}")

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




