"""Argoverse 1 motion-forecasting CSVs → :class:`~pns_plugin.data.vehicle.VehicleSample` (AGENT or all targets).

File format: ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME`` (``CITY_NAME`` is optional here, it is
not used). One sequence has 50 timestamps at about 10 Hz. The sequence's time axis is its sorted
unique ``TIMESTAMP`` values: step ``k`` is the ``k``-th of them, every track is aligned to it and
steps a track lacks are masked. Steps 0–19 are observed (2 s, "now" = step 19) and steps 20–49
are the future (3 s) of the ``AGENT`` track, which is the target. Every other track (``AV`` and
``OTHERS``) that has at least one observed step is a neighbour, ordered ``AV`` first, then by first
appearance in the file; then the extent rule of :mod:`~pns_plugin.data.vehicle` drops the ones
never inside ``x ∈ [-50, 50], y ∈ [-20, 80]`` m of the target frame. Agent types: ``AGENT`` and
``AV`` are ``vehicle``; ``OTHERS`` (no class in the files) is ``other``. The target heading comes
from its observed 10 Hz displacements (circular mean; there is no yaw in the files).

``rate_hz=2`` mirrors nuScenes' rate: every 5th step aligned on "now" — observed steps
``[-1, 4, 9, 14, 19]`` (5 points, ``t = -2.0 … 0 s``) and future steps ``[24, 29, …, 49]`` (6 points,
``t = 0.5 … 3.0 s``). Step −1 (``t = −2.0 s``) is before the recording (AV1 keeps 1.9 s of history),
so that first slot is always masked (``agent_mask`` False); the shapes then match nuScenes.

**Split** (the subset's files carry no official split): a file named ``<name>`` (e.g. ``"17.csv"``)
goes by ``int(sha256(name.encode()).hexdigest(), 16) % 10``: 0–6 → ``train``, 7 → ``val``, 8–9 →
``test`` (``"all"`` is every file). Within a split the files are ordered by their numeric stem
(non-numeric stems after the numeric ones, by name). On the 2,000-file subset this gives
:data:`SUBSET_SPLIT_SIZES`.

**Bad input.** :func:`read_argoverse1_csv` / :func:`load_argoverse1_file` raise
:class:`~pns_plugin.data.errors.DataFormatError` naming the file and line/column: missing column
(line 1), non-numeric cell, empty/NaN/infinite cell, a coordinate beyond
:data:`~pns_plugin.data.vehicle.MAX_ABS_COORDINATE`, wrong number of cells, a duplicated
(``TIMESTAMP``, ``TRACK_ID``) pair (both lines named), and a ``TIMESTAMP`` earlier than the row above it
(the files list every row of a timestamp before any later one: a file whose rows run backwards is
reordered or spliced, not a sequence, so it is refused naming that line and the line above it; a split
load counts it as ``"unordered_timestamps"``);
a carriage return inside a line; blank lines are skipped and never shift the line numbers;
:class:`UnusableSequenceError`
(a ``DataFormatError`` with a ``reason``) for no ``AGENT`` track (``"no_agent"``), several ``AGENT``
track ids (``"multiple_agents"``) and an ``AGENT`` track without every one of the 50 steps
(``"incomplete_agent"``). A sequence with no other track is valid (zero neighbours).
:func:`load_argoverse1` skips every file that raises a ``DataError`` and counts it, by reason, in its
:class:`~pns_plugin.data.vehicle.LoadReport` (``strict=True`` re-raises instead).

**Targets** (``DataSpec.targets``). ``"focal"`` (the default, the official protocol): the ``AGENT``
track, one sample per file. ``"all"``: every track observed at all 50 steps — ``AGENT``, ``AV`` and
``OTHERS`` alike — is a target in its own target-centric frame (its own origin, heading and extent
box; every other track of the file is its neighbour by the rule above, ``AV`` first, and the
``AGENT`` a neighbour like any other). The files give ``OTHERS`` no class; a track followed for the
whole 5 s is taken to be a vehicle (the target row is typed ``vehicle``). Order within a file: the
``AGENT`` first, then the other complete tracks in order of first appearance; a file with no
complete track is skipped (``"no_complete_track"``); ``AGENT`` labelling problems
(``"no_agent"``, ``"multiple_agents"``, ``"incomplete_agent"``) do not apply in this mode.
Sample ids: the file stem for the ``AGENT``, ``"<stem>_<TRACK_ID>"`` for the others.
**Evaluation stays on the AGENT**: ``targets`` applies to the ``train`` (and ``all``) split only;
``val`` and ``test`` use ``eval_targets``, ``"focal"`` unless :func:`load_argoverse1` is asked
otherwise (``eval_targets="all"``). On the 2,000-file subset, ``"all"`` gives
:data:`SUBSET_ALL_TARGET_COUNTS` (18,024 complete tracks in all; train 12,414 from 1,382 files).

**Road map** (``DataSpec.map = "osm_navmap"``): the OpenStreetMap road graph of the file's
``CITY_NAME`` (``<data_root>/argoverse1_navmap_osm/{MIA,PIT}.json``, :mod:`~pns_plugin.data.vehicle.osm_navmap`)
cut around each target into LAformer lane chunks (1 m spacing, ``P = 10`` points, all attributes 0).
These are **road centre lines, not lanes** (one line per road, both directions of a two-way road on
the same geometry). A file without a ``CITY_NAME`` is skipped (``"no_city"``). There is no HD map
for Argoverse 1 here: ``map="hd"`` is a :class:`~pns_plugin.data.errors.DataError` saying so, and the
dataset's default map is ``None`` (map-free).

**Cache.** The processed split is written to ``<cache_dir>/argoverse1_<key>.npz`` (atomic rename),
where ``cache_dir`` is the argument, else ``$PNS_CACHE_DIR``, else ``~/.cache/pns_plugin``, and ``key``
is the sha256 of the settings (rate, extent, targets, map) and of every input file's (name, sha256 of
its bytes), the road graphs included.

**Data root.** ``data_root`` (or ``$PNS_DATA_ROOT``) is the folder that holds
``argoverse1_forecasting_subset/data/*.csv``; a folder that directly holds the CSVs, or holds them in
``data/`` (e.g. an official ``forecasting_train_v1.1/train``), also works.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.checks import first_duplicate, first_lone_carriage_return
from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.roots import resolve_data_root
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.cache import (
    cached_split,
    file_digests,
    finish_split,
    resolve_cache_dir,
    settings_digest,
)
from pns_plugin.data.vehicle.frame import target_heading
from pns_plugin.data.vehicle.osm_navmap import RoadGraph, city_graph_path, extent_radius, load_road_graph, navmap_dir
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.resample import gather_steps, resample_indices
from pns_plugin.data.vehicle.sample import (
    DEFAULT_EXTENT,
    MAX_ABS_COORDINATE,
    Extent,
    UnusableSampleError,
    VehicleSample,
)

__all__ = [
    "DATASET_DIR",
    "SPLITS",
    "SUBSET_SPLIT_SIZES",
    "SUBSET_ALL_TARGET_COUNTS",
    "TARGETS",
    "UnusableSequenceError",
    "Av1Sequence",
    "split_of",
    "split_files",
    "argoverse1_dir",
    "read_argoverse1_csv",
    "sequence_to_sample",
    "complete_tracks",
    "sequence_samples",
    "load_argoverse1_file",
    "load_argoverse1",
    "effective_targets",
]

#: Folder of the subset inside the data root.
DATASET_DIR = "argoverse1_forecasting_subset"
SPLITS = ("train", "val", "test", "all")
#: Split sizes on the 2,000-file subset (``1.csv`` … ``2045.csv``), from the hash rule above.
SUBSET_SPLIT_SIZES = {"train": 1382, "val": 207, "test": 411}
#: Samples with ``targets="all"`` on the 2,000-file subset (every track with all 50 steps).
SUBSET_ALL_TARGET_COUNTS = {"train": 12414, "val": 1868, "test": 3742}
#: ``targets`` values: the AGENT only, or every complete track.
TARGETS = ("focal", "all")
#: Road-map chunks: points per chunk and spacing (m) of the OSM road centre lines.
ROAD_POINTS_PER_SEGMENT = 10
ROAD_SPACING = 1.0

OBS_STEPS = 20
PRED_STEPS = 30
NUM_STEPS = OBS_STEPS + PRED_STEPS
REQUIRED_COLUMNS = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y")
NUMERIC_COLUMNS = ("TIMESTAMP", "X", "Y")
#: A number as the CSV reader (pyarrow) takes it; Python's ``float`` also takes ``1_0`` and other digits.
_NUMBER = re.compile(r"^[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)$", re.IGNORECASE | re.ASCII)


#: A well-formed file whose sequence cannot give a sample; ``reason`` names why.
UnusableSequenceError = UnusableSampleError


@dataclass
class Av1Sequence:
    """One parsed AV1 sequence, tracks aligned on the sorted unique timestamps.

    Attributes:
        path: the CSV file.
        timestamps: ``[T]`` sorted unique timestamps (s).
        track_ids: ``[N]`` track ids, in order of first appearance.
        object_types: ``[N]`` ``"AGENT"`` / ``"AV"`` / ``"OTHERS"`` (the type of a track's first row).
        positions: ``[N, T, 2]`` float64 city-frame positions (0 where missing).
        mask: ``[N, T]`` bool, rows present.
        city: the first ``CITY_NAME`` value, or ``""``.
    """

    path: str
    timestamps: np.ndarray
    track_ids: np.ndarray
    object_types: np.ndarray
    positions: np.ndarray
    mask: np.ndarray
    city: str = ""

    def agent_index(self) -> int:
        idx = np.flatnonzero(self.object_types == "AGENT")
        if len(idx) == 0:
            raise UnusableSequenceError(self.path, "no AGENT track in this sequence", "no_agent")
        if len(idx) > 1:
            ids = ", ".join(self.track_ids[idx][:5])
            raise UnusableSequenceError(
                self.path,
                f"{len(idx)} tracks are labelled AGENT ({ids}); expected exactly one",
                "multiple_agents",
            )
        return int(idx[0])


# ---------------------------------------------------------------------------------------------
# Split
# ---------------------------------------------------------------------------------------------


def split_of(name: str) -> str:
    """Split of a file name (``"17.csv"``) by ``sha256(name) % 10``: 0–6 train, 7 val, 8–9 test."""
    bucket = int(hashlib.sha256(name.encode("utf-8")).hexdigest(), 16) % 10
    return "train" if bucket <= 6 else ("val" if bucket == 7 else "test")


def _sort_key(name: str):
    stem = name.rsplit(".", 1)[0]
    return (0, int(stem), name) if stem.isdigit() else (1, 0, name)


def split_files(names, split: str) -> list[str]:
    """The names of ``names`` that belong to ``split``, ordered by numeric stem."""
    if split not in SPLITS:
        raise InvalidChoiceError("split", split, SPLITS)
    names = sorted((os.path.basename(str(n)) for n in names), key=_sort_key)
    return names if split == "all" else [n for n in names if split_of(n) == split]


def argoverse1_dir(data_root: str | os.PathLike | None = None) -> Path:
    """Folder holding the AV1 CSVs (see "Data root" in the module docstring)."""
    root = resolve_data_root(data_root)
    for cand in (root / DATASET_DIR / "data", root / "data", root):
        if cand.is_dir() and any(cand.glob("*.csv")):
            return cand
    raise DataRootError(
        f"no Argoverse 1 CSVs under {root}: expected {root / DATASET_DIR / 'data'}/*.csv "
        "(or a folder that holds the *.csv files directly or in data/)"
    )


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------


def _locate_bad_cell(path: str, data: bytes, columns: list[str]) -> DataFormatError:
    """Slow scan used only after the fast reader failed: find the first bad line/cell."""
    text = data.decode("utf-8", errors="replace")
    reader = csv.reader(io.StringIO(text))
    next(reader, None)
    numeric = {c: columns.index(c) for c in NUMERIC_COLUMNS}
    for lineno, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != len(columns):
            return DataFormatError(
                path,
                f"expected {len(columns)} cells ({','.join(columns)}), found {len(row)}: {row!r}",
                line=lineno,
            )
        for name, col in numeric.items():
            cell = row[col].strip()
            if not _NUMBER.match(cell):  # every cell it matches is a float
                return DataFormatError(
                    path,
                    f"non-numeric value {cell!r} in column {name}",
                    line=lineno,
                    column=col + 1,
                    field=name,
                )
            value = float(cell)
            if not math.isfinite(value):
                return DataFormatError(
                    path,
                    f"non-finite value {cell!r} in column {name}",
                    line=lineno,
                    column=col + 1,
                    field=name,
                )
    return DataFormatError(path, "the CSV could not be parsed (no bad cell found by the slow scan)")


def _row_lines(data: bytes) -> np.ndarray:
    """``[R]`` 1-based line number of each data row: the lines after the header that are not blank
    (the reader skips empty lines, and a line holding only ``\\r``), so errors name the right line."""
    buf = np.frombuffer(data, np.uint8)
    if buf.size == 0:
        return np.zeros(0, np.int64)
    ends = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], ends + 1])
    length = np.concatenate([ends, [buf.size]]) - starts
    first = buf[np.minimum(starts, buf.size - 1)]
    blank = (length == 0) | ((length == 1) & (first == 13))
    lines = np.flatnonzero(~blank) + 1
    return lines[lines > 1].astype(np.int64)


def _parse_table(path: str, data: bytes):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    first = data.split(b"\n", 1)[0].decode("utf-8", errors="replace").strip().lstrip("\ufeff")
    columns = [c.strip() for c in first.split(",")] if first else []
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise DataFormatError(
            path,
            f"missing column(s) {', '.join(missing)}; header is {first!r}, expected "
            "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME",
            line=1,
        )
    types = {c: pa.float64() for c in NUMERIC_COLUMNS}
    types.update({c: pa.string() for c in columns if c not in NUMERIC_COLUMNS})
    try:
        table = pacsv.read_csv(
            pa.BufferReader(data),
            read_options=pacsv.ReadOptions(use_threads=False, column_names=columns, skip_rows=1),
            convert_options=pacsv.ConvertOptions(
                column_types=types,
                include_columns=list(REQUIRED_COLUMNS) + (["CITY_NAME"] if "CITY_NAME" in columns else []),
            ),
        )
    except pa.ArrowInvalid as exc:
        raise _locate_bad_cell(path, data, columns) from exc
    if table.num_rows == 0:
        raise UnusableSequenceError(path, "the file has a header but no rows", "no_agent")
    cols = {}
    for name in NUMERIC_COLUMNS:
        arr = table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)  # nulls -> NaN
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DataFormatError(
                path,
                f"empty, NaN or infinite value in column {name}",
                line=_line_of(data, row),
                column=columns.index(name) + 1,
                field=name,
            )
        if name in ("X", "Y") and (np.abs(arr) > MAX_ABS_COORDINATE).any():
            row = int(np.flatnonzero(np.abs(arr) > MAX_ABS_COORDINATE)[0])
            raise DataFormatError(
                path,
                f"value {arr[row]:g} in column {name} is beyond {MAX_ABS_COORDINATE:g} m; not a position",
                line=_line_of(data, row),
                column=columns.index(name) + 1,
                field=name,
            )
        cols[name] = arr
    return table, cols, columns


def _line_of(data: bytes, row: int) -> int:
    """1-based line of data row ``row`` (0-based, blank lines not counted) of the file's bytes."""
    lines = _row_lines(data)
    return int(lines[row]) if 0 <= row < len(lines) else row + 2


def read_argoverse1_csv(path: str | os.PathLike, data: bytes | None = None) -> Av1Sequence:
    """Parse one AV1 forecasting CSV (``data`` = its bytes if already read)."""
    import pyarrow.compute as pc

    path = os.fspath(path)
    if data is None:
        with open(path, "rb") as fh:
            data = fh.read()
    lone_cr = first_lone_carriage_return(data)
    if lone_cr is not None:
        raise DataFormatError(path, "a carriage return (\\r) inside the line; expected lines ending in \\n or \\r\\n",
                              line=lone_cr)
    table, cols, columns = _parse_table(path, data)
    tid = table.column("TRACK_ID").combine_chunks()
    if tid.null_count or bool(pc.any(pc.equal(pc.utf8_trim_whitespace(tid), "")).as_py()):
        row = int(
            np.flatnonzero(
                pc.fill_null(pc.equal(pc.utf8_trim_whitespace(tid), ""), True).to_numpy(zero_copy_only=False)
            )[0]
        )
        raise DataFormatError(path, "empty TRACK_ID", line=_line_of(data, row), field="TRACK_ID")
    enc = tid.dictionary_encode()
    track_idx = enc.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    track_ids = np.asarray(enc.dictionary.to_pylist(), dtype=object)
    otype = table.column("OBJECT_TYPE").to_numpy(zero_copy_only=False).astype(str)
    timestamps, time_idx = np.unique(cols["TIMESTAMP"], return_inverse=True)
    n, t = len(track_ids), len(timestamps)
    cell = track_idx * t + time_idx
    duplicate = first_duplicate(cell)
    if duplicate is not None:
        a, b = duplicate
        raise DataFormatError(
            path,
            f"duplicated (TIMESTAMP, TRACK_ID) pair ({float(timestamps[time_idx[b]])!r}, {track_ids[track_idx[b]]}), "
            f"also on line {_line_of(data, a)}; expected one row per track and timestamp",
            line=_line_of(data, b),
        )
    ts = cols["TIMESTAMP"]  # after the duplicates: an appended copy of a row is named as one
    back = np.flatnonzero(ts[1:] < ts[:-1])
    if back.size:
        row = int(back[0]) + 1
        raise DataFormatError(
            path,
            f"TIMESTAMP {float(ts[row])!r} is earlier than {float(ts[row - 1])!r} on line {_line_of(data, row - 1)}; "
            "expected the rows in non-decreasing TIMESTAMP order (every row of a timestamp before any later one, "
            "as Argoverse 1 writes its files)",
            line=_line_of(data, row),
            column=columns.index("TIMESTAMP") + 1,
            field="TIMESTAMP",
            reason="unordered_timestamps",
        )
    positions = np.zeros((n, t, 2), dtype=np.float64)
    mask = np.zeros((n, t), dtype=bool)
    positions[track_idx, time_idx, 0] = cols["X"]
    positions[track_idx, time_idx, 1] = cols["Y"]
    mask[track_idx, time_idx] = True
    first_row = np.zeros(n, dtype=np.int64)
    first_row[track_idx[::-1]] = np.arange(len(track_idx))[::-1]  # first occurrence of each track
    types = np.char.strip(otype[first_row].astype(str))
    # A track with any AGENT row is the AGENT track (robust to inconsistent labels).
    is_agent = np.zeros(n, dtype=bool)
    is_agent[track_idx[np.char.strip(otype) == "AGENT"]] = True
    types = np.where(is_agent, "AGENT", types)
    city = ""
    if "CITY_NAME" in table.column_names and table.num_rows:
        city = str(table.column("CITY_NAME")[0].as_py() or "")
    return Av1Sequence(path, timestamps, track_ids.astype(str), types, positions, mask, city)


def _window(rate_hz: int) -> tuple[np.ndarray, np.ndarray, float]:
    if rate_hz == 10:
        hist, fut = resample_indices(OBS_STEPS - 1, OBS_STEPS, PRED_STEPS, 1)
        return hist, fut, 0.1
    if rate_hz == 2:
        hist, fut = resample_indices(OBS_STEPS - 1, OBS_STEPS // 5 + 1, PRED_STEPS // 5, 5)
        return hist, fut, 0.5
    raise InvalidChoiceError("rate_hz", rate_hz, ("10", "2"))


def sequence_to_sample(
    seq: Av1Sequence,
    rate_hz: int = 10,
    extent: Extent | None = DEFAULT_EXTENT,
    *,
    target: int | None = None,
    road_graph: RoadGraph | None = None,
    road_radius: float | None = None,
) -> tuple[VehicleSample, int]:
    """Target-centric sample of a parsed sequence; returns ``(sample, n_dropped_neighbours)``.

    Args:
        seq: the parsed sequence.
        rate_hz: 10 (``agents [A, 20, 2]``, ``future [30, 2]``) or 2 (``[A, 5, 2]``, ``[6, 2]``).
        extent: neighbour extent / road clip box.
        target: row of the target track (default: the ``AGENT``); it needs all 50 steps.
        road_graph: the city's OSM road graph: adds ``lanes [M, 10, 2]`` (road centre lines, not lanes).
        road_radius: edges within this distance (m) of the target are cut (default: the farthest
            extent corner, :func:`~pns_plugin.data.vehicle.osm_navmap.extent_radius`).
    """
    hist_idx, fut_idx, dt = _window(rate_hz)
    a = seq.agent_index() if target is None else int(target)
    t = len(seq.timestamps)
    if t < NUM_STEPS or not seq.mask[a, :NUM_STEPS].all():
        have = int(seq.mask[a, :NUM_STEPS].sum()) if t else 0
        who = "AGENT" if seq.object_types[a] == "AGENT" else "target"
        raise UnusableSequenceError(
            seq.path,
            f"the {who} track {seq.track_ids[a]} has {have} of the {NUM_STEPS} steps of the 2 s history + "
            f"3 s future (the sequence has {t} timestamps); every step is required",
            "incomplete_agent" if who == "AGENT" else "incomplete_target",
        )
    others = [i for i in range(len(seq.track_ids)) if i != a]
    others.sort(key=lambda i: 0 if seq.object_types[i] == "AV" else 1)  # stable: AV first
    order = np.array([a, *others], dtype=np.int64)
    hist, hmask = gather_steps(seq.positions[order], seq.mask[order], hist_idx)
    observed = hmask.any(axis=1)
    observed[0] = True
    order, hist, hmask = order[observed], hist[observed], hmask[observed]
    codes = np.array(
        [
            AGENT_TYPES["vehicle"] if seq.object_types[i] in ("AGENT", "AV") else AGENT_TYPES["other"]
            for i in order
        ],
        dtype=np.int64,
    )
    codes[0] = AGENT_TYPES["vehicle"]  # a target is a vehicle (an OTHERS target: see "Targets")
    # Heading from the full 10 Hz observed track, so that both rates share one frame.
    heading = target_heading(seq.positions[a, :OBS_STEPS], seq.mask[a, :OBS_STEPS])
    fut, fmask = gather_steps(seq.positions[a], seq.mask[a], fut_idx)
    lines = attrs = None
    if road_graph is not None:
        radius = extent_radius(extent) if road_radius is None else float(road_radius)
        lines, attrs = road_graph.polylines_near(seq.positions[a, OBS_STEPS - 1], radius)
    stem = Path(seq.path).stem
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
        lane_spacing=ROAD_SPACING,
        points_per_segment=ROAD_POINTS_PER_SEGMENT,
        sample_id=stem if seq.object_types[a] == "AGENT" else f"{stem}_{seq.track_ids[a]}",
        dt=dt,
    )


def complete_tracks(seq: Av1Sequence) -> list[int]:
    """Rows of the tracks observed at all 50 steps: the ``AGENT`` first, then by first appearance."""
    if len(seq.timestamps) < NUM_STEPS:
        return []
    rows = np.flatnonzero(seq.mask[:, :NUM_STEPS].all(axis=1)).tolist()
    return sorted(rows, key=lambda i: seq.object_types[i] != "AGENT")  # stable


def sequence_samples(
    seq: Av1Sequence,
    rate_hz: int = 10,
    extent: Extent | None = DEFAULT_EXTENT,
    targets: str = "focal",
    *,
    road_graph: RoadGraph | None = None,
    road_radius: float | None = None,
) -> tuple[list[VehicleSample], int]:
    """The samples of one sequence: its ``AGENT`` (``targets="focal"``) or every complete track
    (``"all"``, see "Targets" in the module docstring); returns ``(samples, n_dropped_neighbours)``."""
    if targets not in TARGETS:
        raise InvalidChoiceError("targets", targets, TARGETS)
    kw = {"road_graph": road_graph, "road_radius": road_radius}
    if targets == "focal":
        sample, dropped = sequence_to_sample(seq, rate_hz, extent, **kw)
        return [sample], dropped
    rows = complete_tracks(seq)
    if not rows:
        raise UnusableSequenceError(seq.path, f"no track has all {NUM_STEPS} steps (targets='all' needs one)",
                                    "no_complete_track")
    samples, dropped = [], 0
    for row in rows:
        sample, n = sequence_to_sample(seq, rate_hz, extent, target=row, **kw)
        samples.append(sample)
        dropped += n
    return samples, dropped


def load_argoverse1_file(
    path: str | os.PathLike, rate_hz: int = 10, extent: Extent | None = DEFAULT_EXTENT
) -> VehicleSample:
    """Read one CSV and build its sample (raises ``DataError`` subclasses on bad input)."""
    return sequence_to_sample(read_argoverse1_csv(path), rate_hz=rate_hz, extent=extent)[0]


# ---------------------------------------------------------------------------------------------
# Split loader
# ---------------------------------------------------------------------------------------------


NO_HD_MAP = (
    "argoverse1 has no HD map here: the official Argoverse 1 vector maps (pruned_argoverse_*_vector_map.xml) are a "
    "separate download that is not shipped; use map='osm_navmap' (the OpenStreetMap road graph: road centre lines, "
    "not lanes) or map=None (map-free, the default for argoverse1)"
)


def effective_targets(split: str, targets: str = "focal", eval_targets: str = "focal") -> str:
    """``targets`` for the ``train`` and ``all`` splits, ``eval_targets`` for ``val`` and ``test``."""
    for kind, value in (("targets", targets), ("eval_targets", eval_targets)):
        if value not in TARGETS:
            raise InvalidChoiceError(kind, value, TARGETS)
    return targets if split in ("train", "all") else eval_targets


def load_argoverse1(
    split: str,
    data_root: str | os.PathLike | None = None,
    rate_hz: int = 10,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    limit: int | None = None,
    *,
    use_cache: bool = True,
    strict: bool = False,
    extent: Extent | None = DEFAULT_EXTENT,
    targets: str = "focal",
    eval_targets: str = "focal",
    map_source: str | None = None,
    navmap_root: str | os.PathLike | None = None,
) -> tuple[list[VehicleSample], LoadReport]:
    """Load one split of the AV1 forecasting CSVs as target-centric samples.

    Args:
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"`` (hash rule of the module docstring).
        data_root: data root (else ``$PNS_DATA_ROOT``), see the module docstring.
        rate_hz: 10 (20 observed + 30 future points) or 2 (5 + 6, nuScenes-like).
        cache_dir: where the processed split is cached (else ``$PNS_CACHE_DIR`` / ``~/.cache/pns_plugin``).
        progress: show a tqdm progress bar.
        limit: only the first ``limit`` files of the split (in numeric order).
        use_cache: read/write the cache (``False``: always parse).
        strict: raise on the first unusable file instead of skipping and counting it.
        extent: neighbour extent box (``None``: keep every observed neighbour).
        targets: ``"focal"`` (the AGENT) or ``"all"`` (every complete track) for ``train`` / ``all``.
        eval_targets: the same choice for ``val`` / ``test`` (default ``"focal"``: the official protocol).
        map_source: ``None`` (map-free) or ``"osm_navmap"`` (road centre lines, ``lanes [M, 10, 2]``);
            ``"hd"`` raises (no HD map here).
        navmap_root: data root (or folder) of ``argoverse1_navmap_osm/`` (default: ``data_root``).

    Returns:
        ``(samples, report)``; ``report.skipped`` counts the skipped files by reason.
    """
    from tqdm.auto import tqdm

    start = time.perf_counter()
    _window(rate_hz)  # validate
    chosen = effective_targets(split, targets, eval_targets)
    if map_source == "hd":
        raise DataError(NO_HD_MAP)
    if map_source not in (None, "osm_navmap"):
        raise InvalidChoiceError("map", map_source, ("osm_navmap", "None"))
    folder = argoverse1_dir(data_root)
    names = split_files([p.name for p in folder.glob("*.csv")], split)
    if limit is not None:
        names = names[: max(int(limit), 0)]
    if not names:
        raise EmptySplitError("no CSV file in this split", split=split, folder=folder)
    map_folder = navmap_dir(navmap_root if navmap_root is not None else data_root) if map_source else None
    report = LoadReport(dataset="argoverse1", split=split, num_inputs=len(names))

    settings = {"dataset": "argoverse1", "split": split, "rate_hz": rate_hz, "extent": repr(extent),
                "targets": chosen, "map": map_source}
    if map_source:
        settings.update(road_points=ROAD_POINTS_PER_SEGMENT, road_spacing=ROAD_SPACING)
    cache_path = None
    if use_cache:
        inputs = [(name, folder / name) for name in names]
        if map_folder is not None:
            inputs += [(f"navmap/{graph.name}", graph) for graph in sorted(map_folder.glob("*.json"))]
        digests = file_digests(inputs, f"argoverse1/{split} hash" if progress else None)
        key = settings_digest(settings, digests)
        tag = f"{split}_{rate_hz}hz" + ("" if chosen == "focal" else f"_{chosen}") + (f"_{map_source}" if map_source
                                                                                     else "")
        cache_path = resolve_cache_dir(cache_dir) / f"argoverse1_{tag}_{key[:24]}.npz"
        cached = cached_split(cache_path, start)
        if cached is not None:
            return cached

    samples: list[VehicleSample] = []
    for name in tqdm(names, desc=f"argoverse1/{split}" + (f" targets={chosen}" if chosen != "focal" else ""),
                     disable=not progress):
        path = folder / name
        with report.guard(strict, fatal=(DataRootError,)):  # a missing road graph is a setup problem
            seq = read_argoverse1_csv(path)
            graph = None
            if map_folder is not None:
                if not seq.city:
                    raise UnusableSequenceError(path, "no CITY_NAME; the road map needs the city (MIA or PIT)",
                                                "no_city")
                graph = load_road_graph(city_graph_path(map_folder, seq.city))
            got, dropped = sequence_samples(seq, rate_hz, extent, chosen, road_graph=graph)
            samples.extend(got)
            report.dropped_neighbours += dropped
    return finish_split(samples, report, cache_path, settings, start)


def _load_split(spec, split: str, progress: bool):
    if spec.map == "hd":
        raise DataError(NO_HD_MAP)
    return load_argoverse1(split, spec.data_root, rate_hz=spec.rate_hz, progress=progress, limit=spec.limit,
                           targets=spec.targets, map_source=spec.map)


def _horizon(spec) -> tuple[int, int]:
    return (5, 6) if spec.rate_hz == 2 else (20, 30)


def _card(spec) -> dict:
    card = {"rate_hz": spec.rate_hz, "split_rule": "sha256(file name) mod 10: 0-6 train, 7 val, 8-9 test",
            "targets": {"train": spec.targets, "val": "focal", "test": "focal"},
            "target_rule": "focal: the AGENT track; all: every track observed at all 50 steps, each in its own frame "
                           "(evaluation on the AGENT)",
            "map": spec.map}
    if spec.map == "osm_navmap":
        card["map"] = ("osm_navmap: OpenStreetMap road centre lines (not lanes, not an HD map), 10-point chunks at "
                       "1 m; CC BY-NC 4.0, OSM data ODbL")
    return card


#: The catalog entry (``DataSpec(dataset="argoverse1")``).
DATASET = DatasetEntry(
    name="argoverse1", kind="vehicle", load=_load_split, horizon=_horizon, augmentation="flip", card=_card,
    default_map=None,
    description="Argoverse 1 motion forecasting CSVs (the AGENT or every complete track; 10 Hz or 2 Hz; optional "
                "OSM road centre lines, not lanes)",
)
