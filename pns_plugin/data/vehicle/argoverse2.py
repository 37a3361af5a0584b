"""Argoverse 2 motion-forecasting scenarios → :class:`~pns_plugin.data.vehicle.VehicleSample`.

A scenario folder ``<scenario_id>/`` holds ``scenario_<id>.parquet`` (one row per track and
timestep; columns :data:`REQUIRED_COLUMNS`) and ``log_map_archive_<id>.json`` (the local HD vector
map). A scenario has 110 timesteps at 10 Hz: 0–49 observed (5 s) and 50–109 the future (6 s),
which the training/validation files include.

**Target and window.** The target is the ``focal_track_id`` track; "now" is the last observed
timestep (49). To match Argoverse 1 the default history of :func:`load_argoverse2_scenario` (the split
loader's ``targets="focal"`` takes the official 50 + 60 instead) is the last ``obs_steps = 20`` observed
steps (30–49, 2 s) and the future ``pred_steps = 30`` steps (50–79, 3 s). ``rate_hz=2`` takes every
5th step aligned on "now": 5 history points (29, 34, …, 49; ``t = -2 … 0 s``, all recorded, unlike
AV1) and 6 future points (54, …, 79). The target's "now" must be recorded; its missing history /
future steps are masked. The target heading is the circular mean of the file's ``heading`` column
over the target's valid steps among the ``obs_steps`` 10 Hz steps ending at "now" (whatever
``rate_hz``, so both rates share one frame).

**Neighbours.** Every other track with at least one step in the history window, in file order,
then the extent rule of :mod:`~pns_plugin.data.vehicle`. Types: ``vehicle``/``bus`` → vehicle,
``pedestrian`` → pedestrian, ``cyclist``/``motorcyclist`` → cyclist, everything else (``static``,
``background``, ``riderless_bicycle``, ``construction``, ``unknown``) → other.

**Lanes.** Every lane segment of the map JSON (``lane_segments[*].centerline``, a list of
``{x, y, z}``; all lane types — VEHICLE, BIKE, BUS — unless ``lane_types`` is given) goes through
:func:`~pns_plugin.data.vehicle.lane_segments`: target frame, ~1 m resampling, clipping to the
extent box, segments of ``P = 10`` points (~9 m, consecutive segments sharing an end point). We use
10 points rather than LAformer's 5-point nuScenes chunks because AV2 lane segments are short and
the scenes dense; pass ``points_per_segment=5`` for the LAformer layout. Attributes
(:data:`~pns_plugin.data.vehicle.LANE_ATTRS`): ``is_intersection`` ±1 (from the map), ``turn`` −1/0/+1
left/straight/right from the centre line's total heading change (±30° threshold), and
``has_traffic_control`` = 0 (AV2 maps do not record it). **Empty map fallback:** when no lane point
lies in the extent box (or the map has no lane segment) the sample still has a map, with ``M = 0``
(``lanes`` ``[0, P, 2]``); :func:`~pns_plugin.data.vehicle.collate_vehicle` pads it with an all-False
lane mask. A lane segment whose centre line has fewer than 2 points or a NaN/inf coordinate is left
out and counted (``Av2Map.skipped_lanes``).
A missing map file is an error unless ``with_map=False`` (map-free sample, ``lanes=None``).

**More targets** (:func:`multi_target_samples`, for latency benchmarks at batch 12/32): one sample
per (track, window) for every track of ``target_types`` that has *every* step of a
``obs_steps + pred_steps`` window; the window's "now" slides from ``obs_steps − 1`` in steps of
``window_stride`` = 10 (1 s) while ``now + pred_steps`` stays inside the scenario, i.e. nows 19, 29,
…, 79 for the defaults. Windows after timestep 49 use the recorded future as their "history"; these
samples are for timing/shape checks, not for evaluation. On the bundled scenario this gives
:data:`SAMPLE_MULTI_TARGET_COUNT` samples (the 7 vehicle tracks that span all 110 steps give 49).

**Split loader** (:func:`load_argoverse2_split`, the catalog's ``argoverse2``): every scenario folder
under ``<data_root>/av2_motion_forecasting_sample`` and ``<data_root>/av2_motion_forecasting_more``
(:func:`split_scenario_dirs`), under one of two protocols (``DataSpec.targets``):

- ``"focal"``: the official Argoverse 2 task — the focal track, 50 observed steps (5 s, 0–49, "now" =
  49) and 60 future steps (6 s, 50–109); horizon ``(50, 60)`` at 10 Hz, ``(11, 12)`` at 2 Hz. A focal
  track with no future step (the test scenario) gives no sample: it is counted as ``inference_only`` in
  the :class:`~pns_plugin.data.vehicle.LoadReport`, not an error (``load_argoverse2_scenario(dir,
  obs_steps=50, pred_steps=60)`` still builds its sample, with an all-False ``future_mask``, for
  inference demos).
- ``"all"``: 2 s + 3 s windows (20 steps incl. "now" + 30) over every ``vehicle``/``bus`` track, for
  training on this little data (:func:`run_windows`: each run of ≥ 50 contiguous recorded steps
  gives windows starting at its first step and every 10 steps (1 s) after it; horizon ``(20, 30)`` /
  ``(5, 6)``). Windows of one track overlap, so they are correlated. The test scenario's 50 observed
  steps hold 5 such windows.

``DataSpec.map``: ``"hd"`` → the scenario's own lanes, ``None`` → no lanes (``lanes is None``);
``"osm_navmap"`` is refused (it pairs with Argoverse 1). **Split** (by scenario, on the protocol
card): :data:`SPLIT_RULE` — train = official train + the av2-api fixture (its official split is not
given), test = official val + official test (the only held-out scenarios; the official test one has
no future), and **no val scenario** (asking for ``val`` is an ``EmptySplitError`` naming the rule).
Sizes at 10 Hz: :data:`BUNDLED_SPLIT_SIZES`. The processed split is cached like Argoverse 1's
(``<cache_dir>/argoverse2_<split>_<targets>_<rate>hz_<key>.npz``, key = sha256 of the settings and of
every input file's bytes). A scenario whose files raise a ``DataError`` is skipped and counted under
its reason (``strict=True`` re-raises); lane segments left out of a map are counted as
``unusable_lane_segment``.

**Sensor-dataset maps** store no ``centerline``: :func:`read_av2_map` then takes the midpoint line of
the lane's left and right boundaries (:func:`boundary_midline`).

**Bad input.** :func:`read_av2_scenario` raises :class:`~pns_plugin.data.errors.DataFormatError`
(naming the file, the column and the row) for an unreadable parquet, a missing column, a null/NaN/inf
number, a coordinate beyond :data:`~pns_plugin.data.vehicle.MAX_ABS_COORDINATE`, a non-integer or
out-of-range timestep and a duplicated (``track_id``, ``timestep``) pair; rows may come in any order (each
is placed by its own ``timestep``; tracks are numbered in order of first appearance). :func:`read_av2_map`
raises it for a map that is not UTF-8 JSON and for a lane point beyond ``MAX_ABS_COORDINATE`` or a centre
line or boundary longer than :data:`~pns_plugin.data.vehicle.sample.MAX_POLYLINE_LENGTH` (lanes are
resampled at 1 m before they are clipped: one corrupt point would make billions of points).

**Data root.** :func:`load_argoverse2` reads every scenario folder (a folder holding a
``scenario_*.parquet``) under ``<data_root>/av2_motion_forecasting_sample`` (``data_root`` or
``$PNS_DATA_ROOT``), or directly under ``data_root`` (e.g. an official ``val/`` folder).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pns_plugin.core.errors import InputError
from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.checks import first_duplicate
from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.roots import resolve_data_root
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.frame import target_heading
from pns_plugin.data.vehicle.lanes import lane_turn_direction
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.resample import gather_steps, resample_indices
from pns_plugin.data.vehicle.sample import (
    DEFAULT_EXTENT,
    LANE_ATTRS,
    MAX_ABS_COORDINATE,
    MAX_POLYLINE_LENGTH,
    Extent,
    UnusableSampleError,
    VehicleSample,
    polyline_length,
)
from pns_plugin.utils.progress import bar_disabled

__all__ = [
    "DATASET_DIR",
    "REQUIRED_COLUMNS",
    "SAMPLE_MULTI_TARGET_COUNT",
    "Av2Scenario",
    "Av2Map",
    "read_av2_scenario",
    "read_av2_map",
    "scenario_files",
    "load_argoverse2_scenario",
    "load_argoverse2",
    "multi_target_samples",
    "all_target_windows",
    "run_windows",
    "window_shape",
    "boundary_midline",
    "SOURCE_DIRS",
    "SPLITS",
    "SPLIT_RULE",
    "BUNDLED_SPLITS",
    "BUNDLED_SPLIT_SIZES",
    "FOCAL_WINDOW",
    "ALL_WINDOW",
    "scenario_split",
    "split_scenario_dirs",
    "scenario_samples",
    "load_argoverse2_split",
    "track_window_sample",
    "count_skipped_lanes",
    "wants_lanes",
]

DATASET_DIR = "av2_motion_forecasting_sample"
REQUIRED_COLUMNS = (
    "observed",
    "track_id",
    "object_type",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "scenario_id",
    "focal_track_id",
)
#: Number of :func:`multi_target_samples` of the bundled scenario with the default settings.
SAMPLE_MULTI_TARGET_COUNT = 74
#: Largest accepted ``timestep`` + 1 (a scenario has 110; the arrays are ``[tracks, timesteps]``).
MAX_TIMESTEPS = 10_000

_TYPE_CODES = {
    "vehicle": AGENT_TYPES["vehicle"],
    "bus": AGENT_TYPES["vehicle"],
    "pedestrian": AGENT_TYPES["pedestrian"],
    "cyclist": AGENT_TYPES["cyclist"],
    "motorcyclist": AGENT_TYPES["cyclist"],
}


@dataclass
class Av2Scenario:
    """Tracks of one scenario on the common timestep axis ``0 … T-1``.

    Attributes:
        path: the parquet file.
        scenario_id: id of the scenario.
        track_ids: ``[N]`` in file order; ``object_types`` ``[N]`` the AV2 type strings.
        positions: ``[N, T, 2]`` float64 (0 where missing); ``headings`` ``[N, T]``; ``mask`` ``[N, T]``.
        focal_index: row of the focal track.
        last_observed: last timestep with ``observed == True`` ("now" of the official task).
        city: city name (``""`` if the column is absent).
    """

    path: str
    scenario_id: str
    track_ids: np.ndarray
    object_types: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    mask: np.ndarray
    focal_index: int
    last_observed: int
    city: str = ""

    @property
    def num_steps(self) -> int:
        return self.positions.shape[1]


@dataclass
class Av2Map:
    """Lane centre lines of a map: ``centerlines[i]`` ``[N_i, 2]`` with ``attrs[i]`` (``LANE_ATTRS``).

    ``skipped_lanes`` counts the lane segments left out because their centre line has fewer than 2
    points or a non-finite coordinate.
    """

    path: str
    lane_ids: list[str]
    lane_types: list[str]
    centerlines: list[np.ndarray]
    attrs: np.ndarray
    skipped_lanes: int = 0

    def select(self, lane_types: tuple[str, ...] | None) -> tuple[list[np.ndarray], np.ndarray]:
        if lane_types is None:
            return self.centerlines, self.attrs
        keep = [i for i, t in enumerate(self.lane_types) if t in lane_types]
        return [self.centerlines[i] for i in keep], self.attrs[keep].reshape(len(keep), len(LANE_ATTRS))

    def near(
        self, origin: np.ndarray, extent: Extent | None, lane_types: tuple[str, ...] | None = None
    ) -> tuple[list[np.ndarray], np.ndarray]:
        """:meth:`select`, less the lanes whose bounding box lies farther from ``origin`` than any
        point of ``extent`` can (the farthest box corner, whatever the rotation): those would be
        clipped away entirely, so the samples are unchanged and building them is faster.
        ``extent=None`` keeps every lane."""
        lines, attrs = self.select(lane_types)
        if extent is None or not lines:
            return lines, attrs
        radius = math.hypot(max(abs(extent.x_min), abs(extent.x_max)), max(abs(extent.y_min), abs(extent.y_max)))
        lo = np.array([line.min(axis=0) for line in lines])
        hi = np.array([line.max(axis=0) for line in lines])
        gap = np.maximum(np.maximum(lo - origin, origin - hi), 0.0)  # [L, 2] distance of the box per axis
        keep = np.flatnonzero(np.hypot(gap[:, 0], gap[:, 1]) <= radius + 1.0)
        return [lines[i] for i in keep], attrs[keep]


# ---------------------------------------------------------------------------------------------
# Readers
# ---------------------------------------------------------------------------------------------


def scenario_files(scenario_dir: str | os.PathLike) -> tuple[Path, Path]:
    """``(parquet, map_json)`` paths of a scenario folder (the map path may not exist)."""
    d = Path(scenario_dir)
    if not d.is_dir():
        raise DataRootError(f"scenario folder {d} does not exist")
    parquets = sorted(d.glob("scenario_*.parquet"))
    if not parquets:
        raise DataRootError(f"no scenario_*.parquet in {d}")
    if len(parquets) > 1:
        raise DataRootError(f"{len(parquets)} scenario_*.parquet files in {d}; expected one")
    maps = sorted(d.glob("log_map_archive_*.json"))
    sid = parquets[0].stem[len("scenario_") :]
    return parquets[0], (maps[0] if maps else d / f"log_map_archive_{sid}.json")


def read_av2_scenario(path: str | os.PathLike) -> Av2Scenario:
    """Read a ``scenario_*.parquet`` with pyarrow into aligned per-track arrays."""
    import pyarrow.parquet as pq

    path = os.fspath(path)
    try:
        schema = pq.read_schema(path)
    except Exception as exc:
        raise DataFormatError(path, f"not a readable parquet file ({exc})") from exc
    missing = [c for c in REQUIRED_COLUMNS if c not in schema.names]
    if missing:
        raise DataFormatError(
            path, f"missing column(s) {', '.join(missing)}; the file has {', '.join(schema.names)}"
        )
    cols = list(REQUIRED_COLUMNS) + (["city"] if "city" in schema.names else [])
    table = pq.read_table(path, columns=cols)
    if table.num_rows == 0:
        raise UnusableSampleError(path, "the scenario has no rows", "empty")
    d = {c: table.column(c).to_numpy(zero_copy_only=False) for c in cols}
    for c in ("timestep", "position_x", "position_y", "heading"):
        try:
            arr = d[c].astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise DataFormatError(path, f"column {c} is not numeric ({exc})", field=c) from exc
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DataFormatError(path, f"null, NaN or infinite value in column {c} at row {row}", field=c)
        if c in ("position_x", "position_y") and (np.abs(arr) > MAX_ABS_COORDINATE).any():
            row = int(np.flatnonzero(np.abs(arr) > MAX_ABS_COORDINATE)[0])
            raise DataFormatError(
                path, f"value {arr[row]:g} in column {c} at row {row} is beyond {MAX_ABS_COORDINATE:g} m", field=c
            )
        d[c] = arr
    raw_steps = d["timestep"]
    if (raw_steps != np.round(raw_steps)).any():
        row = int(np.flatnonzero(raw_steps != np.round(raw_steps))[0])
        raise DataFormatError(path, f"timestep {float(raw_steps[row])!r} at row {row} is not an integer",
                              field="timestep")
    if raw_steps.min() < 0 or raw_steps.max() >= MAX_TIMESTEPS:
        bad_step = raw_steps.min() if raw_steps.min() < 0 else raw_steps.max()
        raise DataFormatError(
            path, f"timestep {int(bad_step)} out of range; expected 0 <= timestep < {MAX_TIMESTEPS} (a scenario has "
            "110)", field="timestep"
        )
    steps = raw_steps.astype(np.int64)
    track = d["track_id"].astype(str)
    track_ids, first, track_idx = np.unique(track, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # file order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    track_idx = rank[track_idx]
    track_ids = track_ids[order]
    n, t = len(track_ids), int(steps.max()) + 1
    cell = track_idx * t + steps
    duplicate = first_duplicate(cell)
    if duplicate is not None:
        a, b = duplicate
        raise DataFormatError(
            path,
            f"duplicated (track_id, timestep) pair ({track_ids[track_idx[b]]}, {int(steps[b])}) at rows {a} and {b}; "
            "expected one row per track and timestep",
            field="timestep",
        )
    positions = np.zeros((n, t, 2))
    headings = np.zeros((n, t))
    mask = np.zeros((n, t), dtype=bool)
    positions[track_idx, steps, 0] = d["position_x"]
    positions[track_idx, steps, 1] = d["position_y"]
    headings[track_idx, steps] = d["heading"]
    mask[track_idx, steps] = True
    otypes = np.empty(n, dtype=object)
    otypes[track_idx[::-1]] = d["object_type"].astype(str)[::-1]
    focal = str(d["focal_track_id"][0])
    hit = np.flatnonzero(track_ids == focal)
    if len(hit) == 0:
        raise UnusableSampleError(path, f"focal track {focal!r} has no rows", "no_focal_track")
    observed = d["observed"].astype(bool)
    last_obs = int(steps[observed].max()) if observed.any() else -1
    if last_obs < 0:
        raise UnusableSampleError(path, "no row has observed == True", "no_observation")
    city = str(d["city"][0]) if "city" in d else ""
    return Av2Scenario(
        path,
        str(d["scenario_id"][0]),
        track_ids,
        otypes.astype(str),
        positions,
        headings,
        mask,
        int(hit[0]),
        last_obs,
        city,
    )


def _polyline(points, path: str, sid, key: str) -> np.ndarray:
    """``[N, 2]`` float64 of a list of ``{x, y, …}`` (a ``DataFormatError`` naming the lane and key otherwise)."""
    try:
        return np.array([[p["x"], p["y"]] for p in points], dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise DataFormatError(path, f"lane segment {sid}: bad {key} ({exc!r}); expected a list of {{x, y, z}}",
                              field=key) from exc


def _check_polyline(points: np.ndarray, path: str, sid, key: str) -> np.ndarray:
    """``points`` when every finite coordinate lies within :data:`MAX_ABS_COORDINATE` and a finite line
    is at most :data:`MAX_POLYLINE_LENGTH` long; a ``DataFormatError`` naming the lane and key otherwise
    (a NaN/inf point is left to the caller, which leaves such a lane out and counts it)."""
    finite = np.isfinite(points)
    big = finite & (np.abs(np.where(finite, points, 0.0)) > MAX_ABS_COORDINATE)
    if big.any():
        k = int(np.flatnonzero(big.any(axis=1))[0])
        raise DataFormatError(path, f"lane segment {sid}: point {k} of {key} is {points[k].tolist()}; expected "
                              f"metres within {MAX_ABS_COORDINATE:g}", field=key)
    if finite.all():
        length = polyline_length(points)
        if length > MAX_POLYLINE_LENGTH:
            raise DataFormatError(path, f"lane segment {sid}: {key} is {length:.4g} m long; expected at most "
                                  f"{MAX_POLYLINE_LENGTH:g} m (a corrupt point?)", field=key)
    return points


def boundary_midline(left: np.ndarray, right: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Centre line of a lane from its two boundaries: ``[K, 2]``, the midpoints of both boundaries
    resampled at the same ``K`` arc-length fractions (``K = max(len(left), len(right), ⌈L/spacing⌉ + 1)``
    with ``L`` the longer boundary's length). Argoverse 2 sensor maps store no centre line.

    Args:
        left, right: ``[N_l, 2]`` / ``[N_r, 2]`` boundary polylines (same driving direction), ``N ≥ 2``.
    """
    def arclen(line):
        return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])

    s_l, s_r = arclen(left), arclen(right)
    k = max(len(left), len(right), int(math.ceil(max(s_l[-1], s_r[-1]) / spacing)) + 1, 2)
    u = np.linspace(0.0, 1.0, k)

    def at(line, s):
        if s[-1] <= 0:  # a degenerate boundary (all points equal): its one point
            return np.repeat(line[:1], k, axis=0)
        t = u * s[-1]
        return np.stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])], axis=1)

    return 0.5 * (at(left, s_l) + at(right, s_r))


