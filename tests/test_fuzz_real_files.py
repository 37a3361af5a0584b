"""Fuzzing the Argoverse 1 and ETH/UCY readers from REAL files of the shared data against brute-force readers.

Each example takes a few small real files (three of the shortest Argoverse 1 sequences; the first lines of
two Social-GAN ``.txt`` files; the first observations of two SR-LSTM ``true_pos_.csv`` files), applies
one to three random mutations (row deletions, row swaps and duplicates, NaN/inf, huge and denormal
values, non-numbers, removed columns, truncated lines, bad separators, blank lines) and reads the result
twice: with the package's reader and with the brute-force reader written plainly below (``csv`` module,
``str.split``, loops and dicts; no package code). Then either

- both load, and the package loads *exactly* what the brute-force reader loads (Argoverse 1: the time
  axis, the tracks, their types, every position and the mask, the city, and the AGENT sample or the
  reason it is unusable; ETH/UCY: the ``(frame, ped, x, y)`` table and every window), or
- the brute-force reader finds the file bad and the package raises a
  :class:`~pns_plugin.core.errors.PnSError` whose message names the file and one of the places (line,
  cell, column or field) that the brute-force reader found bad —

never a traceback from numpy, pyarrow or torch, and never a silent difference. The brute-force readers
are the specification; where the fuzz found the package off it, the case is pinned as an
``@example`` (``fuzz`` profile: see ``tests/conftest.py``).

Run the randomised fuzz profile (many more examples) on demand::

    PNS_DATA_ROOT=/path/to/data .venv/bin/python -m pytest -q -p no:cacheprovider \\
        --hypothesis-profile=fuzz tests/test_fuzz_real_files.py
"""

from __future__ import annotations

import csv
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import require_dataset
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from pns_plugin.core.errors import PnSError
from pns_plugin.data.errors import EmptySplitError
from pns_plugin.data.pedestrian import eth_ucy
from pns_plugin.data.vehicle import argoverse1 as av1
from pns_plugin.data.vehicle.sample import UnusableSampleError
from pns_plugin.data.windows import extract_windows

TMP = Path(tempfile.mkdtemp(prefix="pns_fuzz_real_"))  # hypothesis examples get no function fixtures
FUZZ = settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ============================================================================ the real seed files
AV1_FILES = ("1554.csv", "1923.csv", "440.csv")  # three of the shortest of the 2,000 sequences (194-200 lines)
SGAN_FILES = (("zara1/test/crowds_zara01.txt", 300), ("eth/test/biwi_eth.txt", 300))  # (file, first lines)
SRLSTM_FILES = (("eth/hotel/true_pos_.csv", 10, 160), ("eth/univ/true_pos_.csv", 6, 160))  # (file, skip, columns)


_SEED_DIRS = {"av1": "argoverse1_forecasting_subset", "sgan": "eth_ucy_sgan", "srlstm": "eth_ucy_srlstm"}


def _seed_text(kind: str, index: int) -> str:
    folder = require_dataset(_SEED_DIRS[kind])  # skip without a data root, fail when it lacks the dataset
    if kind == "av1":
        path = folder / "data" / AV1_FILES[index]
    elif kind == "sgan":
        path = folder / SGAN_FILES[index][0]
    else:
        path = folder / SRLSTM_FILES[index][0]
    if not path.is_file():
        pytest.fail(f"the data root has no {path}", pytrace=False)
    text = path.read_text()
    if kind == "sgan":
        return "\n".join(text.split("\n")[: SGAN_FILES[index][1]]) + "\n"
    if kind == "srlstm":
        n = SRLSTM_FILES[index][2]
        return "".join(",".join(line.split(",")[:n]) + "\n" for line in text.split("\n") if line)
    return text


# ============================================================================ brute-force readers (the spec)
#: A number cell, as the readers take them: decimal with an optional exponent, or nan / inf / infinity.
NUMBER = re.compile(r"^[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)$", re.IGNORECASE | re.ASCII)
AV1_REQUIRED = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y")
AV1_MAX_XY = 1e9
ETH_MAX_XY = 1e5
ETH_MAX_ID = 1e9


