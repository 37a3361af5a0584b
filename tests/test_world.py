"""Tests of the generated predecessor world (pns_plugin.data.world)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from pns_plugin.data.pedestrian.eth_ucy import SceneDataset, collate_scenes
from pns_plugin.data.types import SceneBatch
from pns_plugin.data.windows import WindowSet
from pns_plugin.data.world.baselines import constant_velocity, follow_predecessors, world_sanity
from pns_plugin.data.world.config import WorldConfig
from pns_plugin.data.world.dataset import WorldDataset, collate_world
from pns_plugin.data.world.generator import generate_world, make_world_splits
from pns_plugin.data.world.scene import ROLE_DISTRACTOR, ROLE_KEY_PREDECESSOR, ROLE_KEY_SUCCESSOR, World

ARRAYS = (
    "positions",
    "offsets",
    "window_frames",
    "source",
    "agent_ids",
    "predecessor_ids",
    "role",
    "corridor",
    "branch",
    "arc",
    "turn_in_future",
    "bend_angle",
    "has_predecessor",
)


@pytest.fixture(scope="module")
def world() -> World:
    return generate_world(WorldConfig(num_scenes=600, seed=3))


def _check_ids(ids: np.ndarray, offsets: np.ndarray) -> None:
    n = ids.shape[0]
    scene = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    assert ((ids == -1) | ((ids >= 0) & (ids < n))).all()
    valid = ids >= 0
    rows = np.broadcast_to(np.arange(n)[:, None], ids.shape)
    assert (ids[valid] != rows[valid]).all(), "an agent is its own predecessor"
    assert (scene[ids[valid]] == scene[rows[valid]]).all(), "predecessor from another scene"


def test_determinism_bit_identical():
    cfg = WorldConfig(num_scenes=150, seed=11)
    a, b = generate_world(cfg), generate_world(cfg)
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert a.equals(b)
    c = generate_world(replace(cfg, seed=12))
    assert not np.array_equal(a.positions[:5], c.positions[:5])


def test_shapes_dtypes_and_full_length(world):
    cfg = world.config
    assert isinstance(world, WindowSet) and world.num_scenes == cfg.num_scenes == len(world)
    n = world.num_agents
    assert world.positions.shape == (n, 20, 2) and world.positions.dtype == np.float32
    assert world.offsets.dtype == np.int64 and world.offsets[0] == 0 and world.offsets[-1] == n
    assert world.predecessor_ids.shape == (n, 12) and world.predecessor_ids.dtype == np.int64
    assert np.isfinite(world.positions).all(), "every agent must have all 20 steps"
    counts = np.diff(world.offsets)
    assert counts.min() >= 1 and counts.mean() > 5, "many agents per scene"
    assert world.has_predecessor.shape == (world.num_scenes,)
    # ~15 % of the scenes have no predecessor
    assert 0.05 < (~world.has_predecessor).mean() < 0.3
    # realistic walking: metres per 0.4 s step
    speed = np.linalg.norm(np.diff(world.positions, axis=1), axis=-1) / world.dt
    assert 0.8 < np.median(speed) < 1.8 and speed.max() < 3.5
    other = generate_world(WorldConfig(num_scenes=20, obs_len=6, pred_len=10))
    assert other.positions.shape[1] == 16 and other.predecessor_ids.shape[1] == 10
    assert other.obs_len == 6 and other.pred_len == 10


def test_predecessor_ids_valid(world):
    _check_ids(world.predecessor_ids, world.offsets)
    ids = world.predecessor_ids
    assert (ids[world.role == ROLE_DISTRACTOR] == -1).all()
    scene_pred = world.has_predecessor[world.scene_index]
    key = world.role == ROLE_KEY_SUCCESSOR
    # with predecessors the key successor always has someone to follow; without, nobody is ahead
    assert (ids[key & scene_pred] >= 0).all()
    assert (ids[key & ~scene_pred] == -1).all()
    # followed agents walk the same corridor branch
    valid = ids >= 0
    rows = np.broadcast_to(np.arange(world.num_agents)[:, None], ids.shape)
    assert (world.corridor[ids[valid]] == world.corridor[rows[valid]]).all()
    assert (world.branch[ids[valid]] == world.branch[rows[valid]]).all()


def test_route_hidden_from_own_past_but_visible_in_predecessor(world):
    obs_len = world.obs_len
    key = np.flatnonzero((world.role == ROLE_KEY_SUCCESSOR) & world.has_predecessor[world.scene_index])
    # the key successor has not reached its turn at the end of its observation ...
    assert (world.arc[key, obs_len - 1] <= 0).all()
    assert world.turn_in_future[key].mean() > 0.85
    # ... while the predecessor it follows once it has reached the turn has already turned
    k = np.argmax(world.arc[key, obs_len:] > 0, axis=1)
    reached = world.arc[key, obs_len + k] > 0
    pred = world.predecessor_ids[key, k][reached]
    assert (world.arc[pred, obs_len - 1] > 0).mean() > 0.95
    # key predecessors are a few seconds ahead of the key successors
    kp = world.role == ROLE_KEY_PREDECESSOR
    assert kp.sum() == key.size


def test_oracle_beats_constant_velocity_only_with_predecessors(world):
    s = world_sanity(world)
    assert s["num_turning_with"] > 500 and s["num_turning_without"] > 50
    assert s["oracle_with"] <= 0.6 * s["cv_with"], s
    assert abs(s["gain_without"]) < 0.1, s
    assert s["oracle_all"] < s["cv_all"]
    # the future is broadly spread around the straight extrapolation
    assert s["angle_std_turning"] > 20.0 and s["cv_rms_turning"] > 2.0


def test_follow_predecessors_without_ids_is_constant_velocity(world):
    pos = world.positions[:200]
    ids = np.full((200, world.pred_len), -1)
    oracle = follow_predecessors(pos, ids, world.obs_len)
    cv = constant_velocity(pos[:, : world.obs_len], world.pred_len)
    np.testing.assert_allclose(oracle, cv, atol=1e-9)


def test_follow_predecessors_reproduces_a_shifted_trace():
    # predecessor: straight along +x then turns to +y; successor: 2 m behind, 0.3 m to the side
    t = np.arange(20, dtype=np.float64)
    s = 0.5 * t  # 0.5 m per step
    pred = np.stack([np.minimum(s, 2.0), np.maximum(s - 2.0, 0.0)], axis=1)
    succ_obs = np.stack([s[:8] - 3.5, np.full(8, 0.3)], axis=1)
    positions = np.zeros((2, 20, 2))
    positions[0] = pred
    positions[1, :8] = succ_obs
    ids = np.full((2, 12), -1)
    ids[1] = 0
    out = follow_predecessors(positions, ids, obs_len=8)
    # the successor turns where the predecessor turned and keeps walking at 0.5 m/step
    assert out[1, -1, 1] > 3.0 and abs(out[1, -1, 0] - 1.7) < 0.3
    np.testing.assert_allclose(out[0], constant_velocity(positions[:1, :8], 12)[0])


def test_dataset_and_collate_paths(world):
    ds = WorldDataset(world, name="world")
    loader = DataLoader(ds, batch_size=7, shuffle=False, collate_fn=ds.collate_fn)
    batch = next(iter(loader))
    assert isinstance(batch, SceneBatch) and batch.num_scenes == 7 and batch.obs_len == 8
    n = int(world.offsets[7])
    torch.testing.assert_close(batch.positions, torch.from_numpy(world.positions[:n]))
    assert batch.predecessor_ids.dtype == torch.long and batch.predecessor_ids.shape == (n, 12)
    np.testing.assert_array_equal(batch.predecessor_ids.numpy(), world.predecessor_ids[:n])
    # shuffled batches: ids are re-based to the batch
    items = [ds[i] for i in (5, 0, 9)]
    b2 = collate_world(items)
    offsets = np.concatenate([[0], np.cumsum([len(it.positions) for it in items])])
    _check_ids(b2.predecessor_ids.numpy(), offsets)
    # the plain ETH/UCY path accepts a world (and its items) too
    plain = SceneDataset(world)
    b3 = collate_scenes([plain[0], plain[1]])
    b4 = collate_scenes(items)
    assert b3.predecessor_ids is None and b4.num_scenes == 3
    assert plain[3].scene_id == "world-s3:3"


def test_select_rebases_predecessor_ids(world):
    sub = world.select([4, 1, 4])
    assert isinstance(sub, World) and sub.num_scenes == 3
    _check_ids(sub.predecessor_ids, sub.offsets)
    a, b = int(world.offsets[4]), int(world.offsets[5])
    np.testing.assert_array_equal(sub.local_predecessor_ids(0), world.local_predecessor_ids(4))
    np.testing.assert_array_equal(sub.positions[: b - a], world.positions[a:b])
    one = world.scene(4)
    assert one.num_scenes == 1 and one.has_predecessor[0] == world.has_predecessor[4]
    assert one.to_window_set().num_agents == b - a


def test_splits_are_disjoint():
    splits = make_world_splits(WorldConfig(num_scenes=50, seed=5))
    assert set(splits) == {"train", "val", "test"}
    assert splits["train"].num_scenes == 50 and splits["val"].num_scenes == 10
    seeds = {s.config.seed for s in splits.values()}
    assert len(seeds) == 3
    first = [s.positions[0].tobytes() for s in splits.values()]
    assert len(set(first)) == 3
    with pytest.raises(ValueError, match="unknown split"):
        make_world_splits(sizes={"dev": 3})


def test_config_validation_and_overrides():
    with pytest.raises(ValueError, match="num_scenes"):
        WorldConfig(num_scenes=0)
    with pytest.raises(ValueError, match="bend_angle"):
        WorldConfig(bend_angle=(100.0, 30.0))
    cfg = WorldConfig.from_dict({"num_scenes": 4, "bend_angle": [40, 60]})
    assert cfg.bend_angle == (40, 60)
    with pytest.raises(TypeError, match="unknown WorldConfig"):
        WorldConfig.from_dict({"num_scene": 4})
    w = generate_world(cfg, fork_prob=0.0, no_predecessor_prob=1.0)
    assert w.num_scenes == 4 and not w.has_predecessor.any() and (w.branch <= 0).all()
    angles = np.abs(w.bend_angle[w.corridor >= 0])
    assert ((angles >= 40 - 1e-4) & (angles <= 60 + 1e-4)).all()


def test_a_2000_scene_world_keeps_every_invariant_at_scale():
    """2,000 scenes (the default training size; its generation time is in ``benchmarks/pipeline_timings``): every
    scene present and non-empty, complete finite tracks, valid predecessor ids, the key successor of every scene
    with predecessors following someone, and the share of scenes without predecessors at its configured rate."""
    cfg = WorldConfig(num_scenes=2000, seed=0)
    w = generate_world(cfg)
    assert w.num_scenes == 2000 == len(w) and w.offsets.shape == (2001,) and (np.diff(w.offsets) >= 1).all()
    assert w.positions.shape == (w.num_agents, 20, 2) and np.isfinite(w.positions).all()
    _check_ids(w.predecessor_ids, w.offsets)
    key = w.role == ROLE_KEY_SUCCESSOR
    scene_pred = w.has_predecessor[w.scene_index]
    assert (w.predecessor_ids[key & scene_pred] >= 0).all()
    share = float((~w.has_predecessor).mean())  # binomial, n = 2000: sd 0.008 around 0.15
    assert abs(share - cfg.no_predecessor_prob) < 0.04, share


def test_arrays_round_trip(tmp_path):
    w = generate_world(WorldConfig(num_scenes=12, seed=4))
    path = tmp_path / "world.npz"
    np.savez(path, **w.to_arrays())
    with np.load(path) as data:
        back = World.from_arrays(data)
    assert back.equals(w) and back.config == w.config


def test_heading_range_lays_corridors_along_x():
    w = generate_world(WorldConfig(num_scenes=80, seed=2, heading_range=(-10.0, 10.0), position_noise=0.0,
                                   lateral_offset_std=(0.0, 0.0)))
    succ = w.role == ROLE_KEY_SUCCESSOR  # straight before the turn during the whole observation
    d = w.positions[succ, w.obs_len - 1] - w.positions[succ, 0]
    heading = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    assert succ.sum() >= 80 and (np.abs(heading) <= 10.0 + 1e-3).all()
    # the default draws every direction, and the narrow range does not change the other draws' count
    wide = generate_world(WorldConfig(num_scenes=80, seed=2))
    key = wide.role == ROLE_KEY_SUCCESSOR
    d = wide.positions[key, w.obs_len - 1] - wide.positions[key, 0]
    assert np.abs(np.degrees(np.arctan2(d[:, 1], d[:, 0]))).max() > 150
    assert wide.num_agents == w.num_agents
    with pytest.raises(ValueError, match="heading_range"):
        WorldConfig(heading_range=(-200.0, 0.0))


def test_eval_scenes_sets_the_size_of_the_val_and_test_splits():
    from pns_plugin.data.errors import DataError
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.spec import DataSpec

    spec = DataSpec("world", None, batch_size=4, world={"num_scenes": 20}, eval_scenes=7, seed=1)
    assert len(build_loader(spec, "test", train=False, progress=False).dataset) == 7
    assert len(build_loader(spec, "train", train=True, progress=False).dataset) == 20
    default = DataSpec("world", None, batch_size=4, world={"num_scenes": 20}, seed=1)
    assert len(build_loader(default, "val", train=False, progress=False).dataset) == 4
    assert DataSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(DataError, match="eval_scenes"):
        DataSpec("world", None, eval_scenes=0)


def test_world_target_samples_one_per_agent_in_the_target_frame():
    from pns_plugin.data.vehicle.frame import from_target_frame
    from pns_plugin.data.world.targets import world_target_samples

    w = generate_world(WorldConfig(num_scenes=6, seed=7))
    samples = world_target_samples(w)
    assert len(samples) == w.num_agents
    for scene in range(w.num_windows):
        a, b = int(w.offsets[scene]), int(w.offsets[scene + 1])
        for i in range(a, b):
            s = samples[i]
            assert s.sample_id == f"{w.scene_id(scene)}/{i - a}"
            assert s.agents.shape == (b - a, w.obs_len, 2) and s.agent_mask.all() and s.future_mask.all()
            np.testing.assert_allclose(s.agents[0, -1], 0.0, atol=1e-6)  # the target is the origin
            back = from_target_frame(s.agents[0].astype(np.float64), s.origin, s.rotation)
            np.testing.assert_allclose(back, w.positions[i, : w.obs_len], atol=1e-4)
            fut = from_target_frame(s.future.astype(np.float64), s.origin, s.rotation)
            np.testing.assert_allclose(fut, w.positions[i, w.obs_len :], atol=1e-4)
            others = from_target_frame(s.agents[1:].reshape(-1, 2).astype(np.float64), s.origin, s.rotation)
            expect = np.delete(w.positions[a:b, : w.obs_len], i - a, axis=0).reshape(-1, 2)
            np.testing.assert_allclose(others, expect, atol=1e-4)
            # the true predecessor per step is the row holding that agent's observed trace
            pred = w.predecessor_ids[i]
            assert ((s.predecessor_rows >= 0) == (pred >= 0)).all() and (s.predecessor_rows != 0).all()
            for t in np.flatnonzero(pred >= 0):
                row = from_target_frame(s.agents[s.predecessor_rows[t]].astype(np.float64), s.origin, s.rotation)
                np.testing.assert_allclose(row, w.positions[pred[t], : w.obs_len], atol=1e-4)
            # heading of the target (net observed displacement) points along +y in its frame
            d = s.agents[0, -1] - s.agents[0, 0]
            assert d[1] > 0 and abs(d[0]) < 0.5 * d[1]


def test_world_targets_dataset_feeds_laformer_with_pns():
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.registry import backbone_horizon, build_loader
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.data.transforms import train_transform
    from pns_plugin.engine.models import ModelSpec, build_model

    spec = DataSpec("world_targets", None, batch_size=8, world={"num_scenes": 10}, eval_scenes=3, seed=2)
    assert backbone_horizon(spec) == (8, 12) and train_transform(spec) is None
    loader = build_loader(spec, "test", train=False, progress=False)
    batch = next(iter(loader))
    assert batch.agents.shape[0] == 8 and batch.future.shape[1:] == (12, 2)
    assert len(loader.dataset) == generate_world(WorldConfig(num_scenes=3, seed=2 + 2_000_006)).num_agents
    # predecessor ids index the flattened agent pool: row r of sample b is b * A + r
    a = batch.agents.shape[1]
    ids = batch.predecessor_ids
    assert ids.shape == (8, 12) and (ids >= 0).any()
    for b in range(8):
        rows = loader.dataset[b].predecessor_rows
        assert torch.equal(ids[b], torch.where(torch.from_numpy(rows) >= 0, b * a + torch.from_numpy(rows), -1))
    model = build_model(ModelSpec("laformer", dict(hidden_dim=16, num_modes=4, obs_len=8, pred_len=12, num_heads=4),
                                  PnSConfig(loss_weight=0.01).to_dict()))
    out = model(batch)
    assert torch.isfinite(out["loss"]) and torch.isfinite(out["pns_loss"])
