"""nuScenes v1.0-mini as ScenarioNet pickles → :class:`~pns_plugin.data.vehicle.VehicleSample` (2 Hz protocol).

**Files.** ``<data_root>/nuscenes_mini_scenarionet/**/*.pkl``: one ScenarioNet scenario per file (a
dict with ``id``, ``length``, ``metadata``, ``tracks``, ``map_features``; ``dynamic_map_states`` is
unused). ScenarioNet's own index files ``dataset_summary.pkl`` / ``dataset_mapping.pkl`` are not
scenarios and are left out by name. Every file is read with the restricted unpickler of
:mod:`pns_plugin.data.safe_pickle` (numpy arrays and builtin containers only); a file naming any
other global is refused with an :class:`~pns_plugin.data.safe_pickle.UnsafePickleError` that stops
the load (never a skip) and nothing of it runs.

**Keyframes.** ScenarioNet stores the scenes at 10 Hz (``metadata.sample_rate = 0.1`` s; ``ts`` is
``0.0, 0.1, …``), the ego at its true 10 Hz and every other agent as its 2 Hz nuScenes keyframe
annotations linearly interpolated ×5. The keyframes are therefore the steps ``k`` with
``k % 5 == 0`` (``5 = 0.5 s / sample_rate``, :func:`keyframe_steps`). This is derived, not assumed:
on all ten files every non-ego track starts and ends on such a step, and its motion bends only there
(the interpolated steps in between are exactly collinear) — ``tests/test_nuscenes_scenarionet.py``
checks it. Only keyframe steps are read; the interpolated steps are never used.

**Protocol** (LAformer on nuScenes, ``research/laformer.md`` §1): at a keyframe "now" the history is
the 4 previous keyframes + now = 5 points (``t = -2.0 … 0 s``) and the future the next 12 keyframes
(``0.5 … 6.0 s``), ``dt = 0.5`` s; horizon ``(5, 12)`` as :mod:`~pns_plugin.data.vehicle.nuscenes`.

**Targets.** Every non-ego track of ScenarioNet type ``VEHICLE`` (nuScenes ``vehicle.car``,
``.truck``, ``.bus.*``, ``.trailer``, ``.construction``; ``vehicle.bicycle`` / ``.motorcycle`` are
ScenarioNet ``CYCLIST`` and are not targets) at every keyframe "now" where it is annotated at all 17
keyframes of the window (4 past + now + 12 future): one sample per (track, now), stride one keyframe
(0.5 s), so consecutive samples of a track overlap. Parked vehicles are included (no motion filter).
*Deviation from the official challenge*: the challenge's target list (``prediction_scenes.json``,
``"<instance>_<sample>"`` tokens) is not part of these files (ScenarioNet keeps no sample tokens), so
the challenge's own selection cannot be reproduced; ours is "every vehicle with a complete window",
which admits more samples (and more parked cars) than the challenge would. ``DataSpec.targets`` is
ignored (there is no focal track in a nuScenes scene).

**Neighbours.** Every other track annotated at the current keyframe whose type is ``VEHICLE``,
``CYCLIST`` or ``PEDESTRIAN`` (LAformer: ``vehicle.*`` and ``human.*``; traffic cones and barriers
are out), the ego first, then vehicles and cyclists, then pedestrians, each group in file order, with
their own 4 past keyframes (masked where not annotated); then the extent rule of
:mod:`~pns_plugin.data.vehicle`. *Deviation*: nuScenes has no annotation of the ego car, so LAformer
never sees it; ScenarioNet has the ego track and we keep it as a neighbour (``ego_neighbour=False``
drops it). Types: VEHICLE → vehicle, CYCLIST → cyclist, PEDESTRIAN → pedestrian. Target heading:
circular mean of the track's ``heading`` at its 5 history keyframes.

**Lanes** (``DataSpec.map = "hd"``, the default; ``None`` gives map-free samples): the scene's
``LANE_SURFACE_STREET`` features (lane centre lines from the nuScenes map expansion, ``polyline`` =
``(x, y, yaw)`` poses at ~1 m; the yaw column is not used) whose bounding box comes within
``lane_radius`` = 100 m of the target's current position (the devkit's ``get_lanes_in_radius``),
through :func:`~pns_plugin.data.vehicle.build_sample`: target frame, 1 m resampling, clipping to the
extent box, LAformer's 5-point chunks. Road lines (``ROAD_LINE_*``) are lane boundaries, not centre
lines, and are left out. Attributes: ``turn`` from the centre line's geometry; ``is_intersection``
and ``has_traffic_control`` are 0 (unknown: this older converter output keeps no road segments, stop
lines or lane connectivity). ``map="osm_navmap"`` is an error (Argoverse 1 only).

**Split** (official, ``DataSpec.val_scenes = "official"``, the default): scene names in
``nuscenes.utils.splits.mini_train`` (8 scenes) → ``train``, ``mini_val`` (``scene-0103``, ``scene-0916``) →
``val``; nuScenes-mini has no test scenes, so ``test`` is ``mini_val`` as well (LAformer also reports on val);
``all`` is every scene. A scene of the split's official list that is missing from the folder is counted
(``"missing_scene"``); a scene in neither list is used by ``all`` only. The devkit is imported inside
:func:`official_split` only.

*Deviation: the carved validation split* (``DataSpec.val_scenes = "carved"``, ``pns train --val-scenes carved``,
:func:`split_scenes`). The official split's val is its test, so a run that selects a checkpoint on val would
select on test. The carve holds out whole mini_train scenes, :data:`CARVED_VAL_SCENES` (one scene,
``scene-1094``): ``train`` = mini_train without them (7 scenes), ``val`` = them, ``test`` = mini_val (unchanged),
``all`` = every scene. Whole scenes, never windows of one scene: consecutive samples of a track overlap by 16 of
their 17 keyframes, so a scene split in time would put near-copies of a sample on both sides. The rule that
chose the scene (checked on the files by ``tests/test_nuscenes_scenarionet.py``): the mini_train scene whose
number of moving targets (samples whose future reaches 2 m, the evaluation stratum) is closest to the median
over the 8 scenes (82: scene-1094 has 72, scene-1077 92), a tie broken by the sample count closest to its
median (230: scene-1094 has 263, scene-1077 103); every map of mini_train keeps a training scene
(singapore-hollandvillage keeps scene-1077 and scene-1100). Asking for ``val`` with a carved scene missing from
the folder is a :class:`~pns_plugin.data.errors.DataError` naming the scene and the folder (never an empty or
silently smaller split); carved ``train`` counts its own missing scenes like the official one.

**Sizes** on the ten shipped scenes (:data:`MINI_SAMPLE_COUNTS`): ``train`` 2,147 samples (675 of
them moving > 2 m over the 8 s window), ``val``/``test`` 1,113 (69 moving). Carved
(:data:`CARVED_SAMPLE_COUNTS`): ``train`` 1,884, ``val`` 263 (72 of them moving ≥ 2 m over the future),
``test`` 1,113. These sets are tiny and correlated; never compare their metrics with the paper's trainval
numbers.

**Bad input** (:func:`read_scenarionet_scene`, :class:`~pns_plugin.data.errors.DataFormatError`
naming the file and the field): not a dict, a missing key (``tracks``, ``metadata.sample_rate``,
``tracks['<id>'].state.position`` …), a wrong shape, a NaN/inf or out-of-range position or heading
at an annotated step, a lane polyline with a NaN/inf point or longer than
:data:`~pns_plugin.data.vehicle.sample.MAX_POLYLINE_LENGTH`, a ``length`` that is not an integer from 1
to :data:`MAX_STEPS`, a ``sample_rate`` that does not divide 0.5 s into 1 to :data:`MAX_STEPS` steps (a
denormal or zero one included: never an overflow). :func:`load_nuscenes_scenarionet` skips such files and
counts them by reason in its :class:`~pns_plugin.data.vehicle.LoadReport` (``strict=True`` re-raises); an
empty folder is an :class:`~pns_plugin.data.errors.EmptySplitError`, a missing one a ``DataRootError``.

**Cache.** ``<cache_dir>/nuscenes_scenarionet_<split>_<key>.npz`` (atomic), ``key`` = sha256 of the
settings and every file's (name, sha256).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pns_plugin.core.errors import MissingDependencyError
from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.roots import resolve_data_root
from pns_plugin.data.safe_pickle import UnsafePickleError, safe_load
from pns_plugin.data.spec import VAL_SCENES
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.cache import (
    cached_split,
    file_digests,
    finish_split,
    resolve_cache_dir,
    settings_digest,
)
from pns_plugin.data.vehicle.lanes import lane_turn_direction
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.sample import (
    DEFAULT_EXTENT,
    LANE_ATTRS,
    MAX_ABS_COORDINATE,
    MAX_POLYLINE_LENGTH,
    Extent,
    VehicleSample,
    polyline_length,
)
from pns_plugin.utils.progress import bar_disabled

__all__ = [
    "DATASET_DIR",
    "SPLITS",
    "MINI_SAMPLE_COUNTS",
    "ScenarioNetScene",
    "read_scenarionet_scene",
    "keyframe_steps",
    "official_split",
    "CARVED_VAL_SCENES",
    "CARVED_SAMPLE_COUNTS",
    "split_scenes",
    "scene_files",
    "scene_samples",
    "load_nuscenes_scenarionet",
]

DATASET_DIR = "nuscenes_mini_scenarionet"
SPLITS = ("train", "val", "test", "all")
#: split → the ``nuscenes.utils.splits`` list it reads.
SPLIT_LISTS = {"train": "mini_train", "val": "mini_val", "test": "mini_val"}
#: Samples per split on the ten shipped scenes with the defaults (counted by the tests).
MINI_SAMPLE_COUNTS = {"train": 2147, "val": 1113, "test": 1113, "all": 3260}
#: The mini_train scenes held out as the validation split of ``DataSpec.val_scenes = "carved"`` (whole scenes;
#: the rule that chose them is in the module docstring). Declared here only.
CARVED_VAL_SCENES = ("scene-1094",)
#: Samples per split with ``val_scenes="carved"`` and otherwise the defaults (counted by the tests).
CARVED_SAMPLE_COUNTS = {"train": 1884, "val": 263, "test": 1113, "all": 3260}
#: ScenarioNet index files that share the folder but are not scenarios.
INDEX_FILES = ("dataset_summary.pkl", "dataset_mapping.pkl")
KEYFRAME_PERIOD_S = 0.5
N_PAST = 4
N_FUTURE = 12
DT = KEYFRAME_PERIOD_S
REQUIRED_KEYS = ("id", "length", "metadata", "tracks", "map_features")
#: Largest accepted ``length`` (steps; a nuScenes scene has about 200 at 10 Hz): the arrays are
#: ``[tracks, length]``, so a corrupt length must not allocate them.
MAX_STEPS = 100_000
LANE_FEATURE_TYPES = ("LANE_SURFACE_STREET",)
TARGET_TYPE = "VEHICLE"
#: ScenarioNet type → ``AGENT_TYPES`` code of the neighbours kept; the order is the neighbour order.
NEIGHBOUR_TYPES = {"VEHICLE": AGENT_TYPES["vehicle"], "CYCLIST": AGENT_TYPES["cyclist"],
                   "PEDESTRIAN": AGENT_TYPES["pedestrian"]}


@dataclass
class ScenarioNetScene:
    """One scenario's tracks and lanes, validated (global nuScenes map frame, metres).

    Attributes:
        path: the pickle file.
        scene_id: ``"scene-0061"`` …; ``map_name`` the nuScenes map (``"boston-seaport"`` …).
        sample_rate: seconds between steps (0.1).
        track_ids: ``[N]`` in file order; ``types`` ``[N]`` ScenarioNet types; ``sdc_index`` the ego row.
        positions: ``[N, T, 2]`` float64 (0 where not valid); ``headings`` ``[N, T]``; ``valid`` ``[N, T]`` bool.
        lane_ids: ``[L]``; ``lanes``: ``L`` centre lines ``[n_i, 2]`` (n_i ≥ 2).
        skipped_lanes: lane features left out because their polyline has fewer than 2 points.
    """

    path: str
    scene_id: str
    map_name: str
    sample_rate: float
    track_ids: list[str]
    types: list[str]
    sdc_index: int | None
    positions: np.ndarray
    headings: np.ndarray
    valid: np.ndarray
    lane_ids: list[str] = field(default_factory=list)
    lanes: list[np.ndarray] = field(default_factory=list)
    skipped_lanes: int = 0

    @property
    def num_steps(self) -> int:
        return self.valid.shape[1]


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def _array(path: str, value, fieldname: str, ndim: int, length: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(path, f"not a numeric array ({exc})", field=fieldname) from None
    if arr.ndim != ndim or (length is not None and arr.shape[0] != length):
        want = f"a {ndim}-D array" + (f" with {length} rows" if length is not None else "")
        raise DataFormatError(path, f"shape {arr.shape}; expected {want}", field=fieldname)
    return arr


def _get(path: str, obj, key: str, fieldname: str):
    if not isinstance(obj, dict):
        raise DataFormatError(path, f"is a {type(obj).__name__}; expected a dict", field=fieldname.rpartition(".")[0]
                              or fieldname)
    if key not in obj:
        raise DataFormatError(path, f"missing key {key!r}", field=fieldname)
    return obj[key]


def read_scenarionet_scene(path: str | os.PathLike) -> ScenarioNetScene:
    """Read and validate one ScenarioNet scenario pickle (restricted unpickler; rules in the module docstring)."""
    path = os.fspath(path)
    obj = safe_load(path)
    if not isinstance(obj, dict):
        raise DataFormatError(path, f"the pickle holds a {type(obj).__name__}; expected a ScenarioNet scenario dict")
    for key in REQUIRED_KEYS:
        _get(path, obj, key, key)
    scene_id = str(obj["id"])
    length = obj["length"]
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= int(length) <= MAX_STEPS:
        raise DataFormatError(path, f"length {length!r}; expected a positive integer of at most {MAX_STEPS} steps",
                              field="length")
    length = int(length)
    meta = obj["metadata"]
    rate = _get(path, meta, "sample_rate", "metadata.sample_rate")
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise DataFormatError(path, f"sample_rate {rate!r}; expected seconds", field="metadata.sample_rate") from None
    if not (math.isfinite(rate) and rate > 0):
        raise DataFormatError(path, f"sample_rate {rate!r}; expected a positive number of seconds",
                              field="metadata.sample_rate")
    sdc_id = str(meta.get("sdc_id", "")) if isinstance(meta, dict) else ""
    tracks = obj["tracks"]
    if not isinstance(tracks, dict):
        raise DataFormatError(path, f"is a {type(tracks).__name__}; expected a dict of tracks", field="tracks")
    n = len(tracks)
    positions = np.zeros((n, length, 2))
    headings = np.zeros((n, length))
    valid = np.zeros((n, length), dtype=bool)
    track_ids, types = [], []
    for i, (tid, track) in enumerate(tracks.items()):
        where = f"tracks[{str(tid)!r}]"
        ttype = _get(path, track, "type", f"{where}.type")
        state = _get(path, track, "state", f"{where}.state")
        pos = _array(path, _get(path, state, "position", f"{where}.state.position"), f"{where}.state.position", 2,
                     length)
        head = _array(path, _get(path, state, "heading", f"{where}.state.heading"), f"{where}.state.heading", 1,
                      length)
        ok = _array(path, _get(path, state, "valid", f"{where}.state.valid"), f"{where}.state.valid", 1, length)
        if pos.shape[1] < 2:
            raise DataFormatError(path, f"shape {pos.shape}; expected [T, 2 or 3]", field=f"{where}.state.position")
        if not np.isfinite(ok).all():
            raise DataFormatError(path, "NaN/inf in the valid flags", field=f"{where}.state.valid")
        ok = ok > 0.5
        xy = pos[:, :2]
        bad = ok & ~(np.isfinite(xy).all(axis=1) & (np.abs(np.nan_to_num(xy)) <= MAX_ABS_COORDINATE).all(axis=1))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise DataFormatError(path, f"position {xy[k].tolist()} at step {k}, where valid = 1; expected finite "
                                  f"metres within {MAX_ABS_COORDINATE:g}", field=f"{where}.state.position")
        bad = ok & ~np.isfinite(head)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise DataFormatError(path, f"heading {head[k]!r} at step {k}, where valid = 1; expected a finite angle",
                                  field=f"{where}.state.heading")
        positions[i] = np.where(ok[:, None], xy, 0.0)
        headings[i] = np.where(ok, head, 0.0)
        valid[i] = ok
        track_ids.append(str(tid))
        types.append(str(ttype))
    features = obj["map_features"]
    if not isinstance(features, dict):
        raise DataFormatError(path, f"is a {type(features).__name__}; expected a dict", field="map_features")
    lane_ids, lanes, skipped = [], [], 0
    for fid, feat in features.items():
        where = f"map_features[{str(fid)!r}]"
        if str(_get(path, feat, "type", f"{where}.type")) not in LANE_FEATURE_TYPES:
            continue
        line = _array(path, _get(path, feat, "polyline", f"{where}.polyline"), f"{where}.polyline", 2)
        if line.shape[1] < 2:
            raise DataFormatError(path, f"shape {line.shape}; expected [n, 2 or 3] (x, y[, yaw])",
                                  field=f"{where}.polyline")
        xy = line[:, :2]
        if not (np.isfinite(xy).all() and (np.abs(xy) <= MAX_ABS_COORDINATE).all()):
            k = int(np.flatnonzero(~(np.isfinite(xy).all(axis=1) & (np.abs(np.nan_to_num(xy)) <= MAX_ABS_COORDINATE)
                                     .all(axis=1)))[0])
            raise DataFormatError(path, f"point {k} is {xy[k].tolist()}; expected finite metres",
                                  field=f"{where}.polyline")
        if polyline_length(xy) > MAX_POLYLINE_LENGTH:
            raise DataFormatError(path, f"the lane is {polyline_length(xy):.4g} m long; expected at most "
                                  f"{MAX_POLYLINE_LENGTH:g} m (a corrupt point?)", field=f"{where}.polyline")
        if len(xy) < 2:
            skipped += 1
            continue
        lane_ids.append(str(fid))
        lanes.append(xy.copy())
    sdc_index = track_ids.index(sdc_id) if sdc_id in track_ids else None
    return ScenarioNetScene(path, scene_id, str(meta.get("map", "")), rate, track_ids, types, sdc_index,
                            positions, headings, valid, lane_ids, lanes, skipped)


def keyframe_steps(scene: ScenarioNetScene) -> np.ndarray:
    """``[K]`` steps of the 2 Hz keyframes: ``0, s, 2s, …`` with ``s = 0.5 s / sample_rate`` (5 at 10 Hz)."""
    stride = KEYFRAME_PERIOD_S / scene.sample_rate  # inf for a denormal sample_rate, huge for a tiny one
    if not (math.isfinite(stride) and 0.5 <= stride <= MAX_STEPS) or abs(stride - round(stride)) > 1e-6:
        raise DataFormatError(scene.path, f"sample_rate {scene.sample_rate!r} s does not divide the "
                              f"{KEYFRAME_PERIOD_S} s keyframe period; expected {KEYFRAME_PERIOD_S} s / sample_rate to "
                              f"be a whole number of steps from 1 to {MAX_STEPS} (0.1 s: 5)",
                              field="metadata.sample_rate")
    return np.arange(0, scene.num_steps, int(round(stride)), dtype=np.int64)


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------


def _lane_table(scene: ScenarioNetScene) -> tuple[np.ndarray, np.ndarray]:
    """``(attrs [L, 3], bounding boxes [L, 4] = x_min, y_min, x_max, y_max)`` of the scene's lanes."""
    attrs = np.zeros((len(scene.lanes), len(LANE_ATTRS)), dtype=np.float32)
    boxes = np.zeros((len(scene.lanes), 4))
    for i, line in enumerate(scene.lanes):
        attrs[i, LANE_ATTRS.index("turn")] = lane_turn_direction(line)
        boxes[i] = (*line.min(axis=0), *line.max(axis=0))
    return attrs, boxes


