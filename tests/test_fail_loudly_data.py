"""Issue 35, data honesty: what used to pass silently or crash is now a named error or a counted skip.

- an Argoverse 1 CSV whose rows run backwards in time (the last timestamp's rows first) is refused,
  naming the file, the line and the line above it (it used to load, neighbours reordered);
- a file left out of a split (an Argoverse 1 CSV without its Y column) is counted by reason in the
  protocol card, with its name (the card used to keep only ``num_samples``);
- a ScenarioNet ``metadata.sample_rate`` of 2.2e-313 (drawn by the fuzz test of a fresh clone) is a
  ``DataFormatError`` naming the file and the field (it was ``OverflowError: cannot convert float
  infinity to integer``), and so is every other value of the same class: a stride or a length that
  overflows, one corrupt point that makes a lane, an OSM road edge or a sensor log span billions of
  steps or cells, an id beyond 2**53;
- the other readers do not rely on row order (each row carries its own timestep, frame or index):
  reversing a real file gives the same targets.

Every expected value is worked out here by hand (csv module, list operations), never with the loader.
Real files come from ``$PNS_DATA_ROOT`` (each test skips without it).
"""

from __future__ import annotations

import csv
import json
import pickle
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import require_dataset

from pns_plugin.apps.cli import main
from pns_plugin.data.errors import DataFormatError
from pns_plugin.data.pedestrian import eth_ucy
from pns_plugin.data.vehicle import argoverse1 as av1
from pns_plugin.data.vehicle import argoverse2 as av2
from pns_plugin.data.vehicle import av2_sensor as sensor
from pns_plugin.data.vehicle import nuscenes_scenarionet as ns
from pns_plugin.data.vehicle import osm_navmap as osm
from pns_plugin.data.windows import extract_windows

AV1_SMALL = ("1554.csv", "1923.csv", "440.csv")  # three of the shortest real sequences (194-200 lines)


def _root(*parts: str) -> Path:
    """The data root holding ``parts`` (conftest's policy: skip without a data root, fail when it lacks them)."""
    root = require_dataset(parts[0]).parent
    if not Path(root, *parts).exists():
        pytest.fail(f"$PNS_DATA_ROOT={root} has no {'/'.join(parts)}", pytrace=False)
    return root


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "cache"))


def _av1_lines(name: str) -> list[str]:
    return (_root(av1.DATASET_DIR, "data", name) / av1.DATASET_DIR / "data" / name).read_text().splitlines()


def _last_timestamp_first(lines: list[str]) -> tuple[list[str], int]:
    """The file with its last timestamp's rows moved to the front; and how many rows that is."""
    header, rows = lines[0], lines[1:]
    last = max(float(r.split(",")[0]) for r in rows)
    moved = [r for r in rows if float(r.split(",")[0]) == last]
    return [header] + moved + [r for r in rows if float(r.split(",")[0]) != last], len(moved)


# ============================================================================ 1. reordered Argoverse 1 CSV
def test_reordered_argoverse1_csv_is_an_error_naming_file_and_line(tmp_path):
    lines, k = _last_timestamp_first(_av1_lines("1554.csv"))
    path = tmp_path / "1554.csv"
    path.write_text("\n".join(lines) + "\n")
    # by hand: lines 2 .. k+1 hold the last timestamp, line k+2 the first one, which is earlier
    first_ts, last_ts = float(lines[k + 1].split(",")[0]), float(lines[k].split(",")[0])
    with pytest.raises(DataFormatError) as err:
        av1.read_argoverse1_csv(path)
    exc = err.value
    assert (exc.path, exc.line, exc.column, exc.field, exc.reason) == (str(path), k + 2, 1, "TIMESTAMP",
                                                                        "unordered_timestamps")
    assert str(exc) == (f"{path}, line {k + 2}, column 1 (field 'TIMESTAMP'): TIMESTAMP {first_ts!r} is earlier than "
                        f"{last_ts!r} on line {k + 1}; expected the rows in non-decreasing TIMESTAMP order (every row "
                        "of a timestamp before any later one, as Argoverse 1 writes its files)")
    # the same rows in the file's own order load (the real file is in order)
    original = tmp_path / "ok.csv"
    original.write_text("\n".join(_av1_lines("1554.csv")) + "\n")
    assert av1.read_argoverse1_csv(original).timestamps.shape == (50,)


