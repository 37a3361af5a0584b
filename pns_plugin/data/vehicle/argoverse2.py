"""Argoverse 2 motion-forecasting scenarios → :class:`~pns_plugin.data.vehicle.VehicleSample`.

A scenario folder ``<scenario_id>/`` holds ``scenario_<id>.parquet`` (one row per track and
timestep; columns :data:`REQUIRED_COLUMNS`) and ``log_map_archive_<id>.json`` (the local HD vector
map). A scenario has 110 timesteps at 10 Hz: 0–49 observed (5 s) and 50–109 the future (6 s),
which the training/validation files include.

**Target and window.** The target is the ``focal_track_id`` track; "now" is the last observed
timestep (49). To match Argoverse 1 the default history is the last ``obs_steps = 20`` observed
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

**Bad input.** :func:`read_av2_scenario` raises :class:`~pns_plugin.data.errors.DataFormatError`
(naming the file, the column and the row) for an unreadable parquet, a missing column, a null/NaN/inf
number, a coordinate beyond :data:`~pns_plugin.data.vehicle.MAX_ABS_COORDINATE`, a non-integer or
out-of-range timestep and a duplicated (``track_id``, ``timestep``) pair; rows may come in any order.

**Data root.** :func:`load_argoverse2` reads every scenario folder (a folder holding a
``scenario_*.parquet``) under ``<data_root>/av2_motion_forecasting_sample`` (``data_root`` or
``$PNS_DATA_ROOT``), or directly under ``data_root`` (e.g. an official ``val/`` folder).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
    Extent,
    UnusableSampleError,
    VehicleSample,
)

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


def read_av2_map(path: str | os.PathLike) -> Av2Map:
    """Read the lane segments of a ``log_map_archive_*.json``.

    Attributes per lane: ``[is_intersection ±1, turn −1/0/+1, has_traffic_control 0]``.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            obj = json.load(fh)
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, f"invalid JSON: {exc.msg}", line=exc.lineno, column=exc.colno) from exc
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
        try:
            pts = np.array([[p["x"], p["y"]] for p in seg["centerline"]], dtype=np.float64)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            sid = seg.get("id", "?") if isinstance(seg, dict) else "?"
            raise DataFormatError(path, f"lane segment {sid}: bad centerline ({exc})") from exc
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


def _window(obs_steps: int, pred_steps: int, rate_hz: int) -> tuple[int, int, int, float]:
    """``(n_hist, n_fut, stride, dt)``."""
    if obs_steps < 1 or pred_steps < 0:
        raise ValueError(f"need obs_steps >= 1 and pred_steps >= 0, got {obs_steps}, {pred_steps}")
    if rate_hz == 10:
        return obs_steps, pred_steps, 1, 0.1
    if rate_hz == 2:
        return obs_steps // 5 + 1, pred_steps // 5, 5, 0.5
    raise InvalidChoiceError("rate_hz", rate_hz, ("10", "2"))


def _make_sample(
    scn: Av2Scenario,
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
) -> tuple[VehicleSample, int]:
    n_hist, n_fut, stride, dt = _window(obs_steps, pred_steps, rate_hz)
    hist_idx, fut_idx = resample_indices(now, n_hist, n_fut, stride)
    if not (0 <= now < scn.num_steps) or not scn.mask[target, now]:
        raise UnusableSampleError(
            scn.path, f"track {scn.track_ids[target]} has no position at 'now' (timestep {now})", "no_current"
        )
    order = np.array([target, *[i for i in range(len(scn.track_ids)) if i != target]], dtype=np.int64)
    hist, hmask = gather_steps(scn.positions[order], scn.mask[order], hist_idx)
    seen = hmask.any(axis=1)
    seen[0] = True
    order, hist, hmask = order[seen], hist[seen], hmask[seen]
    codes = np.array(
        [_TYPE_CODES.get(scn.object_types[i], AGENT_TYPES["other"]) for i in order], dtype=np.int64
    )
    # Heading over the obs_steps 10 Hz steps ending at "now", whatever the rate (one frame for both).
    head_idx = np.arange(now - obs_steps + 1, now + 1)
    heads, head_mask = gather_steps(scn.headings[target][:, None], scn.mask[target], head_idx)
    heading = target_heading(scn.positions[target, head_idx.clip(0)], head_mask, heads[:, 0])
    fut, fmask = gather_steps(scn.positions[target], scn.mask[target], fut_idx)
    lines = attrs = None
    if amap is not None:
        lines, attrs = amap.select(lane_types)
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
    for d in tqdm(dirs, desc="argoverse2", disable=not progress):
        try:
            samples.append(load_argoverse2_scenario(d, **kwargs))
        except DataError as exc:
            if strict:
                raise
            rep.skip(getattr(exc, "reason", "bad_format"), str(exc))
    rep.num_samples = len(samples)
    if rep.num_skipped:
        warnings.warn(f"load_argoverse2: {rep.summary()}", stacklevel=2)
    return samples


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

    See "More targets" in the module docstring. Ordered by window, then by track (file order).
    ``sample_id`` is ``"<scenario_id>:<track_id>@<now>"``.
    """
    if window_stride < 1:
        raise ValueError(f"window_stride must be >= 1, got {window_stride}")
    scn, amap = _read(scenario_dir, with_map)
    _window(obs_steps, pred_steps, rate_hz)
    out = []
    for now in range(obs_steps - 1, scn.num_steps - pred_steps, window_stride):
        lo, hi = now - obs_steps + 1, now + pred_steps + 1
        full = scn.mask[:, lo:hi].all(axis=1)
        for target in np.flatnonzero(full):
            if scn.object_types[target] not in target_types:
                continue
            sample, _ = _make_sample(
                scn,
                amap,
                int(target),
                now,
                obs_steps=obs_steps,
                pred_steps=pred_steps,
                rate_hz=rate_hz,
                extent=extent,
                lane_types=lane_types,
                lane_spacing=lane_spacing,
                points_per_segment=points_per_segment,
                sample_id=f"{scn.scenario_id}:{scn.track_ids[target]}@{now}",
            )
            out.append(sample)
    return out


def _load_split(spec, split: str, progress: bool):
    return load_argoverse2(spec.data_root), None


def _horizon(spec) -> tuple[int, int]:
    return (5, 6) if spec.rate_hz == 2 else (20, 30)


#: The catalog entry (``DataSpec(dataset="argoverse2")``).
DATASET = DatasetEntry(
    name="argoverse2", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip",
    description="Argoverse 2 motion-forecasting scenarios with their HD maps",
)
