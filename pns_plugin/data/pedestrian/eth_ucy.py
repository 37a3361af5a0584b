"""ETH/UCY pedestrian data: readers, leave-one-scene-out splits, dataset, batching and augmentation.

Two protocols, both over the data root (``data_root`` argument or ``$PNS_DATA_ROOT``):

``"gatraj"`` (default)
    The 8 SR-LSTM ``true_pos_.csv`` files under ``eth_ucy_srlstm/`` split leave-one-scene-out as in
    the official GATraj code (:data:`GATRAJ_SPLITS`): the test set is the held-out scene (``univ`` =
    students001 + students003) and the train set is **every other file, whole**; there is no
    validation split. Frame step 6 for ETH (``eth/univ``), 10 elsewhere; both are 0.4 s.
    ``val_fraction=f`` (ours, for selecting checkpoints without the test scene) carves one: the
    last ``f`` of every training file's frames becomes ``val`` and train keeps the frames before
    that cut, so no window of either split reaches across it (:func:`cut_frame`).

``"sgan"``
    The Social-GAN split ``eth_ucy_sgan/<subset>/{train,val,test}/*.txt`` (train/val hold the
    ``_train``/``_val`` parts of the other scenes). Frame step inferred per file and verified to
    be 10. Caveat: that split's ``biwi_eth`` files put ETH on a 10-frame grid, so one ETH step spans
    about 0.67 s there (see :data:`pns_plugin.data.protocol.NOTE_SGAN_ETH_STEP`).

Windows follow the GATraj rule for both protocols (:mod:`pns_plugin.data.windows`): 8 observed + 12
predicted samples, every annotated frame a candidate start, only complete tracks, single-agent
windows kept unless ``min_agents=2`` (Social-GAN's own loader uses the equivalent of
``min_agents=2``; on these files its consecutive-unique-frame indexing selects the same tracks,
because every per-pedestrian step is exactly the file's skip). GATraj's quirk of dropping one
random window is not reproduced.

Coordinates: both readers return ``(frame, ped, x, y)`` with Social-GAN's ``x, y``. In the SR-LSTM
csv, ``x`` is row 2 and ``y`` is row 3 (checked against the Social-GAN files). GATraj's code calls
row 2 "y" and row 3 "x" and uses row 3 as feature channel 0: swap the two channels only to run the
released GATraj weights (hotel 0.107/0.166 becomes 0.111/0.172 without the swap).
"""

from __future__ import annotations

import io
import math
import os
import pathlib
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import NamedTuple

import numpy as np
import torch
from torch.utils.data import Dataset

from pns_plugin.core.errors import InputError
from pns_plugin.data.cache import cache_key, cached_windowset, default_cache_dir, file_sha256
from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.checks import first_duplicate, first_lone_carriage_return
from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.roots import dataset_dir, resolve_data_root
from pns_plugin.data.types import SceneBatch
from pns_plugin.data.windows import WindowSet, concat_windowsets, extract_windows, infer_skip

__all__ = [
    "FIELDS",
    "PROTOCOLS",
    "SUBSETS",
    "SGAN_SPLITS",
    "GATRAJ_SPLIT_NAMES",
    "SRLSTM_DIR",
    "SGAN_DIR",
    "SGAN_SKIP",
    "SourceFile",
    "SRLSTM_FILES",
    "GATRAJ_SPLITS",
    "read_sgan_txt",
    "read_srlstm_csv",
    "read_trajectory_file",
    "split_files",
    "cut_frame",
    "windows_from_files",
    "load_eth_ucy",
    "SceneItem",
    "SceneDataset",
    "collate_scenes",
    "rotate_scenes",
    "RandomRotation",
]

