"""nuScenes v1.0-mini from the ScenarioNet pickles: keyframe rule, official split, protocol shapes,
frames, lanes, cache, bad input (NaN positions, missing keys, empty folder, a code-running pickle)."""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import require_dataset
from hypothesis import given
from hypothesis import strategies as st

from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, EmptySplitError
from pns_plugin.data.safe_pickle import UnsafePickleError
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle import nuscenes_scenarionet as ns

MINI_TRAIN = ["scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094",
              "scene-1100"]
MINI_VAL = ["scene-0103", "scene-0916"]


def _needs_devkit() -> None:
    pytest.importorskip("nuscenes.utils.splits", reason="the official mini split comes from nuscenes-devkit")


def _folder() -> Path:
    """The mini set (the devkit is an optional extra; skip only without a data root, a missing folder fails)."""
    _needs_devkit()
    return require_dataset(ns.DATASET_DIR)


@pytest.fixture(scope="module")
def scenes():
    return [ns.read_scenarionet_scene(p) for p in ns.scene_files(_folder())]


@pytest.fixture(scope="module")
def val_samples():
    _folder()  # skips only without a data root (or the devkit); a missing mini set fails
    cache = tempfile.mkdtemp(prefix="pns_ns_cache_")
    first = ns.load_nuscenes_scenarionet("val", cache_dir=cache, progress=False)
    again = ns.load_nuscenes_scenarionet("val", cache_dir=cache, progress=False)
    return first, again


# ---------------------------------------------------------------------------------------------
# The real files
# ---------------------------------------------------------------------------------------------


def test_official_split_comes_from_the_devkit():
    _needs_devkit()
    assert ns.official_split("train") == MINI_TRAIN
    assert ns.official_split("val") == MINI_VAL == ns.official_split("test")
    assert ns.official_split("all") is None


def test_keyframes_are_every_fifth_step_and_non_ego_motion_bends_only_there(scenes):
    """The derivation of the keyframe rule: ScenarioNet interpolates the 2 Hz annotations linearly."""
    assert sorted(s.scene_id for s in scenes) == sorted(MINI_TRAIN + MINI_VAL)
    for scene in scenes:
        assert scene.sample_rate == pytest.approx(0.1)
        kf = ns.keyframe_steps(scene)
        assert np.array_equal(kf, np.arange(0, scene.num_steps, 5))
        for i, ok in enumerate(scene.valid):
            if i == scene.sdc_index or not ok.any():
                continue
            steps = np.flatnonzero(ok)
            assert steps[0] % 5 == 0 and steps[-1] % 5 == 0, (scene.scene_id, scene.track_ids[i])
            p = scene.positions[i]
            bend = np.abs(p[2:] - 2 * p[1:-1] + p[:-2]).max(axis=1) > 1e-6
            inner = ok[:-2] & ok[1:-1] & ok[2:]
            kinks = np.flatnonzero(bend & inner) + 1
            assert (kinks % 5 == 0).all(), (scene.scene_id, scene.track_ids[i], kinks[kinks % 5 != 0][:3])


def test_split_sizes_and_no_scene_in_two_splits():
    _folder()
    got = {}
    for split in ns.SPLITS:
        samples, report = ns.load_nuscenes_scenarionet(split, use_cache=False, progress=False, with_map=False)
        got[split] = samples
        assert report.num_skipped == 0 and report.num_samples == len(samples)
        assert report.num_inputs == {"train": 8, "val": 2, "test": 2, "all": 10}[split]
        assert all(s.lanes is None for s in samples)
    assert {k: len(v) for k, v in got.items()} == ns.MINI_SAMPLE_COUNTS
    scene_of = {split: {s.sample_id.split("_")[0] for s in v} for split, v in got.items()}
    assert scene_of["train"] == set(MINI_TRAIN) and scene_of["val"] == set(MINI_VAL)
    assert [s.sample_id for s in got["val"]] == [s.sample_id for s in got["test"]]
    assert len({s.sample_id for s in got["all"]}) == len(got["all"])