def scene_samples(
    scene: ScenarioNetScene,
    *,
    with_map: bool = True,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_radius: float = 100.0,
    points_per_segment: int = 5,
    ego_neighbour: bool = True,
) -> tuple[list[VehicleSample], int]:
    """Every target sample of one scene (rules in the module docstring); returns ``(samples, n_dropped)``.

    Each sample: ``agents [A, 5, 2]``, ``future [12, 2]``, ``lanes [M, points_per_segment, 2]`` (or
    ``None`` without a map), ``dt = 0.5``; ``sample_id = "<scene>_<track id>_<keyframe index>"``.
    """
    kf = keyframe_steps(scene)
    pos = scene.positions[:, kf]  # [N, K, 2]
    ok = scene.valid[:, kf]  # [N, K]
    head = scene.headings[:, kf]
    k_total = len(kf)
    rank = {t: r for r, t in enumerate(NEIGHBOUR_TYPES)}
    candidates = [j for j, t in enumerate(scene.types) if t in NEIGHBOUR_TYPES
                  and (ego_neighbour or j != scene.sdc_index)]
    candidates.sort(key=lambda j: (j != scene.sdc_index, rank[scene.types[j]]))  # stable: file order within a group
    candidates = np.array(candidates, dtype=np.int64)
    if with_map:
        lane_attrs, boxes = _lane_table(scene)
    samples, dropped = [], 0
    width = N_PAST + 1 + N_FUTURE
    for i, ttype in enumerate(scene.types):
        if ttype != TARGET_TYPE or i == scene.sdc_index:
            continue
        for now in range(N_PAST, k_total - N_FUTURE):
            if not ok[i, now - N_PAST : now - N_PAST + width].all():
                continue
            hist_sl = slice(now - N_PAST, now + 1)
            others = candidates[(candidates != i) & ok[candidates, now]]
            rows = np.concatenate([[i], others])
            lines = attrs = None
            if with_map:
                x, y = pos[i, now]
                near = ((boxes[:, 0] <= x + lane_radius) & (boxes[:, 2] >= x - lane_radius)
                        & (boxes[:, 1] <= y + lane_radius) & (boxes[:, 3] >= y - lane_radius))
                idx = np.flatnonzero(near)
                lines, attrs = [scene.lanes[j] for j in idx], lane_attrs[idx]
            codes = np.array([AGENT_TYPES["vehicle"]] + [NEIGHBOUR_TYPES[scene.types[j]] for j in others],
                             dtype=np.int64)
            sample, n_drop = build_sample(
                pos[rows, hist_sl],
                ok[rows, hist_sl],
                codes,
                pos[i, now + 1 : now + 1 + N_FUTURE],
                ok[i, now + 1 : now + 1 + N_FUTURE],
                target_headings=head[i, hist_sl],
                extent=extent,
                lane_polylines=lines,
                lane_attrs=attrs,
                points_per_segment=points_per_segment,
                sample_id=f"{scene.scene_id}_{scene.track_ids[i]}_{now:02d}",
                dt=DT,
            )
            samples.append(sample)
            dropped += n_drop
    return samples, dropped