def _number(cell: str) -> float | None:
    cell = cell.strip()
    return float(cell) if NUMBER.match(cell) else None


def av1_brute_force(text: str):
    """``("ok", sequence dict)`` or ``("bad", places)``: ``("line", n)`` for a bad line, ``("file",)`` for a
    file with a header and no row."""
    lines = text.split("\n")
    # a carriage return inside a line (not a \r\n line end), whatever else the file holds
    bad = {("line", no) for no, line in enumerate(lines, start=1) if "\r" in line[:-1]}
    header = lines[0].strip().lstrip("\ufeff")
    columns = [c.strip() for c in header.split(",")] if header else []
    if any(c not in columns for c in AV1_REQUIRED):
        return "bad", bad | {("line", 1)}
    at = {c: columns.index(c) for c in columns}
    rows = []
    for no, line in enumerate(lines[1:], start=2):
        if ("line", no) in bad:
            continue
        line = line.removesuffix("\r")
        if not line:
            continue  # blank lines are skipped
        cells = next(csv.reader([line]))
        if len(cells) != len(columns):
            bad.add(("line", no))
            continue
        ts, x, y = (_number(cells[at[c]]) for c in ("TIMESTAMP", "X", "Y"))
        if (None in (ts, x, y) or not all(math.isfinite(v) for v in (ts, x, y)) or abs(x) > AV1_MAX_XY
                or abs(y) > AV1_MAX_XY or not cells[at["TRACK_ID"]].strip()):
            bad.add(("line", no))
            continue
        rows.append((no, ts, cells[at["TRACK_ID"]], cells[at["OBJECT_TYPE"]], x, y,
                     cells[at["CITY_NAME"]] if "CITY_NAME" in at else ""))
    seen: dict = {}
    for no, ts, tid, *_ in rows:
        if (ts, tid) in seen:
            bad |= {("line", no), ("line", seen[(ts, tid)])}
        seen.setdefault((ts, tid), no)
    for before, row in zip(rows, rows[1:]):
        if row[1] < before[1]:
            bad.add(("line", row[0]))  # time runs backwards
    if bad:
        return "bad", bad
    if not rows:
        return "bad", {("file",)}
    times = sorted({r[1] for r in rows})
    tracks: list[str] = []
    for r in rows:
        if r[2] not in tracks:
            tracks.append(r[2])
    pos = np.zeros((len(tracks), len(times), 2))
    mask = np.zeros((len(tracks), len(times)), dtype=bool)
    first_type: dict[str, str] = {}
    agent = set()
    for _, ts, tid, otype, x, y, _city in rows:
        i, k = tracks.index(tid), times.index(ts)
        pos[i, k] = (x, y)
        mask[i, k] = True
        first_type.setdefault(tid, otype.strip())
        if otype.strip() == "AGENT":
            agent.add(tid)
    types = ["AGENT" if t in agent else first_type[t] for t in tracks]
    return "ok", {"timestamps": times, "tracks": tracks, "types": types, "positions": pos, "mask": mask,
                  "city": rows[0][6]}


def _table_places(rows: list[tuple], place) -> set:
    """Value problems of parsed ``(frame, ped, x, y)`` observations: ``place(r, c)`` names observation
    ``r``'s field ``c``; the duplicated (frame, ped) pairs name both observations (``place(r, None)``)."""
    bad = set()
    for r, (f, p, x, y) in enumerate(rows):
        for c, v in enumerate((f, p, x, y)):
            if not math.isfinite(v) or (c < 2 and (v != round(v) or abs(v) > ETH_MAX_ID)) or (c >= 2 and
                                                                                           abs(v) > ETH_MAX_XY):
                bad.add(place(r, c))
    seen: dict = {}
    for r, (f, p, _, _) in enumerate(rows):
        if (f, p) in seen:
            bad |= {place(r, None), place(seen[(f, p)], None)}
        seen.setdefault((f, p), r)
    return bad


