"""Argoverse 2 sensor-dataset logs (3D cuboid tracks + ego poses + HD map) → target-centric vehicle windows.

A log folder ``<log_id>/`` holds ``annotations*.feather`` (one row per sweep and track: the cuboid's
centre ``tx_m, ty_m, tz_m`` and rotation ``qw, qx, qy, qz`` **in the ego-vehicle frame** of that sweep;
columns :data:`ANNOTATION_COLUMNS`), ``city_SE3_egovehicle.feather`` (the ego pose ``city_T_ego`` at
about 200 Hz; columns :data:`POSE_COLUMNS`) and ``map/log_map_archive_<log_id>____<CITY>_city_<n>.json``
(the log's vector HD map, city frame). Read with pyarrow only.

**City frame.** Each annotation row is joined with the pose row of the *same* ``timestamp_ns`` (exact
match; an annotation timestamp without a pose is an error naming the pose file) and moved to the city
frame: ``p_city = R(q_pose) · p_ego + t_pose`` with ``R(q)`` the rotation matrix of the unit quaternion
``q = (w, x, y, z)`` (:func:`quaternion_to_rotation`); the yaw is ``yaw(q_pose ⊗ q_box)``
(:func:`quaternion_multiply`, :func:`quaternion_yaw`). Only ``x, y`` are kept.

**Time axis.** The sorted unique annotation timestamps are the sweeps. Sweep ``k`` is step
``Σ_{j≤k} max(1, round(Δ_j / median Δ))``, so a dropped sweep leaves one masked step instead of
joining two tracks across it (the four bundled logs have none: 156–157 contiguous steps, median Δ =
0.1002 s, treated as 10 Hz; a median outside 0.08–0.12 s is an error).

**Tracks.** Rows grouped by ``track_uuid`` (first-appearance order); a track's category is that of its
first row. Two of the bundled logs carry the ego as category ``EGO_VEHICLE``; in the others the ego is
added (``add_ego=True``, track id :data:`EGO_TRACK_ID`) from the pose at each sweep, so every log has
its ego as a vehicle. Agent types: :data:`VEHICLE_CATEGORIES` → vehicle, :data:`PEDESTRIAN_CATEGORIES`
→ pedestrian, :data:`CYCLIST_CATEGORIES` → cyclist, every other category (bollards, cones, signs, …)
→ other.

**Targets and windows** (``DataSpec.targets`` is ignored: a sensor log has no focal track, so every
vehicle is a target — the ``"all"`` protocol by nature). Every track of :data:`VEHICLE_CATEGORIES`
(the MANIFEST's vehicle list, incl. the ego) gives, for every run of ≥ 50 contiguous recorded steps,
the windows of ``OBS_STEPS = 20`` steps (2 s, the last one "now") + ``PRED_STEPS = 30`` (3 s) that
start at the run's first step and every :data:`WINDOW_STRIDE` = 10 steps (1 s) after it while the
window stays inside the run (:func:`~pns_plugin.data.vehicle.argoverse2.run_windows`) — the MANIFEST's
windowing (its 2,123 windows without the added ego; 2,145 with it). Parked cars are targets too
(:func:`moving_windows` counts those that move > 2 m). Windows of one track overlap, so they are
correlated. ``rate_hz=2`` samples every 5th step aligned on "now" (5 + 6 points, the first history
point 2.0 s back, which may be recorded or not).

**Neighbours**: every other track (any category) recorded at one of the window's history steps, then
the extent rule of :mod:`~pns_plugin.data.vehicle` (counted in ``LoadReport.dropped_neighbours``).
The target frame comes from the circular mean of the target's city yaws over its 20 history steps.

**Lanes** (``with_map``; ``DataSpec.map="hd"``): every lane segment of the log's map; the centre
line is the midpoint of the left and right boundaries resampled at the same arc-length fractions
(:func:`~pns_plugin.data.vehicle.argoverse2.boundary_midline`; the sensor maps store no centre line),
then :func:`~pns_plugin.data.vehicle.lane_segments` (target frame, 1 m, extent clip, ``P = 10``).
Attributes: ``is_intersection`` ±1 from the map, ``turn`` from the centre line's heading change,
``has_traffic_control`` 0 (not in AV2 maps). The map's lane types (VEHICLE, BIKE, BUS), boundary mark
types and lane graph are read by nobody yet (``lane_types`` selects lane types).

**Split** (fixed, by log, on the protocol card; :data:`LOG_SPLITS`): test = ``7fab2350`` (PIT),
val = ``adcf7d18`` (PIT), train = ``3b3570b4`` (MIA) + ``3bffdcff`` (PIT). The two held-out logs are the
two that av2-api keeps under its ``sensor/val`` fixtures; training gets both cities. The test log is
never seen in training. Any other log goes by ``sha256(log_id) mod 10``: 0–6 train, 7 val, 8–9 test.
Sizes: :data:`SPLIT_SIZES`.

**Bad input.** A feather file that is unreadable or lacks a column, a null/NaN/inf number (row and
column named), a negative ``timestamp_ns``, a zero or non-unit quaternion, a pose table missing an
annotation timestamp or holding one twice, a duplicated (track, timestamp) annotation, sweeps not at
10 Hz or spanning more than :data:`~pns_plugin.data.vehicle.argoverse2.MAX_TIMESTEPS` steps (one corrupt
timestamp far away; the arrays are ``[tracks, steps]``), a missing pose/annotation
file, a map without ``lane_segments`` → :class:`~pns_plugin.data.errors.DataFormatError` /
``DataRootError`` naming the file. :func:`load_av2_sensor` skips a log that raises and counts it under
its reason (``strict=True`` re-raises); an empty folder is an ``EmptySplitError`` naming it.

**Cache**: ``<cache_dir>/av2_sensor_<split>_<rate>hz_<key>.npz``, key = sha256 of the settings and of
every input file's bytes (as Argoverse 1/2).

**Data root**: ``<data_root>/av2_sensor_tracks_with_maps/<log_id>/`` (``data_root`` or
``$PNS_DATA_ROOT``), or log folders directly under ``data_root``.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.checks import first_duplicate
from pns_plugin.data.errors import DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.roots import resolve_data_root
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.argoverse2 import (
    MAX_TIMESTEPS,
    Av2Map,
    count_skipped_lanes,
    read_av2_map,
    run_windows,
    track_window_sample,
    wants_lanes,
    window_shape,
)
from pns_plugin.data.vehicle.cache import file_digests
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.sample import (
    DEFAULT_EXTENT,
    MAX_ABS_COORDINATE,
    Extent,
    UnusableSampleError,
    VehicleSample,
)
from pns_plugin.utils.progress import bar_disabled

__all__ = [
    "DATASET_DIR",
    "ANNOTATION_COLUMNS",
    "POSE_COLUMNS",
    "VEHICLE_CATEGORIES",
    "PEDESTRIAN_CATEGORIES",
    "CYCLIST_CATEGORIES",
    "OBS_STEPS",
    "PRED_STEPS",
    "WINDOW_STRIDE",
    "EGO_TRACK_ID",
    "LOG_SPLITS",
    "SPLIT_RULE",
    "SPLIT_SIZES",
    "SensorLog",
    "quaternion_to_rotation",
    "quaternion_multiply",
    "quaternion_yaw",
    "ego_to_city",
    "log_files",
    "read_poses",
    "read_sensor_log",
    "log_split",
    "split_log_dirs",
    "target_windows",
    "moving_windows",
    "log_samples",
    "load_av2_sensor",
]

DATASET_DIR = "av2_sensor_tracks_with_maps"
ANNOTATION_COLUMNS = ("timestamp_ns", "track_uuid", "category", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
_QUAT = ("qw", "qx", "qy", "qz")
_TRANS = ("tx_m", "ty_m", "tz_m")
#: Categories that are vehicles (targets); the MANIFEST's list.
VEHICLE_CATEGORIES = (
    "REGULAR_VEHICLE", "LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER",
    "ARTICULATED_BUS", "SCHOOL_BUS", "MOTORCYCLE", "EGO_VEHICLE",
)
PEDESTRIAN_CATEGORIES = ("PEDESTRIAN", "STROLLER", "WHEELCHAIR", "OFFICIAL_SIGNALER")
CYCLIST_CATEGORIES = ("BICYCLE", "BICYCLIST", "MOTORCYCLIST", "WHEELED_DEVICE", "WHEELED_RIDER")
OBS_STEPS = 20
PRED_STEPS = 30
#: Steps between window starts within a run (1 s at 10 Hz).
WINDOW_STRIDE = 10
#: ``track_uuid`` of the ego track added from the poses (logs whose annotations have no EGO_VEHICLE).
EGO_TRACK_ID = "ego"
#: The fixed split of the four bundled logs (see "Split" in the module docstring).
LOG_SPLITS = {
    "7fab2350-7eaf-3b7e-a39d-6937a4c1bede": "test",
    "adcf7d18-0510-35b0-a2fa-b4cea13a6d76": "val",
    "3b3570b4-7b0b-3268-a571-b0889dbf40b6": "train",
    "3bffdcff-c3a7-38b6-a0f2-64196d130958": "train",
}
SPLIT_RULE = (
    "fixed, by log: test = 7fab2350 (PIT), val = adcf7d18 (PIT), train = 3b3570b4 (MIA) + 3bffdcff (PIT); "
    "the test log is never seen in training; other logs: sha256(log id) mod 10, 0-6 train, 7 val, 8-9 test"
)
#: Windows per split of the bundled logs with the defaults (10 Hz, ego added): ``(all, moving > 2 m)``.
SPLIT_SIZES = {"train": (1339, 498), "val": (326, 101), "test": (480, 216)}
#: Bump when the processing changes, so that old caches are not reused.
LOADER_VERSION = 1
#: Accepted median sweep interval (s): 10 Hz.
_SWEEP_DT = (0.08, 0.12)

_CODES = {
    **{c: AGENT_TYPES["vehicle"] for c in VEHICLE_CATEGORIES},
    **{c: AGENT_TYPES["pedestrian"] for c in PEDESTRIAN_CATEGORIES},
    **{c: AGENT_TYPES["cyclist"] for c in CYCLIST_CATEGORIES},
}


# ---------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), Hamilton convention
# ---------------------------------------------------------------------------------------------


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """``[..., 3, 3]`` rotation matrices of ``[..., 4]`` quaternions ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``[..., 4]`` quaternions ``(w, x, y, z)``: rotation ``b`` then ``a``."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """``[...]`` heading (rad, about +z, counter-clockwise from +x) of ``[..., 4]`` quaternions: the
    direction of the rotated x axis in the x-y plane."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def ego_to_city(points: np.ndarray, pose_q: np.ndarray, pose_t: np.ndarray) -> np.ndarray:
    """``p_city = R(q_pose) · p_ego + t_pose`` for ``[N, 3]`` points with their ``[N, 4]`` / ``[N, 3]`` poses."""
    rot = quaternion_to_rotation(pose_q)
    return np.einsum("nij,nj->ni", rot, np.asarray(points, dtype=np.float64)) + np.asarray(pose_t, dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


@dataclass
class SensorLog:
    """City-frame tracks of one log on its sweep axis ``0 … T-1``.

    Attributes:
        path: the log folder; log_id: its name; city: from the map file name (``""`` if none).
        timestamps: ``[T]`` int64 ns of each step (0 at a step with no sweep).
        track_ids: ``[N]`` ``track_uuid`` in first-appearance order; categories: ``[N]`` AV2 category.
        positions: ``[N, T, 2]`` float64 city x, y (0 where missing); yaws: ``[N, T]``; mask: ``[N, T]``.
        annotation_path, pose_path, map_path: the files (``map_path`` ``None`` when absent).
        ego_added: whether the ego track was added from the poses.
    """

    path: str
    log_id: str
    city: str
    timestamps: np.ndarray
    track_ids: np.ndarray
    categories: np.ndarray
    positions: np.ndarray
    yaws: np.ndarray
    mask: np.ndarray
    annotation_path: str
    pose_path: str
    map_path: str | None
    ego_added: bool = False

    @property
    def num_steps(self) -> int:
        return self.mask.shape[1]

    @property
    def type_codes(self) -> np.ndarray:
        """``[N]`` :data:`~pns_plugin.data.types.AGENT_TYPES` codes."""
        return np.array([_CODES.get(c, AGENT_TYPES["other"]) for c in self.categories], dtype=np.int64)

    @property
    def is_vehicle(self) -> np.ndarray:
        """``[N]`` bool, tracks of :data:`VEHICLE_CATEGORIES`."""
        return np.isin(self.categories, VEHICLE_CATEGORIES)


def log_files(log_dir: str | os.PathLike) -> tuple[Path, Path, Path | None]:
    """``(annotations, poses, map_json or None)`` of a log folder."""
    d = Path(log_dir)
    if not d.is_dir():
        raise DataRootError(f"log folder {d} does not exist")
    ann = sorted(d.glob("annotations*.feather"))
    if not ann:
        raise DataRootError(f"no annotations*.feather in log folder {d}")
    if len(ann) > 1:
        raise DataRootError(f"{len(ann)} annotation files in {d} ({', '.join(p.name for p in ann)}); expected one")
    pose = d / "city_SE3_egovehicle.feather"
    if not pose.is_file():
        raise DataRootError(f"no ego-pose table {pose} (city_SE3_egovehicle.feather) beside {ann[0].name}")
    maps = sorted((d / "map").glob("log_map_archive_*.json")) or sorted(d.glob("log_map_archive_*.json"))
    if len(maps) > 1:
        raise DataRootError(f"{len(maps)} log_map_archive_*.json maps for log {d}; expected one")
    return ann[0], pose, (maps[0] if maps else None)


def _read_columns(path: Path, required: tuple[str, ...], what: str) -> dict[str, np.ndarray]:
    """The ``required`` columns of a feather file as numpy arrays, checked (see "Bad input")."""
    import pyarrow.feather as feather

    try:
        table = feather.read_table(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
        raise DataFormatError(path, f"not a readable Arrow/feather file ({type(exc).__name__}: {exc})") from exc
    missing = [c for c in required if c not in table.column_names]
    if missing:
        raise DataFormatError(
            path, f"missing column(s) {', '.join(missing)} of the {what}; the file has "
            f"{', '.join(table.column_names) or 'no column'}; expected {', '.join(required)}",
            field=missing[0],
        )
    if table.num_rows == 0:
        raise UnusableSampleError(path, f"the {what} has no rows", "empty")
    out: dict[str, np.ndarray] = {}
    for c in required:
        col = table.column(c)
        if col.null_count:
            row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise DataFormatError(path, f"null value in column {c} at row {row}", field=c)
        arr = col.to_numpy(zero_copy_only=False)
        if c in ("track_uuid", "category"):
            out[c] = arr.astype(str)
            continue
        if c == "timestamp_ns":
            if not np.issubdtype(arr.dtype, np.integer):
                raise DataFormatError(path, f"column timestamp_ns has type {col.type}; expected integer "
                                      "nanoseconds", field=c)
            bad = (arr < 0) | (arr > 2**63 - 1)  # negative ones would overflow the int64 differences
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise DataFormatError(path, f"timestamp_ns {int(arr[row])} at row {row}; expected nanoseconds since "
                                      "the epoch (0 <= timestamp_ns < 2**63)", field=c)
            out[c] = arr.astype(np.int64)
            continue
        try:
            arr = arr.astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise DataFormatError(path, f"column {c} is not numeric ({exc})", field=c) from exc
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DataFormatError(path, f"NaN or infinite value in column {c} at row {row}", field=c)
        if c in _TRANS and (np.abs(arr) > MAX_ABS_COORDINATE).any():
            row = int(np.flatnonzero(np.abs(arr) > MAX_ABS_COORDINATE)[0])
            raise DataFormatError(path, f"value {arr[row]:g} in column {c} at row {row} is beyond "
                                  f"{MAX_ABS_COORDINATE:g} m; not a position", field=c)
        out[c] = arr
    q = np.stack([out[c] for c in _QUAT], axis=-1)
    with np.errstate(over="ignore"):  # a corrupt 1e300 component: an infinite norm, reported below
        norm = np.linalg.norm(q, axis=-1)
    off = ~(np.abs(norm - 1.0) <= 1e-2)
    if off.any():
        row = int(np.flatnonzero(off)[0])
        raise DataFormatError(path, f"quaternion (qw, qx, qy, qz) = {tuple(np.round(q[row], 6))} at row {row} has "
                              f"norm {norm[row]:.4g}; expected a unit quaternion", field="qw")
    return out


def read_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(timestamps [P] int64 sorted, quaternions [P, 4] (w, x, y, z), translations [P, 3])`` of a
    ``city_SE3_egovehicle.feather``; a timestamp held twice is an error."""
    path = Path(path)
    d = _read_columns(path, POSE_COLUMNS, "ego-pose table")
    ts = d["timestamp_ns"]
    dup = first_duplicate(ts)
    if dup is not None:
        raise DataFormatError(path, f"timestamp_ns {ts[dup[1]]} at rows {dup[0]} and {dup[1]}; expected one pose per "
                              "timestamp", field="timestamp_ns")
    order = np.argsort(ts, kind="stable")
    q = np.stack([d[c] for c in _QUAT], axis=-1)[order]
    t = np.stack([d[c] for c in _TRANS], axis=-1)[order]
    return ts[order], q, t


def _city_of(map_path: Path | None) -> str:
    m = re.search(r"____([A-Za-z]+)_city_", map_path.name) if map_path is not None else None
    return m.group(1) if m else ""


def read_sensor_log(log_dir: str | os.PathLike, add_ego: bool = True) -> SensorLog:
    """Read one log folder into city-frame tracks (rules in the module docstring)."""
    ann_path, pose_path, map_path = log_files(log_dir)
    a = _read_columns(ann_path, ANNOTATION_COLUMNS, "annotation table")
    pose_ts, pose_q, pose_t = read_poses(pose_path)
    ts = a["timestamp_ns"]
    j = np.searchsorted(pose_ts, ts).clip(0, len(pose_ts) - 1)
    missing = pose_ts[j] != ts
    if missing.any():
        row = int(np.flatnonzero(missing)[0])
        n_missing = len(np.unique(ts[missing]))
        raise DataFormatError(
            pose_path,
            f"{n_missing} of the {len(np.unique(ts))} annotation timestamps have no pose (first: timestamp_ns "
            f"{ts[row]} of {ann_path.name} row {row}); expected every annotation timestamp_ns exactly in the pose "
            "table",
            field="timestamp_ns",
        )
    box_q = np.stack([a[c] for c in _QUAT], axis=-1)
    city = ego_to_city(np.stack([a[c] for c in _TRANS], axis=-1), pose_q[j], pose_t[j])
    yaw = quaternion_yaw(quaternion_multiply(pose_q[j], box_q))

    sweeps, sweep_of_row = np.unique(ts, return_inverse=True)
    if len(sweeps) > 1:
        dt = np.diff(sweeps) / 1e9
        median = float(np.median(dt))
        if not _SWEEP_DT[0] <= median <= _SWEEP_DT[1]:
            raise DataFormatError(ann_path, f"sweeps are {median:.4g} s apart (median); expected 10 Hz (0.1 s)",
                                  field="timestamp_ns")
        gaps = np.maximum(1, np.round(dt / median))  # steps between consecutive sweeps
        if gaps.sum() + 1 > MAX_TIMESTEPS:
            raise DataFormatError(ann_path, f"the sweeps span {gaps.sum() + 1:.4g} steps of {median:.4g} s "
                                  f"(timestamp_ns {int(sweeps[0])} to {int(sweeps[-1])}); expected at most "
                                  f"{MAX_TIMESTEPS} (a log is about 157)", field="timestamp_ns")
        steps_of_sweep = np.concatenate([[0], np.cumsum(gaps.astype(np.int64))])
    else:
        steps_of_sweep = np.zeros(1, dtype=np.int64)
    steps = steps_of_sweep[sweep_of_row]
    uuid = a["track_uuid"]
    ids, first, track_of_row = np.unique(uuid, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    track_of_row = rank[track_of_row]
    ids = ids[order]
    dup = first_duplicate(track_of_row, steps)
    if dup is not None:
        raise DataFormatError(
            ann_path, f"track {ids[track_of_row[dup[1]]]} twice at timestamp_ns {ts[dup[1]]} (rows {dup[0]} and "
            f"{dup[1]}); expected one row per track and sweep", field="track_uuid")
    categories = a["category"][first[order]]
    n, t = len(ids), int(steps_of_sweep[-1]) + 1
    positions = np.zeros((n, t, 2))
    yaws = np.zeros((n, t))
    mask = np.zeros((n, t), dtype=bool)
    positions[track_of_row, steps] = city[:, :2]
    yaws[track_of_row, steps] = yaw
    mask[track_of_row, steps] = True
    step_ts = np.zeros(t, dtype=np.int64)
    step_ts[steps_of_sweep] = sweeps
    ego_added = add_ego and "EGO_VEHICLE" not in set(categories.tolist())
    if ego_added:
        k = np.searchsorted(pose_ts, sweeps)
        ego_pos = np.zeros((1, t, 2))
        ego_yaw = np.zeros((1, t))
        ego_mask = np.zeros((1, t), dtype=bool)
        ego_pos[0, steps_of_sweep] = pose_t[k, :2]
        ego_yaw[0, steps_of_sweep] = quaternion_yaw(pose_q[k])
        ego_mask[0, steps_of_sweep] = True
        ids = np.concatenate([ids, [EGO_TRACK_ID]])
        categories = np.concatenate([categories, ["EGO_VEHICLE"]])
        positions = np.concatenate([positions, ego_pos])
        yaws = np.concatenate([yaws, ego_yaw])
        mask = np.concatenate([mask, ego_mask])
    d = Path(log_dir)
    return SensorLog(str(d), d.name, _city_of(map_path), step_ts, ids.astype(str), categories.astype(str),
                     positions, yaws, mask, str(ann_path), str(pose_path),
                     None if map_path is None else str(map_path), ego_added)


# ---------------------------------------------------------------------------------------------
# Windows and samples
# ---------------------------------------------------------------------------------------------


def target_windows(log: SensorLog, window_stride: int = WINDOW_STRIDE) -> list[tuple[int, int]]:
    """``[(track_row, now), …]``: every vehicle window of the log (see "Targets and windows")."""
    return run_windows(log.mask, log.is_vehicle, OBS_STEPS, PRED_STEPS, window_stride)


def moving_windows(log: SensorLog, windows: list[tuple[int, int]], min_displacement: float = 2.0) -> int:
    """How many ``windows`` move more than ``min_displacement`` metres between their first and last step."""
    count = 0
    for row, now in windows:
        first, last = log.positions[row, now - OBS_STEPS + 1], log.positions[row, now + PRED_STEPS]
        count += bool(np.hypot(*(last - first)) > min_displacement)
    return count


def log_samples(
    log: SensorLog,
    amap: Av2Map | None,
    report: LoadReport | None = None,
    *,
    rate_hz: int = 10,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
    window_stride: int = WINDOW_STRIDE,
    bar=None,
) -> list[VehicleSample]:
    """One sample per :func:`target_windows` entry, ``sample_id = "<log_id>:<track_uuid>@<now>"``.

    Each sample: ``agents [A, T_h, 2]`` (``T_h`` = 20 at 10 Hz, 5 at 2 Hz), ``future [T_f, 2]`` (30 / 6),
    ``lanes [M, P, 2]`` (``None`` when ``amap`` is ``None``). Dropped neighbours are added to ``report``;
    ``bar`` (a tqdm bar) gets the windows as its total grows and one update per sample.
    """
    rep = report if report is not None else LoadReport()
    codes = log.type_codes
    out = []
    windows = target_windows(log, window_stride)
    if bar is not None:
        bar.total = (bar.total or 0) + len(windows)
        bar.refresh()
    for row, now in windows:
        sample, dropped = track_window_sample(
            log.positions, log.mask, log.yaws, codes, amap, row, now, obs_steps=OBS_STEPS, pred_steps=PRED_STEPS,
            rate_hz=rate_hz, extent=extent, lane_types=lane_types, lane_spacing=lane_spacing,
            points_per_segment=points_per_segment, sample_id=f"{log.log_id}:{log.track_ids[row]}@{now}",
            path=log.annotation_path, track_id=str(log.track_ids[row]),
        )
        rep.dropped_neighbours += dropped
        out.append(sample)
        if bar is not None:
            bar.update()
    return out


# ---------------------------------------------------------------------------------------------
# Splits
# ---------------------------------------------------------------------------------------------

SPLITS = ("train", "val", "test", "all")


def log_split(log_id: str) -> str:
    """Split of a log: :data:`LOG_SPLITS`, else ``sha256(log_id) mod 10`` (0–6 train, 7 val, 8–9 test)."""
    if log_id in LOG_SPLITS:
        return LOG_SPLITS[log_id]
    bucket = int(hashlib.sha256(log_id.encode("utf-8")).hexdigest(), 16) % 10
    return "train" if bucket <= 6 else ("val" if bucket == 7 else "test")


def split_log_dirs(split: str, data_root: str | os.PathLike | None = None) -> list[Path]:
    """The log folders of ``split`` (by log id) under ``<root>/av2_sensor_tracks_with_maps`` or ``<root>``.

    A log folder is one that holds an ``annotations*.feather`` or a ``city_SE3_egovehicle.feather``.
    """
    if split not in SPLITS:
        raise InvalidChoiceError("split", split, SPLITS)
    root = resolve_data_root(data_root)
    base = root / DATASET_DIR if (root / DATASET_DIR).is_dir() else root
    found = {p.parent for pat in ("annotations*.feather", "city_SE3_egovehicle.feather") for p in base.rglob(pat)}
    dirs = sorted(found, key=lambda p: (p.name, str(p)))
    if not dirs:
        raise EmptySplitError(
            "no Argoverse 2 sensor log found (expected <log_id>/annotations*.feather and "
            "<log_id>/city_SE3_egovehicle.feather)", folder=base)
    chosen = dirs if split == "all" else [d for d in dirs if log_split(d.name) == split]
    if not chosen:
        raise EmptySplitError(f"no log in this split; the split rule is: {SPLIT_RULE}", split=split, folder=base)
    return chosen


def _log_digests(d: Path) -> list[tuple[str, str]]:
    files = sorted(d.glob("annotations*.feather")) + sorted(d.glob("city_SE3_egovehicle.feather"))
    files += sorted((d / "map").glob("log_map_archive_*.json")) + sorted(d.glob("log_map_archive_*.json"))
    return file_digests([(f"{d.name}/{f.name}", f) for f in files])


def load_av2_sensor(
    split: str,
    data_root: str | os.PathLike | None = None,
    *,
    with_map: bool = True,
    rate_hz: int = 10,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    limit: int | None = None,
    use_cache: bool = True,
    strict: bool = False,
    add_ego: bool = True,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
    window_stride: int = WINDOW_STRIDE,
) -> tuple[list[VehicleSample], LoadReport]:
    """One split of the sensor logs as target-centric samples (rules in the module docstring).

    Args:
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"`` (:func:`log_split`).
        with_map: lanes from each log's map (``False``: ``lanes is None``, the map is not read).
        rate_hz: 10 (20 + 30 points) or 2 (5 + 6).
        cache_dir: processed-split cache (else ``$PNS_CACHE_DIR`` / ``~/.cache/pns_plugin``).
        limit: only the first ``limit`` logs of the split (by log id).
        strict: raise on the first log that raises a ``DataError`` instead of skipping and counting it.
        add_ego: add the ego track from the poses where the annotations have none.

    Returns:
        ``(samples, report)``; ``report.num_inputs`` counts logs, ``report.skipped`` skipped logs by
        reason and unusable lane segments.
    """
    from tqdm.auto import tqdm

    from pns_plugin.data.vehicle.cache import cached_split, finish_split, settings_digest
    from pns_plugin.utils.paths import resolve_cache_dir

    start = time.perf_counter()
    window_shape(OBS_STEPS, PRED_STEPS, rate_hz)
    dirs = split_log_dirs(split, data_root)
    if limit is not None:
        dirs = dirs[: max(int(limit), 0)]
    report = LoadReport(dataset="av2_sensor", split=split, num_inputs=len(dirs))
    settings = {"dataset": "av2_sensor", "version": LOADER_VERSION, "split": split, "with_map": with_map,
                "rate_hz": rate_hz, "add_ego": add_ego, "extent": repr(extent), "lane_types": lane_types,
                "lane_spacing": lane_spacing, "points_per_segment": points_per_segment,
                "window_stride": window_stride}
    cache_path = None
    if use_cache:
        digests = [pair for d in dirs for pair in _log_digests(d)]
        key = settings_digest(settings, digests)
        cache_path = resolve_cache_dir(cache_dir) / f"av2_sensor_{split}_{rate_hz}hz_{key[:24]}.npz"
        cached = cached_split(cache_path, start)
        if cached is not None:
            return cached
    samples: list[VehicleSample] = []
    bar = tqdm(total=0, desc=f"av2_sensor/{split} ({len(dirs)} logs)", unit="window", disable=bar_disabled(progress))
    for d in dirs:
        with report.guard(strict):
            log = read_sensor_log(d, add_ego=add_ego)
            amap = None
            if with_map:
                if log.map_path is None:
                    raise DataRootError(f"no map/log_map_archive_*.json in log folder {d}; pass with_map=False "
                                        "(DataSpec.map=None) for map-free samples")
                amap = read_av2_map(log.map_path)
            part_report = LoadReport()
            part = log_samples(log, amap, part_report, rate_hz=rate_hz, extent=extent, lane_types=lane_types,
                               lane_spacing=lane_spacing, points_per_segment=points_per_segment,
                               window_stride=window_stride, bar=bar)
            count_skipped_lanes(report, amap)
            report.dropped_neighbours += part_report.dropped_neighbours
            samples += part
    bar.close()
    return finish_split(samples, report, cache_path, settings, start)


def _load_split(spec, split: str, progress: bool):
    return load_av2_sensor(split, spec.data_root, with_map=wants_lanes(spec.map), rate_hz=spec.rate_hz,
                           progress=progress, limit=spec.limit)


def _horizon(spec) -> tuple[int, int]:
    n_hist, n_fut, _, _ = window_shape(OBS_STEPS, PRED_STEPS, spec.rate_hz)
    return n_hist, n_fut


def _card(spec) -> dict:
    return {
        "rate_hz": spec.rate_hz,
        "targets": "all (every vehicle with a complete window; DataSpec.targets is ignored: a sensor log has no "
                   "focal track)",
        "map": spec.map or "none",
        "windows": f"{OBS_STEPS} observed steps (2 s, incl. now) + {PRED_STEPS} future (3 s) at 10 Hz; windows start "
                   f"at each contiguous run's first sweep and every {WINDOW_STRIDE} sweeps (1 s) after it; the ego "
                   "is a vehicle in every log; windows of one track overlap (correlated)",
        "frame": "ego-frame cuboids joined with city_SE3_egovehicle on timestamp_ns: p_city = R(q) p + t",
        "split_rule": SPLIT_RULE,
        "split_sizes": {k: {"windows": v[0], "moving_more_than_2m": v[1]} for k, v in SPLIT_SIZES.items()},
        "note": "4 real logs of about 15.5 s (3 Pittsburgh, 1 Miami): a smoke-test / tiny-overfit set, not a "
                "benchmark; lidar-labelled boxes jitter more than motion-forecasting tracks",
    }


#: The catalog entry (``DataSpec(dataset="av2_sensor")``).
DATASET = DatasetEntry(
    name="av2_sensor", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip", card=_card,
    description="Argoverse 2 sensor logs: every vehicle's 2 s + 3 s windows in the city frame, with the log's HD map",
)
