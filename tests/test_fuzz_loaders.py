"""Fuzzing every loader (hypothesis): whatever the bytes, a reader either returns a valid, finite
result or raises a :class:`~pns_plugin.data.errors.DataError` naming the file. No other exception,
no NaN/inf in what it returns, and the model fed with what it returns gives finite outputs.

Readers fuzzed: ETH/UCY Social-GAN ``.txt`` and SR-LSTM ``.csv`` (random bytes, random cells,
mutations of valid files), window extraction (row order, duplicates), Argoverse 1 CSVs (mutations
of a valid sequence), Argoverse 2 parquet scenarios and map JSONs (mutations / random JSON), and
GATraj+PnS / LAformer+PnS on random scenes (one agent, far-apart agents with the paper's
thresholds, coordinates up to the accepted bounds). The readers on mutated *real* files, against
brute-force readers: ``tests/test_fuzz_real_files.py``.

The default hypothesis profile is derandomised (``tests/conftest.py``); the randomised fuzz profile
runs on demand, and each failure it finds is pinned here as an ``@example``::

    PNS_DATA_ROOT=/path/to/data .venv/bin/python -m pytest -q -p no:cacheprovider \
        --hypothesis-profile=fuzz tests/test_fuzz_loaders.py tests/test_fuzz_real_files.py
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from pns_plugin.core.errors import InputError
from pns_plugin.data.errors import DataError
from pns_plugin.data.pedestrian.eth_ucy import MAX_ABS_COORDINATE, collate_scenes, read_sgan_txt, read_srlstm_csv
from pns_plugin.data.windows import extract_windows

#: The profile's settings (tests/conftest.py: derandomised by default) plus ``filter_too_much``: some
#: mutations are rejected by ``assume``.
FUZZ = settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
TMP = Path(tempfile.mkdtemp(prefix="pns_fuzz_"))  # hypothesis examples do not get function fixtures

CELLS = st.one_of(
    st.integers(-3, 60).map(str),
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.sampled_from(["nan", "NaN", "inf", "-inf", "abc", "", " ", "1e7", "-2e5", "1e400", "0x10", "1,2", "+.5",
                     "-0", "1.", ".5e1", "\u00e9", "\x00", "10", "20", "0"]),
)


def _write(name: str, data: bytes | str) -> Path:
    path = TMP / name
    path.write_bytes(data.encode("utf-8", errors="surrogatepass") if isinstance(data, str) else data)
    return path


def _check_table(table: np.ndarray) -> None:
    assert table.dtype == np.float64 and table.ndim == 2 and table.shape[1] == 4 and table.shape[0] >= 1
    assert np.isfinite(table).all()
    assert (table[:, :2] == np.round(table[:, :2])).all()
    assert (np.abs(table[:, 2:]) <= MAX_ABS_COORDINATE).all()
    pairs = table[:, :2].astype(np.int64)
    assert len(np.unique(pairs, axis=0)) == len(pairs)
    try:
        ws = extract_windows(table, 10, obs_len=2, pred_len=1)
    except InputError as exc:  # a sample off its pedestrian's frame grid: named, never silently dropped
        assert "has samples at frames" in str(exc)
        return
    assert np.isfinite(ws.positions).all()


def _read_or_data_error(reader, path: Path):
    try:
        table = reader(path)
    except DataError as exc:
        assert str(path) in str(exc)
        event(f"{type(exc).__name__}")
        return None
    event("read")
    return table


# ============================================================================ ETH/UCY readers
@FUZZ
@given(st.binary(max_size=400))
def test_eth_ucy_readers_on_random_bytes(data):
    for name, reader in (("fuzz.txt", read_sgan_txt), ("fuzz.csv", read_srlstm_csv)):
        table = _read_or_data_error(reader, _write(name, data))
        if table is not None:
            _check_table(table)


@FUZZ
@given(st.lists(st.lists(CELLS, max_size=6), max_size=12), st.sampled_from([" ", "\t", "  "]),
       st.sampled_from(["\n", "\r\n"]))
def test_sgan_txt_on_random_cells(rows, sep, eol):
    table = _read_or_data_error(read_sgan_txt, _write("cells.txt", eol.join(sep.join(r) for r in rows)))
    if table is not None:
        _check_table(table)


@FUZZ
@given(st.lists(st.lists(CELLS, min_size=1, max_size=5), min_size=1, max_size=5))
def test_srlstm_csv_on_random_cells(rows):
    table = _read_or_data_error(read_srlstm_csv, _write("cells.csv", "\n".join(",".join(r) for r in rows)))
    if table is not None:
        _check_table(table)


def _valid_rows(n_peds: int, n_frames: int) -> list[list[str]]:
    return [[str(10 * f), str(p), f"{0.4 * f + p:.3f}", f"{0.3 * p - 0.1 * f:.3f}"]
            for f in range(n_frames) for p in range(n_peds)]


@FUZZ
@given(st.integers(1, 4), st.integers(1, 8), st.data())
def test_sgan_txt_on_mutated_valid_files(n_peds, n_frames, data):
    rows = _valid_rows(n_peds, n_frames)
    kind = data.draw(st.sampled_from(["cell", "drop_cell", "extra_cell", "duplicate", "shuffle", "garbage_line"]))
    i = data.draw(st.integers(0, len(rows) - 1))
    if kind == "cell":
        rows[i][data.draw(st.integers(0, 3))] = data.draw(CELLS)
    elif kind == "drop_cell":
        del rows[i][data.draw(st.integers(0, 3))]
    elif kind == "extra_cell":
        rows[i].append(data.draw(CELLS))
    elif kind == "duplicate":
        rows.append(list(rows[i]))
    elif kind == "shuffle":
        rows = data.draw(st.permutations(rows))
    else:
        rows.insert(i, [data.draw(CELLS)])
    table = _read_or_data_error(read_sgan_txt, _write("mutated.txt", "\n".join("\t".join(r) for r in rows)))
    if kind == "duplicate":
        assert table is None  # a duplicated (frame, ped) pair is always an error
    if table is not None:
        _check_table(table)


@FUZZ
@given(st.integers(1, 5), st.integers(20, 26), st.randoms(use_true_random=False))
def test_window_extraction_ignores_row_order(n_peds, n_frames, rnd):
    """Non-monotonic timestamps: rows in any order give exactly the windows of the sorted file."""
    table = np.array(_valid_rows(n_peds, n_frames), dtype=np.float64)
    order = list(range(len(table)))
    rnd.shuffle(order)
    a, b = extract_windows(table, 10), extract_windows(table[order], 10)
    assert a.equals(b) and a.num_windows == n_frames - 19


# ============================================================================ Argoverse 1
AV1_HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def _av1_rows(offset: float = 0.0, others: int = 1) -> list[list[str]]:
    rows = []
    for k in range(50):
        ts = f"{100.0 + 0.1 * k:.3f}"
        rows.append([ts, "a-1", "AGENT", repr(offset + 10 + k * 1.0), repr(offset + 20 + k * 0.5), "PIT"])
        for j in range(others):
            rows.append([ts, f"o-{j}", "OTHERS", repr(offset + 12 + j + k * 0.8), repr(offset + 21 + k * 0.4), "PIT"])
    return rows


def _check_vehicle_sample(s) -> None:
    for arr in (s.agents, s.future, s.origin):
        assert np.isfinite(arr).all()
    assert math.isfinite(s.rotation)
    assert s.agents[0, -1].tolist() == [0.0, 0.0] and s.agent_mask[0, -1]
    if s.lanes is not None:
        assert np.isfinite(s.lanes).all() and np.isfinite(s.lane_attrs).all()


@FUZZ
@given(st.integers(0, 2), st.data())
def test_argoverse1_on_mutated_sequences(others, data):
    from pns_plugin.data.vehicle import argoverse1 as av1

    rows = _av1_rows(others=others)
    for _ in range(data.draw(st.integers(1, 3))):
        kind = data.draw(st.sampled_from(["cell", "drop_cell", "extra_cell", "duplicate", "drop_row", "shuffle",
                                          "type", "huge"]))
        i = data.draw(st.integers(0, len(rows) - 1))
        if kind == "cell":
            rows[i][data.draw(st.integers(0, 5))] = data.draw(CELLS)
        elif kind == "drop_cell":
            del rows[i][data.draw(st.integers(0, len(rows[i]) - 1))]
        elif kind == "extra_cell":
            rows[i].append(data.draw(CELLS))
        elif kind == "duplicate":
            rows.append(list(rows[i]))
        elif kind == "drop_row" and len(rows) > 1:
            del rows[i]
        elif kind == "shuffle":
            rows = data.draw(st.permutations(rows))
        elif kind == "type":
            rows[i][2] = data.draw(st.sampled_from(["AGENT", "AV", "OTHERS", "", "agent"]))
        else:
            rows[i][3] = repr(data.draw(st.floats(-1e12, 1e12)))
    path = _write("av1.csv", "\n".join([AV1_HEADER] + [",".join(r) for r in rows]) + "\n")
    try:
        sample = av1.load_argoverse1_file(path)
    except DataError as exc:
        assert str(path) in str(exc)
        event(type(exc).__name__)
        return
    event("sample")
    _check_vehicle_sample(sample)


# ============================================================================ Argoverse 2
def _av2_columns(n_tracks: int = 3, steps: int = 60):
    cols = {k: [] for k in ("observed", "track_id", "object_type", "timestep", "position_x", "position_y",
                            "heading", "scenario_id", "focal_track_id", "city")}
    for tr in range(n_tracks):
        for t in range(steps):
            cols["observed"].append(t < 50)
            cols["track_id"].append(f"t{tr}")
            cols["object_type"].append(["vehicle", "pedestrian", "cyclist", "static"][tr % 4])
            cols["timestep"].append(t)
            cols["position_x"].append(100.0 + tr * 5 + t * 0.8)
            cols["position_y"].append(200.0 + tr * 2 + t * 0.1)
            cols["heading"].append(0.1 * tr)
            cols["scenario_id"].append("fuzz")
            cols["focal_track_id"].append("t0")
            cols["city"].append("PIT")
    return cols


def _write_av2(folder: Path, cols: dict, lanes_json: str | None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), folder / "scenario_fuzz.parquet")
    if lanes_json is not None:
        (folder / "log_map_archive_fuzz.json").write_text(lanes_json)


_LANE = {"id": 1, "is_intersection": False, "lane_type": "VEHICLE",
         "centerline": [{"x": 90.0 + i, "y": 200.0, "z": 0.0} for i in range(40)]}
_LANES = json.dumps({"lane_segments": {"1": _LANE}})


@FUZZ
@given(st.data())
def test_argoverse2_on_mutated_scenarios(data):
    pytest.importorskip("pyarrow", reason="pyarrow (extra 'argoverse') reads Argoverse 2 parquet files")
    from pns_plugin.data.vehicle import argoverse2 as av2

    cols = _av2_columns()
    n = len(cols["timestep"])
    for _ in range(data.draw(st.integers(1, 3))):
        kind = data.draw(st.sampled_from(["number", "duplicate", "drop_rows", "shuffle", "timestep", "focal",
                                          "observed"]))
        i = data.draw(st.integers(0, n - 1))
        if kind == "number":
            c = data.draw(st.sampled_from(["position_x", "position_y", "heading"]))
            cols[c][i] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e7, 1e12, -1e300, 0.0]))
        elif kind == "duplicate":
            for c in cols:
                cols[c].append(cols[c][i])
        elif kind == "drop_rows":
            keep = [j for j in range(len(cols["timestep"])) if not (i <= j < i + data.draw(st.integers(1, 80)))]
            cols = {c: [v[j] for j in keep] for c, v in cols.items()}
        elif kind == "shuffle":
            order = data.draw(st.permutations(range(len(cols["timestep"]))))
            cols = {c: [v[j] for j in order] for c, v in cols.items()}
        elif kind == "timestep":
            cols["timestep"] = [float(t) for t in cols["timestep"]]
            cols["timestep"][i % len(cols["timestep"])] = data.draw(st.sampled_from([0.5, -1.0, 1e9, 49.0, 200.0]))
        elif kind == "focal":
            cols["focal_track_id"] = [data.draw(st.sampled_from(["t1", "nobody", ""]))] * len(cols["timestep"])
        else:
            cols["observed"] = [data.draw(st.booleans())] * len(cols["timestep"])
        n = max(len(cols["timestep"]), 1)
    assume(len(cols["timestep"]) > 0)
    folder = TMP / "av2" / "scen"
    _write_av2(folder, cols, _LANES)
    try:
        sample = av2.load_argoverse2_scenario(folder)
    except DataError as exc:
        assert str(folder) in str(exc)
        event(type(exc).__name__)
        return
    event("sample")
    _check_vehicle_sample(sample)


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats(allow_nan=True) | st.text(max_size=4),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(
        st.sampled_from(["lane_segments", "centerline", "x", "y", "z", "id", "is_intersection", "lane_type"]),
        children, max_size=4),
    max_leaves=20,
)


@FUZZ
@given(st.one_of(JSON, st.fixed_dictionaries({"lane_segments": JSON}),
                 st.fixed_dictionaries({"lane_segments": st.lists(st.fixed_dictionaries(
                     {"id": st.integers(0, 9), "centerline": st.lists(st.fixed_dictionaries(
                         {"x": st.one_of(st.floats(-1e3, 1e3), JSON),
                          "y": st.floats(allow_nan=True, allow_infinity=True)}),
                         max_size=5)}),
                     max_size=3)})))
def test_argoverse2_map_on_random_json(obj):
    from pns_plugin.data.vehicle import argoverse2 as av2

    path = _write("log_map_archive_fuzz.json", json.dumps(obj))
    try:
        amap = av2.read_av2_map(path)
    except DataError as exc:
        assert str(path) in str(exc)
        event(type(exc).__name__)
        return
    event(f"map with {min(len(amap.centerlines), 1)}+ lanes")
    assert len(amap.centerlines) == len(amap.lane_ids) == amap.attrs.shape[0]
    for line in amap.centerlines:
        assert line.ndim == 2 and line.shape[1] == 2 and len(line) >= 2 and np.isfinite(line).all()


@FUZZ
@given(st.binary(max_size=300))
def test_argoverse2_scenario_on_random_bytes(data):
    pytest.importorskip("pyarrow", reason="pyarrow (extra 'argoverse') reads Argoverse 2 parquet files")
    from pns_plugin.data.vehicle import argoverse2 as av2

    path = _write("scenario_bytes.parquet", data)
    try:
        av2.read_av2_scenario(path)
    except DataError as exc:
        assert str(path) in str(exc)


# ============================================================================ models on what loaders return
_MODELS: dict = {}


def _model(name: str, thresholds: bool):
    key = (name, thresholds)
    if key not in _MODELS:
        from pns_plugin.core.config import PnSConfig
        from pns_plugin.engine.models import ModelSpec, build_model

        pns = (PnSConfig.paper_thresholds() if thresholds else PnSConfig()).to_dict()
        kwargs = dict(hidden_dim=16, num_modes=4)
        if name == "laformer":
            kwargs.update(obs_len=20, pred_len=30)
        torch.manual_seed(0)
        _MODELS[key] = build_model(ModelSpec(name, kwargs, pns))
    return _MODELS[key]


def _assert_finite_outputs(model, batch) -> None:
    model.train()
    torch.manual_seed(0)
    out = model(batch)
    assert torch.isfinite(out["loss"]), out["loss"]
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    model.zero_grad(set_to_none=True)
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert torch.isfinite(out["loc"]).all() and torch.isfinite(out["pi"]).all()


@settings(max_examples=15)  # cost: each example builds and trains a model step
@given(st.lists(st.integers(1, 4), min_size=1, max_size=3), st.sampled_from([0.3, 30.0, 3000.0]),
       st.floats(-MAX_ABS_COORDINATE + 1e3, MAX_ABS_COORDINATE - 1e3), st.booleans(), st.integers(0, 2**16))
def test_gatraj_pns_finite_on_random_scenes(agents_per_scene, spacing, offset, thresholds, seed):
    """One-agent scenes (no candidate), far-apart agents (every candidate filtered by 20 m / ±90°),
    coordinates up to the accepted bound: the loss, its gradients and the predictions stay finite."""
    rng = np.random.default_rng(seed)
    rows = []
    for n in agents_per_scene:
        start = offset + spacing * rng.normal(size=(n, 1, 2))
        steps = rng.normal(0.4, 0.2, size=(n, 20, 2)).cumsum(1)
        rows.append(np.ascontiguousarray((start + steps).astype(np.float32)))
    batch = collate_scenes([(pos, i, f"s{i}") for i, pos in enumerate(rows)])
    _assert_finite_outputs(_model("gatraj", thresholds), batch)


@settings(max_examples=6)  # cost: each example builds and trains a model step
@given(st.integers(0, 3), st.sampled_from([1.0, 200.0]), st.booleans(), st.integers(0, 2**16))
def test_laformer_pns_finite_on_random_samples(n_neighbours, spacing, thresholds, seed):
    from pns_plugin.data.vehicle.build import build_sample
    from pns_plugin.data.vehicle.dataset import collate_vehicle

    rng = np.random.default_rng(seed)
    a = n_neighbours + 1
    hist = 1e7 + spacing * rng.normal(size=(a, 1, 2)) + rng.normal(1, 0.1, (a, 20, 2)).cumsum(1)
    hist[0] = 1e7 + np.linspace(0, 19, 20)[:, None] * np.array([1.0, 0.5])
    mask = np.ones(hist.shape[:2], bool)
    if n_neighbours:
        mask[1:, : rng.integers(0, 19)] = False  # neighbours seen at a single step included
    fut = hist[0, -1] + np.linspace(1, 30, 30)[:, None] * np.array([1.0, 0.5])
    sample, _ = build_sample(hist, mask, np.zeros(n_neighbours + 1, np.int64), fut, np.ones(30, bool))
    _assert_finite_outputs(_model("laformer", thresholds), collate_vehicle([sample]))