def test_samples_follow_the_2hz_protocol_and_sit_on_the_scene_tracks(scenes, val_samples):
    (samples, report), _ = val_samples
    assert len(samples) == ns.MINI_SAMPLE_COUNTS["val"] and report.num_skipped == 0
    by_id = {s.scene_id: s for s in scenes}
    for s in samples[::37]:
        assert s.agents.shape[1:] == (5, 2) and s.future.shape == (12, 2) and s.dt == 0.5
        assert s.agent_mask[0].all() and s.future_mask.all()  # complete window
        assert np.array_equal(s.agents[0, -1], [0.0, 0.0]) and s.agent_type[0] == AGENT_TYPES["vehicle"]
        scene_id, track, now = s.sample_id.rsplit("_", 2)
        scene = by_id[scene_id]
        row = scene.track_ids.index(track)
        assert scene.types[row] == "VEHICLE" and row != scene.sdc_index
        step = 5 * int(now)
        truth = scene.positions[row, step + 5 : step + 61 : 5]  # the 12 future keyframes, 10 Hz steps
        assert np.allclose(s.to_global(s.future), truth, atol=1e-4)
        hist = scene.positions[row, step - 20 : step + 1 : 5]
        assert np.allclose(s.to_global(s.agents[0]), hist, atol=1e-4)
        # heading: the target's mean yaw points along +y of the frame
        yaw = scene.headings[row, step - 20 : step + 1 : 5]
        mean = np.arctan2(np.sin(yaw).mean(), np.cos(yaw).mean())
        assert np.isclose(np.cos(mean + s.rotation), 0.0, atol=1e-6) and np.sin(mean + s.rotation) > 0.99
        assert set(s.agent_type[1:].tolist()) <= {AGENT_TYPES[k] for k in ("vehicle", "cyclist", "pedestrian")}


def test_lanes_are_laformer_chunks_and_moving_targets_drive_on_them(val_samples):
    (samples, _), _ = val_samples
    assert all(s.lanes is not None and s.lanes.shape[1:] == (5, 2) and s.lane_attrs.shape[1] == 3 for s in samples)
    assert np.mean([s.num_lanes for s in samples]) > 50
    gaps = []
    for s in samples:
        if np.hypot(*s.future[-1]) < 10:
            continue  # parked or slow
        pts = s.lanes[s.lane_mask]
        d = np.hypot(*(s.future[:, None, :] - pts[None]).transpose(2, 0, 1)).min(axis=1)
        gaps.append(np.median(d))
        assert np.all(np.abs(pts[:, 0]) <= 50 + 1e-3) and np.all((pts[:, 1] >= -20 - 1e-3) & (pts[:, 1] <= 80 + 1e-3))
    assert len(gaps) >= 20 and np.median(gaps) < 1.5  # the MANIFEST: moving vehicles 0.2-1.05 m from a centre line


def test_cache_returns_the_same_samples(val_samples):
    (first, rep1), (again, rep2) = val_samples
    assert not rep1.from_cache and rep2.from_cache and rep2.cache_path and rep2.cache_path.endswith(".npz")
    assert len(first) == len(again)
    for a, b in zip(first[::50], again[::50], strict=True):
        assert a.sample_id == b.sample_id and np.array_equal(a.agents, b.agents)
        assert np.array_equal(a.lanes, b.lanes) and np.array_equal(a.future, b.future)


def test_dataspec_entry_card_and_map_choice(val_samples):
    from pns_plugin.data.registry import backbone_horizon
    from pns_plugin.data.spec import DataSpec

    spec = DataSpec("nuscenes_scenarionet", None)
    assert spec.map == "hd" and spec.kind == "vehicle" and backbone_horizon(spec) == (5, 12)
    card = ns.DATASET.card(spec)
    assert "nuScenes v1.0-mini, 10 scenes" in card["data"] and "mini_val" in card["split_rule"]
    with pytest.raises(DataError, match="Argoverse 1"):
        ns.DATASET.load(DataSpec("nuscenes_scenarionet", None, map="osm_navmap"), "val", False)