def test_reordered_csv_in_a_split_is_counted_and_the_cli_names_it(tmp_path, capsys):
    """In a split the file is skipped and counted under its reason; with nothing else left, `pns train`
    stops with one line naming the file and the line (exit 2, no traceback)."""
    names = [n for n in AV1_SMALL if av1.split_of(n) == "train"]
    assert names, f"none of {AV1_SMALL} is in the train split"
    name = names[0]
    lines, k = _last_timestamp_first(_av1_lines(name))
    folder = tmp_path / "root" / av1.DATASET_DIR / "data"
    folder.mkdir(parents=True)
    (folder / name).write_text("\n".join(lines) + "\n")
    samples, report = av1.load_argoverse1("train", tmp_path / "root", progress=False, use_cache=False)
    assert samples == [] and dict(report.skipped) == {"unordered_timestamps": 1}
    assert report.inputs == {"unordered_timestamps": [str(folder / name)]}
    with pytest.raises(DataFormatError, match=rf"line {k + 2}, column 1 \(field 'TIMESTAMP'\)"):
        av1.load_argoverse1("train", tmp_path / "root", progress=False, use_cache=False, strict=True)
    with pytest.warns(UserWarning, match=r"unordered_timestamps: 1\).*first: "):
        code = main(["train", "--dataset", "argoverse1", "--backbone", "laformer", "--data-root",
                     str(tmp_path / "root"), "--epochs", "1", "--no-progress", "--out", str(tmp_path / "run"),
                     "--device", "cpu"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and not (tmp_path / "run").exists()
    assert err[0].startswith("pns: error: split 'train': no usable sample")
    assert f"{folder / name}, line {k + 2}, column 1 (field 'TIMESTAMP'): TIMESTAMP" in err[0]


# ============================================================================ 2. skipped inputs in the card
def _copy_split_files(tmp_path, split: str, n: int) -> tuple[Path, list[str]]:
    src = _root(av1.DATASET_DIR) / av1.DATASET_DIR / "data"
    names = sorted((p.name for p in src.glob("*.csv") if av1.split_of(p.name) == split),
                   key=lambda s: (src / s).stat().st_size)[:n]  # the smallest files of the split
    folder = tmp_path / "root" / av1.DATASET_DIR / "data"
    folder.mkdir(parents=True)
    for name in names:
        shutil.copyfile(src / name, folder / name)
    return folder, names


def _drop_column(path: Path, column: str) -> None:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    j = rows[0].index(column)
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([r[:j] + r[j + 1:] for r in rows])


def test_a_removed_y_column_is_counted_by_reason_in_the_card(tmp_path):
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.evaluation import protocol_card

    folder, names = _copy_split_files(tmp_path, "test", 3)
    _drop_column(folder / names[1], "Y")
    spec = DataSpec(dataset="argoverse1", data_root=str(tmp_path / "root"), batch_size=2)
    for attempt in ("parsed", "from the cache"):
        with pytest.warns(UserWarning, match=rf"bad_format: 1\).*first: .*{re.escape(names[1])}, line 1: missing "
                                             r"column\(s\) Y"):
            loader = build_loader(spec, "test", train=False, progress=False)
        card = protocol_card(spec, loader, "test", "per_agent", (5, 1))
        assert card["num_samples"] == 2, attempt
        assert card["skipped"] == {"bad_format": 1}, attempt
        assert card["skipped_inputs"] == {"bad_format": [f"{av1.DATASET_DIR}/data/{names[1]}"]}, attempt
    json.dumps(card)  # JSON-ready


def test_every_card_has_the_skipped_fields(tmp_path):
    """Scene data skips nothing (a bad ETH/UCY file is an error; the world has no files): empty fields."""
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.evaluation import protocol_card

    spec = DataSpec(dataset="world", world={"num_scenes": 4}, eval_scenes=2, batch_size=2)
    loader = build_loader(spec, "test", progress=False)
    card = protocol_card(spec, loader, "test", "per_agent", (20, 1))
    assert card["skipped"] == {} and card["skipped_inputs"] == {}
    folder, _ = _copy_split_files(tmp_path, "test", 2)
    spec = DataSpec(dataset="argoverse1", data_root=str(tmp_path / "root"), batch_size=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing skipped, nothing announced
        card = protocol_card(spec, build_loader(spec, "test", progress=False), "test", "per_agent", (5, 1))
    assert card["num_samples"] == 2 and card["skipped"] == {} and card["skipped_inputs"] == {}


# ============================================================================ 3. the denormal sample_rate
def _scenarionet_scene() -> dict:
    path = _root(ns.DATASET_DIR) / ns.DATASET_DIR / "nuscenes_2" / "0.pkl"
    if not path.is_file():
        pytest.fail(f"the data root has no {path}", pytrace=False)
    with open(path, "rb") as fh:
        return pickle.load(fh)  # the shipped data: trusted here, read with the plain unpickler


@pytest.mark.parametrize("rate", [2.2e-313, 5e-324, 1e-300, 1e300, 0.3])
def test_a_sample_rate_that_overflows_the_keyframe_stride_is_a_named_error(tmp_path, rate):
    obj = _scenarionet_scene()
    obj["metadata"]["sample_rate"] = rate
    path = tmp_path / "scene.pkl"
    path.write_bytes(pickle.dumps(obj, protocol=4))
    scene = ns.read_scenarionet_scene(path)
    with pytest.raises(DataFormatError) as err:
        ns.scene_samples(scene)
    assert str(err.value).startswith(f"{path} (field 'metadata.sample_rate'): sample_rate {rate!r} s does not divide "
                                     "the 0.5 s keyframe period; expected 0.5 s / sample_rate to be a whole number of "
                                     "steps from 1 to 100000 (0.1 s: 5)")


def test_the_fresh_clone_failure_is_a_counted_skip(tmp_path):
    obj = _scenarionet_scene()
    folder = tmp_path / ns.DATASET_DIR
    folder.mkdir()
    (folder / "good.pkl").write_bytes(pickle.dumps(obj, protocol=4))
    bad = dict(obj, id="scene-bad", metadata=dict(obj["metadata"], sample_rate=2.2e-313))
    (folder / "bad.pkl").write_bytes(pickle.dumps(bad, protocol=4))
    samples, report = ns.load_nuscenes_scenarionet("all", tmp_path, progress=False, use_cache=False)
    assert samples and dict(report.skipped) == {"bad_format": 1} and report.inputs == {"bad_format": [
        str(folder / "bad.pkl")]}
    assert "sample_rate 2.2e-313 s does not divide" in report.examples["bad_format"][0]


def test_a_scenarionet_length_that_would_not_fit_is_a_named_error(tmp_path):
    obj = _scenarionet_scene()
    obj["length"] = 10**12  # the arrays are [tracks, length]: 10**12 steps would be a MemoryError
    path = tmp_path / "long.pkl"
    path.write_bytes(pickle.dumps(obj, protocol=4))
    with pytest.raises(DataFormatError, match=r"\(field 'length'\): length 1000000000000; expected a positive integer "
                                              r"of at most 100000 steps"):
        ns.read_scenarionet_scene(path)


def test_a_scenarionet_lane_kilometres_long_is_a_named_error(tmp_path):
    obj = _scenarionet_scene()
    fid = next(k for k, f in obj["map_features"].items() if f["type"] == "LANE_SURFACE_STREET")
    line = np.array(obj["map_features"][fid]["polyline"], dtype=np.float64)
    line[-1, 0] = line[-1, 0] + 5e8  # within 1e9 m, but the lane would resample to 5e8 points
    obj["map_features"][fid]["polyline"] = line
    path = tmp_path / "lane.pkl"
    path.write_bytes(pickle.dumps(obj, protocol=4))
    with pytest.raises(DataFormatError, match=rf"\(field \"map_features\['{fid}'\]\.polyline\"\): the lane is "
                                              r"5(\.\d+)?e\+08 m long; expected at most 10000 m"):
        ns.read_scenarionet_scene(path)


# ============================================================================ the same class elsewhere
def _av2_map(tmp_path, mutate) -> Path:
    root = _root(av2.DATASET_DIR)
    src = next((root / av2.DATASET_DIR).glob("*/log_map_archive_*.json"))
    obj = json.loads(src.read_text())
    mutate(obj)
    path = tmp_path / src.name
    path.write_text(json.dumps(obj))
    return path


def _first_lane(obj) -> dict:
    segs = obj["lane_segments"]
    return next(iter(segs.values())) if isinstance(segs, dict) else segs[0]


def test_av2_lanes_far_away_or_kilometres_long_are_named_errors(tmp_path):
    path = _av2_map(tmp_path, lambda o: _first_lane(o)["centerline"][0].update(x=1e300))
    with pytest.raises(DataFormatError, match=r"\(field 'centerline'\): lane segment \S+: point 0 of centerline is "
                                              r"\[1e\+300, [^\]]+\]; expected metres within 1e\+09"):
        av2.read_av2_map(path)
    path = _av2_map(tmp_path, lambda o: _first_lane(o)["centerline"][-1].update(x=4e8))
    with pytest.raises(DataFormatError, match=r"centerline is 4(\.\d+)?e\+08 m long; expected at most 10000 m"):
        av2.read_av2_map(path)
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"lane_segments": {"\xe9": 1}}')
    with pytest.raises(DataFormatError, match=r"latin1\.json: not UTF-8 text"):
        av2.read_av2_map(path)


def test_a_sensor_map_boundary_kilometres_long_is_a_named_error(tmp_path):
    root = _root(sensor.DATASET_DIR)
    src = next((root / sensor.DATASET_DIR).glob("*/map/log_map_archive_*.json"))
    obj = json.loads(src.read_text())
    _first_lane(obj)["left_lane_boundary"][-1]["y"] = -7e8
    path = tmp_path / src.name
    path.write_text(json.dumps(obj))
    with pytest.raises(DataFormatError, match=r"\(field 'left_lane_boundary'\): lane segment \S+: left_lane_boundary "
                                              r"is 7(\.\d+)?e\+08 m long"):
        av2.read_av2_map(path)


def test_an_osm_road_edge_kilometres_long_or_a_huge_node_id_is_a_named_error(tmp_path):
    root = _root(osm.NAVMAP_DIR)
    obj = json.loads((root / osm.NAVMAP_DIR / "MIA.json").read_text())
    i = next(i for i, succ in enumerate(obj["adjacency"]) if succ)
    obj["nodes"][i]["x"] = 9e8  # its edges now span 9e8 m: the grid index would cover ~1e14 cells
    path = tmp_path / "MIA.json"
    path.write_text(json.dumps(obj))
    with pytest.raises(DataFormatError, match=rf"MIA\.json \(field 'adjacency\[{i}\]\[0\]'\): the edge from "
                                              rf"nodes\[{i}\] to nodes\[\d+\] is 9(\.\d+)?e\+08 m long; expected at "
                                              r"most 10000 m"):
        osm.read_road_graph(path)
    obj = json.loads((root / osm.NAVMAP_DIR / "MIA.json").read_text())
    obj["nodes"][0]["id"] = 10**30
    path.write_text(json.dumps(obj))
    with pytest.raises(DataFormatError, match=r"\(field 'nodes\[0\]\.id'\): node id 10{30}; expected an integer "
                                              r"\(64-bit\) or a string"):
        osm.read_road_graph(path)


def _sensor_slice(tmp_path, mutate) -> Path:
    """The first 60 sweeps of a real sensor log (annotations, poses, map), ``mutate(ann, pose)`` applied."""
    import pyarrow as pa
    import pyarrow.feather as feather

    root = _root(sensor.DATASET_DIR)
    src = root / sensor.DATASET_DIR / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
    ann = feather.read_table(src / "annotations.feather").to_pydict()
    pose = feather.read_table(src / "city_SE3_egovehicle.feather").to_pydict()
    keep = set(sorted(set(ann["timestamp_ns"]))[:60])
    rows = [i for i, t in enumerate(ann["timestamp_ns"]) if t in keep]
    ann = {c: [v[i] for i in rows] for c, v in ann.items()}
    mutate(ann, pose)
    log = tmp_path / src.name
    (log / "map").mkdir(parents=True)
    feather.write_feather(pa.table(ann), log / "annotations.feather")
    feather.write_feather(pa.table(pose), log / "city_SE3_egovehicle.feather")
    for m in (src / "map").glob("*.json"):
        shutil.copyfile(m, log / "map" / m.name)
    return log


def test_a_sensor_log_whose_sweeps_span_millions_of_steps_is_a_named_error(tmp_path):
    def far(ann, pose):  # the last sweep (and its pose) 11 days later: 9.5e6 s / 0.1 s, about 9.5e6 steps
        last = max(ann["timestamp_ns"])
        ann["timestamp_ns"] = [t + 950_000 * 10**9 if t == last else t for t in ann["timestamp_ns"]]
        pose["timestamp_ns"] = [t + 950_000 * 10**9 if t == last else t for t in pose["timestamp_ns"]]

    log = _sensor_slice(tmp_path, lambda a, p: None)
    assert sensor.read_sensor_log(log).num_steps == 60  # the slice itself is fine
    log = _sensor_slice(tmp_path / "far", far)
    with pytest.raises(DataFormatError, match=r"annotations\.feather \(field 'timestamp_ns'\): the sweeps span "
                                              r"9\.\d+e\+06 steps of 0\.1\d* s \(timestamp_ns \d+ to \d+\); expected "
                                              r"at most 10000"):
        sensor.read_sensor_log(log)

    def negative(ann, pose):
        ann["timestamp_ns"][0] = -ann["timestamp_ns"][0]

    log = _sensor_slice(tmp_path / "neg", negative)
    with pytest.raises(DataFormatError, match=r"\(field 'timestamp_ns'\): timestamp_ns -\d+ at row 0; expected "
                                              r"nanoseconds since the epoch"):
        sensor.read_sensor_log(log)


@pytest.mark.parametrize("value", ["1e300", "9007199254740993", "-1e17", "1000000001"])
def test_an_eth_ucy_id_beyond_1e9_is_a_named_error(tmp_path, value):
    """Ids are parsed as float64: 1e300 used to pass as an integer and wrap in astype(int64), and
    9007199254740993 reads as ...992 (beyond 2**53 float64 cannot tell them apart)."""
    src = _root(eth_ucy.SGAN_DIR) / eth_ucy.SGAN_DIR / "zara1" / "test" / "crowds_zara01.txt"
    lines = src.read_text().splitlines()[:40]
    cells = lines[4].split("\t")
    lines[4] = "\t".join([value] + cells[1:])
    path = tmp_path / "ids.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=rf"ids\.txt, line 5, column 1 \(field 'frame'\): found "
                                              rf"{re.escape(repr(float(value)))}; expected an integer frame id within "
                                              r"\+-1e\+09"):
        eth_ucy.read_sgan_txt(path)


# ============================================================================ row order elsewhere
def test_argoverse2_rows_in_any_order_give_the_same_target(tmp_path):
    """AV2 places every row by its own ``timestep``: the reversed file gives the same focal track history and
    future (neighbours come in first-appearance order, as documented; here they are compared as a set)."""
    import pyarrow.parquet as pq

    root = _root(av2.DATASET_DIR)
    src = next((root / av2.DATASET_DIR).glob("*/scenario_*.parquet"))
    table = pq.read_table(src)
    folder = tmp_path / src.parent.name
    folder.mkdir()
    pq.write_table(table.take(list(range(table.num_rows))[::-1]), folder / src.name)
    a = av2.load_argoverse2_scenario(src.parent, with_map=False)
    b = av2.load_argoverse2_scenario(folder, with_map=False)
    assert np.array_equal(a.agents[0], b.agents[0]) and np.array_equal(a.future, b.future)
    assert a.rotation == b.rotation and np.array_equal(a.origin, b.origin)
    assert sorted(r.tobytes() for r in a.agents[1:]) == sorted(r.tobytes() for r in b.agents[1:])


def test_eth_ucy_rows_in_any_order_give_the_same_windows(tmp_path):
    src = _root(eth_ucy.SGAN_DIR) / eth_ucy.SGAN_DIR / "zara1" / "test" / "crowds_zara01.txt"
    lines = src.read_text().splitlines()[:600]
    path = tmp_path / "reversed.txt"
    path.write_text("\n".join(lines[::-1]) + "\n")
    a = extract_windows(eth_ucy.read_sgan_txt(src)[:600], 10)
    b = extract_windows(eth_ucy.read_sgan_txt(path), 10)
    assert a.num_windows > 0
    for key in ("positions", "offsets", "window_frames", "agent_ids"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
