"""Tests of the Argoverse 2 split loader: every scenario of both folders, ``targets="focal"`` (official
5 s + 6 s) and ``"all"`` (2 s + 3 s windows of every vehicle), the inference-only test scenario, the
split rule, ``DataSpec.map``, the cache, and the boundary-midpoint centre lines of sensor-style maps.

Real-data tests read ``$PNS_DATA_ROOT`` (``av2_motion_forecasting_sample/`` and
``av2_motion_forecasting_more/``) and are skipped when it is not set.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pns_plugin.data.errors import DataFormatError, EmptySplitError, InvalidChoiceError
from pns_plugin.data.vehicle import argoverse2 as av2
from pns_plugin.data.vehicle.dataset import collate_vehicle

pytest.importorskip("pyarrow", reason="pyarrow reads the Argoverse 2 parquet files")

DATA_ROOT = os.environ.get("PNS_DATA_ROOT")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py
TEST_SCENARIO = "0a0af725-fbc3-41de-b969-3be718f694e2"
VAL_SCENARIO = "00a0ec58-1fb9-4a2b-bfd7-f4e5da7a9eff"


# ---------------------------------------------------------------------------------------------
# Pure functions
# ---------------------------------------------------------------------------------------------


def test_boundary_midline_hand_worked():
    left = np.array([[0.0, 4.0], [10.0, 4.0]])
    right = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    mid = av2.boundary_midline(left, right)
    assert mid.shape == (11, 2)  # ⌈10 m / 1 m⌉ + 1 points
    assert mid == pytest.approx(np.stack([np.linspace(0, 10, 11), np.full(11, 2.0)], 1))
    # A quarter circle: boundaries of radius 9 and 11 about the origin → the midline has radius 10.
    a = np.linspace(0, np.pi / 2, 7)
    inner, outer = 9 * np.stack([np.cos(a), np.sin(a)], 1), 11 * np.stack([np.cos(a), np.sin(a)], 1)
    mid = av2.boundary_midline(outer, inner)
    assert np.hypot(*mid.T) == pytest.approx(np.full(len(mid), 10.0), abs=0.15)
    assert mid[0] == pytest.approx([10, 0]) and mid[-1] == pytest.approx([0, 10], abs=1e-9)


def test_run_windows_hand_worked():
    mask = np.zeros((3, 120), dtype=bool)
    mask[0, :110] = True  # one run of 110 → starts 0, 10, …, 60 → nows 19 … 79
    mask[1, 5:60] = True  # a run of 55 → start 5 (now 24)
    mask[1, 61:111] = True  # a run of exactly 50 → start 61 (now 80)
    mask[2, :] = True  # not eligible
    got = av2.run_windows(mask, np.array([True, True, False]))
    assert got == [(0, n) for n in range(19, 80, 10)] + [(1, 24), (1, 80)]
    with pytest.raises(ValueError, match="window_stride"):
        av2.run_windows(mask, np.ones(3, bool), window_stride=0)


def test_scenario_split_rule():
    assert av2.scenario_split(Path("x/train/0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca")) == "train"
    assert av2.scenario_split(Path("whatever/0a1e6f0a-1817-4a98-b02e-db8c9327d151")) == "train"
    assert av2.scenario_split(Path(f"x/val/{VAL_SCENARIO}")) == "test"
    assert av2.scenario_split(Path(f"x/test/{TEST_SCENARIO}")) == "test"
    assert av2.scenario_split(Path("root/val/abc")) == "test"
    assert av2.scenario_split(Path("root/train/abc")) == "train"
    assert av2.scenario_split(Path("root/abc")) == "train"
    assert "no val scenario" in av2.SPLIT_RULE


def test_sensor_style_map_without_centerlines(tmp_path):
    segs = {"1": {"id": 1, "is_intersection": True, "lane_type": "BIKE",
                  "left_lane_boundary": [{"x": 0, "y": 2, "z": 1}, {"x": 30, "y": 2, "z": 1}],
                  "right_lane_boundary": [{"x": 0, "y": 0, "z": 1}, {"x": 30, "y": 0, "z": 1}]},
            "2": {"id": 2, "centerline": [{"x": 0, "y": 5, "z": 0}, {"x": 1, "y": 5, "z": 0}]}}
    path = tmp_path / "log_map_archive_x.json"
    path.write_text(json.dumps({"lane_segments": segs}))
    amap = av2.read_av2_map(path)
    assert amap.lane_ids == ["1", "2"] and amap.lane_types == ["BIKE", ""]
    assert amap.centerlines[0][:, 1] == pytest.approx(1.0) and amap.attrs[0].tolist() == [1, 0, 0]
    path.write_text(json.dumps({"lane_segments": [{"id": 7, "right_lane_boundary": [{"x": 0, "y": 0}]}]}))
    with pytest.raises(DataFormatError, match=r"lane segment 7: no 'centerline' and no 'left_lane_boundary'"):
        av2.read_av2_map(path)
    path.write_text(json.dumps({"lane_segments": [{"id": 8, "left_lane_boundary": 3, "right_lane_boundary": []}]}))
    with pytest.raises(DataFormatError, match=r"lane segment 8: bad left_lane_boundary"):
        av2.read_av2_map(path)
    path.write_text(json.dumps({"lane_segments": [3]}))
    with pytest.raises(DataFormatError, match=r"a lane segment is a int; expected an object"):
        av2.read_av2_map(path)


def test_map_near_keeps_exactly_the_lanes_the_extent_can_reach(tmp_path):
    from pns_plugin.data.vehicle.lanes import lane_segments
    from pns_plugin.data.vehicle.sample import Extent

    rng = np.random.default_rng(0)
    lines = [rng.uniform(-300, 300, 2) + np.cumsum(rng.normal(0, 5, (8, 2)), 0) for _ in range(200)]
    amap = av2.Av2Map("m", [str(i) for i in range(200)], [""] * 200, lines, np.zeros((200, 3), np.float32))
    origin, extent = np.array([10.0, -20.0]), Extent()
    near, attrs = amap.near(origin, extent)
    assert 0 < len(near) < 200 and len(attrs) == len(near)
    for rot in (0.0, 1.0, 2.5):
        full = lane_segments(lines, amap.attrs, origin, rot, extent)
        part = lane_segments(near, attrs, origin, rot, extent)
        assert all(np.array_equal(a, b) for a, b in zip(full, part, strict=True))


# ---------------------------------------------------------------------------------------------
# The real scenarios
# ---------------------------------------------------------------------------------------------


@needs_data
def test_focal_protocol_split_sizes_and_the_inference_only_test_scenario():
    train, rep = av2.load_argoverse2_split("train", DATA_ROOT, targets="focal", use_cache=False, progress=False)
    test, trep = av2.load_argoverse2_split("test", DATA_ROOT, targets="focal", use_cache=False, progress=False)
    sizes = av2.BUNDLED_SPLIT_SIZES["focal"]
    assert len(train) == sizes["train"] == 2 and len(test) == sizes["test"] == 1
    assert rep.num_skipped == 0 and trep.num_inputs == 2 and trep.skipped == {"inference_only": 1}
    assert TEST_SCENARIO in trep.examples["inference_only"][0]
    assert test[0].sample_id == VAL_SCENARIO
    for s in train + test:
        assert s.agents.shape[1:] == (50, 2) and s.future.shape == (60, 2) and s.future_mask.all()
        assert s.agent_mask[0].all() and s.lanes is not None and s.num_lanes > 10
    assert not {s.sample_id for s in train} & {s.sample_id for s in test}
    # The test scenario still builds an inference sample: 50 observed steps and no future.
    inference = av2.load_argoverse2_scenario(Path(DATA_ROOT) / "av2_motion_forecasting_more" / "test" / TEST_SCENARIO,
                                             obs_steps=50, pred_steps=60)
    assert inference.agent_mask[0].all() and not inference.future_mask.any()
    with pytest.raises(EmptySplitError, match=r"split 'val'.*no scenario in this split; the split rule is"):
        av2.load_argoverse2_split("val", DATA_ROOT, use_cache=False, progress=False)


@needs_data
def test_all_targets_windows_every_vehicle():
    train, rep = av2.load_argoverse2_split("train", DATA_ROOT, targets="all", use_cache=False, progress=False)
    test, trep = av2.load_argoverse2_split("test", DATA_ROOT, targets="all", use_cache=False, progress=False)
    # MANIFESTs: train 33 (0a0a2bb7) + 74 (the fixture); test 87 (00a0ec58) + 5 (0a0af725, inside its 5 s).
    assert len(train) == av2.BUNDLED_SPLIT_SIZES["all"]["train"] == 107
    assert len(test) == av2.BUNDLED_SPLIT_SIZES["all"]["test"] == 92
    assert rep.num_skipped == 0 and trep.num_skipped == 0
    per_scenario = {}
    for s in test:
        per_scenario[s.sample_id.split(":")[0]] = per_scenario.get(s.sample_id.split(":")[0], 0) + 1
    assert per_scenario == {VAL_SCENARIO: 87, TEST_SCENARIO: 5}
    assert len({s.sample_id for s in train + test}) == 199
    for s in train + test:
        assert s.agents.shape[1:] == (20, 2) and s.future.shape == (30, 2)
        assert s.agent_mask[0].all() and s.future_mask.all() and s.agents[0, -1].tolist() == [0.0, 0.0]
        assert s.agent_type[0] == 0  # vehicles only
    # Moving targets start on their lanes (a frame/lane check in the target frame).
    dist = [float(np.hypot(*s.lanes[s.lane_mask].T).min()) for s in train + test
            if np.hypot(*s.future[-1]) > 10 and s.num_lanes]
    assert len(dist) > 50 and float(np.median(dist)) < 1.0
    batch = collate_vehicle(train[:16])
    assert batch.lanes.shape[0] == 16 and batch.lanes.shape[2:] == (10, 2) and batch.lane_attrs.shape[-1] == 3


@needs_data
def test_rates_maps_horizons_and_the_card(monkeypatch, tmp_path):
    from pns_plugin.data.catalog import get_dataset
    from pns_plugin.data.registry import backbone_horizon, load_split
    from pns_plugin.data.spec import DataSpec

    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path))
    assert backbone_horizon(DataSpec("argoverse2")) == (50, 60)
    assert backbone_horizon(DataSpec("argoverse2", rate_hz=2)) == (11, 12)
    assert backbone_horizon(DataSpec("argoverse2", targets="all")) == (20, 30)
    assert backbone_horizon(DataSpec("argoverse2", targets="all", rate_hz=2)) == (5, 6)
    samples = load_split(DataSpec("argoverse2", targets="all", map=None, rate_hz=2, data_root=DATA_ROOT), "train",
                         progress=False)
    assert len(samples) == 107 and all(s.lanes is None for s in samples)
    assert samples[0].agents.shape[1:] == (5, 2) and samples[0].future.shape == (6, 2) and samples[0].dt == 0.5
    with pytest.warns(UserWarning, match=r"inference_only: 1"):
        focal = load_split(DataSpec("argoverse2", data_root=DATA_ROOT), "test", progress=False)
    assert len(focal) == 1 and focal[0].lanes is not None
    with pytest.raises(InvalidChoiceError, match=r"unknown map 'osm_navmap'.*Argoverse 1 only"):
        load_split(DataSpec("argoverse2", map="osm_navmap", data_root=DATA_ROOT), "train", progress=False)
    card = get_dataset("argoverse2").card(DataSpec("argoverse2", targets="all"))
    assert card["targets"] == "all" and card["bundled_split_sizes"] == {"train": 107, "val": 0, "test": 92}
    assert "official val 00a0ec58" in card["split_rule"] and "far too small" in card["note"]


@needs_data
def test_cache_round_trip_and_a_bad_scenario_is_a_counted_skip(tmp_path):
    root = tmp_path / "root"
    src = Path(DATA_ROOT) / "av2_motion_forecasting_more"
    shutil.copytree(src / "train", root / "av2_motion_forecasting_more" / "train")
    shutil.copytree(src / "val", root / "av2_motion_forecasting_more" / "val")
    bad = root / "av2_motion_forecasting_more" / "val" / "bad"
    bad.mkdir()
    import pyarrow.parquet as pq

    table = pq.read_table(next((src / "val" / VAL_SCENARIO).glob("*.parquet"))).drop_columns(["heading"])
    pq.write_table(table, bad / "scenario_bad.parquet")
    samples, report = av2.load_argoverse2_split("test", root, targets="all", cache_dir=tmp_path / "c", progress=False)
    assert len(samples) == 87 and report.num_inputs == 2 and report.skipped == {"bad_format": 1}
    assert "scenario_bad.parquet: missing column(s) heading" in report.examples["bad_format"][0]
    again, cached = av2.load_argoverse2_split("test", root, targets="all", cache_dir=tmp_path / "c", progress=False)
    assert cached.from_cache and cached.skipped == report.skipped
    assert [s.sample_id for s in again] == [s.sample_id for s in samples]
    assert all(np.array_equal(a.lanes, b.lanes) and np.array_equal(a.agents, b.agents)
               for a, b in zip(samples, again, strict=True))
    with pytest.raises(DataFormatError, match="heading"):
        av2.load_argoverse2_split("test", root, targets="all", use_cache=False, progress=False, strict=True)
    (tmp_path / "none").mkdir()
    with pytest.raises(EmptySplitError, match=r"no Argoverse 2 scenario folder"):
        av2.load_argoverse2_split("all", tmp_path / "none", progress=False)
    with pytest.raises(InvalidChoiceError, match="unknown targets 'some'"):
        av2.load_argoverse2_split("all", root, targets="some", progress=False)