def sgan_brute_force(data: bytes):
    """``("ok", rows)`` (``(frame, ped, x, y)`` in file order), ``("empty", ...)`` or ``("bad", places)``."""
    if not data.strip():
        return "empty", {("file",)}
    bad, rows, line_of = set(), [], []
    for no, raw in enumerate(data.split(b"\n"), start=1):
        cells = raw.split()
        if b"\r" in raw[:-1]:
            bad.add(("line", no))  # a carriage return inside the line
            continue
        if not cells:
            continue
        values = [_number(c.decode("ascii", "replace")) for c in cells]
        if len(cells) != 4:
            bad.add(("line", no))
        elif None in values:
            bad |= {("cell", no, j + 1) for j, v in enumerate(values) if v is None}
        else:
            rows.append(tuple(values))
            line_of.append(no)
    bad |= _table_places(rows, lambda r, c: ("line", line_of[r]) if c is None else ("cell", line_of[r], c + 1))
    return ("bad", bad) if bad else ("ok", rows)


def srlstm_brute_force(data: bytes):
    """The same for the transposed SR-LSTM csv: 4 comma-separated lines (frame, ped, x, y), one column per
    observation; ``("column", j)`` names observation ``j``, ``("file",)`` a file of other than 4 rows."""
    if not data.strip():
        return "empty", {("file",)}
    bad, table, line_no, width = set(), [], [], None
    for no, raw in enumerate(data.split(b"\n"), start=1):
        if b"\r" in raw[:-1]:
            bad.add(("line", no))  # a carriage return inside the line
            continue
        raw = raw.removesuffix(b"\r")
        if not raw:
            continue
        if not raw.strip():
            bad.add(("line", no))
            continue
        cells = raw.split(b",")
        width = len(cells) if width is None else width
        if len(cells) != width:
            bad.add(("line", no))
        values = [_number(c.decode("ascii", "replace")) for c in cells]
        bad |= {("cell", no, j + 1) for j, v in enumerate(values) if v is None}
        table.append(values)
        line_no.append(no)
    if len(table) != 4:
        bad.add(("file",))
    if bad:
        return "bad", bad
    rows = list(zip(*table, strict=True))
    bad = _table_places(rows, lambda r, c: ("column", r + 1) if c is None else ("cell", line_no[c], r + 1))
    return ("bad", bad) if bad else ("ok", rows)


def brute_force_windows(rows: list[tuple], skip: int, length: int = 20):
    """``"off_grid"`` when a pedestrian's consecutive samples are not a multiple of ``skip`` apart, else
    ``[(start frame, [(ped, [(x, y) * length])])]``: every annotated frame whose pedestrians are present at
    all ``length`` frames ``s, s + skip, …``, pedestrians by id."""
    frames_of: dict = {}
    at = {}
    for f, p, x, y in rows:
        frames_of.setdefault(p, []).append(f)
        at[(f, p)] = (x, y)
    for frames in frames_of.values():
        frames.sort()
        if any((b - a) % skip for a, b in zip(frames, frames[1:])):
            return "off_grid"
    out = []
    for s in sorted({f for f, _, _, _ in rows}):
        peds = sorted(p for (f, p) in at if f == s and all((s + k * skip, p) in at for k in range(length)))
        if peds:
            out.append((s, [(p, [at[(s + k * skip, p)] for k in range(length)]) for p in peds]))
    return out


# ============================================================================ mutations
SPECIAL = st.sampled_from([
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "", " ", "1e400", "-1e400", "1e300", "1000000001",
    "9007199254740993", "123456789012.5", "5e-324", "2.2e-313", "-1e-320", "1e-400", "0", "-0", "-0.0", "1_0",
    "abc", "0x10", "+.5", "1.", "NA", "null", "1d5", "\u00e9"])