def test_a_real_training_batch_through_laformer_hd_is_scored_by_the_reference(val_samples):
    """On six real mini-val samples: ``loss = L_NLL + L_cls + λ_lane L_lane`` with every term recomputed by hand —
    the NLL and cls of LAformer's mixture outputs (``tests/reference_maths.py``), the lane labels by a plain loop
    (nearest vertex of a lane with at least one valid segment) and the lane NLL from the model's log-probabilities."""
    import sys

    import torch
    from pns_backbones.laformer import LAformer

    from pns_plugin.data.vehicle.dataset import collate_vehicle

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import reference_maths as ref

    (samples, _), _ = val_samples
    batch = collate_vehicle(samples[:6])
    torch.manual_seed(0)
    model = LAformer(obs_len=5, pred_len=12, use_map=True, hidden_dim=32)
    out = model(batch)
    mdn = ref.mdn_terms(out["loc"].detach(), out["scale"].detach(), out["pi"].detach(), batch.future,
                        batch.future_mask.bool(), "sum", "sum")
    assert torch.allclose(out["reg"], mdn["reg"], rtol=1e-5) and torch.allclose(out["cls"], mdn["cls"], rtol=1e-5)
    b, m = batch.lanes.shape[:2]
    point = batch.lane_mask.bool()
    usable = point & (point[..., 1:] & point[..., :-1]).any(-1, keepdim=True)  # lanes the model scores
    lanes = torch.arange(b * m)
    labels = ref.predecessor_labels(lanes // m, lanes, batch.future, batch.lanes.reshape(b * m, -1, 2),
                                    usable.reshape(b * m, -1), batch.future_mask.bool())
    labels = torch.where(labels >= 0, labels % m, labels)  # lane index within the sample
    assert torch.equal(out["lane_labels"], labels) and (labels >= 0).sum() > 0
    log_p = out["lane_log_probs"].detach()
    per_sample = [-sum(float(log_p[i, labels[i, t], t]) for t in range(labels.shape[1]) if labels[i, t] >= 0)
                  for i in range(b) if (labels[i] >= 0).any()]
    lane_loss = model.lane_loss_weight * sum(per_sample) / len(per_sample)
    assert out["lane_loss"].item() == pytest.approx(lane_loss, rel=1e-5)
    assert out["loss"].item() == pytest.approx(mdn["reg"].item() + mdn["cls"].item() + lane_loss, rel=1e-5)


# ---------------------------------------------------------------------------------------------
# The carved validation split (DataSpec.val_scenes = "carved", a named deviation)
# ---------------------------------------------------------------------------------------------


def test_carved_split_scene_lists_are_disjoint_whole_scenes_that_cover_mini_train():
    _needs_devkit()
    train, val = ns.split_scenes("train", "carved"), ns.split_scenes("val", "carved")
    assert val == list(ns.CARVED_VAL_SCENES) and len(val) >= 1
    assert not set(train) & set(val) and sorted(train + val) == sorted(MINI_TRAIN)
    assert ns.split_scenes("test", "carved") == MINI_VAL and ns.split_scenes("all", "carved") is None
    assert not set(train + val) & set(ns.split_scenes("test", "carved"))
    for split in ns.SPLITS:  # the default is the official split, unchanged
        assert ns.split_scenes(split) == ns.official_split(split)
    with pytest.raises(DataError, match="val_scenes"):
        ns.split_scenes("val", "by_window")
    with pytest.raises(DataError, match="split"):
        ns.split_scenes("holdout", "carved")