#: Column names of a trajectory table.
FIELDS = ("frame", "ped", "x", "y")
PROTOCOLS = ("gatraj", "sgan")
SUBSETS = ("eth", "hotel", "zara1", "zara2", "univ")
SGAN_SPLITS = ("train", "val", "test")
GATRAJ_SPLIT_NAMES = ("train", "test")
SRLSTM_DIR = "eth_ucy_srlstm"
SGAN_DIR = "eth_ucy_sgan"
#: Frame-id step of every Social-GAN file (verified per file on load).
SGAN_SKIP = 10
#: Bumped when the window rule itself changes (part of the cache key).
WINDOW_RULE = "gatraj-complete-tracks-v1"
#: Largest accepted ``|x|`` / ``|y|`` (metres). Windows store float32 positions, whose resolution at
#: 1e5 m is 8 mm; at 1e7 m it is 1 m, which would silently quantise every step of a pedestrian, so
#: larger coordinates are rejected (shift such data to a local origin first).
MAX_ABS_COORDINATE = 1e5
#: Largest accepted ``|frame|`` / ``|ped|`` id (the shipped files stay below 20,000). The readers parse ids
#: as float64: up to 1e9 its spacing is below 1.2e-7, so a fractional id is still seen as one, and ids
#: convert to int64 exactly (beyond 2**53 a float64 cannot even tell 9007199254740993 from ...992).
MAX_ABS_ID = 10**9


@dataclass(frozen=True)
class SourceFile:
    """One trajectory file of a split: path, short name and frame-id step."""

    path: pathlib.Path
    name: str
    skip: int


#: The 8 SR-LSTM files in GATraj's ``data_dirs`` order: (short name, path under eth_ucy_srlstm/, skip).
SRLSTM_FILES: tuple[tuple[str, str, int], ...] = (
    ("eth", "eth/univ/true_pos_.csv", 6),
    ("hotel", "eth/hotel/true_pos_.csv", 10),
    ("zara01", "ucy/zara/zara01/true_pos_.csv", 10),
    ("zara02", "ucy/zara/zara02/true_pos_.csv", 10),
    ("students001", "ucy/univ/students001/true_pos_.csv", 10),
    ("students003", "ucy/univ/students003/true_pos_.csv", 10),
    ("uni_examples", "ucy/univ/uni_examples/true_pos_.csv", 10),
    ("zara03", "ucy/zara/zara03/true_pos_.csv", 10),
)

_GATRAJ_TEST = {
    "eth": ("eth",),
    "hotel": ("hotel",),
    "zara1": ("zara01",),
    "zara2": ("zara02",),
    "univ": ("students001", "students003"),
}
#: GATraj leave-one-out: subset -> {"test": held-out files, "train": all other files (whole)}.
GATRAJ_SPLITS: dict[str, dict[str, tuple[str, ...]]] = {
    subset: {
        "train": tuple(name for name, _, _ in SRLSTM_FILES if name not in test),
        "test": test,
    }
    for subset, test in _GATRAJ_TEST.items()
}


# ============================================================================ readers
_WHITESPACE = np.frombuffer(b" \t\r\n\v\f", np.uint8)
_NUMBER = re.compile(rb"^[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)$", re.IGNORECASE)


def _read_bytes(path: pathlib.Path) -> bytes:
    if not path.is_file():
        raise DataRootError(f"trajectory file {path} not found")
    data = path.read_bytes()
    lone_cr = first_lone_carriage_return(data)
    if lone_cr is not None:
        raise DataFormatError(path, "found a carriage return (\\r) inside the line; expected lines ending in \\n or "
                              "\\r\\n", line=lone_cr)
    return data


def _data_line_numbers(data: bytes, *, whitespace_is_blank: bool) -> np.ndarray:
    """1-based numbers of the lines that hold data, vectorised over the bytes."""
    buf = np.frombuffer(data, np.uint8)
    if buf.size == 0:
        return np.zeros(0, np.int64)
    is_nl = buf == 10
    line_of = np.cumsum(is_nl) - is_nl
    blank_bytes = _WHITESPACE if whitespace_is_blank else np.array([10, 13], np.uint8)
    content = ~np.isin(buf, blank_bytes)
    has = np.zeros(int(line_of[-1]) + 1, bool)
    has[line_of[content]] = True
    return np.flatnonzero(has).astype(np.int64) + 1


