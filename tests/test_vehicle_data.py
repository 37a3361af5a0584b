"""Tests of the vehicle data layer: shared sample format, Argoverse 1 and Argoverse 2 loaders.

Real-data tests read ``$PNS_DATA_ROOT`` (the folder holding ``argoverse1_forecasting_subset/`` and
``av2_motion_forecasting_sample/``) and are skipped when it is not set.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, InvalidChoiceError
from pns_plugin.data.types import AGENT_TYPES, VehicleBatch
from pns_plugin.data.vehicle import argoverse1 as av1
from pns_plugin.data.vehicle import argoverse2 as av2
from pns_plugin.data.vehicle.build import build_sample
from pns_plugin.data.vehicle.cache import load_samples, save_samples
from pns_plugin.data.vehicle.dataset import VehicleDataset, collate_vehicle
from pns_plugin.data.vehicle.frame import (
    circular_mean,
    from_target_frame,
    rotation_matrix,
    target_frame,
    target_heading,
    to_target_frame,
)
from pns_plugin.data.vehicle.lanes import lane_segments, lane_turn_direction, resample_polyline
from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.resample import downsample_sample, filter_neighbours, gather_steps, resample_indices
from pns_plugin.data.vehicle.sample import Extent, UnusableSampleError, VehicleSample

DATA_ROOT = os.environ.get("PNS_DATA_ROOT")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py
AV2_SCENARIO = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def _av1_dir() -> Path:
    return Path(DATA_ROOT) / av1.DATASET_DIR / "data"


def _av2_dir() -> Path:
    return Path(DATA_ROOT) / av2.DATASET_DIR / AV2_SCENARIO


# ---------------------------------------------------------------------------------------------
# Frame maths
# ---------------------------------------------------------------------------------------------


def test_circular_mean_near_pi_hand_worked():
    # Arithmetic mean of 3.0, -3.0, 3.1 is 1.03 rad (pointing the wrong way); the circular mean is
    # atan2(sin 3.0 - sin 3.0 + sin 3.1, 2 cos 3.0 + cos 3.1) = atan2(0.04158, -2.97914) = 3.12764.
    got = circular_mean(np.array([3.0, -3.0, 3.1]))
    assert got == pytest.approx(math.atan2(math.sin(3.1), 2 * math.cos(3.0) + math.cos(3.1)), abs=1e-12)
    assert got == pytest.approx(3.12764, abs=1e-5)
    # Symmetric around the ±π cut: exactly ±π.
    assert abs(circular_mean(np.array([math.pi - 0.1, -math.pi + 0.1]))) == pytest.approx(math.pi, abs=1e-12)
    assert circular_mean(np.array([0.0, math.pi])) is None  # cancel out
    assert circular_mean(np.array([])) is None


def test_heading_near_pi_gives_plus_y_frame():
    # A target driving towards -x, yaw flipping between π - 0.05 and -π + 0.05.
    pos = np.stack([10.0 - np.arange(5.0), np.full(5, 3.0)], axis=1)
    yaw = np.array([math.pi - 0.05, -math.pi + 0.05] * 2 + [math.pi - 0.05])
    origin, rot = target_frame(pos, headings=yaw)
    assert origin == pytest.approx([6.0, 3.0])
    assert rot == pytest.approx(-math.pi / 2, abs=0.02)  # π/2 - π
    ahead = to_target_frame(np.array([[5.0, 3.0]]), origin, rot)[0]
    assert ahead == pytest.approx([0.0, 1.0], abs=0.03)


def test_heading_from_displacements_skips_tiny_steps_and_falls_back():
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [1.001, 1.0], [2.0, 2.0]])
    assert target_heading(pts) == pytest.approx(math.pi / 4, abs=1e-3)
    static = np.zeros((6, 2)) + np.array([[0.0, 0.01]] * 6) * np.arange(6)[:, None] * 0.1
    assert target_heading(static) == 0.0  # documented fallback
    origin, rot = target_frame(static)
    assert rot == pytest.approx(math.pi / 2)
    creeper = np.stack([np.zeros(10), 0.05 * np.arange(10)], axis=1)  # 0.05 m per step, 0.45 m in all
    assert target_heading(creeper) == pytest.approx(math.pi / 2)
    masked = np.array([[0.0, 0.0], [99.0, -99.0], [0.0, 2.0]])
    assert target_heading(masked, np.array([True, False, True])) == pytest.approx(math.pi / 2)


@given(
    heading=st.floats(-math.pi, math.pi, allow_nan=False),
    speed=st.floats(0.5, 30.0),
    x0=st.floats(-1e4, 1e4),
    y0=st.floats(-1e4, 1e4),
)
def test_any_straight_track_ends_at_origin_heading_plus_y(heading, speed, x0, y0):
    t = np.arange(20) * 0.1
    pos = np.stack([x0 + speed * t * math.cos(heading), y0 + speed * t * math.sin(heading)], axis=1)
    origin, rot = target_frame(pos)
    local = to_target_frame(pos, origin, rot)
    assert local[-1] == pytest.approx([0.0, 0.0], abs=1e-6)
    d = local[-1] - local[0]
    assert d[0] == pytest.approx(0.0, abs=1e-6 * max(1.0, abs(x0) + abs(y0))) and d[1] > 0
    assert -math.pi <= rot < math.pi


def test_frame_formula_and_round_trip():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(7, 2)) * 10
    origin, rot = np.array([3.0, -2.0]), 0.7
    local = to_target_frame(pts, origin, rot)
    expect = (rotation_matrix(rot) @ (pts - origin).T).T
    assert local == pytest.approx(expect)
    assert from_target_frame(local, origin, rot) == pytest.approx(pts)


# ---------------------------------------------------------------------------------------------
# Neighbours, resampling, lanes
# ---------------------------------------------------------------------------------------------


def test_extent_filter_counts_dropped_and_is_configurable():
    agents = np.zeros((4, 3, 2))
    agents[1] = [[0, 10], [0, 20], [0, 30]]  # inside
    agents[2] = [[60, 0], [55, 0], [49, 0]]  # last point inside
    agents[3] = [[0, -30], [0, -25], [0, -21]]  # never inside
    mask = np.ones((4, 3), dtype=bool)
    types = np.zeros(4, dtype=np.int64)
    a, m, t, dropped = filter_neighbours(agents, mask, types)
    assert dropped == 1 and a.shape[0] == 3
    mask2 = mask.copy()
    mask2[2, 2] = False  # the only inside point is invalid
    assert filter_neighbours(agents, mask2, types)[3] == 2
    assert filter_neighbours(agents, mask, types, Extent(-10, 10, -40, 40))[3] == 1  # drops row 2
    assert filter_neighbours(agents, mask, types, None)[3] == 0


def test_resample_indices_keep_now():
    hist, fut = resample_indices(19, 5, 6, stride=5)
    assert hist.tolist() == [-1, 4, 9, 14, 19]
    assert fut.tolist() == [24, 29, 34, 39, 44, 49]
    values = np.arange(50, dtype=float)[:, None].repeat(2, 1)
    out, m = gather_steps(values, np.ones(50, bool), hist, axis=0)
    assert m.tolist() == [False, True, True, True, True]
    assert out[:, 0].tolist() == [0, 4, 9, 14, 19]
    h10, f10 = resample_indices(19, 20, 30)
    assert h10.tolist() == list(range(20)) and f10.tolist() == list(range(20, 50))


def test_lane_segments_resample_clip_and_chunk():
    line = np.stack([np.zeros(6), np.linspace(0, 25, 6)], axis=1)  # 25 m straight ahead
    assert len(resample_polyline(line, 1.0)) == 26
    lanes, mask, attrs = lane_segments([line], [[1, 0, -1]], np.zeros(2), 0.0, points_per_segment=10)
    # 26 points, segments share end points: [0..9], [9..18], [18..25]
    assert lanes.shape == (3, 10, 2) and mask.sum(1).tolist() == [10, 10, 8]
    assert lanes[1, 0].tolist() == lanes[0, 9].tolist()
    assert attrs.tolist() == [[1, 0, -1]] * 3
    far = line + np.array([0.0, 500.0])
    lanes, mask, attrs = lane_segments([far], [[0, 0, 0]], np.zeros(2), 0.0)
    assert lanes.shape == (0, 10, 2) and mask.shape == (0, 10) and attrs.shape == (0, 3)
    # A lane crossing the box edge is clipped to the inside part.
    long_line = np.array([[0.0, -40.0], [0.0, 0.0]])
    lanes, mask, _ = lane_segments([long_line], [[0, 0, 0]], np.zeros(2), 0.0, points_per_segment=5)
    assert lanes[mask][:, 1].min() >= -20.0 and mask.sum() >= 20


def test_turn_direction_from_geometry():
    t = np.linspace(0, math.pi / 2, 20)
    left = np.stack([10 * np.sin(t), 10 - 10 * np.cos(t)], axis=1)  # heading +x, turning to +y
    right = left * np.array([1.0, -1.0])
    straight = np.stack([np.linspace(0, 20, 10), np.zeros(10)], axis=1)
    assert lane_turn_direction(left) == -1
    assert lane_turn_direction(right) == 1
    assert lane_turn_direction(straight) == 0
    # Rotation invariant.
    assert lane_turn_direction(to_target_frame(left, np.array([5.0, 5.0]), 2.0)) == -1


def _toy_sample(n_agents: int, n_lanes: int | None, sid: str = "s", t_h: int = 4) -> VehicleSample:
    hist = np.zeros((n_agents, t_h, 2))
    hist[:, :, 1] = np.arange(t_h)[None] * 1.0
    hist[:, :, 0] = np.arange(n_agents)[:, None] * 2.0
    lanes = None
    if n_lanes is not None:
        lanes = [np.array([[0.0, 0.0], [0.0, 5.0]]) + np.array([i * 3.0, 0.0]) for i in range(n_lanes)]
    sample, _ = build_sample(
        hist,
        np.ones((n_agents, t_h), bool),
        np.zeros(n_agents, np.int64),
        np.stack([np.zeros(3), np.arange(4.0, 7.0)], axis=1),
        np.ones(3, bool),
        lane_polylines=lanes,
        lane_attrs=None if lanes is None else np.ones((n_lanes, 3)),
        points_per_segment=4,
        sample_id=sid,
        dt=0.5,
    )
    return sample


def test_build_sample_puts_target_at_origin_heading_plus_y():
    s = _toy_sample(3, 2)
    assert s.agents[0, -1].tolist() == [0.0, 0.0]
    assert s.rotation == pytest.approx(0.0)  # moving along +y already
    assert s.future[:, 1].tolist() == [1.0, 2.0, 3.0]
    assert s.lanes.shape[1:] == (4, 2) and s.num_lanes >= 2


def test_collate_pads_agents_and_lanes():
    a = _toy_sample(2, 1, "a")
    b = _toy_sample(4, 3, "b")
    c = _toy_sample(1, None, "c")
    batch = collate_vehicle([a, b, c])
    assert isinstance(batch, VehicleBatch)
    assert batch.agents.shape == (3, 4, 4, 2) and batch.agents.dtype == torch.float32
    assert batch.agent_mask[0, 2:].any().item() is False
    assert batch.agent_mask[1].all().item() is True
    assert batch.agent_mask[2, 1:].any().item() is False
    assert (batch.agent_type[0, 2:] == AGENT_TYPES["other"]).all()
    m = max(a.num_lanes, b.num_lanes)
    assert batch.lanes.shape == (3, m, 4, 2) and batch.lane_attrs.shape == (3, m, 3)
    assert batch.lane_mask[0, a.num_lanes :].any().item() is False
    assert batch.lane_mask[2].any().item() is False  # map-free sample gets M = 0
    assert batch.sample_ids == ["a", "b", "c"] and batch.dt == 0.5
    assert batch.future.shape == (3, 3, 2) and batch.origin.shape == (3, 2) and batch.rotation.shape == (3,)
    assert collate_vehicle([c]).lanes is None
    with pytest.raises(ValueError, match="T_h"):
        collate_vehicle([a, _toy_sample(2, 1, t_h=5)])
    loader = torch.utils.data.DataLoader(VehicleDataset([a, b, c]), batch_size=2, collate_fn=collate_vehicle)
    assert [x.batch_size for x in loader] == [2, 1]


def test_save_load_round_trip(tmp_path):
    samples = [_toy_sample(2, 1, "a"), _toy_sample(3, None, "b"), _toy_sample(1, 0, "c")]
    save_samples(tmp_path / "x.npz", samples, meta={"k": 1})
    back, meta = load_samples(tmp_path / "x.npz")
    assert meta == {"k": 1} and [s.sample_id for s in back] == ["a", "b", "c"]
    for s, r in zip(samples, back, strict=True):
        assert np.array_equal(s.agents, r.agents) and np.array_equal(s.agent_mask, r.agent_mask)
        assert (s.lanes is None) == (r.lanes is None)
        if s.lanes is not None:
            assert np.array_equal(s.lanes, r.lanes) and np.array_equal(s.lane_attrs, r.lane_attrs)
    assert not list(tmp_path.glob("*.tmp"))


# ---------------------------------------------------------------------------------------------
# Argoverse 1
# ---------------------------------------------------------------------------------------------


@needs_data
def test_av1_split_sizes_over_all_names():
    names = [p.name for p in _av1_dir().glob("*.csv")]
    assert len(names) == 2000
    splits = {s: av1.split_files(names, s) for s in ("train", "val", "test")}
    assert {s: len(v) for s, v in splits.items()} == av1.SUBSET_SPLIT_SIZES
    assert sum(map(len, splits.values())) == 2000
    assert len(set().union(*splits.values())) == 2000
    assert splits["val"][:3] == sorted(splits["val"], key=lambda n: int(n[:-4]))[:3]
    with pytest.raises(InvalidChoiceError, match="split"):
        av1.split_files(names, "training")


@needs_data
def test_av1_loads_shapes_frame_and_cache(tmp_path):
    samples, report = av1.load_argoverse1("val", rate_hz=10, cache_dir=tmp_path, progress=False, limit=25)
    assert len(samples) == 25 and report.num_skipped == 0 and not report.from_cache
    for s in samples:
        assert s.agents.shape[1:] == (20, 2) and s.future.shape == (30, 2) and s.dt == 0.1
        assert s.agent_mask[0].all() and s.future_mask.all()
        assert s.agents[0, -1].tolist() == [0.0, 0.0]
        assert s.agent_type[0] == AGENT_TYPES["vehicle"]
        assert s.lanes is None
        assert (np.abs(s.agents[~s.agent_mask]) == 0).all()
    # The target's observed displacement direction is +y on average.
    d = np.concatenate([np.diff(s.agents[0], axis=0) for s in samples])
    d = d[np.linalg.norm(d, axis=1) > 0.1]
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    mean_dir = unit.mean(0)
    assert mean_dir[1] > 0.95 and abs(mean_dir[0]) < 0.1
    # Back to the global frame: the first sample's target matches its CSV.
    seq = av1.read_argoverse1_csv(_av1_dir() / f"{samples[0].sample_id}.csv")
    a = seq.agent_index()
    assert samples[0].to_global(samples[0].future) == pytest.approx(seq.positions[a, 20:50], abs=1e-3)
    again, rep2 = av1.load_argoverse1("val", rate_hz=10, cache_dir=tmp_path, progress=False, limit=25)
    assert rep2.from_cache and rep2.num_samples == 25
    assert all(np.array_equal(x.agents, y.agents) for x, y in zip(samples, again, strict=True))
    batch = collate_vehicle(samples)
    assert batch.agents.shape[:3] == (25, max(s.num_agents for s in samples), 20)


@needs_data
def test_av1_two_hz_mirrors_nuscenes(tmp_path):
    s10, _ = av1.load_argoverse1("train", rate_hz=10, use_cache=False, progress=False, limit=5)
    s2, _ = av1.load_argoverse1("train", rate_hz=2, use_cache=False, progress=False, limit=5)
    for a, b in zip(s10, s2, strict=True):
        assert b.agents.shape[1:] == (5, 2) and b.future.shape == (6, 2) and b.dt == 0.5
        assert b.agent_mask[0].tolist() == [False, True, True, True, True]
        assert b.rotation == pytest.approx(a.rotation)
        assert b.future == pytest.approx(a.future[4::5])
        assert b.agents[0, 1:] == pytest.approx(a.agents[0, 4::5])
        d = downsample_sample(a)
        assert d.dt == pytest.approx(0.5) and d.agent_mask[0].tolist() == b.agent_mask[0].tolist()
        assert np.array_equal(d.future, b.future) and np.array_equal(d.agents[0], b.agents[0])


def _write_av1(path: Path, n_steps: int = 50, agent: bool = True, others: int = 1, agent_steps=None) -> Path:
    rows = [HEADER]
    for k in range(n_steps):
        ts = 100.0 + 0.1 * k
        if agent and (agent_steps is None or k in agent_steps):
            rows.append(f"{ts:.3f},a-1,AGENT,{10 + k * 1.0},{20 + k * 0.5},PIT")
        for j in range(others):
            rows.append(f"{ts:.3f},o-{j},OTHERS,{12 + j + k * 0.8},{21 + k * 0.4},PIT")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_av1_bad_inputs_name_file_and_line(tmp_path):
    good = _write_av1(tmp_path / "1.csv")
    s = av1.load_argoverse1_file(good)
    assert s.num_neighbours == 1 and s.agents.shape == (2, 20, 2)

    text = good.read_text().splitlines()
    bad = tmp_path / "missing.csv"
    bad.write_text("\n".join([text[0].replace(",X,", ",XX,")] + text[1:]))
    with pytest.raises(DataFormatError, match=r"missing\.csv, line 1: missing column\(s\) X"):
        av1.read_argoverse1_csv(bad)

    rows = list(text)
    rows[5] = rows[5].replace(rows[5].split(",")[3], "abc", 1)
    bad = tmp_path / "text.csv"
    bad.write_text("\n".join(rows))
    with pytest.raises(
        DataFormatError, match=r"text\.csv, line 6, column 4 \(field 'X'\): non-numeric value 'abc'"
    ):
        av1.read_argoverse1_csv(bad)

    rows = list(text)
    parts = rows[8].split(",")
    parts[4] = "NaN"
    rows[8] = ",".join(parts)
    bad = tmp_path / "nan.csv"
    bad.write_text("\n".join(rows))
    with pytest.raises(DataFormatError, match=r"nan\.csv, line 9, column 5 \(field 'Y'\): empty, NaN"):
        av1.read_argoverse1_csv(bad)

    rows = list(text)
    rows[3] = ",".join(rows[3].split(",")[:4])
    bad = tmp_path / "short.csv"
    bad.write_text("\n".join(rows))
    with pytest.raises(DataFormatError, match=r"short\.csv, line 4: expected 6 cells"):
        av1.read_argoverse1_csv(bad)

    no_agent = _write_av1(tmp_path / "noagent.csv", agent=False)
    with pytest.raises(UnusableSampleError, match=r"noagent\.csv: no AGENT track") as info:
        av1.load_argoverse1_file(no_agent)
    assert info.value.reason == "no_agent"

    short = _write_av1(tmp_path / "nohist.csv", agent_steps=set(range(10, 50)))
    with pytest.raises(
        UnusableSampleError, match=r"nohist\.csv: the AGENT track a-1 has 40 of the 50"
    ) as info:
        av1.load_argoverse1_file(short)
    assert info.value.reason == "incomplete_agent"

    alone = av1.load_argoverse1_file(_write_av1(tmp_path / "alone.csv", others=0))
    assert alone.num_neighbours == 0 and alone.agents.shape == (1, 20, 2)
    assert collate_vehicle([alone, s]).agent_mask[0, 1:].any().item() is False


def test_av1_loader_skips_with_counts(tmp_path, monkeypatch):
    folder = tmp_path / av1.DATASET_DIR / "data"
    folder.mkdir(parents=True)
    _write_av1(folder / "1.csv")
    _write_av1(folder / "2.csv", others=0)
    _write_av1(folder / "3.csv", agent=False)
    _write_av1(folder / "4.csv", agent_steps=set(range(30)))
    (folder / "5.csv").write_text(HEADER + "\n1.0,a,AGENT,x,2,PIT\n")
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path))
    samples, report = av1.load_argoverse1("all", cache_dir=tmp_path / "cache", progress=False)
    assert [s.sample_id for s in samples] == ["1", "2"]
    assert dict(report.skipped) == {"no_agent": 1, "incomplete_agent": 1, "bad_format": 1}
    assert report.num_inputs == 5 and report.num_samples == 2
    assert "5.csv" in report.examples["bad_format"][0]
    _, cached = av1.load_argoverse1("all", cache_dir=tmp_path / "cache", progress=False)
    assert cached.from_cache and dict(cached.skipped) == dict(report.skipped)
    with pytest.raises(DataError, match=r"3\.csv"):
        av1.load_argoverse1("all", use_cache=False, progress=False, strict=True)
    monkeypatch.delenv("PNS_DATA_ROOT")
    with pytest.raises(DataRootError, match="PNS_DATA_ROOT"):
        av1.load_argoverse1("all", progress=False)


# ---------------------------------------------------------------------------------------------
# Argoverse 2
# ---------------------------------------------------------------------------------------------


@needs_data
def test_av2_focal_sample_with_real_map():
    samples = av2.load_argoverse2()
    assert len(samples) == 1
    s = samples[0]
    assert s.sample_id == AV2_SCENARIO
    assert s.agents.shape[1:] == (20, 2) and s.future.shape == (30, 2) and s.future_mask.all()
    assert s.agents[0, -1].tolist() == [0.0, 0.0]
    d = np.diff(s.agents[0], axis=0)
    ang = np.arctan2(d[:, 1], d[:, 0])
    assert circular_mean(ang) == pytest.approx(math.pi / 2, abs=0.1)  # heading along +y
    assert s.num_lanes > 20 and s.lanes.shape[1:] == (10, 2)
    assert set(np.unique(s.lane_attrs)) <= {-1.0, 0.0, 1.0}
    assert (s.lane_attrs[:, 0] == 1).any() and (s.lane_attrs[:, 0] == -1).any()  # intersections both ways
    assert (s.lane_attrs[:, 2] == 0).all()  # AV2 has no traffic-control flag
    inside = s.lanes[s.lane_mask]
    box = Extent()
    assert box.contains(inside).all()
    two = av2.load_argoverse2_scenario(_av2_dir(), rate_hz=2)
    assert two.agents.shape[1:] == (5, 2) and two.agent_mask[0].all() and two.future.shape == (6, 2)
    assert two.future == pytest.approx(s.future[4::5], abs=1e-5)


@needs_data
def test_av2_multi_target_samples_fill_a_batch():
    samples = av2.multi_target_samples(_av2_dir())
    assert len(samples) == av2.SAMPLE_MULTI_TARGET_COUNT >= 32
    assert len({s.sample_id for s in samples}) == len(samples)
    for s in samples:
        assert s.agent_mask[0].all() and s.future_mask.all() and s.agents[0, -1].tolist() == [0.0, 0.0]
    batch = collate_vehicle(samples[:32])
    assert batch.agents.shape[:3] == (32, max(s.num_agents for s in samples[:32]), 20)
    assert batch.lanes.shape[0] == 32 and batch.lanes.shape[2:] == (10, 2)


@needs_data
def test_av2_empty_map_missing_map_and_bad_parquet(tmp_path):
    src = _av2_dir()
    scen = tmp_path / "scen"
    scen.mkdir()
    shutil.copy(src / f"scenario_{AV2_SCENARIO}.parquet", scen)
    with pytest.raises(DataRootError, match="with_map=False"):
        av2.load_argoverse2_scenario(scen)
    assert av2.load_argoverse2_scenario(scen, with_map=False).lanes is None

    (scen / f"log_map_archive_{AV2_SCENARIO}.json").write_text(json.dumps({"lane_segments": {}}))
    empty = av2.load_argoverse2_scenario(scen)
    assert empty.lanes.shape == (0, 10, 2) and empty.lane_attrs.shape == (0, 3)
    full = av2.load_argoverse2_scenario(src)
    batch = collate_vehicle([empty, full])
    assert batch.lane_mask[0].any().item() is False and batch.lane_mask[1].any().item() is True

    (scen / f"log_map_archive_{AV2_SCENARIO}.json").write_text("{not json")
    with pytest.raises(DataFormatError, match=r"log_map_archive_.*\.json, line 1, column 2: invalid JSON"):
        av2.load_argoverse2_scenario(scen)

    import pyarrow.parquet as pq

    table = pq.read_table(src / f"scenario_{AV2_SCENARIO}.parquet").drop_columns(["heading"])
    bad = tmp_path / "bad"
    bad.mkdir()
    pq.write_table(table, bad / "scenario_bad.parquet")
    with pytest.raises(DataFormatError, match=r"scenario_bad\.parquet: missing column\(s\) heading"):
        av2.load_argoverse2_scenario(bad, with_map=False)
    report = LoadReport()
    with pytest.warns(UserWarning, match="1 skipped"):
        got = av2.load_argoverse2(tmp_path, strict=False, report=report, with_map=False)
    assert len(got) == 1 and report.skipped == {"bad_format": 1}