def read_av2_map(path: str | os.PathLike) -> Av2Map:
    """Read the lane segments of a ``log_map_archive_*.json``.

    A lane's centre line is its ``centerline`` (motion-forecasting maps) or, when the segment has
    none (sensor-dataset maps), :func:`boundary_midline` of its ``left_lane_boundary`` and
    ``right_lane_boundary``. Attributes per lane: ``[is_intersection ±1, turn −1/0/+1,
    has_traffic_control 0]`` (AV2 maps do not record traffic control).
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            obj = json.load(fh)
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f"invalid JSON: {exc.msg}", line=exc.lineno, column=exc.colno) from exc
    except UnicodeDecodeError as exc:
        raise DataFormatError(path, f"not UTF-8 text ({exc}); expected a JSON map archive") from None
    if not isinstance(obj, dict) or "lane_segments" not in obj:
        raise DataFormatError(path, "no 'lane_segments' key; not an Argoverse 2 map archive")
    segs = obj["lane_segments"]
    if isinstance(segs, dict):
        segs = list(segs.values())
    if not isinstance(segs, list):
        raise DataFormatError(path, f"'lane_segments' is a {type(segs).__name__}; expected an object or a list")
    ids, types, lines, attrs = [], [], [], []
    skipped = 0
    for seg in segs:
        if not isinstance(seg, dict):
            raise DataFormatError(path, f"a lane segment is a {type(seg).__name__}; expected an object",
                                  field="lane_segments")
        sid = seg.get("id", "?")
        if "centerline" in seg:
            pts = _check_polyline(_polyline(seg["centerline"], path, sid, "centerline"), path, sid, "centerline")
        elif "left_lane_boundary" in seg and "right_lane_boundary" in seg:
            left = _check_polyline(_polyline(seg["left_lane_boundary"], path, sid, "left_lane_boundary"), path, sid,
                                   "left_lane_boundary")
            right = _check_polyline(_polyline(seg["right_lane_boundary"], path, sid, "right_lane_boundary"), path, sid,
                                    "right_lane_boundary")
            if min(len(left), len(right)) < 2 or not (np.isfinite(left).all() and np.isfinite(right).all()):
                skipped += 1
                continue
            pts = boundary_midline(left, right)
        else:
            raise DataFormatError(
                path, f"lane segment {sid}: no 'centerline' and no 'left_lane_boundary' + 'right_lane_boundary'",
                field="centerline")
        if len(pts) < 2 or not np.isfinite(pts).all():
            skipped += 1
            continue
        ids.append(str(seg.get("id", len(ids))))
        types.append(str(seg.get("lane_type", "")))
        lines.append(pts)
        inter = seg.get("is_intersection")
        tc = seg.get("has_traffic_control")
        attrs.append(
            [
                0.0 if inter is None else (1.0 if inter else -1.0),
                float(lane_turn_direction(pts)),
                0.0 if tc is None else (1.0 if tc else -1.0),
            ]
        )
    arr = np.array(attrs, dtype=np.float32).reshape(len(attrs), len(LANE_ATTRS))
    return Av2Map(path, ids, types, lines, arr, skipped)


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------


def window_shape(obs_steps: int, pred_steps: int, rate_hz: int) -> tuple[int, int, int, float]:
    """``(n_hist, n_fut, stride, dt)`` of a window of ``obs_steps`` (including "now") + ``pred_steps``
    10 Hz steps sampled at ``rate_hz`` (10, or 2: every 5th step aligned on "now", ``obs_steps // 5 + 1``
    history points of which the first may fall before the window)."""
    if obs_steps < 1 or pred_steps < 0:
        raise InputError(f"need obs_steps >= 1 and pred_steps >= 0, got {obs_steps}, {pred_steps}")
    if rate_hz == 10:
        return obs_steps, pred_steps, 1, 0.1
    if rate_hz == 2:
        return obs_steps // 5 + 1, pred_steps // 5, 5, 0.5
    raise InvalidChoiceError("rate_hz", rate_hz, ("10", "2"))


_window = window_shape


def track_window_sample(
    positions: np.ndarray,
    mask: np.ndarray,
    headings: np.ndarray,
    type_codes: np.ndarray,
    amap: Av2Map | None,
    target: int,
    now: int,
    *,
    obs_steps: int,
    pred_steps: int,
    rate_hz: int,
    extent: Extent | None,
    lane_types: tuple[str, ...] | None,
    lane_spacing: float,
    points_per_segment: int,
    sample_id: str,
    path: str = "",
    track_id: str = "",
) -> tuple[VehicleSample, int]:
    """One target-centric sample cut from a table of city-frame tracks; ``(sample, n_dropped_neighbours)``.

    The rules of the module docstring ("Target and window", "Neighbours", "Lanes"), shared by the
    motion-forecasting scenarios and the sensor logs (:mod:`~pns_plugin.data.vehicle.av2_sensor`).

    Args:
        positions: ``[N, T, 2]`` float64 global positions (any value where masked).
        mask: ``[N, T]`` bool recorded steps; headings: ``[N, T]`` yaw (rad); type_codes: ``[N]``
            :data:`~pns_plugin.data.types.AGENT_TYPES` codes.
        target, now: the target's row and its "now" step (must be recorded).
        path, track_id: named in the error when "now" is not recorded.
    """
    n_hist, n_fut, stride, dt = window_shape(obs_steps, pred_steps, rate_hz)
    hist_idx, fut_idx = resample_indices(now, n_hist, n_fut, stride)
    if not (0 <= now < mask.shape[1]) or not mask[target, now]:
        raise UnusableSampleError(path, f"track {track_id} has no position at 'now' (timestep {now})", "no_current")
    order = np.concatenate([[target], np.delete(np.arange(len(mask)), target)]).astype(np.int64)
    hist, hmask = gather_steps(positions[order], mask[order], hist_idx)
    seen = hmask.any(axis=1)
    seen[0] = True
    order, hist, hmask = order[seen], hist[seen], hmask[seen]
    codes = np.asarray(type_codes, dtype=np.int64)[order]
    # Heading over the obs_steps 10 Hz steps ending at "now", whatever the rate (one frame for both).
    head_idx = np.arange(now - obs_steps + 1, now + 1)
    heads, head_mask = gather_steps(headings[target][:, None], mask[target], head_idx)
    heading = target_heading(positions[target, head_idx.clip(0)], head_mask, heads[:, 0])
    fut, fmask = gather_steps(positions[target], mask[target], fut_idx)
    lines = attrs = None
    if amap is not None:
        lines, attrs = amap.near(positions[target, now], extent, lane_types)
    return build_sample(
        hist,
        hmask,
        codes,
        fut,
        fmask,
        target_headings=np.full(len(hist_idx), heading),
        extent=extent,
        lane_polylines=lines,
        lane_attrs=attrs,
        lane_spacing=lane_spacing,
        points_per_segment=points_per_segment,
        sample_id=sample_id,
        dt=dt,
    )


def _make_sample(scn: Av2Scenario, amap: Av2Map | None, target: int, now: int, **kwargs) -> tuple[VehicleSample, int]:
    codes = np.array([_TYPE_CODES.get(t, AGENT_TYPES["other"]) for t in scn.object_types], dtype=np.int64)
    return track_window_sample(scn.positions, scn.mask, scn.headings, codes, amap, target, now, path=scn.path,
                               track_id=str(scn.track_ids[target]), **kwargs)


def _read(scenario_dir, with_map: bool) -> tuple[Av2Scenario, Av2Map | None]:
    parquet, map_path = scenario_files(scenario_dir)
    scn = read_av2_scenario(parquet)
    amap = None
    if with_map:
        if not map_path.is_file():
            raise DataRootError(
                f"map file {map_path} not found (expected log_map_archive_<scenario_id>.json next to "
                f"{parquet.name}); pass with_map=False for map-free samples"
            )
        amap = read_av2_map(map_path)
    return scn, amap


def load_argoverse2_scenario(
    scenario_dir: str | os.PathLike,
    *,
    obs_steps: int = 20,
    pred_steps: int = 30,
    rate_hz: int = 10,
    with_map: bool = True,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
) -> VehicleSample:
    """The focal-track sample of one scenario folder (see the module docstring for every rule)."""
    scn, amap = _read(scenario_dir, with_map)
    sample, _ = _make_sample(
        scn,
        amap,
        scn.focal_index,
        scn.last_observed,
        obs_steps=obs_steps,
        pred_steps=pred_steps,
        rate_hz=rate_hz,
        extent=extent,
        lane_types=lane_types,
        lane_spacing=lane_spacing,
        points_per_segment=points_per_segment,
        sample_id=scn.scenario_id,
    )
    return sample


def _scenario_dirs(data_root) -> list[Path]:
    root = resolve_data_root(data_root)
    base = root / DATASET_DIR if (root / DATASET_DIR).is_dir() else root
    dirs = sorted(p.parent for p in base.glob("*/scenario_*.parquet"))
    if not dirs and any(base.glob("scenario_*.parquet")):
        dirs = [base]
    if not dirs:
        raise EmptySplitError("no scenario folder (<id>/scenario_<id>.parquet) found", folder=base)
    return dirs


def load_argoverse2(
    data_root: str | os.PathLike | None = None,
    *,
    limit: int | None = None,
    progress: bool = False,
    strict: bool = True,
    report: LoadReport | None = None,
    **kwargs,
) -> list[VehicleSample]:
    """Focal-track samples of every scenario folder under the data root (sorted by folder name).

    ``kwargs`` go to :func:`load_argoverse2_scenario`. With ``strict=False`` a scenario that raises a
    ``DataError`` is skipped, counted in ``report`` (if given) and announced with a warning.
    """
    from tqdm.auto import tqdm

    dirs = _scenario_dirs(data_root)
    if limit is not None:
        dirs = dirs[: max(int(limit), 0)]
    rep = report if report is not None else LoadReport()
    rep.dataset, rep.split, rep.num_inputs = "argoverse2", rep.split or "all", len(dirs)
    samples = []
    for d in tqdm(dirs, desc="argoverse2", disable=bar_disabled(progress)):
        try:
            samples.append(load_argoverse2_scenario(d, **kwargs))
        except DataError as exc:
            if strict:
                raise
            rep.skip(getattr(exc, "reason", "bad_format"), str(exc), getattr(exc, "path", d))
    rep.num_samples = len(samples)
    if rep.num_skipped:
        warnings.warn(f"load_argoverse2: {rep.summary()}", stacklevel=2)
    return samples


def all_target_windows(
    scn: Av2Scenario,
    obs_steps: int = 20,
    pred_steps: int = 30,
    window_stride: int = 10,
    target_types: tuple[str, ...] = ("vehicle", "bus"),
) -> list[tuple[int, int]]:
    """``[(track_row, now), …]``: every track of ``target_types`` recorded at *every* step of an
    ``obs_steps + pred_steps`` window whose "now" runs ``obs_steps − 1, + window_stride, …`` while
    ``now + pred_steps`` stays inside the scenario; ordered by window, then by track (file order)."""
    if window_stride < 1:
        raise InputError(f"window_stride must be >= 1, got {window_stride}")
    out = []
    for now in range(obs_steps - 1, scn.num_steps - pred_steps, window_stride):
        full = scn.mask[:, now - obs_steps + 1 : now + pred_steps + 1].all(axis=1)
        out += [(int(t), now) for t in np.flatnonzero(full) if scn.object_types[t] in target_types]
    return out


def run_windows(
    mask: np.ndarray, eligible: np.ndarray, obs_steps: int = 20, pred_steps: int = 30, window_stride: int = 10
) -> list[tuple[int, int]]:
    """``[(track_row, now), …]`` of the all-target protocol: every run of at least ``obs_steps +
    pred_steps`` contiguous recorded steps of an eligible track gives the windows that start at the run's
    first step and every ``window_stride`` steps after it while the window stays inside the run;
    ``now = start + obs_steps − 1``. Ordered by track, then by ``now``.

    Args:
        mask: ``[N, T]`` bool, recorded steps; eligible: ``[N]`` bool, tracks that may be targets.
    """
    if window_stride < 1:
        raise InputError(f"window_stride must be >= 1, got {window_stride}")
    mask = np.asarray(mask, dtype=bool)
    length = obs_steps + pred_steps
    out = []
    for i in np.flatnonzero(np.asarray(eligible, dtype=bool)):
        edges = np.diff(np.concatenate([[0], mask[i].astype(np.int8), [0]]))
        for first, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            out += [(int(i), int(s + obs_steps - 1)) for s in range(first, stop - length + 1, window_stride)]
    return out


def multi_target_samples(
    scenario_dir: str | os.PathLike,
    *,
    obs_steps: int = 20,
    pred_steps: int = 30,
    rate_hz: int = 10,
    window_stride: int = 10,
    target_types: tuple[str, ...] = ("vehicle", "bus"),
    with_map: bool = True,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
) -> list[VehicleSample]:
    """Many samples from one scenario: every fully-recorded (track, sliding window) pair.

    See "More targets" in the module docstring (:func:`all_target_windows`). ``sample_id`` is
    ``"<scenario_id>:<track_id>@<now>"``.
    """
    scn, amap = _read(scenario_dir, with_map)
    window_shape(obs_steps, pred_steps, rate_hz)
    out = []
    for target, now in all_target_windows(scn, obs_steps, pred_steps, window_stride, target_types):
        sample, _ = _make_sample(
            scn, amap, target, now, obs_steps=obs_steps, pred_steps=pred_steps, rate_hz=rate_hz, extent=extent,
            lane_types=lane_types, lane_spacing=lane_spacing, points_per_segment=points_per_segment,
            sample_id=f"{scn.scenario_id}:{scn.track_ids[target]}@{now}",
        )
        out.append(sample)
    return out


# ---------------------------------------------------------------------------------------------
# Splits of every scenario under the data root (the catalog's loader)
# ---------------------------------------------------------------------------------------------

#: Folders of the data root searched for scenarios (each optional; at least one must exist).
SOURCE_DIRS = ("av2_motion_forecasting_sample", "av2_motion_forecasting_more")
SPLITS = ("train", "val", "test", "all")
TARGETS = ("focal", "all")
#: Object types that are targets of the all-vehicle windows.
TARGET_TYPES = ("vehicle", "bus")
#: ``(obs_steps, pred_steps)`` at 10 Hz: the official focal-track protocol and the all-vehicle windows.
FOCAL_WINDOW = (50, 60)
ALL_WINDOW = (20, 30)
#: Our split of the four bundled scenarios (see "Split" in the module docstring).
BUNDLED_SPLITS = {
    "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca": "train",  # official train, pittsburgh
    "0a1e6f0a-1817-4a98-b02e-db8c9327d151": "train",  # av2-api test fixture (official split not given), austin
    "00a0ec58-1fb9-4a2b-bfd7-f4e5da7a9eff": "test",  # official val, washington-dc
    "0a0af725-fbc3-41de-b969-3be718f694e2": "test",  # official test (no future), austin
}
#: Scored samples per split of the bundled data at 10 Hz (``targets`` → split → count); in ``focal``
#: mode the test split also holds 1 inference-only scenario (counted in the LoadReport).
BUNDLED_SPLIT_SIZES = {
    "focal": {"train": 2, "val": 0, "test": 1},
    "all": {"train": 107, "val": 0, "test": 92},
}
SPLIT_RULE = (
    "by scenario: train = official train 0a0a2bb7 (pittsburgh) + the av2-api fixture 0a1e6f0a (austin; no "
    "official split); test = official val 00a0ec58 (washington-dc) + official test 0a0af725 (austin; no future: "
    "inference-only for targets=focal, its 5 windows inside the 5 s history for targets=all); no val scenario. "
    "Other scenarios: official folder train/ -> train, val/ or test/ -> test, none -> train"
)
#: Bump when the processing changes, so that old caches are not reused.
LOADER_VERSION = 1


def scenario_split(scenario_dir: str | os.PathLike) -> str:
    """Our split of a scenario folder: :data:`BUNDLED_SPLITS`, else its official folder
    (``train/`` → train, ``val/`` and ``test/`` → test), else train."""
    d = Path(scenario_dir)
    if d.name in BUNDLED_SPLITS:
        return BUNDLED_SPLITS[d.name]
    parts = [p.lower() for p in d.parts[:-1]]
    for part in reversed(parts):
        if part == "train":
            return "train"
        if part in ("val", "test"):
            return "test"
    return "train"


def split_scenario_dirs(split: str, data_root: str | os.PathLike | None = None) -> list[Path]:
    """The scenario folders of ``split`` under the data root, ordered by scenario id.

    Searches ``<root>/av2_motion_forecasting_sample`` and ``<root>/av2_motion_forecasting_more`` (at
    any depth), or the data root itself when it holds neither.
    """
    if split not in SPLITS:
        raise InvalidChoiceError("split", split, SPLITS)
    root = resolve_data_root(data_root)
    bases = [root / d for d in SOURCE_DIRS if (root / d).is_dir()] or [root]
    dirs = sorted({p.parent for b in bases for p in b.rglob("scenario_*.parquet")}, key=lambda p: (p.name, str(p)))
    if not dirs:
        raise EmptySplitError(
            "no Argoverse 2 scenario folder (<id>/scenario_<id>.parquet) found", folder=", ".join(map(str, bases))
        )
    chosen = dirs if split == "all" else [d for d in dirs if scenario_split(d) == split]
    if not chosen:
        raise EmptySplitError(f"no scenario in this split; the split rule is: {SPLIT_RULE}", split=split,
                              folder=", ".join(map(str, bases)))
    return chosen


def wants_lanes(map_kind) -> bool:
    """``DataSpec.map`` → ``with_map``: ``"hd"`` True, ``None`` False; ``"osm_navmap"`` is refused here."""
    if map_kind in ("hd", True):
        return True
    if map_kind in (None, "none", False):
        return False
    raise InvalidChoiceError("map", map_kind, ("hd", "None"),
                             hint="the OpenStreetMap road graph (osm_navmap) pairs with Argoverse 1 only")


def count_skipped_lanes(report: LoadReport, amap: Av2Map | None) -> None:
    """Count a map's unusable lane segments in ``report`` (reason ``unusable_lane_segment``)."""
    if amap is not None and amap.skipped_lanes:
        report.skip("unusable_lane_segment", f"{amap.path}: {amap.skipped_lanes} lane segment(s) with < 2 points or a "
                    "NaN/inf coordinate left out", amap.path, count=amap.skipped_lanes)