SEPARATORS = st.sampled_from([";", "\t", " ", ",,", ", ", "|", ","])
BLANKS = st.sampled_from(["", " ", "\t", "\r"])
VALUE = st.one_of(SPECIAL, st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-5, 3000).map(str),
                  SEPARATORS, BLANKS)
ROW_KINDS = ("delete", "delete_block", "swap", "duplicate", "cell", "drop_column", "drop_cell", "truncate",
             "separator", "separator_all", "blank", "move_to_front")
UNIT = st.floats(0, 1, exclude_max=True)
#: A mutation ``(kind, a, b, value)``: ``a`` and ``b`` in [0, 1) pick rows, cells or lengths; ``value`` is the
#: new cell, separator or blank line. Plain tuples, so that a failure can be pinned as an ``@example``.
ROW_MUTATION = st.tuples(st.sampled_from(ROW_KINDS), UNIT, UNIT, VALUE)
CSV_MUTATION = st.one_of(ROW_MUTATION, st.tuples(st.sampled_from(("delete_obs", "swap_obs", "duplicate_obs")), UNIT,
                                                 UNIT, st.just("")))


def _pick(seq, u: float):
    return seq[int(u * len(seq))]


def mutate_rows(lines: list[str], sep: str, mutation: tuple, body_from: int, n_cells: int) -> list[str]:
    """``lines`` of a separated text file (``lines[body_from:]`` its data rows) after one mutation."""
    kind, a, b, value = mutation
    lines = list(lines)
    body = list(range(body_from, len(lines)))
    if not body:
        return lines
    i = _pick(body, a)
    if kind == "delete":
        del lines[i]
    elif kind == "delete_block":
        del lines[i:i + 1 + int(b * 60)]
    elif kind == "swap":
        j = _pick(body, b)
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "duplicate":
        lines.insert(_pick(body, b), lines[i])
    elif kind in ("cell", "drop_cell"):
        cells = lines[i].split(sep)
        k = int(b * len(cells))
        if kind == "cell":
            cells[k] = value
        else:
            del cells[k]
        lines[i] = sep.join(cells)
    elif kind == "drop_column":
        c = int(a * n_cells)
        lines = [sep.join(cell for j, cell in enumerate(line.split(sep)) if j != c) for line in lines]
    elif kind == "truncate":
        at = int(a * len(lines))
        lines[at] = lines[at][: int(b * len(lines[at]))]
    elif kind == "separator":
        at = int(a * len(lines))
        lines[at] = lines[at].replace(sep, value, 1 + int(b * 5))
    elif kind == "separator_all":
        lines = [line.replace(sep, value) for line in lines]
    elif kind == "blank":
        lines.insert(i, value if not value.strip() else "")
    elif kind == "move_to_front":  # a late row moved to the front of the data
        lines.insert(body_from, lines.pop(_pick(body[len(body) // 2:], a)))
    else:
        raise AssertionError(kind)
    return lines


def mutate_csv(lines: list[str], mutation: tuple) -> list[str]:
    """The transposed SR-LSTM csv (4 rows, one column per observation) after one mutation: of its
    observations (delete, swap, duplicate one) or of its text rows (:func:`mutate_rows`)."""
    kind, a, b, _ = mutation
    rows = [line.split(",") for line in lines if line]
    n = min((len(r) for r in rows), default=0)
    if not kind.endswith("_obs"):
        return mutate_rows(lines, ",", mutation, 0, max(n, 1))
    if n < 2:
        return lines
    j = int(a * n)
    if kind == "delete_obs":
        rows = [r[:j] + r[j + 1:] for r in rows]
    elif kind == "swap_obs":
        k = int(b * n)
        for r in rows:
            r[j], r[k] = r[k], r[j]
    else:
        rows = [r[:j] + [r[j]] + r[j:] for r in rows]
    return [",".join(r) for r in rows] + [""]


def _write(name: str, text: str | bytes) -> Path:
    path = TMP / name
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return path


def _named(exc: BaseException, path: Path, places: set) -> None:
    """``exc`` is a PnSError naming ``path`` and one of the brute-force reader's bad ``places``."""
    assert isinstance(exc, PnSError), f"{type(exc).__name__} is not a PnSError: {exc}"
    message = str(exc)
    assert str(path) in message and "\n" not in message, message
    line, column = getattr(exc, "line", None), getattr(exc, "column", None)
    if line is not None:
        ok = ("line", line) in places or ("cell", line, column) in places or (
            column is None and any(p[:2] == ("cell", line) for p in places))
    elif column is not None:
        ok = ("column", column) in places or any(p[0] == "cell" and p[2] == column for p in places)
    else:
        ok = ("file",) in places or bool(getattr(exc, "field", None)) and any(p[0] == "field" for p in places)
    assert ok, f"the error names line {line}, column {column}; the bad places are {sorted(places)[:8]}: {message}"


# ============================================================================ Argoverse 1
def _check_av1(text: str) -> str:
    path = _write("fuzz.csv", text)
    verdict, spec = av1_brute_force(text)
    try:
        seq = av1.read_argoverse1_csv(path)
    except Exception as exc:  # noqa: BLE001 - every exception is checked against the brute force
        assert verdict == "bad", f"the brute force loads it, the package raised {type(exc).__name__}: {exc}"
        _named(exc, path, spec)
        return "error"
    assert verdict == "ok", f"the package loaded a file the brute force finds bad at {sorted(spec)[:5]}"
    assert seq.timestamps.tolist() == spec["timestamps"]
    assert list(seq.track_ids) == spec["tracks"] and list(seq.object_types) == spec["types"]
    assert np.array_equal(seq.positions, spec["positions"]) and np.array_equal(seq.mask, spec["mask"])
    assert seq.city == spec["city"]
    agents = [i for i, t in enumerate(spec["types"]) if t == "AGENT"]
    complete = len(agents) == 1 and len(spec["timestamps"]) >= 50 and spec["mask"][agents[0], :50].all()
    try:
        sample = av1.load_argoverse1_file(path)
    except UnusableSampleError as exc:
        want = "no_agent" if not agents else "multiple_agents" if len(agents) > 1 else "incomplete_agent"
        assert exc.reason == want and not complete and str(path) in str(exc)
        return want
    assert complete
    a = agents[0]
    assert np.array_equal(sample.origin, spec["positions"][a, 19]) and sample.future_mask.all()
    # float32 target-frame future: exact to a few 1e-8 of its distance from the origin
    future = spec["positions"][a, 20:50]
    reach = np.abs(future - sample.origin).max()
    assert np.allclose(sample.to_global(sample.future), future, atol=1e-3 + 1e-6 * reach, rtol=0)
    assert sample.agent_mask[0].all() and sample.sample_id == "fuzz"
    return "sample"


@FUZZ
@given(st.sampled_from(range(len(AV1_FILES))), st.lists(ROW_MUTATION, min_size=1, max_size=3))
# Found by the fuzz profile on the code before issue 35 (commit 9063b9d):
# two rows swapped, so time runs backwards: it loaded silently
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("swap", 0.0, 0.5, "nan")])
# a blank line before a duplicated row: the error named the line above the right one
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("duplicate", 0.0, 0.5, "nan"), ("blank", 0.0, 0.0, "")])
# found on this code: a lone carriage return in a cell, which pyarrow takes for a line end (rows split, line
# numbers off); now refused naming its line
@example(index=0, mutations=[("cell", 0.0, 0.0, "\r")])
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("drop_column", 0.0, 0.0, "nan"), ("cell", 0.0, 0.0, "\r")])
@example(index=0, mutations=[("cell", 0.99609375, 0.0, "\r")])  # a \r as the file's last byte ends its line
def test_argoverse1_reader_against_brute_force_on_mutated_real_files(index, mutations):
    lines = _seed_text("av1", index).split("\n")
    for mutation in mutations:
        lines = mutate_rows(lines, ",", mutation, 1, 6)
        event(f"mutation {mutation[0]}")
    event(f"outcome {_check_av1(chr(10).join(lines))}")