def _show(raw: bytes, limit: int = 60) -> str:
    text = raw.decode("utf-8", errors="replace").rstrip("\r")
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _fmt(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else str(value)


def _check_values(path: pathlib.Path, table: np.ndarray, locate, locate_obs, describe_obs) -> None:
    """Vectorised checks of a parsed ``[K, 4]`` table; raises :class:`DataFormatError`.

    ``locate(r, c)`` gives the location kwargs of observation ``r``, field ``c``; ``locate_obs(r)``
    those of the whole observation ``r``; ``describe_obs(r)`` names it in words.
    """
    bad = ~np.isfinite(table)
    if bad.any():
        r, c = (int(v) for v in np.argwhere(bad)[0])
        raise DataFormatError(path, f"found {_fmt(table[r, c])}; expected a finite number", **locate(r, c))
    huge = np.abs(table[:, 2:4]) > MAX_ABS_COORDINATE
    if huge.any():
        r, c = (int(v) for v in np.argwhere(huge)[0])
        raise DataFormatError(
            path,
            f"found {_fmt(table[r, c + 2])} m; expected |{FIELDS[c + 2]}| <= {MAX_ABS_COORDINATE:g} m (positions are "
            "stored as float32, which cannot resolve pedestrian steps that far from the origin: shift the "
            "coordinates to a local origin)",
            **locate(r, c + 2),
        )
    for c in (0, 1):
        col = table[:, c]
        nonint = np.flatnonzero((col != np.round(col)) | (np.abs(col) > MAX_ABS_ID))
        if nonint.size:
            r = int(nonint[0])
            raise DataFormatError(
                path, f"found {_fmt(col[r])}; expected an integer {FIELDS[c]} id within +-{MAX_ABS_ID:.0e}",
                **locate(r, c),
            )
    frames = table[:, 0].astype(np.int64)
    peds = table[:, 1].astype(np.int64)
    duplicate = first_duplicate(frames, peds)
    if duplicate is not None:
        a, b = duplicate
        raise DataFormatError(
            path,
            f"duplicated (frame, ped) pair ({frames[b]}, {peds[b]}), also at {describe_obs(a)}; "
            "expected each pedestrian at most once per frame",
            **locate_obs(b),
        )


def _diagnose_txt(path: pathlib.Path, data: bytes, exc: Exception | None) -> None:
    """Slow path, only after the vectorised parse failed: find and report the first bad line."""
    for i, raw in enumerate(data.split(b"\n"), start=1):
        cells = raw.split()
        if not cells:
            continue
        if len(cells) != 4:
            raise DataFormatError(
                path,
                f"found {len(cells)} columns ({_show(raw)}); expected 4 whitespace-separated columns "
                "'frame ped x y'",
                line=i,
            )
        for j, cell in enumerate(cells):
            if not _NUMBER.match(cell):
                raise DataFormatError(
                    path,
                    f"found {_show(cell)}, which is not a number; expected a decimal number",
                    line=i,
                    column=j + 1,
                    field=FIELDS[j],
                )
    raise DataFormatError(path, f"could not be parsed as 'frame ped x y' rows ({exc})")


def read_sgan_txt(path: str | os.PathLike, *, split: str | None = None) -> np.ndarray:
    """Read a Social-GAN ``frame ped x y`` txt file (whitespace or tab separated).

    Returns:
        float64 ``[K, 4]`` ``(frame, ped, x, y)``, rows in file order.

    Raises:
        EmptySplitError: the file holds no data row.
        DataFormatError: a carriage return inside a line, wrong column count (first bad line), non-numeric
            cell, NaN/inf,
            ``|x|`` or ``|y|`` above :data:`MAX_ABS_COORDINATE`, non-integer frame or ped id (or one beyond
            :data:`MAX_ABS_ID`), duplicated (frame, ped) pair (both line numbers). Rows may come in any
            frame order: window extraction sorts them, so the windows do not depend on the row order.
    """
    path = pathlib.Path(path)
    data = _read_bytes(path)
    if not data.strip():
        raise EmptySplitError(
            "file is empty; expected whitespace-separated rows 'frame ped x y'",
            split=split,
            folder=path.parent,
            path=path,
        )
    try:
        table = np.loadtxt(io.BytesIO(data), dtype=np.float64, ndmin=2, comments=None)
    except ValueError as exc:
        _diagnose_txt(path, data, exc)
        raise  # pragma: no cover - _diagnose_txt always raises
    if table.shape[1] != 4:
        _diagnose_txt(path, data, None)
    lines: list[np.ndarray] = []

    def line_of(r: int) -> int:
        if not lines:
            lines.append(_data_line_numbers(data, whitespace_is_blank=True))
        return int(lines[0][r])

    _check_values(
        path,
        table,
        locate=lambda r, c: {"line": line_of(r), "column": c + 1, "field": FIELDS[c]},
        locate_obs=lambda r: {"line": line_of(r)},
        describe_obs=lambda r: f"line {line_of(r)}",
    )
    return table


def _diagnose_csv(path: pathlib.Path, data: bytes, exc: Exception | None) -> None:
    """Slow path, only after the vectorised parse failed: find and report the first bad cell."""
    n0 = first_line = None
    row = 0
    for i, raw in enumerate(data.split(b"\n"), start=1):
        raw = raw.rstrip(b"\r")
        if not raw:
            continue
        if not raw.strip():
            raise DataFormatError(
                path, "line holds only whitespace; expected comma-separated numbers", line=i
            )
        cells = raw.split(b",")
        field = FIELDS[row] if row < len(FIELDS) else None
        if n0 is None:
            n0, first_line = len(cells), i
        elif len(cells) != n0:
            raise DataFormatError(
                path,
                f"found {len(cells)} comma-separated values; expected {n0}, as on line {first_line} "
                "(one column per observation)",
                line=i,
                field=field,
            )
        for j, cell in enumerate(cells):
            if not _NUMBER.match(cell.strip()):
                what = "an empty cell" if not cell.strip() else f"{_show(cell)}, which is not a number"
                raise DataFormatError(
                    path, f"found {what}; expected a decimal number", line=i, column=j + 1, field=field
                )
        row += 1
    raise DataFormatError(path, f"could not be parsed as a 4-row comma-separated table ({exc})")


def read_srlstm_csv(path: str | os.PathLike, *, split: str | None = None) -> np.ndarray:
    """Read an SR-LSTM ``true_pos_.csv`` (4 rows x K columns: frame, ped, row 2, row 3).

    The result uses Social-GAN's coordinates: ``x = row 2``, ``y = row 3`` (GATraj's code names
    them the other way round; see the module docstring).

    Returns:
        float64 ``[K, 4]`` ``(frame, ped, x, y)``, one row per csv column.

    Raises:
        EmptySplitError: the file holds no data.
        DataFormatError: a carriage return inside a line, not exactly 4 rows, rows of different length,
            non-numeric cell, NaN/inf,
            ``|x|`` or ``|y|`` above :data:`MAX_ABS_COORDINATE`, non-integer frame/ped id (or one beyond
            :data:`MAX_ABS_ID`), duplicated (frame, ped) pair. Cells are located by line (= row) and
            column, both 1-based. Columns may come in any frame order (as the txt rows).
    """
    path = pathlib.Path(path)
    data = _read_bytes(path)
    if not data.strip():
        raise EmptySplitError(
            "file is empty; expected 4 comma-separated rows (frame, ped, x, y)",
            split=split,
            folder=path.parent,
            path=path,
        )
    try:
        raw = np.loadtxt(io.BytesIO(data), dtype=np.float64, delimiter=",", ndmin=2, comments=None)
    except ValueError as exc:
        _diagnose_csv(path, data, exc)
        raise  # pragma: no cover - _diagnose_csv always raises
    if raw.shape[0] != 4:
        raise DataFormatError(
            path,
            f"found {raw.shape[0]} rows of {raw.shape[1]} values; expected 4 rows (frame, ped, x, y) "
            "with one column per observation",
        )
    lines = _data_line_numbers(data, whitespace_is_blank=False)
    table = np.ascontiguousarray(raw.T)
    _check_values(
        path,
        table,
        locate=lambda r, c: {"line": int(lines[c]), "column": r + 1, "field": FIELDS[c]},
        locate_obs=lambda r: {"column": r + 1},
        describe_obs=lambda r: f"column {r + 1}",
    )
    return table


def read_trajectory_file(path: str | os.PathLike, *, split: str | None = None) -> np.ndarray:
    """:func:`read_srlstm_csv` for ``.csv`` files, :func:`read_sgan_txt` otherwise."""
    if os.fspath(path).lower().endswith(".csv"):
        return read_srlstm_csv(path, split=split)
    return read_sgan_txt(path, split=split)


# ============================================================================ splits
def _check_choice(kind: str, value: object, valid: Sequence[str], hint: str = "") -> None:
    if value not in valid:
        raise InvalidChoiceError(kind, value, valid, hint)


def split_files(
    subset: str,
    split: str,
    protocol: str = "gatraj",
    data_root: str | os.PathLike | None = None,
    carve_val: bool = False,
) -> list[SourceFile]:
    """The files of one split, in load order, with their expected frame step.

    ``carve_val`` (GATraj protocol): ``"val"`` is a valid split and names the training files (their
    last frames: :func:`cut_frame`).

    Raises:
        InvalidChoiceError: unknown protocol, subset or split (the message lists the valid ones).
        DataRootError: the data root or the dataset folder is missing.
        EmptySplitError: the Social-GAN split folder holds no ``*.txt``.
    """
    _check_choice("protocol", protocol, PROTOCOLS)
    _check_choice("subset", subset, SUBSETS)
    if protocol == "gatraj":
        _check_choice(
            "split",
            split,
            (*GATRAJ_SPLIT_NAMES, "val") if carve_val else GATRAJ_SPLIT_NAMES,
            "the GATraj protocol has no validation split: train uses every other file whole "
            "(val_fraction / pns train --val-fraction carves one from the training files)",
        )
        root = dataset_dir(resolve_data_root(data_root), SRLSTM_DIR, "the SR-LSTM true_pos_.csv files")
        by_name = {name: (rel, skip) for name, rel, skip in SRLSTM_FILES}
        out = []
        for name in GATRAJ_SPLITS[subset]["train" if split == "val" else split]:
            rel, skip = by_name[name]
            path = root / rel
            if not path.is_file():
                raise DataRootError(f"SR-LSTM file {path} not found (expected {SRLSTM_DIR}/{rel})")
            out.append(SourceFile(path, name, skip))
        return out
    _check_choice("split", split, SGAN_SPLITS)
    root = dataset_dir(resolve_data_root(data_root), SGAN_DIR, "<subset>/{train,val,test}/*.txt")
    folder = root / subset / split
    if not folder.is_dir():
        raise DataRootError(
            f"Social-GAN split folder {folder} not found (expected {SGAN_DIR}/{subset}/{split}/)"
        )
    paths = sorted(p for p in folder.iterdir() if p.suffix == ".txt" and p.is_file())
    if not paths:
        raise EmptySplitError("no *.txt trajectory file found", split=split, folder=folder)
    return [SourceFile(p, p.stem, SGAN_SKIP) for p in paths]


def _progress(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm.auto import tqdm  # lazy: no import-time side effects

    return tqdm(items, desc=desc, unit="file", delay=0.5, leave=False)


def _verify_skip(path: pathlib.Path, table: np.ndarray, expected: int) -> int:
    inferred = infer_skip(table)
    if inferred is not None and inferred != expected:
        raise DataFormatError(
            path,
            f"found a most common per-pedestrian frame step of {inferred}; expected {expected} "
            "(0.4 s between samples)",
            field="frame",
        )
    return expected


def cut_frame(table: np.ndarray, val_fraction: float) -> float:
    """The first frame id of a file's validation part: the last ``val_fraction`` of its distinct frames.

    Train keeps the rows with ``frame < cut``, val the rows with ``frame >= cut``; a window spans
    consecutive samples of one file, so none of either split reaches across the cut.

    Args:
        table: ``[K, 4]`` ``(frame, ped, x, y)`` rows of one file.
        val_fraction: in ``(0, 1)``.
    """
    frames = np.unique(table[:, 0])
    index = min(max(int(math.floor(len(frames) * (1.0 - float(val_fraction)))), 1), len(frames) - 1)
    return float(frames[index])


def _portion(table: np.ndarray, part: tuple[str, float] | None) -> np.ndarray:
    if part is None:
        return table
    which, fraction = part
    cut = cut_frame(table, fraction)
    return table[table[:, 0] < cut] if which == "head" else table[table[:, 0] >= cut]


def windows_from_files(
    files: Sequence[SourceFile],
    *,
    obs_len: int = 8,
    pred_len: int = 12,
    min_agents: int = 1,
    drop_zero_last_obs: bool = False,
    split: str | None = None,
    hashes: Sequence[str] | None = None,
    progress: bool = True,
    part: tuple[str, float] | None = None,
) -> WindowSet:
    """Read every file, verify its frame step, cut its windows and concatenate them (no cache).

    ``part``: ``("head", f)`` keeps each file's frames before :func:`cut_frame` ``(table, f)``,
    ``("tail", f)`` those from it on (the carved train / val of the GATraj protocol); ``None``: whole files.
    """
    if hashes is None:
        hashes = [file_sha256(f.path) for f in files]
    parts = []
    for f, sha in zip(_progress(files, progress, f"ETH/UCY {split or ''}".strip()), hashes):
        table = read_trajectory_file(f.path, split=split)
        skip = _verify_skip(f.path, table, f.skip)
        table = _portion(table, part)
        parts.append(
            extract_windows(
                table,
                skip,
                obs_len=obs_len,
                pred_len=pred_len,
                min_agents=min_agents,
                drop_zero_last_obs=drop_zero_last_obs,
                file=f.path,
                file_name=f.name,
                sha256=sha,
            )
        )
    if not parts:
        raise EmptySplitError("no trajectory file given", split=split)
    return concat_windowsets(parts)


def load_eth_ucy(
    subset: str,
    split: str,
    protocol: str = "gatraj",
    data_root: str | os.PathLike | None = None,
    obs_len: int = 8,
    pred_len: int = 12,
    min_agents: int = 1,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    *,
    use_cache: bool = True,
    drop_zero_last_obs: bool = False,
    val_fraction: float | None = None,
) -> WindowSet:
    """Load one ETH/UCY split as a :class:`WindowSet`.

    Args:
        subset: held-out scene, one of :data:`SUBSETS`.
        split: ``"train"`` or ``"test"`` (GATraj); ``"train"``, ``"val"`` or ``"test"`` (Social-GAN).
        protocol: ``"gatraj"`` (SR-LSTM files, :data:`GATRAJ_SPLITS`) or ``"sgan"``.
        data_root: folder holding ``eth_ucy_srlstm/`` and ``eth_ucy_sgan/``; default ``$PNS_DATA_ROOT``.
        obs_len, pred_len: window length (8 + 12).
        min_agents: 1 keeps single-agent windows (GATraj), 2 drops them (Social-GAN).
        cache_dir: cache folder; default ``$PNS_CACHE_DIR`` or ``~/.cache/pns_plugin``.
        progress: show a tqdm bar over the files when loading takes more than half a second.
        use_cache: ``False`` neither reads nor writes the cache.
        drop_zero_last_obs: GATraj's ``x(t=7) != 0`` test (changes no count on these files).
        val_fraction: GATraj protocol only: carve a validation split from the training files, the
            last ``val_fraction`` of each file's frames (``split="val"``), train keeping the frames
            before the cut; the test split is unchanged. ``None`` (default): the published protocol
            (train = every other file whole, no val).

    Raises:
        InvalidChoiceError, DataRootError, EmptySplitError, DataFormatError (all :class:`DataError`).
    """
    if val_fraction is not None:
        if protocol != "gatraj":
            raise InvalidChoiceError("protocol", protocol, ("gatraj",),
                                     "val_fraction carves a validation split for the GATraj protocol only "
                                     "(the Social-GAN split has its own val)")
        if not 0.0 < float(val_fraction) < 1.0:
            raise DataError(f"val_fraction must lie in (0, 1), got {val_fraction}")
    carve = val_fraction is not None
    files = split_files(subset, split, protocol, data_root, carve_val=carve)
    part = None
    if carve and split in ("train", "val"):
        part = ("head" if split == "train" else "tail", float(val_fraction))
    hashes = [file_sha256(f.path) for f in files]

    def build() -> WindowSet:
        ws = windows_from_files(
            files,
            obs_len=obs_len,
            pred_len=pred_len,
            min_agents=min_agents,
            drop_zero_last_obs=drop_zero_last_obs,
            split=split,
            hashes=hashes,
            progress=progress,
            part=part,
        )
        if ws.num_windows == 0:
            folder = os.path.commonpath([str(f.path.parent) for f in files])
            raise EmptySplitError(
                f"no window of {obs_len + pred_len} consecutive samples (with at least {min_agents} "
                f"agent(s)) in {len(files)} file(s)",
                split=split,
                folder=folder,
            )
        return ws

    if use_cache:
        settings = {
            "protocol": protocol,
            "subset": subset,
            "split": split,
            "obs_len": int(obs_len),
            "pred_len": int(pred_len),
            "min_agents": int(max(min_agents, 1)),
            "drop_zero_last_obs": bool(drop_zero_last_obs),
            "skips": [f.skip for f in files],
            "names": [f.name for f in files],
            "window_rule": WINDOW_RULE,
        }
        if part is not None:
            settings["part"] = list(part)
        key = cache_key(hashes, settings)
        directory = default_cache_dir() if cache_dir is None else pathlib.Path(cache_dir)
        ws, _ = cached_windowset(directory, key, build, prefix=f"eth_ucy-{protocol}-{subset}-{split}")
        ws.files = [os.fspath(f.path) for f in files]  # the cache may come from another data root
    else:
        ws = build()
    return ws


# ============================================================================ dataset / batching
class SceneItem(NamedTuple):
    """One scene: ``positions`` float32 ``[n_i, T, 2]``, its window ``index`` and ``scene_id``."""

    positions: np.ndarray
    index: int
    scene_id: str


class SceneDataset(Dataset):
    """Map-style dataset over the windows of a :class:`WindowSet` (one item = one scene)."""

    def __init__(self, windows: WindowSet, name: str = "") -> None:
        self.windows = windows
        self.name = name

    @property
    def obs_len(self) -> int:
        return self.windows.obs_len

    def __len__(self) -> int:
        return self.windows.num_windows

    def __getitem__(self, index: int) -> SceneItem:
        index = int(index)
        sid = self.windows.scene_id(index)
        return SceneItem(self.windows.window(index), index, f"{self.name}/{sid}" if self.name else sid)

    @property
    def collate_fn(self):
        """:func:`collate_scenes` bound to this dataset's ``obs_len``."""
        return partial(collate_scenes, obs_len=self.obs_len)


def collate_scenes(items: Sequence[SceneItem | tuple], obs_len: int = 8) -> SceneBatch:
    """Concatenate scenes into a :class:`SceneBatch` (``batch`` vector, ``scene_ids``).

    ``items`` are :class:`SceneItem` (or ``(positions, index[, scene_id])`` tuples).
    """
    if len(items) == 0:
        raise InputError("collate_scenes got no scene")
    arrays = [np.asarray(it[0], dtype=np.float32) for it in items]
    counts = torch.tensor([a.shape[0] for a in arrays], dtype=torch.long)
    positions = torch.from_numpy(np.concatenate(arrays, axis=0))
    batch = torch.repeat_interleave(torch.arange(len(arrays)), counts)
    scene_ids = [str(it[2]) if len(it) > 2 else str(it[1]) for it in items]
    return SceneBatch(
        positions=positions, batch=batch, num_scenes=len(arrays), obs_len=obs_len, scene_ids=scene_ids
    )


def rotate_scenes(batch: SceneBatch, angles: torch.Tensor, about: str = "origin") -> SceneBatch:
    """Rotate scene ``b`` by ``angles[b]`` radians (counter-clockwise) about the world origin or
    about the scene's mean position (``about="scene_mean"``). Returns a new batch."""
    if about not in ("origin", "scene_mean"):
        raise InputError(f"about must be 'origin' or 'scene_mean', got {about!r}")
    pos = batch.positions
    angles = torch.as_tensor(angles).to(device=pos.device, dtype=pos.dtype).reshape(-1)
    if angles.numel() != batch.num_scenes:
        raise InputError(f"need one angle per scene ({batch.num_scenes}), got {angles.numel()}")
    cos, sin = torch.cos(angles)[batch.batch], torch.sin(angles)[batch.batch]  # [N]
    if about == "scene_mean":
        sums = pos.new_zeros(batch.num_scenes, 2).index_add_(0, batch.batch, pos.sum(1))
        n = torch.bincount(batch.batch, minlength=batch.num_scenes).clamp(min=1).to(pos.dtype) * pos.shape[1]
        center = (sums / n[:, None])[batch.batch][:, None, :]  # [N, 1, 2]
    else:
        center = pos.new_zeros(1, 1, 2)
    rel = pos - center
    x, y = rel[..., 0], rel[..., 1]
    c, s = cos[:, None], sin[:, None]
    rotated = torch.stack([c * x - s * y, s * x + c * y], dim=-1) + center
    return replace(batch, positions=rotated)


class RandomRotation:
    """Training augmentation: rotate every scene by an angle drawn from ``U[0, max_angle)``.

    GATraj draws one angle ``U[0, pi)`` per *batch* and rotates the absolute world coordinates about
    the world origin. By default this draws one angle per *scene* (``per_scene=True``) about the
    origin; ``per_scene=False`` is GATraj's exact rule. The centre does not matter for
    translation-invariant models (``about="scene_mean"`` is available). Angles come from
    ``torch.rand`` with the given (or a ``seed``-ed) CPU ``torch.Generator``, so the sequence is
    deterministic; ``last_angles`` holds the angles of the latest call.
    """

    def __init__(
        self,
        max_angle: float = math.pi,
        *,
        per_scene: bool = True,
        about: str = "origin",
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        if about not in ("origin", "scene_mean"):
            raise InputError(f"about must be 'origin' or 'scene_mean', got {about!r}")
        self.max_angle = float(max_angle)
        self.per_scene = per_scene
        self.about = about
        if generator is None:
            generator = torch.Generator()
            if seed is not None:
                generator.manual_seed(int(seed))
        self.generator = generator
        self.last_angles: torch.Tensor | None = None

    def __call__(self, batch: SceneBatch) -> SceneBatch:
        n = batch.num_scenes if self.per_scene else 1
        angles = torch.rand(n, generator=self.generator, dtype=torch.float64) * self.max_angle
        if not self.per_scene:
            angles = angles.expand(batch.num_scenes)
        self.last_angles = angles
        return rotate_scenes(batch, angles, self.about)


def _load_split(spec, split: str, progress: bool) -> WindowSet:
    return load_eth_ucy(spec.subset, split, spec.protocol, spec.data_root, min_agents=spec.min_agents,
                        progress=progress, val_fraction=spec.val_fraction)


def _horizon(spec) -> tuple[int, int]:
    return 8, 12


def _full_card(spec, windows, split: str, best_of_k_rule: str, k: int) -> dict:
    from pns_plugin.data.protocol import card_for
    from pns_plugin.data.roots import resolve_data_root

    # file paths relative to the root the data came from ($PNS_DATA_ROOT included): a card names no machine path
    return card_for(windows, protocol=spec.protocol, subset=spec.subset, split=split, best_of_k_rule=best_of_k_rule,
                    k=k, data_root=resolve_data_root(spec.data_root), val_fraction=spec.val_fraction).to_dict()


#: The catalog entry (``DataSpec(dataset="eth_ucy")``).
DATASET = DatasetEntry(
    name="eth_ucy", kind="scene", load=_load_split, horizon=_horizon, augmentation="rotation", full_card=_full_card,
    description="ETH/UCY pedestrians (GATraj's SR-LSTM files, leave-one-out, or the Social-GAN split)",
)