def scenario_samples(
    scenario_dir: str | os.PathLike,
    targets: str = "focal",
    report: LoadReport | None = None,
    *,
    with_map: bool = True,
    rate_hz: int = 10,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
    window_stride: int = 10,
) -> list[VehicleSample]:
    """The samples of one scenario under the ``targets`` protocol (see "Split loader").

    ``focal``: the focal track, 50 observed steps (incl. "now" = the last observed timestep) + 60
    future steps; a focal track with no future step (a test scenario) gives no sample and is counted
    as ``inference_only`` in ``report``. ``all``: :func:`all_target_windows` with 20 + 30 steps; a
    scenario with no complete window is counted as ``no_complete_window``.
    """
    if targets not in TARGETS:
        raise InvalidChoiceError("targets", targets, TARGETS)
    rep = report if report is not None else LoadReport()
    scn, amap = _read(scenario_dir, with_map)
    count_skipped_lanes(rep, amap)
    common = dict(rate_hz=rate_hz, extent=extent, lane_types=lane_types, lane_spacing=lane_spacing,
                  points_per_segment=points_per_segment)
    out = []
    if targets == "focal":
        obs, pred = FOCAL_WINDOW
        sample, dropped = _make_sample(scn, amap, scn.focal_index, scn.last_observed, obs_steps=obs,
                                       pred_steps=pred, sample_id=scn.scenario_id, **common)
        if not sample.future_mask.any():
            rep.skip("inference_only", f"{scn.path}: focal track {scn.track_ids[scn.focal_index]} has no future "
                     f"step after timestep {scn.last_observed} (a test scenario); usable for inference only", scn.path)
            return out
        rep.dropped_neighbours += dropped
        return [sample]
    obs, pred = ALL_WINDOW
    eligible = np.isin(scn.object_types, TARGET_TYPES)
    windows = run_windows(scn.mask, eligible, obs, pred, window_stride)
    if not windows:
        rep.skip("no_complete_window", f"{scn.path}: no vehicle track is recorded at all {obs + pred} steps of a "
                 f"window", scn.path)
    for target, now in windows:
        sample, dropped = _make_sample(scn, amap, target, now, obs_steps=obs, pred_steps=pred,
                                       sample_id=f"{scn.scenario_id}:{scn.track_ids[target]}@{now}", **common)
        rep.dropped_neighbours += dropped
        out.append(sample)
    return out