def test_the_real_seed_files_load_as_the_brute_force_reads_them():
    """The unmutated seeds: every Argoverse 1 seed gives its AGENT sample; every ETH/UCY seed its windows."""
    for i in range(len(AV1_FILES)):
        assert _check_av1(_seed_text("av1", i)) == "sample"
    for i in range(len(SGAN_FILES)):
        assert _check_eth(_seed_text("sgan", i).encode(), "sgan", 10) > 0
    for i, (_, skip, _) in enumerate(SRLSTM_FILES):
        assert _check_eth(_seed_text("srlstm", i).encode(), "srlstm", skip) > 0


# ============================================================================ ETH/UCY
def _check_eth(data: bytes, kind: str, skip: int) -> int:
    """Read ``data`` with the package and the brute force; returns the number of windows (-1: an error)."""
    path = _write("fuzz.txt" if kind == "sgan" else "fuzz.csv", data)
    verdict, spec = (sgan_brute_force if kind == "sgan" else srlstm_brute_force)(data)
    reader = eth_ucy.read_sgan_txt if kind == "sgan" else eth_ucy.read_srlstm_csv
    try:
        table = reader(path)
    except Exception as exc:  # noqa: BLE001 - every exception is checked against the brute force
        assert verdict != "ok", f"the brute force loads it, the package raised {type(exc).__name__}: {exc}"
        if verdict == "empty":
            assert isinstance(exc, EmptySplitError) and str(path) in str(exc), exc
        else:
            _named(exc, path, spec)
        return -1
    assert verdict == "ok", f"the package loaded a file the brute force finds bad at {sorted(spec)[:5]}"
    assert table.dtype == np.float64 and table.tolist() == [list(r) for r in spec]
    windows = brute_force_windows(spec, skip)
    try:
        ws = extract_windows(table, skip, file=path)
    except Exception as exc:  # noqa: BLE001
        assert windows == "off_grid", f"{type(exc).__name__}: {exc}"
        _named(exc, path, {("file",)})
        return -1
    assert windows != "off_grid", "a sample off its pedestrian's grid was not reported"
    assert ws.window_frames.tolist() == [s for s, _ in windows]
    assert ws.agents_per_window.tolist() == [len(agents) for _, agents in windows]
    assert ws.agent_ids.tolist() == [p for _, agents in windows for p, _ in agents]
    want = np.array([xy for _, agents in windows for _, track in agents for xy in track], dtype=np.float64)
    assert np.array_equal(ws.positions.reshape(-1, 2), want.astype(np.float32).reshape(-1, 2))
    return ws.num_windows