# ---------------------------------------------------------------------------------------------
# Split loader
# ---------------------------------------------------------------------------------------------


def official_split(split: str) -> list[str] | None:
    """Scene names of ``split`` from nuscenes-devkit's ``nuscenes.utils.splits`` (``None`` for ``all``)."""
    if split not in SPLITS:
        raise InvalidChoiceError("split", split, SPLITS)
    if split == "all":
        return None
    try:
        from nuscenes.utils import splits
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("the official nuScenes-mini split comes from nuscenes-devkit: pip install "
                                     "nuscenes-devkit (or the pns_plugin 'nuscenes' extra)") from exc
    return list(getattr(splits, SPLIT_LISTS[split]))


def split_scenes(split: str, val_scenes: str = "official") -> list[str] | None:
    """Scene names of ``split`` (``None`` for ``all``): :func:`official_split`, or with ``val_scenes="carved"``
    ``train`` = mini_train without :data:`CARVED_VAL_SCENES`, ``val`` = :data:`CARVED_VAL_SCENES`, ``test`` =
    mini_val (the module docstring's deviation)."""
    if val_scenes not in VAL_SCENES:
        raise InvalidChoiceError("val_scenes", val_scenes, VAL_SCENES)
    wanted = official_split(split)
    if val_scenes == "official" or split in ("test", "all"):
        return wanted
    if split == "val":
        return list(CARVED_VAL_SCENES)
    return [s for s in wanted if s not in CARVED_VAL_SCENES]