def test_carved_split_sizes_on_the_real_files_and_the_rule_that_chose_the_scene():
    """Carved train + val are exactly the official train's samples, split by whole scene; the counts and the
    load reports are right; the held-out scene is the one the module docstring's rule picks."""
    from pns_plugin.data.vehicle.moving import MOVING_THRESHOLD, target_displacement

    _folder()
    official, rep = ns.load_nuscenes_scenarionet("train", use_cache=False, progress=False, with_map=False)
    assert len(official) == rep.num_samples == ns.MINI_SAMPLE_COUNTS["train"] and rep.num_inputs == 8
    got = {}
    for split in ns.SPLITS:
        samples, report = ns.load_nuscenes_scenarionet(split, use_cache=False, progress=False, with_map=False,
                                                       val_scenes="carved")
        got[split] = samples
        assert report.num_skipped == 0 and report.num_samples == len(samples)
        assert report.num_inputs == {"train": 7, "val": 1, "test": 2, "all": 10}[split]
    assert {k: len(v) for k, v in got.items()} == ns.CARVED_SAMPLE_COUNTS
    scene_of = {split: {s.sample_id.split("_")[0] for s in v} for split, v in got.items()}
    assert scene_of["val"] == set(ns.CARVED_VAL_SCENES) and scene_of["test"] == set(MINI_VAL)
    assert scene_of["train"] == set(MINI_TRAIN) - set(ns.CARVED_VAL_SCENES)
    ids = {split: [s.sample_id for s in v] for split, v in got.items()}
    assert sorted(ids["train"] + ids["val"]) == sorted(s.sample_id for s in official)
    # the rule: the mini_train scene whose moving-target count is closest to the median, ties broken by the
    # sample count closest to its median
    count, moving = {}, {}
    for s in official:
        scene = s.sample_id.split("_")[0]
        count[scene] = count.get(scene, 0) + 1
        moving[scene] = moving.get(scene, 0) + (target_displacement(s) >= MOVING_THRESHOLD)
    med_m, med_c = np.median(list(moving.values())), np.median(list(count.values()))
    chosen = min(MINI_TRAIN, key=lambda sc: (abs(moving[sc] - med_m), abs(count[sc] - med_c), sc))
    assert (chosen,) == ns.CARVED_VAL_SCENES
    val_moving = sum(target_displacement(s) >= MOVING_THRESHOLD for s in got["val"])
    assert val_moving == moving[chosen] > 0


def test_dataspec_val_scenes_is_left_out_of_the_key_while_official(tmp_path):
    """The default keeps every DataSpec dict (and so every run key) as it was; "carved" is part of the key, a flag,
    the loader's split and the card; other datasets refuse it."""
    import json

    from pns_plugin.apps.train_flags import FLAGS
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.models import ModelSpec
    from pns_plugin.experiments import provenance
    from pns_plugin.experiments.store import Job, RunStore

    default = DataSpec("nuscenes_scenarionet", None)
    assert "val_scenes" not in default.to_dict() and DataSpec.from_dict(default.to_dict()) == default
    carved = DataSpec("nuscenes_scenarionet", None, val_scenes="carved")
    assert carved.to_dict()["val_scenes"] == "carved" and DataSpec.from_dict(carved.to_dict()) == carved
    # a committed run record (made before the field existed): its specs rebuild its key byte for byte
    path = sorted((provenance.REPO_ROOT / "reproductions" / "results" / "runs").glob("*.json"))[0]
    record = json.loads(path.read_text())
    stored = json.loads(record["key_src"])
    data = DataSpec.from_dict(record["data_spec"])
    assert data.val_scenes == "official" and data.to_dict() == record["data_spec"]
    job = Job(data, ModelSpec.from_dict(record["model_spec"]), TrainConfig.from_dict(record["train_config"]),
              tuple(stored["ks"]), stored["rule"], stored["split"])
    store = RunStore(Path("unused"), code_version=stored["code_version"], clean=True)
    assert store.key(job) == record["key_src"] and store.run_dir(job).name == path.stem
    data_spec, _, _ = FLAGS.parse(["--backbone", "laformer", "--dataset", "nuscenes_scenarionet", "--val-scenes",
                                   "carved"])
    assert data_spec.val_scenes == "carved"
    assert FLAGS.parse(["--backbone", "laformer", "--dataset", "nuscenes_scenarionet"])[0].val_scenes == "official"
    assert "carved" in ns.DATASET.card(carved)["split_rule"] and ns.DATASET.card(default) == ns.DATASET.card(
        DataSpec("nuscenes_scenarionet", None))
    assert ns.DATASET.card(carved)["full_mini_sample_counts"] == ns.CARVED_SAMPLE_COUNTS
    with pytest.raises(DataError, match="nuscenes_scenarionet's mini_train scenes only"):
        DataSpec("argoverse1", None, val_scenes="carved")
    with pytest.raises(DataError, match="val_scenes"):
        DataSpec("nuscenes_scenarionet", None, val_scenes="windows")