@FUZZ
@given(st.sampled_from(range(len(SGAN_FILES))), st.lists(ROW_MUTATION, min_size=1, max_size=3))
# Found by the fuzz profile on the code before issue 35 (commit 9063b9d):
# a frame id set to 1: a sample off its pedestrian's grid, which hid that pedestrian's windows
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("delete", 0.0, 0.0, "nan"), ("cell", 0.0, 0.0, "1.0")])
# a frame id of 1000000001 (ids are bounded at 1e9 since: beyond 2**53 they round, 1e300 wrapped in int64)
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("delete", 0.0, 0.0, "nan"),
                             ("cell", 0.0, 0.0, "1000000001.0")])
@example(index=1, mutations=[("cell", 0.5, 0.0, "1e300")])
# found on this code: a lone carriage return as a separator: numpy refused the file without naming a line
@example(index=0, mutations=[("delete", 0.0, 0.0, "nan"), ("separator", 0.0, 0.0, "\r")])
@example(index=0, mutations=[("duplicate", 0.0, 0.0, "nan"), ("separator", 0.0, 0.0, "\r")])
def test_sgan_reader_against_brute_force_on_mutated_real_files(index, mutations):
    lines = _seed_text("sgan", index).split("\n")
    for mutation in mutations:
        lines = mutate_rows(lines, "\t", mutation, 0, 4)
        event(f"mutation {mutation[0]}")
    event("outcome " + ("error" if _check_eth("\n".join(lines).encode("utf-8"), "sgan", 10) < 0 else "windows"))