def _split_source(split: str, val_scenes: str) -> str:
    """Where a split's scene list comes from, for messages (``"mini_train"``, ``"carved from mini_train"``)."""
    if val_scenes == "carved" and split == "val":
        return "the carved validation scenes of mini_train, CARVED_VAL_SCENES"
    if val_scenes == "carved" and split == "train":
        return "mini_train without the carved validation scenes"
    return SPLIT_LISTS[split]


def scenarionet_dir(data_root: str | os.PathLike | None = None) -> Path:
    """``<data_root>/nuscenes_mini_scenarionet`` (or ``data_root`` itself when it holds the pickles)."""
    root = resolve_data_root(data_root)
    for cand in (root / DATASET_DIR, root):
        if cand.is_dir() and any(p.name not in INDEX_FILES for p in cand.rglob("*.pkl")):
            return cand
    if (root / DATASET_DIR).is_dir():
        raise EmptySplitError("no ScenarioNet scenario (*.pkl) in this folder", folder=root / DATASET_DIR)
    raise DataRootError(f"no ScenarioNet scenarios under {root}: expected {root / DATASET_DIR}/**/*.pkl")


def scene_files(folder: str | os.PathLike) -> list[Path]:
    """Every scenario pickle under ``folder`` (recursively, sorted by relative path; index files left out)."""
    folder = Path(folder)
    return sorted((p for p in folder.rglob("*.pkl") if p.name not in INDEX_FILES),
                  key=lambda p: p.relative_to(folder).as_posix())