# ---------------------------------------------------------------------------------------------
# Bad input (synthetic scenarios, written by us)
# ---------------------------------------------------------------------------------------------


def _scenario(scene_id: str = "scene-0061", steps: int = 101, n_vehicles: int = 2) -> dict:
    t = np.arange(steps) * 0.1
    tracks = {}
    for v in range(n_vehicles):
        pos = np.stack([10.0 * t + 3.0 * v, np.full(steps, 4.0 * v), np.zeros(steps)], axis=1)
        tracks[f"veh{v}"] = {"type": "VEHICLE", "metadata": {"type": "vehicle.car"},
                             "state": {"position": pos, "heading": np.zeros(steps), "velocity": np.zeros((steps, 2)),
                                       "valid": np.ones(steps)}}
    tracks["ego"] = {"type": "VEHICLE", "state": {"position": np.zeros((steps, 3)), "heading": np.zeros(steps),
                                                  "valid": np.ones(steps)}}
    lane = np.stack([np.linspace(-50, 150, 201), np.zeros(201), np.zeros(201)], axis=1)
    return {"id": scene_id, "version": "test", "length": steps, "dynamic_map_states": {},
            "metadata": {"sample_rate": 0.1, "sdc_id": "ego", "map": "boston-seaport", "ts": t},
            "tracks": tracks,
            "map_features": {"lane0": {"type": "LANE_SURFACE_STREET", "polyline": lane, "polygon": np.zeros((4, 2))},
                             "line0": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": lane[:, :2]}}}


def _write(folder: Path, name: str, obj) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def test_synthetic_scene_gives_the_expected_windows(tmp_path):
    scene = ns.read_scenarionet_scene(_write(tmp_path, "a.pkl", _scenario()))
    samples, _ = ns.scene_samples(scene)
    # 101 steps = 21 keyframes; nows 4..8 (now + 12 <= 20) for each of the 2 vehicles; the ego is no target
    assert len(samples) == 2 * 5
    s = samples[0]
    assert s.num_agents == 3 and s.agent_type.tolist() == [AGENT_TYPES["vehicle"]] * 3  # target, ego, other car
    assert np.allclose(s.future[:, 0], 0.0, atol=1e-9) and np.allclose(np.diff(s.future[:, 1]), 5.0)
    assert s.lanes.shape[1:] == (5, 2) and s.num_lanes > 0
    no_ego, _ = ns.scene_samples(scene, ego_neighbour=False)
    assert no_ego[0].num_agents == 2


@pytest.mark.parametrize(
    ("mutate", "field", "match"),
    [
        (lambda d: d["tracks"]["veh0"]["state"]["position"].__setitem__((30, 0), np.nan),
         "tracks['veh0'].state.position", "at step 30, where valid = 1"),
        (lambda d: d["tracks"]["veh1"]["state"]["heading"].__setitem__(7, np.inf),
         "tracks['veh1'].state.heading", "at step 7"),
        (lambda d: d.pop("tracks"), "tracks", "missing key 'tracks'"),
        (lambda d: d["metadata"].pop("sample_rate"), "metadata.sample_rate", "missing key 'sample_rate'"),
        (lambda d: d["tracks"]["veh0"].pop("state"), "tracks['veh0'].state", "missing key 'state'"),
        (lambda d: d["tracks"]["veh0"]["state"].pop("valid"), "tracks['veh0'].state.valid", "missing key"),
        (lambda d: d["tracks"]["veh0"]["state"].__setitem__("position", np.zeros((5, 3))),
         "tracks['veh0'].state.position", "expected a 2-D array with 101 rows"),
        (lambda d: d["map_features"]["lane0"]["polyline"].__setitem__((3, 1), np.nan),
         "map_features['lane0'].polyline", "point 3"),
        (lambda d: d["metadata"].__setitem__("sample_rate", 0.3), "metadata.sample_rate", "does not divide"),
        (lambda d: d.__setitem__("length", "long"), "length", "expected a positive integer"),
    ],
)
def test_bad_fields_name_the_file_and_field(tmp_path, mutate, field, match):
    obj = _scenario()
    mutate(obj)
    path = _write(tmp_path, "bad.pkl", obj)
    with pytest.raises(DataFormatError, match=match) as info:
        scene = ns.read_scenarionet_scene(path)
        ns.keyframe_steps(scene)
    assert info.value.path == str(path) and info.value.field == field


def test_nan_where_not_valid_is_ignored(tmp_path):
    obj = _scenario()
    obj["tracks"]["veh0"]["state"]["position"][50:] = np.nan
    obj["tracks"]["veh0"]["state"]["valid"][50:] = 0
    scene = ns.read_scenarionet_scene(_write(tmp_path, "a.pkl", obj))
    assert np.isfinite(scene.positions).all() and not scene.valid[0, 50:].any()


def test_loader_counts_bad_and_missing_scenes_and_refuses_a_code_running_pickle(tmp_path):
    _needs_devkit()
    root = tmp_path / "root"
    folder = root / ns.DATASET_DIR
    _write(folder / "a", "good.pkl", _scenario("scene-0061"))
    bad = _scenario("scene-0553")
    bad["tracks"]["veh0"]["state"]["position"][0, 1] = np.nan
    _write(folder / "b", "bad.pkl", bad)
    _write(folder, "dataset_summary.pkl", {"not": "a scenario"})  # ScenarioNet index file: left out by name
    samples, report = ns.load_nuscenes_scenarionet("train", root, cache_dir=tmp_path / "c", progress=False)
    assert len(samples) == 10 and report.num_samples == 10
    assert report.skipped["bad_format"] == 1 and "bad.pkl" in report.examples["bad_format"][0]
    # 8 mini_train scenes, one good; the unreadable file's scene cannot be known, so 7 are missing
    assert report.skipped["missing_scene"] == 7 and report.num_inputs == 2
    with pytest.raises(DataFormatError, match="bad.pkl"):
        ns.load_nuscenes_scenarionet("train", root, progress=False, use_cache=False, strict=True)
    with pytest.raises(EmptySplitError, match="no usable scene"):
        ns.load_nuscenes_scenarionet("val", root, progress=False, use_cache=False)

    marker = tmp_path / "PWNED"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    _write(folder / "c", "evil.pkl", {"id": "scene-1100", "tracks": Evil()})
    with pytest.raises(UnsafePickleError, match=r"evil\.pkl.*refused global"):
        ns.load_nuscenes_scenarionet("all", root, progress=False, use_cache=False)
    assert not marker.exists()


def test_carved_val_without_its_scene_is_a_one_line_error_and_carved_train_counts_its_missing(tmp_path):
    _needs_devkit()
    root = tmp_path / "root"
    folder = root / ns.DATASET_DIR
    _write(folder, "a.pkl", _scenario("scene-0061"))
    _write(folder, "b.pkl", _scenario("scene-0103"))
    with pytest.raises(DataError) as info:
        ns.load_nuscenes_scenarionet("val", root, progress=False, use_cache=False, val_scenes="carved")
    message = str(info.value)
    assert "\n" not in message and ns.CARVED_VAL_SCENES[0] in message and str(folder) in message
    samples, report = ns.load_nuscenes_scenarionet("train", root, progress=False, use_cache=False,
                                                   val_scenes="carved")
    assert len(samples) == report.num_samples == 10 and report.num_inputs == 1
    # 7 carved-train scenes, one here; the carved scene is val's, never counted as train's
    assert report.skipped["missing_scene"] == 6
    assert not any(ns.CARVED_VAL_SCENES[0] in e for e in report.examples["missing_scene"])
    test, rep = ns.load_nuscenes_scenarionet("test", root, progress=False, use_cache=False, val_scenes="carved")
    assert len(test) == 10 and rep.skipped["missing_scene"] == 1  # scene-0916
    _write(folder, "c.pkl", _scenario(ns.CARVED_VAL_SCENES[0]))
    val, rep = ns.load_nuscenes_scenarionet("val", root, progress=False, use_cache=False, val_scenes="carved")
    assert {s.sample_id.split("_")[0] for s in val} == set(ns.CARVED_VAL_SCENES) and rep.num_skipped == 0


def test_empty_or_missing_folder_is_a_clear_error(tmp_path):
    _needs_devkit()
    (tmp_path / ns.DATASET_DIR).mkdir()
    with pytest.raises(EmptySplitError, match=f"{ns.DATASET_DIR}: no ScenarioNet scenario"):
        ns.load_nuscenes_scenarionet("train", tmp_path, progress=False)
    (tmp_path / "other").mkdir()
    with pytest.raises(DataRootError, match="no ScenarioNet scenarios under"):
        ns.load_nuscenes_scenarionet("train", tmp_path / "other", progress=False)


# ---------------------------------------------------------------------------------------------
# Fuzz: mutated scenarios give a valid scene (with finite samples) or a DataError naming the file
# ---------------------------------------------------------------------------------------------

_TMP = Path(tempfile.mkdtemp(prefix="pns_ns_fuzz_"))
_VALUES = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 300),
                    st.text(max_size=3), st.just(np.full((3,), np.nan)), st.just(np.zeros((101, 2))),
                    st.just({}), st.just([]))