def load_argoverse2_split(
    split: str,
    data_root: str | os.PathLike | None = None,
    *,
    targets: str = "focal",
    with_map: bool = True,
    rate_hz: int = 10,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    limit: int | None = None,
    use_cache: bool = True,
    strict: bool = False,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_types: tuple[str, ...] | None = None,
    lane_spacing: float = 1.0,
    points_per_segment: int = 10,
    window_stride: int = 10,
) -> tuple[list[VehicleSample], LoadReport]:
    """One split of every Argoverse 2 scenario under the data root, as target-centric samples.

    Args:
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"`` (:func:`scenario_split`).
        targets: ``"focal"`` (official 5 s + 6 s, focal track) or ``"all"`` (2 s + 3 s windows of
            every fully recorded vehicle); see :func:`scenario_samples`.
        with_map: lanes from each scenario's map (``False``: ``lanes is None``).
        rate_hz: 10 or 2 (:func:`window_shape`).
        cache_dir: processed-split cache (else ``$PNS_CACHE_DIR`` / ``~/.cache/pns_plugin``); the key is
            the sha256 of the settings and of every input file's bytes.
        limit: only the first ``limit`` scenarios of the split (by scenario id).
        strict: raise on the first scenario that raises a ``DataError`` instead of skipping and counting it.

    Returns:
        ``(samples, report)``: ``report.skipped`` counts by reason (``inference_only``, the reason of a
        bad file, ``unusable_lane_segment``, …).
    """
    from tqdm.auto import tqdm

    from pns_plugin.data.vehicle.cache import cached_split, file_digests, finish_split, settings_digest
    from pns_plugin.utils.paths import resolve_cache_dir

    start = time.perf_counter()
    if targets not in TARGETS:
        raise InvalidChoiceError("targets", targets, TARGETS)
    window_shape(*ALL_WINDOW, rate_hz)
    dirs = split_scenario_dirs(split, data_root)
    if limit is not None:
        dirs = dirs[: max(int(limit), 0)]
    report = LoadReport(dataset="argoverse2", split=split, num_inputs=len(dirs))
    settings = {"dataset": "argoverse2", "version": LOADER_VERSION, "split": split, "targets": targets,
                "with_map": with_map, "rate_hz": rate_hz, "extent": repr(extent), "lane_types": lane_types,
                "lane_spacing": lane_spacing, "points_per_segment": points_per_segment,
                "window_stride": window_stride}
    cache_path = None
    if use_cache:
        files = [(d, f) for d in dirs
                 for f in sorted(d.glob("scenario_*.parquet")) + sorted(d.glob("log_map_archive_*.json"))]
        digests = file_digests([(f"{d.name}/{f.name}", f) for d, f in files])
        key = settings_digest(settings, digests)
        cache_path = resolve_cache_dir(cache_dir) / f"argoverse2_{split}_{targets}_{rate_hz}hz_{key[:24]}.npz"
        cached = cached_split(cache_path, start)
        if cached is not None:
            return cached
    samples: list[VehicleSample] = []
    for d in tqdm(dirs, desc=f"argoverse2/{split} ({targets})", disable=bar_disabled(progress)):
        with report.guard(strict):
            samples += scenario_samples(
                d, targets, report, with_map=with_map, rate_hz=rate_hz, extent=extent, lane_types=lane_types,
                lane_spacing=lane_spacing, points_per_segment=points_per_segment, window_stride=window_stride,
            )
    return finish_split(samples, report, cache_path, settings, start)


