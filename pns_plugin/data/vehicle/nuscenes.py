"""nuScenes prediction challenge → :class:`~pns_plugin.data.vehicle.VehicleSample` (LAformer protocol).

Needs the optional extra ``nuscenes-devkit`` (``pip install nuscenes-devkit``); it is imported
inside the functions only, so importing this module never requires it.

**Pointing it at a real download.** ``dataroot`` is the folder you unpacked nuScenes into::

    <dataroot>/v1.0-trainval/*.json          # the 13 tables (category, attribute, visibility, instance,
                                             # sensor, calibrated_sensor, ego_pose, log, scene, sample,
                                             # sample_data, sample_annotation, map) — "Full dataset
                                             # (v1.0) Trainval" metadata; the sensor blobs are not needed
    <dataroot>/maps/<hash>.png               # the map masks the map table names (come with the metadata)
    <dataroot>/maps/expansion/*.json         # "Map expansion" pack (v1.3): boston-seaport.json, ...
    <dataroot>/maps/prediction/prediction_scenes.json   # "Prediction challenge" file

(``v1.0-mini`` works the same with ``version="v1.0-mini"`` and the ``mini_train``/``mini_val``
splits.) Then ``load_nuscenes("val", "/data/sets/nuscenes")``. Splits are the devkit's
``get_prediction_challenge_split``: ``train``, ``train_val``, ``val``, ``mini_train``, ``mini_val``.

**Protocol** (LAformer, ``research/laformer.md`` §1). One sample per challenge token
``"<instance>_<sample>"``; the target is that instance. History: ``PredictHelper.get_past_for_agent(
seconds=2, just_xy=False)`` (at most 4 records, *newest first* — reversed here) plus the current
annotation = 5 points at 2 Hz (``t = -2.0 … 0 s``); future: ``get_future_for_agent(seconds=6)``, 12
points (0.5 … 6 s). Records are placed on the slots of the keyframes before/after the current one
(``sample.prev`` / ``sample.next`` chain), so a missing keyframe leaves a masked slot. Unlike LAformer
(which repeats the oldest record), a history shorter than 4 records is *masked* at the front; a
target with **no** past record is skipped and counted (``"too_little_history"``) in the
:class:`~pns_plugin.data.vehicle.LoadReport`, as is an annotation missing from the database and a
sample that would use a NaN/inf or out-of-range translation (``"bad_translation"``). An unreadable
table, challenge file or map expansion is a :class:`~pns_plugin.data.errors.DataFormatError` naming
the file (and line/column for invalid JSON); a missing one a ``DataRootError``. Missing
future slots are masked (``future_mask`` False).
Heading: circular mean of the target's yaws (from the annotation quaternions) over its history.
Neighbours: every annotation of the current keyframe whose ``category_name`` starts with ``vehicle``
or ``human`` (not the target), with their own past from the helper, vehicles first then humans,
then the extent rule of :mod:`~pns_plugin.data.vehicle`. Types: ``vehicle.bicycle`` /
``vehicle.motorcycle`` → cyclist, other ``vehicle.*`` → vehicle, ``human.*`` → pedestrian.

**Lanes** (``with_map=True``): ``NuScenesMap(dataroot, log["location"])`` (one per location, reused)
and ``static_layers.get_lanes_in_radius(x, y, radius=100, discretization_meters=1, map_api)`` (lanes
and lane connectors around the target's current position), then
:func:`~pns_plugin.data.vehicle.lane_segments` with LAformer's 5-point segments (~4 m at 1 m
spacing). Attributes: ``is_intersection`` ±1 from the ``road_segment`` under the lane's middle point
(0 when none), ``turn`` from the lane's geometry, ``has_traffic_control`` +1 if a lane point lies in
a ``stop_line`` polygon, else −1. No lane in the box gives ``M = 0`` (LAformer drops such samples;
we keep them).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from pns_plugin.core.errors import MissingDependencyError
from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.errors import DataFormatError, DataRootError, InvalidChoiceError
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.lanes import lane_turn_direction
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.sample import DEFAULT_EXTENT, LANE_ATTRS, MAX_ABS_COORDINATE, Extent, VehicleSample
from pns_plugin.utils.progress import bar_disabled

__all__ = [
    "SPLITS",
    "PAST_SECONDS",
    "FUTURE_SECONDS",
    "category_code",
    "quaternion_to_yaw",
    "NuScenesLaneSource",
    "NuScenesSampleBuilder",
    "load_nuscenes",
]

SPLITS = ("train", "train_val", "val", "mini_train", "mini_val")
#: The tables ``NuScenes`` reads from ``<dataroot>/<version>/``.
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
          "scene", "sample", "sample_data", "sample_annotation", "map")
PAST_SECONDS = 2.0
FUTURE_SECONDS = 6.0
RATE_HZ = 2
DT = 0.5


class MapFileError(DataFormatError):
    """A map expansion file is unreadable: a setup problem that stops the loader (never a per-sample skip)."""


def _json_error(path: Path, exc: json.JSONDecodeError) -> DataFormatError:
    return DataFormatError(path, f"invalid JSON: {exc.msg}", line=exc.lineno, column=exc.colno)


def _locate_bad_table(tables: Path, exc: Exception) -> DataFormatError:
    """Slow path after the devkit failed on the tables: find the unreadable file."""
    for name in TABLES:
        path = tables / f"{name}.json"
        try:
            with open(path, encoding="utf-8") as fh:
                json.load(fh)
        except json.JSONDecodeError as bad:
            return _json_error(path, bad)
    return DataFormatError(tables, f"the devkit could not load these tables ({type(exc).__name__}: {exc})")


def _check_translation(sid: str, rec: dict) -> None:
    xy = np.asarray(rec["translation"][:2], dtype=np.float64)
    if not (np.isfinite(xy).all() and (np.abs(xy) <= MAX_ABS_COORDINATE).all()):
        from pns_plugin.data.vehicle.sample import UnusableSampleError

        raise UnusableSampleError(
            sid, f"annotation {rec.get('token', '?')} has translation {list(rec['translation'])}; expected finite "
            f"metres within {MAX_ABS_COORDINATE:g}", "bad_translation"
        )


def _require_devkit():
    try:
        import nuscenes  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "the nuScenes loader needs the nuscenes-devkit: pip install nuscenes-devkit "
            "(or the pns_plugin 'nuscenes' extra)"
        ) from exc


def category_code(category_name: str) -> int | None:
    """``AGENT_TYPES`` code of a nuScenes category, ``None`` for non-agent categories."""
    if category_name.startswith(("vehicle.bicycle", "vehicle.motorcycle")):
        return AGENT_TYPES["cyclist"]
    if category_name.startswith("vehicle"):
        return AGENT_TYPES["vehicle"]
    if category_name.startswith("human"):
        return AGENT_TYPES["pedestrian"]
    return None


def quaternion_to_yaw(q) -> float:
    """Yaw (rotation about z) of a ``[w, x, y, z]`` quaternion."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class NuScenesLaneSource:
    """Lane polylines and attributes around a point, from the devkit's map expansion.

    Holds one ``NuScenesMap`` per location and caches the polygons it extracts.
    """

    def __init__(self, dataroot: str | os.PathLike, radius: float = 100.0, discretization: float = 1.0):
        self.dataroot = os.fspath(dataroot)
        self.radius = float(radius)
        self.discretization = float(discretization)
        self._maps: dict = {}
        self._polygons: dict = {}

    def map_api(self, location: str):
        if location not in self._maps:
            from nuscenes.map_expansion.map_api import NuScenesMap

            path = Path(self.dataroot) / "maps" / "expansion" / f"{location}.json"
            if not path.is_file():
                raise DataRootError(
                    f"map expansion file {path} not found: install the nuScenes 'Map expansion' pack "
                    "under <dataroot>/maps/expansion/, or pass with_map=False"
                )
            try:
                self._maps[location] = NuScenesMap(dataroot=self.dataroot, map_name=location)
            except json.JSONDecodeError as exc:
                raise MapFileError(path, f"invalid JSON: {exc.msg}", line=exc.lineno, column=exc.colno) from exc
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise MapFileError(path, f"not a nuScenes map expansion ({type(exc).__name__}: {exc})") from exc
        return self._maps[location]

    def _polygon(self, location: str, map_api, polygon_token: str):
        key = (location, polygon_token)
        if key not in self._polygons:
            self._polygons[key] = map_api.extract_polygon(polygon_token)
        return self._polygons[key]

    def lanes(self, location: str, x: float, y: float) -> tuple[list[np.ndarray], np.ndarray]:
        """``(polylines [N_i, 2] global, attrs [L, 3])`` of the lanes within ``radius`` of ``(x, y)``."""
        from nuscenes.prediction.input_representation import static_layers
        from shapely.geometry import Point

        api = self.map_api(location)
        lanes = static_layers.get_lanes_in_radius(x, y, self.radius, self.discretization, api)
        near = api.get_records_in_radius(x, y, self.radius, ["road_segment", "stop_line"])
        roads = [
            (
                self._polygon(location, api, api.get("road_segment", t)["polygon_token"]),
                bool(api.get("road_segment", t).get("is_intersection", False)),
            )
            for t in near.get("road_segment", [])
        ]
        stops = [
            self._polygon(location, api, api.get("stop_line", t)["polygon_token"])
            for t in near.get("stop_line", [])
        ]
        polylines, attrs = [], []
        for token in sorted(lanes):
            poses = np.asarray(lanes[token], dtype=np.float64).reshape(-1, 3)
            if len(poses) < 2:
                continue
            pts = poses[:, :2]
            mid = Point(*pts[len(pts) // 2])
            inter = 0.0
            for poly, is_int in roads:
                if poly.contains(mid):
                    inter = 1.0 if is_int else -1.0
                    break
            control = -1.0
            if stops:
                points = [Point(*p) for p in pts]
                if any(poly.contains(p) for poly in stops for p in points):
                    control = 1.0
            polylines.append(pts)
            attrs.append([inter, float(lane_turn_direction(pts)), control])
        return polylines, np.asarray(attrs, dtype=np.float32).reshape(len(attrs), len(LANE_ATTRS))


class NuScenesSampleBuilder:
    """Builds LAformer-protocol samples from a loaded ``NuScenes`` (see the module docstring)."""

    def __init__(
        self,
        nusc,
        lanes: NuScenesLaneSource | None = None,
        extent: Extent | None = DEFAULT_EXTENT,
        points_per_segment: int = 5,
        lane_spacing: float = 1.0,
    ):
        from nuscenes.prediction import PredictHelper

        self.nusc = nusc
        self.helper = PredictHelper(nusc)
        self.lane_source = lanes
        self.extent = extent
        self.points_per_segment = points_per_segment
        self.lane_spacing = lane_spacing
        self.n_past = int(PAST_SECONDS * RATE_HZ)
        self.n_future = int(FUTURE_SECONDS * RATE_HZ)

    def _chain(self, sample_token: str, direction: str, n: int) -> list[str | None]:
        out, tok = [], sample_token
        for _ in range(n):
            tok = self.nusc.get("sample", tok)[direction] if tok else ""
            out.append(tok or None)
        return out

    def _track(self, instance: str, sample_token: str, slots: dict[str, int], n_slots: int):
        """Past records of an instance on the history slots: ``(xy [T, 2], yaw [T], mask [T])``."""
        xy = np.zeros((n_slots, 2))
        yaw = np.zeros(n_slots)
        mask = np.zeros(n_slots, dtype=bool)
        past = self.helper.get_past_for_agent(instance, sample_token, PAST_SECONDS, False, just_xy=False)
        current = self.helper.get_sample_annotation(instance, sample_token)
        for rec in [*past[::-1], current]:  # the helper gives the newest record first
            k = slots.get(rec["sample_token"])
            if k is None:
                continue
            _check_translation(f"{instance}_{sample_token}", rec)
            xy[k] = rec["translation"][:2]
            yaw[k] = quaternion_to_yaw(rec["rotation"])
            mask[k] = True
        return xy, yaw, mask, len(past)

    def build(self, instance: str, sample_token: str) -> tuple[VehicleSample, int]:
        """``(sample, n_dropped_neighbours)``; raises ``KeyError`` / ``ValueError`` on unusable tokens."""
        from pns_plugin.data.vehicle.sample import UnusableSampleError

        sid = f"{instance}_{sample_token}"
        n_slots = self.n_past + 1
        try:
            past_tokens = self._chain(sample_token, "prev", self.n_past)[::-1]
            slots = {tok: k for k, tok in enumerate(past_tokens) if tok is not None}
            slots[sample_token] = self.n_past
            xy, yaw, mask, n_past = self._track(instance, sample_token, slots, n_slots)
        except KeyError as exc:
            raise UnusableSampleError(
                sid, f"unknown sample or no annotation of the target in it ({exc})", "no_annotation"
            ) from exc
        if n_past < 1:
            raise UnusableSampleError(
                sid,
                "the target has no past annotation (needs >= 1 of the 4 in the last 2 s)",
                "too_little_history",
            )
        fut_tokens = self._chain(sample_token, "next", self.n_future)
        fslots = {tok: k for k, tok in enumerate(fut_tokens) if tok is not None}
        fut = np.zeros((self.n_future, 2))
        fmask = np.zeros(self.n_future, dtype=bool)
        for rec in self.helper.get_future_for_agent(
            instance, sample_token, FUTURE_SECONDS, False, just_xy=False
        ):
            k = fslots.get(rec["sample_token"])
            if k is not None:
                _check_translation(sid, rec)
                fut[k] = rec["translation"][:2]
                fmask[k] = True

        vehicles, humans = [], []
        for ann in self.helper.get_annotations_for_sample(sample_token):
            if ann["instance_token"] == instance:
                continue
            code = category_code(ann["category_name"])
            if code is None:
                continue
            (humans if ann["category_name"].startswith("human") else vehicles).append(
                (ann["instance_token"], code)
            )
        hist, hmask, codes = [xy], [mask], [AGENT_TYPES["vehicle"]]
        for inst, code in vehicles + humans:
            nxy, _, nmask, _ = self._track(inst, sample_token, slots, n_slots)
            hist.append(nxy)
            hmask.append(nmask)
            codes.append(code)

        lines = attrs = None
        if self.lane_source is not None:
            scene = self.nusc.get("scene", self.nusc.get("sample", sample_token)["scene_token"])
            location = self.nusc.get("log", scene["log_token"])["location"]
            lines, attrs = self.lane_source.lanes(location, float(xy[-1, 0]), float(xy[-1, 1]))
        return build_sample(
            np.stack(hist),
            np.stack(hmask),
            np.array(codes, dtype=np.int64),
            fut,
            fmask,
            target_headings=yaw,
            extent=self.extent,
            lane_polylines=lines,
            lane_attrs=attrs,
            lane_spacing=self.lane_spacing,
            points_per_segment=self.points_per_segment,
            sample_id=sid,
            dt=DT,
        )


def load_nuscenes(
    split: str,
    dataroot: str | os.PathLike,
    version: str = "v1.0-trainval",
    with_map: bool = True,
    limit: int | None = None,
    progress: bool = True,
    *,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_radius: float = 100.0,
    points_per_segment: int = 5,
    nusc=None,
    strict: bool = False,
) -> tuple[list[VehicleSample], LoadReport]:
    """Samples of a prediction-challenge split (see the module docstring for the layout and rules).

    Args:
        split: ``train``, ``train_val``, ``val``, ``mini_train`` or ``mini_val``.
        dataroot: the nuScenes folder (``<dataroot>/<version>/*.json``, ``<dataroot>/maps/...``).
        version: table folder name, ``v1.0-trainval`` or ``v1.0-mini``.
        with_map: add lane segments from the map expansion.
        limit: only the first ``limit`` tokens of the split.
        progress: tqdm progress bar.
        extent: neighbour extent / lane clip box.
        lane_radius: radius (m) of the lane query around the target.
        points_per_segment: lane segment length ``P`` (LAformer: 5).
        nusc: an already loaded ``NuScenes`` (skips loading the tables again).
        strict: raise on the first unusable token instead of skipping and counting it.
    """
    _require_devkit()
    from nuscenes import NuScenes
    from nuscenes.eval.prediction.splits import get_prediction_challenge_split
    from tqdm.auto import tqdm


    start = time.perf_counter()
    if split not in SPLITS:
        raise InvalidChoiceError("split", split, SPLITS)
    root = Path(dataroot).expanduser()
    tables = root / version
    if not tables.is_dir():
        raise DataRootError(f"nuScenes tables {tables} not found: expected <dataroot>/{version}/*.json")
    scenes_file = root / "maps" / "prediction" / "prediction_scenes.json"
    if not scenes_file.is_file():
        raise DataRootError(
            f"{scenes_file} not found: install the nuScenes prediction challenge file under "
            "<dataroot>/maps/prediction/"
        )
    try:
        tokens = get_prediction_challenge_split(split, dataroot=str(root))
    except json.JSONDecodeError as exc:
        raise _json_error(scenes_file, exc) from exc
    except (KeyError, TypeError, AttributeError) as exc:
        raise DataFormatError(scenes_file, f"no {split!r} token list ({type(exc).__name__}: {exc})") from exc
    if limit is not None:
        tokens = tokens[: max(int(limit), 0)]
    if nusc is None:
        missing = [name for name in TABLES if not (tables / f"{name}.json").is_file()]
        if missing:
            raise DataRootError(f"nuScenes table(s) {', '.join(f'{m}.json' for m in missing)} missing in {tables}")
        try:
            nusc = NuScenes(version=version, dataroot=str(root), verbose=False)
        except (ValueError, KeyError, TypeError, AssertionError, IndexError) as exc:
            raise _locate_bad_table(tables, exc) from exc
    lanes = NuScenesLaneSource(root, radius=lane_radius) if with_map else None
    builder = NuScenesSampleBuilder(nusc, lanes, extent=extent, points_per_segment=points_per_segment)
    report = LoadReport(dataset="nuscenes", split=split, num_inputs=len(tokens))
    samples: list[VehicleSample] = []
    for token in tqdm(tokens, desc=f"nuscenes/{split}", disable=bar_disabled(progress)):
        instance, _, sample_token = token.partition("_")
        with report.guard(strict, fatal=(DataRootError, MapFileError)):  # map files: a setup problem
            sample, dropped = builder.build(instance, sample_token)
            samples.append(sample)
            report.dropped_neighbours += dropped
    report.num_samples = len(samples)
    report.seconds = time.perf_counter() - start
    return samples, report


def _load_split(spec, split: str, progress: bool):
    from pns_plugin.data.roots import resolve_data_root

    return load_nuscenes(split, resolve_data_root(spec.data_root), version=spec.nuscenes_version,
                         limit=spec.limit, progress=progress)


def _horizon(spec) -> tuple[int, int]:
    return 5, 12


#: The catalog entry (``DataSpec(dataset="nuscenes")``).
DATASET = DatasetEntry(
    name="nuscenes", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip",
    description="nuScenes prediction challenge through nuscenes-devkit (licence-bound, user-provided)",
)