_PATHS = [("tracks", "veh0", "state", "position"), ("tracks", "veh0", "state", "heading"),
          ("tracks", "veh0", "state", "valid"), ("tracks", "veh1", "type"), ("tracks", "veh0"),
          ("metadata", "sample_rate"), ("metadata",), ("length",), ("map_features", "lane0", "polyline"),
          ("map_features", "lane0"), ("map_features",), ("id",), ("tracks",)]


@given(st.lists(st.tuples(st.sampled_from(_PATHS), _VALUES, st.booleans()), min_size=1, max_size=3),
       st.integers(0, 100), st.floats(-1e12, 1e12))
def test_fuzzed_scenarios(mutations, step, value):
    obj = _scenario()
    obj["tracks"]["veh0"]["state"]["position"][step, 0] = value
    for keys, new, delete in mutations:
        parent = obj
        for k in keys[:-1]:
            parent = parent.get(k) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        if delete:
            parent.pop(keys[-1], None)
        else:
            parent[keys[-1]] = new
    path = _TMP / "fuzz.pkl"
    path.write_bytes(pickle.dumps(obj, protocol=4))
    try:
        scene = ns.read_scenarionet_scene(path)
        samples, _ = ns.scene_samples(scene)
    except DataError as exc:
        assert str(path) in str(exc)
        return
    for s in samples:
        assert np.isfinite(s.agents).all() and np.isfinite(s.future).all() and np.isfinite(s.lanes).all()