@FUZZ
@given(st.sampled_from(range(len(SRLSTM_FILES))), st.lists(CSV_MUTATION, min_size=1, max_size=3))
# Found by the fuzz profile on the code before issue 35 (commit 9063b9d): two text rows swapped (frame ids
# and ped ids exchanged), which put samples off their pedestrians' grids and hid windows silently
@example(index=0, mutations=[("swap", 0.0, 0.25, "nan")])
def test_srlstm_reader_against_brute_force_on_mutated_real_files(index, mutations):
    lines = _seed_text("srlstm", index).split("\n")
    for mutation in mutations:
        lines = mutate_csv(lines, mutation)
        event(f"mutation {mutation[0]}")
    n = _check_eth("\n".join(lines).encode("utf-8"), "srlstm", SRLSTM_FILES[index][1])
    event("outcome " + ("error" if n < 0 else "windows"))


@pytest.mark.parametrize("mutate, expect", [
    (lambda ls: ls, "sample"),
    (lambda ls: ls[:1] + ls[1:][::-1], "error"),  # every row backwards in time
    (lambda ls: ls[:1] + [""] + ls[1:], "sample"),  # a blank line: skipped, later lines keep their numbers
    (lambda ls: [ls[0].replace(",Y,", ",Z,")] + ls[1:], "error"),
])
def test_argoverse1_brute_force_cases_by_hand(mutate, expect):
    assert _check_av1("\n".join(mutate(_seed_text("av1", 0).split("\n")))) == expect


def test_the_brute_force_readers_themselves_on_tiny_files():
    """The specification checked on files small enough to work out by hand."""
    h = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
    assert av1_brute_force(f"{h}\n1,a,AGENT,1,2,PIT\n0,a,AGENT,1,2,PIT\n") == ("bad", {("line", 3)})
    assert av1_brute_force(f"{h}\n1,a,AGENT,1,2,PIT\n1,a,AV,1,2,PIT\n") == ("bad", {("line", 2), ("line", 3)})
    assert av1_brute_force(f"{h}\n1,a,AGENT,nan,2,PIT\n\n1,b,AV,1,1e10,PIT\n") == ("bad", {("line", 2), ("line", 4)})
    ok, seq = av1_brute_force(f"{h}\n1,b,AV,1,2,MIA\n1,a,AGENT,3,4,MIA\n2,a,OTHERS,5,6,MIA\n")
    assert ok == "ok" and seq["tracks"] == ["b", "a"] and seq["types"] == ["AV", "AGENT"] and seq["city"] == "MIA"
    assert seq["positions"].tolist() == [[[1, 2], [0, 0]], [[3, 4], [5, 6]]]
    assert sgan_brute_force(b"0 1 2 3\n\n10 1 2 x\n") == ("bad", {("cell", 3, 4)})
    assert sgan_brute_force(b"0 1 2 3\n0 1 5 5\n") == ("bad", {("line", 1), ("line", 2)})
    assert srlstm_brute_force(b"0,10\n1,1\n2,3\n") == ("bad", {("file",)})
    assert srlstm_brute_force(b"0,0\n1,1\n2,3\n4,5\n") == ("bad", {("column", 1), ("column", 2)})
    assert brute_force_windows([(0, 1, 0, 0), (5, 1, 0, 0)], 10) == "off_grid"
    rows = [(10 * k, 7, k, -k) for k in range(3)]
    assert brute_force_windows(rows, 10, 2) == [(0, [(7, [(0, 0), (1, -1)])]), (10, [(7, [(1, -1), (2, -2)])])]
