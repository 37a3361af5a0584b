"""Tests of the Argoverse 2 sensor-log loader (``pns_plugin.data.vehicle.av2_sensor``).

Hand-worked quaternion maths, the pose join end to end on a small synthetic log written with pyarrow,
every bad input of the real-maps issue (each a DataError naming the file, or a counted skip), and, on
the four real logs under ``$PNS_DATA_ROOT`` (skipped when it is not set): the MANIFEST's window
counts, the fixed split by log, and the pose-join sanity check — moving vehicles lie on their lanes.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.vehicle import argoverse2 as av2
from pns_plugin.data.vehicle import av2_sensor as sensor
from pns_plugin.data.vehicle.frame import to_target_frame

pa = pytest.importorskip("pyarrow", reason="pyarrow reads the Argoverse 2 feather files")
import pyarrow.feather as feather  # noqa: E402

DATA_ROOT = os.environ.get("PNS_DATA_ROOT")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py
#: MANIFEST.md of av2_sensor_tracks_with_maps: (vehicle windows, of which moving > 2 m), ego not added.
MANIFEST_WINDOWS = {
    "7fab2350-7eaf-3b7e-a39d-6937a4c1bede": (469, 205),
    "adcf7d18-0510-35b0-a2fa-b4cea13a6d76": (315, 92),
    "3b3570b4-7b0b-3268-a571-b0889dbf40b6": (628, 275),
    "3bffdcff-c3a7-38b6-a0f2-64196d130958": (711, 223),
}


def _yaw_q(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


# ---------------------------------------------------------------------------------------------
# Quaternions, hand-worked
# ---------------------------------------------------------------------------------------------


def test_quaternion_rotation_hand_worked():
    # 90° about z: (x, y, z) -> (-y, x, z); then + t.
    q90 = _yaw_q(math.pi / 2)
    assert sensor.quaternion_to_rotation(q90) == pytest.approx(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]), abs=1e-12)
    city = sensor.ego_to_city(np.array([[1.0, 0, 0], [2.0, 1.0, 0.5]]), np.stack([q90, q90]),
                              np.array([[10.0, 20, 0], [10.0, 20, 0]]))
    assert city == pytest.approx(np.array([[10.0, 21.0, 0.0], [9.0, 22.0, 0.5]]), abs=1e-12)
    # 180° about x: (x, y, z) -> (x, -y, -z).
    assert sensor.ego_to_city(np.array([[1.0, 2, 3]]), np.array([[0.0, 1, 0, 0]]), np.zeros((1, 3))) == \
        pytest.approx(np.array([[1.0, -2, -3]]), abs=1e-12)
    # 120° about (1, 1, 1)/√3, q = (½, ½, ½, ½): cycles the axes x -> y -> z -> x.
    rot = sensor.quaternion_to_rotation(np.array([0.5, 0.5, 0.5, 0.5]))
    assert rot @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)
    assert rot @ np.array([0, 1.0, 0]) == pytest.approx([0, 0, 1], abs=1e-12)
    assert rot @ np.array([0, 0, 1.0]) == pytest.approx([1, 0, 0], abs=1e-12)
    # A scaled quaternion is normalised first.
    assert sensor.quaternion_to_rotation(2 * q90) == pytest.approx(sensor.quaternion_to_rotation(q90))


def test_quaternion_yaw_composition_hand_worked():
    # Pose yaw 90° ⊗ box yaw 30° = 120°; 170° ⊗ 20° = 190° = −170° (wrapped).
    q = sensor.quaternion_multiply(_yaw_q(math.radians(90)), _yaw_q(math.radians(30)))
    assert q == pytest.approx(_yaw_q(math.radians(120)), abs=1e-12)
    assert math.degrees(sensor.quaternion_yaw(q)) == pytest.approx(120.0)
    q = sensor.quaternion_multiply(_yaw_q(math.radians(170)), _yaw_q(math.radians(20)))
    assert math.degrees(sensor.quaternion_yaw(q)) == pytest.approx(-170.0)
    # Non-commutative: 90° about z then 90° about x differs from the reverse order.
    qx = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0])
    a = sensor.quaternion_multiply(_yaw_q(math.pi / 2), qx)
    b = sensor.quaternion_multiply(qx, _yaw_q(math.pi / 2))
    assert not np.allclose(a, b)
    # a = Rz(90°)·Rx(90°): the box's x axis stays on the ego's x axis, then turns to +y: yaw 90°.
    assert math.degrees(sensor.quaternion_yaw(a)) == pytest.approx(90.0)


# ---------------------------------------------------------------------------------------------
# A small synthetic log written with pyarrow
# ---------------------------------------------------------------------------------------------

SWEEPS = 60
T0 = 315_000_000_000_000_000
DT = 100_000_000  # 0.1 s


def _tables(sweeps: int = SWEEPS):
    """Ego drives +y from (100, 50) at 10 m/s facing +y (yaw 90°). Box "car" is 5 m ahead of the ego
    (ego frame (5, 0)), box "side" 3 m to its left ((0, 3)); "cone" is a static bollard."""
    ann = {c: [] for c in sensor.ANNOTATION_COLUMNS}
    pose = {c: [] for c in sensor.POSE_COLUMNS}
    qe = _yaw_q(math.pi / 2)
    for k in range(sweeps):
        ts = T0 + k * DT
        for pk in range(20):  # 200 Hz poses; the sweep's pose is the one at the exact timestamp
            pt = ts + pk * 5_000_000
            y = 50.0 + 10.0 * (pt - T0) / 1e9
            for c, v in zip(sensor.POSE_COLUMNS, (pt, *qe, 100.0, y, 0.0), strict=True):
                pose[c].append(v)
        for uuid, cat, (x, y) in (("car", "REGULAR_VEHICLE", (5.0, 0.0)), ("side", "BUS", (0.0, 3.0)),
                                  ("cone", "BOLLARD", (8.0 - k, -4.0))):
            for c, v in zip(sensor.ANNOTATION_COLUMNS, (ts, uuid, cat, 1.0, 0.0, 0.0, 0.0, x, y, 0.0), strict=True):
                ann[c].append(v)
    return ann, pose


def _map(lane_segments=None) -> dict:
    if lane_segments is None:
        # Lane along +y under the ego's path x = 100 (boundaries at x = 98.25 and 101.75), another at x = 97.
        lane_segments = {
            "1": {"id": 1, "is_intersection": False, "lane_type": "VEHICLE",
                  "left_lane_boundary": [{"x": 98.25, "y": 40.0, "z": 0}, {"x": 98.25, "y": 140.0, "z": 0}],
                  "right_lane_boundary": [{"x": 101.75, "y": 40.0, "z": 0}, {"x": 101.75, "y": 90.0, "z": 0},
                                          {"x": 101.75, "y": 140.0, "z": 0}]},
            "2": {"id": 2, "is_intersection": True, "lane_type": "BUS",
                  "left_lane_boundary": [{"x": 95.5, "y": 40.0, "z": 0}, {"x": 95.5, "y": 140.0, "z": 0}],
                  "right_lane_boundary": [{"x": 98.5, "y": 40.0, "z": 0}, {"x": 98.5, "y": 140.0, "z": 0}]},
        }
    return {"lane_segments": lane_segments, "pedestrian_crossings": {}, "drivable_areas": {}}


def write_log(folder: Path, ann=None, pose=None, amap=None, name="annotations.feather") -> Path:
    base_ann, base_pose = _tables()
    folder.mkdir(parents=True, exist_ok=True)
    feather.write_feather(pa.table(base_ann if ann is None else ann), folder / name)
    feather.write_feather(pa.table(base_pose if pose is None else pose), folder / "city_SE3_egovehicle.feather")
    (folder / "map").mkdir(exist_ok=True)
    text = amap if isinstance(amap, str) else json.dumps(_map() if amap is None else amap)
    (folder / "map" / f"log_map_archive_{folder.name}____PIT_city_1.json").write_text(text)
    return folder


def test_synthetic_log_pose_join_end_to_end(tmp_path):
    log = sensor.read_sensor_log(write_log(tmp_path / "syn"))
    assert log.city == "PIT" and log.num_steps == SWEEPS and log.ego_added
    assert list(log.track_ids) == ["car", "side", "cone", sensor.EGO_TRACK_ID]
    k = np.arange(SWEEPS)
    ego_y = 50.0 + 1.0 * k
    # Facing +y: ego-frame x (forward) is city +y, ego-frame y (left) is city −x.
    assert log.positions[0] == pytest.approx(np.stack([np.full(SWEEPS, 100.0), ego_y + 5], 1))
    assert log.positions[1] == pytest.approx(np.stack([np.full(SWEEPS, 97.0), ego_y], 1))
    assert log.positions[3] == pytest.approx(np.stack([np.full(SWEEPS, 100.0), ego_y], 1))
    assert log.yaws[:2] == pytest.approx(np.full((2, SWEEPS), math.pi / 2))
    assert log.mask.all()
    # Vehicles: car, side (BUS), ego; the bollard is a neighbour only. One run of 60 steps: windows start
    # at 0 and 10 (0 + 50 <= 60, 10 + 50 <= 60), "now" = 19 and 29.
    windows = sensor.target_windows(log)
    assert windows == [(0, 19), (0, 29), (1, 19), (1, 29), (3, 19), (3, 29)]
    assert sensor.moving_windows(log, windows) == 6
    samples = sensor.log_samples(log, av2.read_av2_map(log.map_path))
    s = samples[0]
    assert s.sample_id == "syn:car@19" and s.agents.shape == (4, 20, 2) and s.future.shape == (30, 2)
    # Target frame: heading +y stays +y; the bus 3 m to the ego's left is 3 m left of the ego, i.e. at
    # x = −3 relative to the car's lane, 5 m behind the car.
    assert s.agents[0, -1].tolist() == [0.0, 0.0]
    assert s.future[-1] == pytest.approx([0.0, 30.0], abs=1e-5)
    assert s.agents[1, -1] == pytest.approx([-3.0, -5.0], abs=1e-5)
    assert list(s.agent_type) == [0, 0, 3, 0]
    # Lanes: the centre line of lane 1 is x = 100 (the midpoint of 98.25 and 101.75) → x = 0 here.
    lane1 = s.lanes[(s.lane_attrs[:, 0] == -1)]
    assert np.abs(lane1[..., 0][s.lane_mask[s.lane_attrs[:, 0] == -1]]).max() < 1e-4
    assert set(np.unique(s.lane_attrs[:, 0])) == {-1.0, 1.0}


def test_dropped_sweep_leaves_a_masked_step(tmp_path):
    ann, pose = _tables()
    keep = [i for i, ts in enumerate(ann["timestamp_ns"]) if ts != T0 + 30 * DT]
    ann = {c: [v[i] for i in keep] for c, v in ann.items()}
    log = sensor.read_sensor_log(write_log(tmp_path / "gap", ann=ann))
    assert log.num_steps == SWEEPS and not log.mask[:, 30].any() and log.mask[:, 29].all()
    assert sensor.target_windows(log) == []  # runs of 30 and 29 steps: no 50-step window crosses the gap


def test_log_with_ego_annotations_is_not_given_a_second_ego(tmp_path):
    ann, _ = _tables()
    for k in range(SWEEPS):
        for c, v in zip(sensor.ANNOTATION_COLUMNS, (T0 + k * DT, "e", "EGO_VEHICLE", 1.0, 0, 0, 0, 0.0, 0.0, 0.0),
                        strict=True):
            ann[c].append(v)
    log = sensor.read_sensor_log(write_log(tmp_path / "ego", ann=ann, name="annotations_with_ego.feather"))
    assert not log.ego_added and list(log.track_ids) == ["car", "side", "cone", "e"]
    assert log.positions[3] == pytest.approx(log.positions[0] - [0, 5])


# ---------------------------------------------------------------------------------------------
# Bad input: each a DataError naming the file, or a counted skip
# ---------------------------------------------------------------------------------------------


def _drop(table: dict, column: str) -> dict:
    return {c: v for c, v in table.items() if c != column}


def _set(table: dict, column: str, row: int, value) -> dict:
    out = {c: list(v) for c, v in table.items()}
    out[column][row] = value
    return out


def test_annotation_file_without_its_columns(tmp_path):
    ann, _ = _tables()
    folder = write_log(tmp_path / "nocol", ann=_drop(ann, "tx_m"))
    with pytest.raises(DataFormatError, match=r"nocol/annotations\.feather \(field 'tx_m'\): missing column\(s\) "
                                              r"tx_m of the annotation table"):
        sensor.read_sensor_log(folder)


def test_pose_table_without_its_columns_or_missing_timestamps(tmp_path):
    _, pose = _tables()
    folder = write_log(tmp_path / "nots", pose=_drop(pose, "timestamp_ns"))
    with pytest.raises(DataFormatError, match=r"city_SE3_egovehicle\.feather.*missing column\(s\) timestamp_ns"):
        sensor.read_sensor_log(folder)
    # Drop the pose of sweep 7: the annotation timestamp has no exact match.
    keep = [i for i, ts in enumerate(pose["timestamp_ns"]) if ts != T0 + 7 * DT]
    folder = write_log(tmp_path / "gap", pose={c: [v[i] for i in keep] for c, v in pose.items()})
    with pytest.raises(DataFormatError, match=rf"gap/city_SE3_egovehicle\.feather \(field 'timestamp_ns'\): 1 of the "
                                              rf"{SWEEPS} annotation timestamps have no pose \(first: timestamp_ns "
                                              rf"{T0 + 7 * DT} of annotations\.feather row 21\)"):
        sensor.read_sensor_log(folder)
    # A pose timestamp held twice.
    dup = {c: list(v) + [v[0]] for c, v in pose.items()}
    with pytest.raises(DataFormatError, match=r"city_SE3_egovehicle\.feather.*one pose per timestamp"):
        sensor.read_sensor_log(write_log(tmp_path / "dup", pose=dup))


def test_map_without_lane_segments_or_lanes_without_boundaries(tmp_path):
    folder = write_log(tmp_path / "nomap", amap={"drivable_areas": {}})
    log = sensor.read_sensor_log(folder)  # the tracks do not need the map
    with pytest.raises(DataFormatError, match=r"log_map_archive_nomap____PIT_city_1\.json: no 'lane_segments' key"):
        av2.read_av2_map(log.map_path)
    with pytest.raises(DataFormatError, match=r"lane segment 5: no 'centerline' and no 'left_lane_boundary'"):
        av2.read_av2_map(sensor.read_sensor_log(write_log(tmp_path / "nob", amap=_map(
            {"5": {"id": 5, "left_lane_boundary": []}}))).map_path)
    with pytest.raises(DataFormatError, match=r"\.json, line 1, column 2: invalid JSON"):
        av2.read_av2_map(sensor.read_sensor_log(write_log(tmp_path / "badjson", amap="{oops")).map_path)
    # A lane with a NaN boundary point or a single-point boundary is left out and counted.
    segs = _map()["lane_segments"]
    segs["3"] = {"id": 3, "left_lane_boundary": [{"x": float("nan"), "y": 1, "z": 0}, {"x": 1, "y": 2, "z": 0}],
                 "right_lane_boundary": [{"x": 0, "y": 1, "z": 0}, {"x": 0, "y": 2, "z": 0}]}
    segs["4"] = {"id": 4, "left_lane_boundary": [{"x": 0, "y": 1, "z": 0}],
                 "right_lane_boundary": [{"x": 0, "y": 1, "z": 0}, {"x": 0, "y": 2, "z": 0}]}
    folder = write_log(tmp_path / "nanlane", amap=_map(segs))
    amap = av2.read_av2_map(sensor.read_sensor_log(folder).map_path)
    assert amap.lane_ids == ["1", "2"] and amap.skipped_lanes == 2
    samples, report = sensor.load_av2_sensor("all", tmp_path / "nanlane", use_cache=False, progress=False)
    assert len(samples) == 6 and report.skipped == {"unusable_lane_segment": 2}
    assert "nanlane" in report.examples["unusable_lane_segment"][0]


def test_nan_positions_and_bad_quaternions(tmp_path):
    ann, pose = _tables()
    with pytest.raises(DataFormatError, match=r"nan/annotations\.feather \(field 'ty_m'\): NaN or infinite value in "
                                              r"column ty_m at row 4"):
        sensor.read_sensor_log(write_log(tmp_path / "nan", ann=_set(ann, "ty_m", 4, float("nan"))))
    with pytest.raises(DataFormatError, match=r"city_SE3_egovehicle\.feather \(field 'tx_m'\): NaN or infinite value "
                                              r"in column tx_m at row 2"):
        sensor.read_sensor_log(write_log(tmp_path / "inf", pose=_set(pose, "tx_m", 2, float("inf"))))
    with pytest.raises(DataFormatError, match=r"null value in column tx_m at row 1"):
        sensor.read_sensor_log(write_log(tmp_path / "null", ann=_set(ann, "tx_m", 1, None)))
    with pytest.raises(DataFormatError, match=r"beyond 1e\+09 m"):
        sensor.read_sensor_log(write_log(tmp_path / "huge", ann=_set(ann, "tx_m", 0, 1e12)))
    with pytest.raises(DataFormatError, match=r"at row 3 has norm 0; expected a unit quaternion"):
        sensor.read_sensor_log(write_log(tmp_path / "zeroq", ann=_set(_set(ann, "qw", 3, 0.0), "qx", 3, 0.0)))
    with pytest.raises(DataFormatError, match=r"column timestamp_ns has type double; expected integer"):
        sensor.read_sensor_log(write_log(tmp_path / "fts", ann=dict(ann, timestamp_ns=[float(t) for t in
                                                                        ann["timestamp_ns"]])))


def test_duplicates_wrong_rate_and_unreadable_files(tmp_path):
    ann, _ = _tables()
    dup = {c: list(v) + [v[0]] for c, v in ann.items()}
    with pytest.raises(DataFormatError, match=r"track car twice at timestamp_ns .* \(rows 0 and 180\)"):
        sensor.read_sensor_log(write_log(tmp_path / "dup", ann=dup))
    slow = dict(ann, timestamp_ns=[T0 + (ts - T0) * 5 for ts in ann["timestamp_ns"]])  # 2 Hz sweeps
    _, pose = _tables()
    pose5 = dict(pose, timestamp_ns=[T0 + (ts - T0) * 5 for ts in pose["timestamp_ns"]])
    with pytest.raises(DataFormatError, match=r"sweeps are 0\.5 s apart \(median\); expected 10 Hz"):
        sensor.read_sensor_log(write_log(tmp_path / "slow", ann=slow, pose=pose5))
    folder = write_log(tmp_path / "bytes")
    (folder / "annotations.feather").write_bytes(b"not an arrow file at all")
    with pytest.raises(DataFormatError, match=r"bytes/annotations\.feather: not a readable Arrow/feather file"):
        sensor.read_sensor_log(folder)


def test_missing_files_and_empty_folders(tmp_path):
    folder = write_log(tmp_path / "root" / "nopose")
    (folder / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(DataRootError, match=r"no ego-pose table .*nopose/city_SE3_egovehicle\.feather"):
        sensor.read_sensor_log(folder)
    (tmp_path / "empty").mkdir()
    with pytest.raises(EmptySplitError, match=r"folder .*empty: no Argoverse 2 sensor log found"):
        sensor.load_av2_sensor("all", tmp_path / "empty", use_cache=False, progress=False)
    with pytest.raises(DataRootError, match=r"no ego-pose table .*nopose/city_SE3_egovehicle\.feather"):
        sensor.load_av2_sensor("all", tmp_path / "root", use_cache=False, progress=False, strict=True)
    (folder / "annotations.feather").unlink()
    (folder / "city_SE3_egovehicle.feather").write_bytes(b"")
    with pytest.raises(DataRootError, match=r"no annotations\*\.feather in log folder .*nopose"):
        sensor.load_av2_sensor("all", tmp_path / "root", use_cache=False, progress=False, strict=True)
    # A map-less log: an error naming the fix with the map, a map-free sample without it.
    folder = write_log(tmp_path / "nomap" / "syn")
    (folder / "map" / "log_map_archive_syn____PIT_city_1.json").unlink()
    with pytest.raises(DataRootError, match=r"no map/log_map_archive_\*\.json in log folder .*syn; pass with_map="):
        sensor.load_av2_sensor("all", tmp_path / "nomap", use_cache=False, progress=False, strict=True)
    samples, _ = sensor.load_av2_sensor("all", tmp_path / "nomap", with_map=False, use_cache=False, progress=False)
    assert len(samples) == 6 and all(s.lanes is None for s in samples)


def test_a_broken_log_is_a_counted_skip_and_the_cache_round_trips(tmp_path):
    root = tmp_path / "root"
    write_log(root / "good")
    ann, _ = _tables()
    write_log(root / "bad", ann=_drop(ann, "category"))
    samples, report = sensor.load_av2_sensor("all", root, cache_dir=tmp_path / "cache", progress=False)
    assert len(samples) == 6 and report.num_inputs == 2 and report.skipped == {"bad_format": 1}
    assert "bad/annotations.feather" in report.examples["bad_format"][0] and "category" in report.examples[
        "bad_format"][0]
    again, cached = sensor.load_av2_sensor("all", root, cache_dir=tmp_path / "cache", progress=False)
    assert cached.from_cache and cached.skipped == report.skipped and len(again) == 6
    for a, b in zip(samples, again, strict=True):
        assert a.sample_id == b.sample_id and np.array_equal(a.agents, b.agents) and np.array_equal(a.lanes, b.lanes)
    # Changing a file changes the key: the cache is not reused.
    write_log(root / "bad")
    fresh, rep = sensor.load_av2_sensor("all", root, cache_dir=tmp_path / "cache", progress=False)
    assert not rep.from_cache and len(fresh) == 12 and rep.num_skipped == 0
    with pytest.raises(DataFormatError, match="category"):
        write_log(root / "bad", ann=_drop(ann, "category"))
        sensor.load_av2_sensor("all", root, use_cache=False, progress=False, strict=True)


def test_split_rule_and_choices():
    assert {sensor.log_split(k) for k in sensor.LOG_SPLITS} == {"train", "val", "test"}
    assert sensor.log_split("7fab2350-7eaf-3b7e-a39d-6937a4c1bede") == "test"
    assert sensor.log_split("adcf7d18-0510-35b0-a2fa-b4cea13a6d76") == "val"
    assert sensor.log_split("some-other-log") in ("train", "val", "test")
    with pytest.raises(InvalidChoiceError, match="unknown split 'dev'"):
        sensor.split_log_dirs("dev", "/")
    with pytest.raises(InvalidChoiceError, match="osm_navmap"):
        sensor._load_split(type("S", (), {"map": "osm_navmap", "data_root": None, "rate_hz": 10, "limit": None})(),
                           "test", False)


def test_fuzzed_annotation_tables_raise_data_errors_or_load(tmp_path):
    """Random cell corruption of the synthetic log: a DataError naming a file of the log, or a valid log."""
    rng = np.random.default_rng(0)
    base, _ = _tables(sweeps=52)
    values = [float("nan"), float("inf"), -1e300, 0.0, 1e9 + 1, None, 2.0]
    for trial in range(40):
        ann = {c: list(v) for c, v in base.items()}
        for _ in range(int(rng.integers(1, 4))):
            col = sensor.ANNOTATION_COLUMNS[int(rng.integers(3, len(sensor.ANNOTATION_COLUMNS)))]
            ann[col][int(rng.integers(len(ann[col])))] = values[int(rng.integers(len(values)))]
        if rng.random() < 0.2:
            ann = _drop(ann, sensor.ANNOTATION_COLUMNS[int(rng.integers(len(sensor.ANNOTATION_COLUMNS)))])
        folder = tmp_path / f"f{trial}"
        try:
            write_log(folder, ann=ann)
            log = sensor.read_sensor_log(folder)
        except DataError as exc:
            assert str(folder) in str(exc)
            continue
        assert np.isfinite(log.positions).all() and np.isfinite(log.yaws).all()
        for s in sensor.log_samples(log, None):
            assert np.isfinite(s.agents).all() and np.isfinite(s.future).all()


# ---------------------------------------------------------------------------------------------
# The four real logs
# ---------------------------------------------------------------------------------------------


def _real_dirs():
    return sensor.split_log_dirs("all", DATA_ROOT)


@needs_data
def test_real_logs_window_counts_match_the_manifest_and_the_split_sizes():
    by_split: dict[str, list[int]] = {"train": [0, 0], "val": [0, 0], "test": [0, 0]}
    dirs = _real_dirs()
    assert sorted(d.name for d in dirs) == sorted(MANIFEST_WINDOWS)
    for d in dirs:
        plain = sensor.read_sensor_log(d, add_ego=False)
        w = sensor.target_windows(plain)
        assert (len(w), sensor.moving_windows(plain, w)) == MANIFEST_WINDOWS[d.name]
        assert plain.num_steps in (156, 157) and plain.city in ("PIT", "MIA")
        log = sensor.read_sensor_log(d)
        w = sensor.target_windows(log)
        # The added ego (7fab2350, adcf7d18) spans all 156 sweeps: 11 more windows.
        assert len(w) - MANIFEST_WINDOWS[d.name][0] == (11 if log.ego_added else 0)
        counts = by_split[sensor.log_split(d.name)]
        counts[0] += len(w)
        counts[1] += sensor.moving_windows(log, w)
    assert {k: tuple(v) for k, v in by_split.items()} == sensor.SPLIT_SIZES


def _point_to_polyline_distance(points: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    """``[N]`` distance of each point to the nearest segment of any polyline."""
    a = np.concatenate([line[:-1] for line in lines])
    b = np.concatenate([line[1:] for line in lines])
    ab = b - a
    t = np.clip(np.einsum("nsk,sk->ns", points[:, None] - a[None], ab) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None] - closest) ** 2).sum(-1)).min(axis=1)


@needs_data
def test_real_logs_moving_vehicles_lie_on_their_lanes():
    """The pose join is right: moving vehicles are a median < 2 m from the nearest lane centre line of
    their log's map (MANIFEST: 0.43–0.86 m); without the transform they are kilometres away."""
    for d in _real_dirs():
        log = sensor.read_sensor_log(d)
        amap = av2.read_av2_map(log.map_path)
        lines, _ = amap.select(("VEHICLE", "BUS"))
        moving = []
        for i in np.flatnonzero(log.is_vehicle):
            pts = log.positions[i][log.mask[i]]
            if len(pts) > 1 and np.hypot(*(pts[-1] - pts[0])) > 10:
                moving.append(pts[::5])
        pts = np.concatenate(moving)
        median = float(np.median(_point_to_polyline_distance(pts, lines)))
        assert median < 2.0, f"{d.name}: moving vehicles a median {median:.2f} m from the lanes"
        ego_frame = feather.read_table(log.annotation_path, columns=["tx_m", "ty_m"])
        raw = np.stack([ego_frame.column(c).to_numpy() for c in ("tx_m", "ty_m")], 1)[::50]
        assert float(np.median(_point_to_polyline_distance(raw, lines))) > 100.0