def load_nuscenes_scenarionet(
    split: str,
    data_root: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    limit: int | None = None,
    *,
    with_map: bool = True,
    use_cache: bool = True,
    strict: bool = False,
    extent: Extent | None = DEFAULT_EXTENT,
    lane_radius: float = 100.0,
    points_per_segment: int = 5,
    ego_neighbour: bool = True,
    val_scenes: str = "official",
) -> tuple[list[VehicleSample], LoadReport]:
    """Load one split of the ScenarioNet nuScenes-mini scenes as target-centric samples.

    Args:
        split: ``"train"`` (mini_train), ``"val"`` / ``"test"`` (mini_val) or ``"all"``; with
            ``val_scenes="carved"`` ``train`` / ``val`` are mini_train without / with only
            :data:`CARVED_VAL_SCENES` (:func:`split_scenes`).
        data_root: data root (else ``$PNS_DATA_ROOT``) holding ``nuscenes_mini_scenarionet/``.
        cache_dir: cache folder (else ``$PNS_CACHE_DIR`` / ``~/.cache/pns_plugin``).
        progress: tqdm progress bars.
        limit: only the first ``limit`` scenes of the split (by scene name).
        with_map: lane segments from the scenes' lane centre lines (``False``: ``lanes is None``).
        use_cache: read/write the cache.
        strict: raise on the first unusable file instead of skipping and counting it.
        extent: neighbour extent / lane clip box; ``lane_radius``: lane preselection radius (m);
        points_per_segment: lane chunk length ``P`` (LAformer: 5); ego_neighbour: keep the ego car.
        val_scenes: ``"official"`` (the published mini split) or ``"carved"`` (the module docstring's deviation).

    Raises:
        DataError: ``val_scenes="carved"``, ``split="val"`` and a carved scene is not under the folder.

    Returns:
        ``(samples, report)``; samples ordered by scene name, then track (file order), then time.
    """
    from tqdm.auto import tqdm

    start = time.perf_counter()
    wanted = split_scenes(split, val_scenes)
    folder = scenarionet_dir(data_root)
    files = scene_files(folder)
    settings = {"dataset": "nuscenes_scenarionet", "split": split, "with_map": bool(with_map), "extent": repr(extent),
                "lane_radius": float(lane_radius), "points_per_segment": int(points_per_segment),
                "ego_neighbour": bool(ego_neighbour), "limit": limit, "scenes": wanted}
    if val_scenes != "official":  # the official split's cache keys stay as they were
        settings["val_scenes"] = val_scenes
    cache_path = None
    if use_cache:
        digests = file_digests([(p.relative_to(folder).as_posix(), p) for p in files],
                               f"nuscenes_scenarionet/{split} hash" if progress else None)
        key = settings_digest(settings, digests)
        cache_path = resolve_cache_dir(cache_dir) / f"nuscenes_scenarionet_{split}_{key[:24]}.npz"
        cached = cached_split(cache_path, start)
        if cached is not None:
            return cached

    report = LoadReport(dataset="nuscenes_scenarionet", split=split)
    scenes: dict[str, ScenarioNetScene] = {}
    n_bad = 0
    for p in tqdm(files, desc=f"nuscenes_scenarionet/{split} read", disable=bar_disabled(progress), leave=False):
        scene = None
        # a pickle that tries to run code stops the load: it is never a quiet skip
        with report.guard(strict, fatal=(UnsafePickleError,)):
            scene = read_scenarionet_scene(p)
        if scene is None:
            n_bad += 1
            continue
        if scene.scene_id in scenes:
            report.skip("duplicate_scene", f"{p}: scene {scene.scene_id} is also in {scenes[scene.scene_id].path}", p)
            n_bad += 1
            continue
        scenes[scene.scene_id] = scene
    if wanted is None:
        names = sorted(scenes)
    else:
        absent = sorted(set(wanted) - set(scenes))
        if val_scenes == "carved" and split == "val" and absent:
            raise DataError(f"the carved validation split (val_scenes='carved') is mini_train's "
                            f"{', '.join(CARVED_VAL_SCENES)}; {', '.join(absent)} is not under {folder}")
        names = [s for s in sorted(wanted) if s in scenes]
        for missing in absent:
            report.skip("missing_scene", f"{missing} ({_split_source(split, val_scenes)}) is not under {folder}",
                        missing)
    if limit is not None:
        names = names[: max(int(limit), 0)]
    report.num_inputs = len(names) + n_bad
    if not names:
        raise EmptySplitError(f"no usable scene of this split ({report.summary()})", split=split, folder=folder)

    samples: list[VehicleSample] = []
    for name in tqdm(names, desc=f"nuscenes_scenarionet/{split}", disable=bar_disabled(progress)):
        scene = scenes[name]
        with report.guard(strict):
            got, dropped = scene_samples(scene, with_map=with_map, extent=extent, lane_radius=lane_radius,
                                         points_per_segment=points_per_segment, ego_neighbour=ego_neighbour)
            if scene.skipped_lanes:
                report.skip("lane_under_2_points", f"{scene.path}: {scene.skipped_lanes} lane polyline(s) with fewer "
                            "than 2 points left out", scene.path, count=scene.skipped_lanes)
            samples.extend(got)
            report.dropped_neighbours += dropped
    return finish_split(samples, report, cache_path, settings, start)


