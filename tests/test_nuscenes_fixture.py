"""The nuScenes loader on a tiny synthetic nuScenes-format dataset (``tests/nuscenes_fixture.py``).

Uses the real devkit (``NuScenes``, ``PredictHelper``, ``NuScenesMap`` and
``static_layers.get_lanes_in_radius``) on a minimal map expansion JSON that ``NuScenesMap`` loads; no
stub. Skipped when ``nuscenes-devkit`` is not installed.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes", reason="nuscenes-devkit is not installed (optional extra 'nuscenes')")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nuscenes_fixture import EXPECTED, build_nuscenes_fixture, token  # noqa: E402

from pns_plugin.data.errors import DataRootError, InvalidChoiceError  # noqa: E402
from pns_plugin.data.types import AGENT_TYPES  # noqa: E402
from pns_plugin.data.vehicle.dataset import collate_vehicle
from pns_plugin.data.vehicle.nuscenes import load_nuscenes, quaternion_to_yaw  # noqa: E402

VERSION = "v1.0-mini"


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return build_nuscenes_fixture(tmp_path_factory.mktemp("nuscenes"), VERSION)


@pytest.fixture(scope="module")
def nusc(root):
    from nuscenes import NuScenes

    return NuScenes(version=VERSION, dataroot=str(root), verbose=False)


@pytest.fixture(scope="module")
def train(root, nusc):
    return load_nuscenes("mini_train", root, version=VERSION, progress=False, nusc=nusc)


@pytest.fixture(scope="module")
def val(root, nusc):
    return load_nuscenes("mini_val", root, version=VERSION, progress=False, nusc=nusc)


def _by_target(samples, name: str, k: int, scene: str = "A"):
    sid = f"{token('inst-' + name)}_{token(f'sample-{scene}-{k}')}"
    (s,) = [s for s in samples if s.sample_id == sid]
    return s


def test_skip_counts(train, val):
    for (samples, report), split in ((train, "mini_train"), (val, "mini_val")):
        exp = EXPECTED[split]
        assert report.num_inputs == len(exp["targets"])
        assert report.num_samples == len(samples) == len(exp["targets"]) - exp["skipped"]
        assert dict(report.skipped) == {"too_little_history": exp["skipped"]}
        assert "no past annotation" in report.examples["too_little_history"][0]


def test_shapes_and_frame(train, val):
    for samples, _ in (train, val):
        for s in samples:
            assert s.agents.shape[1:] == (5, 2) and s.future.shape == (12, 2) and s.dt == 0.5
            assert s.agents[0, -1].tolist() == [0.0, 0.0] and s.agent_mask[0, -1]
            assert s.lanes is not None and s.lanes.shape[1:] == (5, 2)
    batch = collate_vehicle(train[0] + val[0])
    assert batch.agents.shape[2:] == (5, 2) and batch.future.shape[1:] == (12, 2)


def test_circular_mean_heading_near_pi_and_plus_y(train):
    s = _by_target(train[0], "carW", 4)
    # carW drives towards -x with yaw flipping across ±π: rotation = π/2 - π = -π/2 (an arithmetic
    # mean of the yaws would give ≈ 0 heading and a +π/2 rotation, pointing the car along -y).
    assert s.rotation == pytest.approx(-math.pi / 2, abs=0.01)
    assert s.future[:, 1] == pytest.approx(2.5 * np.arange(1, 13), abs=0.15)
    assert np.abs(s.future[:, 0]).max() < 0.2
    assert s.future_mask.all()
    assert s.to_global(s.future)[-1] == pytest.approx([300.0 - 2.5 * 16, 100.0], abs=1e-3)


def test_past_is_chronological_and_padded_at_the_front(train):
    s = _by_target(train[0], "carW", 8)
    assert s.agent_mask[0].all()
    assert s.agents[0, :, 1] == pytest.approx([-10.0, -7.5, -5.0, -2.5, 0.0], abs=0.1)
    early = _by_target(train[0], "carW", 1)  # one past record only
    assert early.agent_mask[0].tolist() == [False, False, False, True, True]
    assert early.agents[0, 3, 1] == pytest.approx(-2.5, abs=0.1)
    late = _by_target(train[0], "late", 12)  # two past records
    assert late.agent_mask[0].tolist() == [False, False, True, True, True]
    tail = _by_target(train[0], "carW", 15)  # scene ends 4 keyframes later
    assert tail.future_mask.tolist() == [True] * 4 + [False] * 8


def test_devkit_returns_past_newest_first(root, nusc):
    from nuscenes.prediction import PredictHelper

    helper = PredictHelper(nusc)
    past = helper.get_past_for_agent(token("inst-carW"), token("sample-A-8"), 2, False, just_xy=True)
    assert past[:, 0].tolist() == pytest.approx([302.5 - 2.5 * 8 + x for x in (0, 2.5, 5, 7.5)])
    yaw = quaternion_to_yaw(helper.get_sample_annotation(token("inst-carN"), token("sample-A-3"))["rotation"])
    assert yaw == pytest.approx(math.pi / 2)


def test_neighbours_categories_extent_and_gaps(train):
    s = _by_target(train[0], "carW", 8)
    # carN, bike, gappy (vehicles first), then ped; barrier is not an agent, far is outside the box.
    assert s.agent_type.tolist() == [
        AGENT_TYPES["vehicle"],
        AGENT_TYPES["vehicle"],
        AGENT_TYPES["cyclist"],
        AGENT_TYPES["vehicle"],
        AGENT_TYPES["pedestrian"],
    ]
    gappy = s.agents[3]
    assert s.agent_mask[3].tolist() == [True, True, False, True, True]  # keyframe 6 missing
    assert gappy[2].tolist() == [0.0, 0.0]
    assert train[1].dropped_neighbours >= len(train[0])  # "far" is dropped from every carW/carN/late sample


def test_lanes_from_the_map_expansion(val):
    s = _by_target(val[0], "carT", 8, scene="B")
    attrs = s.lane_attrs
    assert s.num_lanes > 10 and s.lane_mask.any(axis=1).all()
    # laneA: not an intersection, straight, crosses the stop line; laneB: intersection, left turn.
    assert [-1.0, 0.0, 1.0] in attrs.tolist()
    assert [1.0, -1.0, -1.0] in attrs.tolist()
    pts = s.lanes[s.lane_mask]
    assert (pts[:, 1] >= -20).all() and (pts[:, 1] <= 80).all()
    # The target drives on laneA: some lane point lies right under it.
    assert np.min(np.linalg.norm(pts, axis=1)) < 0.6


def test_map_free_and_errors(root, nusc, tmp_path):
    samples, report = load_nuscenes(
        "mini_val", root, version=VERSION, with_map=False, progress=False, nusc=nusc
    )
    assert samples and all(s.lanes is None for s in samples)
    assert collate_vehicle(samples).lanes is None
    limited, rep = load_nuscenes(
        "mini_train", root, version=VERSION, with_map=False, limit=2, progress=False, nusc=nusc
    )
    assert rep.num_inputs == 2 and len(limited) == 2
    with pytest.raises(InvalidChoiceError, match="split"):
        load_nuscenes("test", root, version=VERSION)
    with pytest.raises(DataRootError, match=r"v1\.0-trainval"):
        load_nuscenes("val", root)
    with pytest.raises(DataRootError, match="prediction_scenes.json"):
        load_nuscenes("mini_val", tmp_path, version=VERSION) if (tmp_path / VERSION).mkdir() is None else None


@pytest.mark.parametrize("use_map", [False, True])
def test_laformer_pns_trains_and_evaluates_on_the_fixture(train, val, use_map):
    """A training step of LAformer(+HD)+PnS on the fixture's mini_train, then the evaluator on
    mini_val: the nuScenes path end to end (2 s observed = 5 points, 6 s predicted = 12 at 2 Hz)."""
    import torch
    from pns_backbones.laformer import LAformer

    import pns_plugin
    from pns_plugin.engine.evaluation import evaluate

    torch.manual_seed(0)
    train_batch, val_batch = collate_vehicle(train[0]), collate_vehicle(val[0])
    assert train_batch.agents.shape[2] == 5 and train_batch.future.shape[1] == 12
    model = pns_plugin.attach(LAformer(num_modes=10, obs_len=5, pred_len=12, use_map=use_map))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = model(train_batch)["loss"].item()
    for _ in range(3):
        optimizer.zero_grad()
        out = model(train_batch)
        out["loss"].backward()
        optimizer.step()
    assert torch.isfinite(out["loss"]) and torch.isfinite(out["pns_loss"]) and out["loss"].item() < before
    metrics = evaluate(model, [val_batch], ks=(10, 5, 1))
    assert metrics["num_agents"] == val_batch.batch_size
    for key in ("minADE_10", "minADE_5", "minFDE_1", "MRmax_10", "MR_10", "pns_top1_acc"):
        assert np.isfinite(metrics[key]), key
    assert metrics["minADE_10"] <= metrics["minADE_5"] <= metrics["minADE_1"] + 1e-6