@pytest.fixture(scope="module")
def test_split(dataset_dir):
    dataset_dir(sensor.DATASET_DIR)
    return sensor.load_av2_sensor("test", DATA_ROOT, use_cache=False, progress=False)


@needs_data
def test_real_test_split_samples(test_split):
    samples, report = test_split
    assert len(samples) == sensor.SPLIT_SIZES["test"][0] and report.num_skipped == 0 and report.num_inputs == 1
    assert {s.sample_id.split(":")[0] for s in samples} == {"7fab2350-7eaf-3b7e-a39d-6937a4c1bede"}
    for s in samples[::25]:
        assert s.agents.shape[1:] == (20, 2) and s.future.shape == (30, 2) and s.future_mask.all()
        assert s.agent_mask[0].all() and s.agents[0, -1].tolist() == [0.0, 0.0]
        assert s.lanes is not None and s.lanes.shape[1:] == (10, 2) and s.num_lanes > 0
    # Moving targets start on a lane: the target's "now" (the origin) is near a lane centre line.
    near = []
    for s in samples:
        if np.hypot(*s.future[-1]) > 10 and s.num_lanes:
            lines = [lane[m] for lane, m in zip(s.lanes, s.lane_mask, strict=True) if m.sum() >= 2]
            near.append(float(_point_to_polyline_distance(np.zeros((1, 2)), lines)[0]))
    assert len(near) > 100 and float(np.median(near)) < 1.5
    # Every target is a vehicle; the sample frames are consistent with the log's city frame.
    log = sensor.read_sensor_log(Path(DATA_ROOT) / sensor.DATASET_DIR / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
    s = samples[0]
    _, track, now = s.sample_id.replace("@", ":").split(":")
    row = list(log.track_ids).index(track)
    assert log.is_vehicle[row]
    local = to_target_frame(log.positions[row, int(now) + 1 : int(now) + 31], s.origin, s.rotation)
    assert local == pytest.approx(s.future, abs=1e-4)


@needs_data
def test_train_and_test_logs_are_disjoint_and_the_registry_card(monkeypatch, tmp_path):
    from pns_plugin.data.catalog import get_dataset
    from pns_plugin.data.registry import backbone_horizon, load_split
    from pns_plugin.data.spec import DataSpec

    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path))
    train = {d.name for d in sensor.split_log_dirs("train", DATA_ROOT)}
    val = {d.name for d in sensor.split_log_dirs("val", DATA_ROOT)}
    test = {d.name for d in sensor.split_log_dirs("test", DATA_ROOT)}
    assert len(train) == 2 and len(val) == 1 and len(test) == 1 and not (train & test) and not (train & val)
    spec = DataSpec("av2_sensor", map=None, data_root=DATA_ROOT)
    assert backbone_horizon(spec) == (20, 30)
    assert backbone_horizon(DataSpec("av2_sensor", rate_hz=2)) == (5, 6)
    samples = load_split(spec, "val", progress=False)
    assert len(samples) == sensor.SPLIT_SIZES["val"][0] and all(s.lanes is None for s in samples)
    card = get_dataset("av2_sensor").card(spec)
    assert "test = 7fab2350" in card["split_rule"] and card["map"] == "none" and "not a benchmark" in card["note"]
    assert card["split_sizes"]["test"] == {"windows": 480, "moving_more_than_2m": 216}


@needs_data
def test_real_sample_renders_with_its_lanes(test_split, tmp_path):
    from pns_plugin.apps.viz import new_figure, plot_scene, save_figure

    samples, _ = test_split
    s = max(samples, key=lambda x: np.hypot(*x.future[-1]))
    fig, ax = new_figure()
    for lane, m in zip(s.lanes, s.lane_mask, strict=True):
        ax.plot(lane[m, 0], lane[m, 1], color="#2ca02c", lw=0.6)
    obs = np.where(s.agent_mask[..., None], s.agents, np.nan)
    future = np.full((s.num_agents, s.future_len, 2), np.nan)
    future[0] = s.future
    plot_scene(ax, obs, future, title=s.sample_id)
    path = save_figure(fig, tmp_path / "av2_sensor.png")
    assert Path(path).stat().st_size > 10_000