def _load_split(spec, split: str, progress: bool):
    return load_argoverse2_split(split, spec.data_root, targets=spec.targets, with_map=wants_lanes(spec.map),
                                 rate_hz=spec.rate_hz, progress=progress, limit=spec.limit)


def _horizon(spec) -> tuple[int, int]:
    obs, pred = FOCAL_WINDOW if spec.targets == "focal" else ALL_WINDOW
    n_hist, n_fut, _, _ = window_shape(obs, pred, spec.rate_hz)
    return n_hist, n_fut


def _card(spec) -> dict:
    obs, pred = FOCAL_WINDOW if spec.targets == "focal" else ALL_WINDOW
    return {
        "rate_hz": spec.rate_hz,
        "targets": spec.targets,
        "map": spec.map or "none",
        "protocol": (
            f"official Argoverse 2: the focal track, {obs} observed steps (5 s, incl. now) + {pred} future (6 s)"
            if spec.targets == "focal" else
            f"every vehicle/bus track recorded at all {obs} + {pred} steps (2 s incl. now + 3 s) of a window; "
            "windows start at each contiguous run's first step and every 1 s (10 steps) after it, anywhere in "
            "the recorded 11 s (5 s for a test scenario); windows of one track overlap"
        ),
        "split_rule": SPLIT_RULE,
        "bundled_split_sizes": BUNDLED_SPLIT_SIZES[spec.targets],
        "note": "4 real scenarios: a format and smoke-test set, far too small for a benchmark",
    }


#: The catalog entry (``DataSpec(dataset="argoverse2")``).
DATASET = DatasetEntry(
    name="argoverse2", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip", card=_card,
    description="Argoverse 2 motion-forecasting scenarios (both folders) with their HD maps; "
                "targets=focal (5 s + 6 s) or all (2 s + 3 s windows)",
)