def _check_map(spec) -> bool:
    if spec.map == "osm_navmap":
        raise DataError("map 'osm_navmap' is the Argoverse 1 OpenStreetMap road graph; nuscenes_scenarionet has its "
                        "own HD lanes: use map='hd' (the default) or map=None (map-free)")
    return spec.map == "hd"


def _load_split(spec, split: str, progress: bool):
    return load_nuscenes_scenarionet(split, spec.data_root, progress=progress, limit=spec.limit,
                                     with_map=_check_map(spec), val_scenes=spec.val_scenes)


def _horizon(spec) -> tuple[int, int]:
    return N_PAST + 1, N_FUTURE


def _card(spec) -> dict:
    card = {
        "data": "nuScenes v1.0-mini, 10 scenes (ScenarioNet pickles); a tiny set: never compare with trainval numbers",
        "rate_hz": 2,
        "keyframes": "steps k % 5 == 0 of the 10 Hz ScenarioNet tracks (0.5 s / sample_rate 0.1 s)",
        "window": "4 past + current keyframe (2 s) observed, 12 future keyframes (6 s)",
        "targets": "every non-ego VEHICLE track annotated at all 17 keyframes of the window, every keyframe "
                   "(the challenge's own token list is not in these files)",
        "neighbours": "VEHICLE, CYCLIST, PEDESTRIAN tracks at the current keyframe, ego included",
        "split_rule": "official nuscenes.utils.splits: mini_train (8 scenes) = train, mini_val (scene-0103, "
                      "scene-0916) = val = test (mini has no test scenes)",
        "map": "nuScenes map-expansion lane centre lines, 5-point chunks" if spec.map == "hd" else None,
        "full_mini_sample_counts": dict(MINI_SAMPLE_COUNTS),
    }
    if spec.val_scenes == "carved":  # the official split's card stays as it was
        card.update(split_rule=f"carved (a deviation from the official split): val = {', '.join(CARVED_VAL_SCENES)} "
                    "(whole mini_train scenes, held out: the one whose moving-target count is closest to the median), "
                    "train = the other mini_train scenes, test = mini_val (scene-0103, scene-0916)",
                    full_mini_sample_counts=dict(CARVED_SAMPLE_COUNTS))
    return card


#: The catalog entry (``DataSpec(dataset="nuscenes_scenarionet")``).
DATASET = DatasetEntry(
    name="nuscenes_scenarionet", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip", card=_card,
    description="nuScenes v1.0-mini, 10 scenes (ScenarioNet pickles, restricted unpickler): 2 Hz keyframes, "
                "2 s + 6 s, HD lane centre lines",
)