@pytest.mark.parametrize("number", [5, 6, 7, 8, 10])
def test_the_vehicle_tables_recipe_selects_on_the_carved_split(number):
    """Tables 5-8 and 10 on nuScenes-mini: ``--recipe`` validates every epoch, so it trains on the carved split (as
    Table 4 does) and its card says so; without ``--recipe`` nothing is selected and the split stays official."""
    from pns_reproductions import tables

    from pns_plugin.experiments.runner import Runner
    from pns_plugin.experiments.store import RunStore

    for extra, expected in ((["--recipe"], {"carved"}), ([], {"official"})):
        args = tables.parser(number).parse_args(["--dataset", "nuscenes_scenarionet", "--seeds", "0", *extra])
        args.allow_dirty = True
        runner = Runner(tables.experiment(number), tables.params_of(number, args),
                        RunStore("unused", code_version="v", clean=True), tables.paper(number))
        runner.args = args
        jobs = [job for item in runner.plan() for _, _, job in item["jobs"]]
        assert jobs and {job.data.val_scenes for job in jobs} == expected
        if extra:
            assert all(job.cfg.val_every == 1 for job in jobs)
        card = runner.hooks.block_card(runner.selected_blocks()[0])
        assert ("carved_split" in card) == bool(extra)
        if extra:
            assert ns.CARVED_VAL_SCENES[0] in card["carved_split"]
