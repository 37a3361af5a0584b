"""ETH/UCY data layer: official GATraj counts, Social-GAN split, windows, cache, batching, cards."""

from __future__ import annotations

import json
import math
import pathlib
import re
from collections import defaultdict

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from pns_plugin.core.errors import InputError
from pns_plugin.data import cache as cache_mod
from pns_plugin.data.cache import CacheWarning, cache_key, cache_path, cached_windowset
from pns_plugin.data.errors import DataError, DataFormatError, DataRootError, InvalidChoiceError
from pns_plugin.data.pedestrian import eth_ucy
from pns_plugin.data.pedestrian.eth_ucy import (
    GATRAJ_SPLITS,
    SRLSTM_FILES,
    SUBSETS,
    RandomRotation,
    SceneDataset,
    collate_scenes,
    load_eth_ucy,
    read_sgan_txt,
    read_srlstm_csv,
    rotate_scenes,
    split_files,
    windows_from_files,
)
from pns_plugin.data.protocol import (
    BEST_OF_K_PER_AGENT,
    GATRAJ_REFERENCE_COUNTS,
    NOTE_GATRAJ_RANDOM_WINDOW,
    NOTE_SGAN_ETH_STEP,
    ProtocolCard,
    card_for,
)
from pns_plugin.data.roots import dataset_dir, resolve_data_root
from pns_plugin.data.samplers import SceneBatchSampler
from pns_plugin.data.types import SceneBatch
from pns_plugin.data.windows import WindowSet, concat_windowsets, extract_windows, infer_skip


@pytest.fixture(scope="session")
def data_root(data_root, dataset_dir) -> pathlib.Path:
    """The suite's data root (tests/conftest.py: skip only without one), holding both ETH/UCY folders (else: fail)."""
    dataset_dir(eth_ucy.SRLSTM_DIR)
    dataset_dir(eth_ucy.SGAN_DIR)
    return data_root


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    # Never touch ~/.cache from the tests, even when a test forgets cache_dir.
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "default-cache"))


def _load(*args, **kwargs) -> WindowSet:
    kwargs.setdefault("use_cache", False)
    kwargs.setdefault("progress", False)
    return load_eth_ucy(*args, **kwargs)


# ------------------------------------------------------------------------------------------ brute force
def brute_force_windows(table, skip, obs_len=8, pred_len=12, min_agents=1):
    """Reference implementation with plain Python loops: [(start_frame, [(ped, [(x, y)] * T)])]."""
    t = obs_len + pred_len
    pos = {}
    peds_at = defaultdict(set)
    for frame, ped, x, y in table.tolist():
        pos[(int(frame), int(ped))] = (x, y)
        peds_at[int(frame)].add(int(ped))
    out = []
    for start in sorted(peds_at):
        agents = []
        for ped in sorted(peds_at[start]):
            if all((start + k * skip, ped) in pos for k in range(t)):
                agents.append((ped, [pos[(start + k * skip, ped)] for k in range(t)]))
        if agents and len(agents) >= min_agents:
            out.append((start, agents))
    return out


def assert_matches_brute_force(ws: WindowSet, ref) -> None:
    assert ws.num_windows == len(ref)
    assert ws.num_agents == sum(len(a) for _, a in ref)
    for w, (start, agents) in enumerate(ref):
        assert ws.window_frames[w] == start
        lo, hi = ws.offsets[w], ws.offsets[w + 1]
        assert list(ws.agent_ids[lo:hi]) == [p for p, _ in agents]
        expect = np.array([traj for _, traj in agents], dtype=np.float32)
        np.testing.assert_array_equal(ws.positions[lo:hi], expect)


# ------------------------------------------------------------------------------------------ official counts
@pytest.mark.parametrize("subset", SUBSETS)
def test_gatraj_official_test_counts(data_root, subset):
    ws = _load(subset, "test", "gatraj", data_root=data_root)
    expected = {
        "eth": (904, 2614),
        "hotel": (413, 1075),
        "zara1": (705, 2356),
        "zara2": (998, 5910),
        "univ": (947, 24334),
    }[subset]
    assert (ws.num_windows, ws.num_agents) == expected
    assert GATRAJ_REFERENCE_COUNTS[subset] == expected
    assert ws.positions.shape == (expected[1], 20, 2) and ws.positions.dtype == np.float32
    assert ws.offsets.shape == (expected[0] + 1,) and ws.offsets.dtype == np.int64


def test_gatraj_train_counts_and_per_file_counts(data_root):
    train = {s: _load(s, "train", data_root=data_root) for s in SUBSETS}
    got = {s: (w.num_windows, w.num_agents) for s, w in train.items()}
    assert got == {
        "eth": (4078, 36784),
        "hotel": (4569, 38323),
        "zara1": (4277, 37042),
        "zara2": (3984, 33488),
        "univ": (4035, 15064),
    }
    files = [
        eth_ucy.SourceFile(data_root / eth_ucy.SRLSTM_DIR / rel, name, skip)
        for name, rel, skip in SRLSTM_FILES
    ]
    ws = windows_from_files(files, progress=False)
    per_file = dict(zip(ws.file_names, ws.per_file_counts()))
    assert per_file == {
        "eth": (904, 2614),
        "hotel": (413, 1075),
        "zara01": (705, 2356),
        "zara02": (998, 5910),
        "students001": (425, 14295),
        "students003": (522, 10039),
        "uni_examples": (320, 621),
        "zara03": (695, 2488),
    }
    singles = {
        n: int(np.count_nonzero(ws.agents_per_window[ws.source == i] == 1))
        for i, n in enumerate(ws.file_names)
    }
    assert singles == {
        "eth": 301,
        "hotel": 137,
        "zara01": 103,
        "zara02": 77,
        "students001": 0,
        "students003": 0,
        "uni_examples": 132,
        "zara03": 134,
    }
    assert ws.skips == [6, 10, 10, 10, 10, 10, 10, 10]


def test_gatraj_split_definitions():
    names = [n for n, _, _ in SRLSTM_FILES]
    assert names == [
        "eth",
        "hotel",
        "zara01",
        "zara02",
        "students001",
        "students003",
        "uni_examples",
        "zara03",
    ]
    assert GATRAJ_SPLITS["univ"]["test"] == ("students001", "students003")
    for split in GATRAJ_SPLITS.values():
        assert set(split["train"]) | set(split["test"]) == set(names)
        assert not set(split["train"]) & set(split["test"])
        assert "val" not in split
    assert GATRAJ_SPLITS["eth"]["train"] == tuple(names[1:])


def test_zero_check_does_not_change_counts(data_root):
    for subset in SUBSETS:
        a = _load(subset, "test", data_root=data_root)
        b = _load(subset, "test", data_root=data_root, drop_zero_last_obs=True)
        assert a.equals(b)


def test_min_agents_drops_single_agent_windows(data_root):
    a = _load("eth", "test", data_root=data_root)
    b = _load("eth", "test", data_root=data_root, min_agents=2)
    assert b.num_windows == a.num_windows - a.num_single_agent_windows
    assert b.num_agents == a.num_agents - a.num_single_agent_windows
    assert b.num_single_agent_windows == 0 and b.min_agents == 2


def test_srlstm_channels_match_sgan_xy(data_root):
    # SR-LSTM row 2 / row 3 are Social-GAN's x / y: the zara1 test windows coincide to rounding.
    a = _load("zara1", "test", "gatraj", data_root=data_root)
    b = _load("zara1", "test", "sgan", data_root=data_root)
    np.testing.assert_array_equal(a.window_frames, b.window_frames)
    np.testing.assert_array_equal(a.agent_ids, b.agent_ids)
    assert np.abs(a.positions - b.positions).max() < 1e-3


# ------------------------------------------------------------------------------------------ Social-GAN split
def test_sgan_split_counts(data_root, capsys):
    counts = {}
    for subset in SUBSETS:
        for split in ("train", "val", "test"):
            ws = _load(subset, split, "sgan", data_root=data_root)
            counts[(subset, split)] = (ws.num_windows, ws.num_agents)
            assert ws.num_windows > 0 and ws.num_agents >= ws.num_windows
            assert set(ws.skips) == {10}
    again = _load("eth", "test", "sgan", data_root=data_root)
    assert (again.num_windows, again.num_agents) == counts[("eth", "test")]
    # Test scenes other than ETH/HOTEL are the same recordings as the SR-LSTM files.
    for subset in ("zara1", "zara2", "univ"):
        assert counts[(subset, "test")] == GATRAJ_REFERENCE_COUNTS[subset]
    sgan2 = {s: _load(s, "test", "sgan", data_root=data_root, min_agents=2) for s in SUBSETS}
    with capsys.disabled():
        print("\nSGAN split windows / agents (min_agents=1):", counts)
        print("SGAN test, min_agents=2:", {s: (w.num_windows, w.num_agents) for s, w in sgan2.items()})
    assert all(w.num_single_agent_windows == 0 and w.num_windows > 0 for w in sgan2.values())


def test_sgan_eth_card_has_step_caveat(data_root):
    ws = _load("eth", "test", "sgan", data_root=data_root)
    card = card_for(ws, protocol="sgan", subset="eth", split="test", data_root=data_root)
    assert NOTE_SGAN_ETH_STEP in card.notes
    assert card.files[0]["path"] == "eth_ucy_sgan/eth/test/biwi_eth.txt"
    assert card.files[0]["skip"] == 10


# ------------------------------------------------------------------------------------------ windows
@pytest.mark.parametrize("name", ["eth", "uni_examples"])
def test_windows_equal_brute_force_on_real_file(data_root, name):
    rel, skip = {n: (r, s) for n, r, s in SRLSTM_FILES}[name]
    table = read_srlstm_csv(data_root / eth_ucy.SRLSTM_DIR / rel)
    assert infer_skip(table) == skip
    for min_agents in (1, 2):
        ws = extract_windows(table, skip, min_agents=min_agents)
        assert_matches_brute_force(ws, brute_force_windows(table, skip, min_agents=min_agents))


def test_windows_equal_brute_force_on_small_written_file(tmp_path):
    # Two peds on a 10-frame grid, one with a gap, one ped off-grid; obs 3 + pred 2.
    rows = [(f, 1, f / 10, 1.0) for f in range(0, 100, 10)]
    rows += [(f, 2, 2.0, f / 10) for f in (0, 10, 20, 30, 50, 60, 70, 80, 90)]
    rows += [(f, 3, 3.0, 3.0) for f in (5, 15, 25, 35, 45)]
    path = tmp_path / "small.txt"
    path.write_text("".join(f"{f}\t{p}.0\t{x:.2f}\t{y:.2f}\n" for f, p, x, y in rows))
    table = read_sgan_txt(path)
    ws = extract_windows(table, 10, obs_len=3, pred_len=2, file=path)
    ref = brute_force_windows(table, 10, 3, 2)
    assert_matches_brute_force(ws, ref)
    assert list(ws.window_frames) == [0, 5, 10, 20, 30, 40, 50]
    assert list(ws.agents_per_window) == [1, 1, 1, 1, 1, 1, 2]  # ped 2 misses frame 40


@given(
    pairs=st.sets(st.tuples(st.integers(0, 40), st.integers(0, 5)), max_size=150),
    skip=st.integers(1, 3),
    obs_len=st.integers(1, 4),
    pred_len=st.integers(0, 3),
    min_agents=st.integers(1, 3),
    seed=st.integers(0, 2**16),
)
def test_windows_equal_brute_force_random(pairs, skip, obs_len, pred_len, min_agents, seed):
    """Random tables inside ``extract_windows``' contract: every sample on the frame grid of step ``skip``
    (``phase + skip * i``; gaps allowed), as the readers' data is. Samples off that grid are an error
    (the next test)."""
    phase = seed % skip
    rows = sorted((phase + skip * i, ped) for i, ped in pairs)
    table = np.array([(f, p, 0.5 * f + p, p - 0.25 * f) for f, p in rows], dtype=np.float64).reshape(-1, 4)
    table = table[np.random.default_rng(seed).permutation(len(table))]
    ws = extract_windows(table, skip, obs_len=obs_len, pred_len=pred_len, min_agents=min_agents)
    assert_matches_brute_force(ws, brute_force_windows(table, skip, obs_len, pred_len, min_agents))


def test_samples_off_the_frame_grid_are_not_silently_dropped(tmp_path):
    """Found by the property test above: a sample between two grid points (frames 19, 20, 21 at skip 2)
    used to unlink its neighbours and hide the window 19 -> 21; it is now an error naming the pedestrian
    and the frames (issue 35: nothing silently dropped)."""
    table = np.array([(f, 2, 0.5 * f + 2, 2 - 0.25 * f) for f in (19, 20, 21)], dtype=np.float64)
    with pytest.raises(InputError, match=r"pedestrian 2 has samples at frames 19 and 20, 1 apart; expected every "
                                         r"sample of a pedestrian on one grid of frame step 2"):
        extract_windows(table, 2, obs_len=1, pred_len=1)
    path = tmp_path / "off_grid.txt"
    path.write_text("".join(f"{f}\t2\t1.0\t2.0\n" for f in (0, 10, 20, 25, 30)))
    with pytest.raises(DataFormatError, match=rf"{re.escape(str(path))} \(field 'frame'\): pedestrian 2 has samples "
                                              r"at frames 20 and 25, 5 apart"):
        extract_windows(read_sgan_txt(path), 10, obs_len=2, pred_len=1, file=path)


def test_windowset_concat_select_and_arrays_roundtrip(data_root):
    a = _load("hotel", "test", data_root=data_root)
    b = _load("zara1", "test", data_root=data_root)
    c = concat_windowsets([a, b])
    assert (c.num_windows, c.num_agents) == (a.num_windows + b.num_windows, a.num_agents + b.num_agents)
    assert c.files == a.files + b.files and c.skips == [10, 10]
    np.testing.assert_array_equal(c.window(a.num_windows), b.window(0))
    assert c.scene_id(a.num_windows) == f"zara01:{int(b.window_frames[0])}"
    sub = c.select([a.num_windows + 3, 5])
    np.testing.assert_array_equal(sub.window(0), b.window(3))
    np.testing.assert_array_equal(sub.window(1), a.window(5))
    assert WindowSet.from_arrays(c.to_arrays()).equals(c)
    assert c.select(np.arange(c.num_windows)).equals(c)


def test_univ_test_split_has_its_24334_agents(data_root):
    """The largest test split read from the CSVs (its extraction time is measured in
    ``benchmarks/pipeline_timings``, case ``eth_ucy_univ_test_windows``)."""
    ws = _load("univ", "test", data_root=data_root)
    assert ws.num_agents == 24334


# ------------------------------------------------------------------------------------------ cache
def test_cache_hit_miss_and_corruption(data_root, tmp_path, monkeypatch):
    cdir = tmp_path / "cache"
    first = load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False)
    entries = sorted(cdir.glob("*.npz"))
    assert len(entries) == 1
    assert not list(cdir.glob("*.tmp")), "atomic write must not leave temporary files"

    real_reader = eth_ucy.read_trajectory_file

    def no_reading(*args, **kwargs):
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(eth_ucy, "read_trajectory_file", no_reading)
    second = load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False)
    assert second.equals(first)

    # A changed setting must not reuse the entry.
    with pytest.raises(AssertionError, match="cache should have been used"):
        load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False, pred_len=11)
    monkeypatch.setattr(eth_ucy, "read_trajectory_file", real_reader)
    short = load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False, pred_len=11)
    assert short.seq_len == 19 and short.num_windows > first.num_windows
    assert len(list(cdir.glob("*.npz"))) == 2

    # A corrupted file is detected, reported and rebuilt.
    entries[0].write_bytes(b"this is not an npz file")
    with pytest.warns(CacheWarning, match="unreadable"):
        rebuilt = load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False)
    assert rebuilt.equals(first)
    monkeypatch.setattr(eth_ucy, "read_trajectory_file", no_reading)
    assert load_eth_ucy("hotel", "test", data_root=data_root, cache_dir=cdir, progress=False).equals(first)


def test_cache_key_mismatch_is_rebuilt(tmp_path):
    table = np.array([(f, 1, f, 0.0) for f in range(0, 50, 10)], dtype=np.float64)
    calls = []

    def build():
        calls.append(1)
        return extract_windows(table, 10, obs_len=3, pred_len=2)

    key = cache_key(["abc"], {"obs_len": 3})
    ws, hit = cached_windowset(tmp_path, key, build, prefix="t")
    assert not hit and len(calls) == 1
    ws2, hit = cached_windowset(tmp_path, key, build, prefix="t")
    assert hit and len(calls) == 1 and ws2.equals(ws)
    # Same file name (same key prefix) but another stored key: rebuilt with a warning.
    other = key[:32] + "0" * 32
    assert cache_path(tmp_path, other, "t") == cache_path(tmp_path, key, "t")
    with pytest.warns(CacheWarning, match="expected"):
        _, hit = cached_windowset(tmp_path, other, build, prefix="t")
    assert not hit and len(calls) == 2
    assert cache_key(["abc"], {"obs_len": 3}) != cache_key(["abd"], {"obs_len": 3})
    assert cache_key(["abc"], {"obs_len": 3}) != cache_key(["abc"], {"obs_len": 4})


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "x"))
    assert cache_mod.default_cache_dir() == tmp_path / "x"
    monkeypatch.delenv("PNS_CACHE_DIR")
    assert cache_mod.default_cache_dir() == pathlib.Path.home() / ".cache" / "pns_plugin"


def test_progress_bar_wraps_every_file_of_the_split_and_changes_nothing(data_root, tmp_path, monkeypatch):
    """``progress=True`` hands the split's files to a tqdm bar (desc "ETH/UCY test", unit "file"; tqdm itself
    decides whether to draw) and yields exactly the windows of ``progress=False``."""
    import tqdm.auto

    bars = []

    class Recorder:  # stands in for tqdm: records what it was given, iterates like it
        def __init__(self, items, **kwargs):
            self.items, self.kwargs = list(items), kwargs
            bars.append(self)

        def __iter__(self):
            return iter(self.items)

    monkeypatch.setattr(tqdm.auto, "tqdm", Recorder)
    ws = load_eth_ucy("zara2", "test", data_root=data_root, cache_dir=tmp_path, progress=True)
    assert len(bars) == 1 and bars[0].kwargs["desc"] == "ETH/UCY test" and bars[0].kwargs["unit"] == "file"
    assert [f.path for f in bars[0].items] == [f.path for f in split_files("zara2", "test", data_root=data_root)]
    assert ws.num_windows == 998 and ws.equals(_load("zara2", "test", data_root=data_root))


# ------------------------------------------------------------------------------------------ dataset / collate
def test_collate_produces_scene_batch(data_root):
    ws = _load("zara1", "test", data_root=data_root)
    ds = SceneDataset(ws, name="zara1-test")
    assert len(ds) == 705
    items = [ds[i] for i in (0, 7, 3)]
    assert items[1].index == 7 and items[1].positions.shape == (ws.agents_per_window[7], 20, 2)
    batch = ds.collate_fn(items)
    assert isinstance(batch, SceneBatch)
    counts = [len(it.positions) for it in items]
    assert batch.num_scenes == 3 and batch.num_agents == sum(counts) and batch.obs_len == 8
    assert batch.batch.dtype == torch.long
    assert batch.batch.tolist() == sum(([b] * c for b, c in enumerate(counts)), [])
    assert batch.ptr.tolist() == [0, counts[0], counts[0] + counts[1], sum(counts)]
    np.testing.assert_array_equal(batch.positions.numpy(), np.concatenate([it.positions for it in items]))
    assert batch.positions.dtype == torch.float32
    assert batch.scene_ids == [f"zara1-test/{ws.scene_id(i)}" for i in (0, 7, 3)]
    assert batch.pred_len == 12 and batch.current.shape == (sum(counts), 2)
    # Plain (positions, index) tuples work too.
    b2 = collate_scenes([(ws.window(0), 0), (ws.window(1), 1)], obs_len=8)
    assert b2.scene_ids == ["0", "1"] and b2.num_scenes == 2


def test_dataloader_with_batch_sampler(data_root):
    ws = _load("hotel", "test", data_root=data_root)
    ds = SceneDataset(ws)
    sampler = SceneBatchSampler(ds, batch_size=32, seed=3)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=ds.collate_fn)
    batches = list(loader)
    assert len(batches) == len(sampler) == math.ceil(413 / 32)
    assert sum(b.num_scenes for b in batches) == 413
    assert sum(b.num_agents for b in batches) == 1075


def test_batch_sampler_shuffling_and_replicas():
    s = SceneBatchSampler(100, batch_size=32, seed=7)
    e0 = list(s)
    assert [len(b) for b in e0] == [32, 32, 32, 4]
    assert sorted(i for b in e0 for i in b) == list(range(100))
    assert list(SceneBatchSampler(100, batch_size=32, seed=7)) == e0  # reproducible
    s.set_epoch(1)
    e1 = list(s)
    assert e1 != e0 and sorted(i for b in e1 for i in b) == list(range(100))
    fixed = SceneBatchSampler(100, batch_size=32, seed=7, reshuffle_each_epoch=False)
    fixed.set_epoch(5)
    assert list(fixed) == e0
    assert list(SceneBatchSampler(10, 4, shuffle=False)) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert list(SceneBatchSampler(10, 4, shuffle=False, drop_last=True)) == [[0, 1, 2, 3], [4, 5, 6, 7]]
    assert len(SceneBatchSampler(10, 4, drop_last=True)) == 2
    reps = [SceneBatchSampler(101, 8, seed=1, num_replicas=4, rank=r) for r in range(4)]
    for r in reps:
        r.set_epoch(2)
    parts = [[i for b in r for i in b] for r in reps]
    assert all(len(p) == 26 for p in parts) and all(len(r) == 4 for r in reps)
    assert set().union(*map(set, parts)) == set(range(101))
    with pytest.raises(ValueError):
        SceneBatchSampler(10, 4, num_replicas=2, rank=2)


def test_random_rotation_deterministic_and_rigid(data_root):
    ws = _load("zara1", "test", data_root=data_root)
    ds = SceneDataset(ws)
    batch = ds.collate_fn([ds[i] for i in range(6)])
    r1 = RandomRotation(seed=0)(batch)
    r2 = RandomRotation(generator=torch.Generator().manual_seed(0))(batch)
    torch.testing.assert_close(r1.positions, r2.positions)
    rot = RandomRotation(seed=1)
    out = rot(batch)
    assert rot.last_angles.shape == (6,)
    assert bool(((rot.last_angles >= 0) & (rot.last_angles < math.pi)).all())
    # Rotation about the origin keeps norms and in-scene distances.
    torch.testing.assert_close(out.positions.norm(dim=-1), batch.positions.norm(dim=-1), atol=1e-4, rtol=1e-5)
    sel = batch.batch == 2
    d0 = torch.cdist(batch.positions[sel][:, 7], batch.positions[sel][:, 7])
    d1 = torch.cdist(out.positions[sel][:, 7], out.positions[sel][:, 7])
    torch.testing.assert_close(d0, d1, atol=1e-4, rtol=1e-5)
    assert out.batch is batch.batch and out.scene_ids == batch.scene_ids
    # Explicit angle check: 90 degrees maps (x, y) to (-y, x).
    quarter = rotate_scenes(batch, torch.full((6,), math.pi / 2))
    torch.testing.assert_close(quarter.positions[..., 0], -batch.positions[..., 1], atol=1e-4, rtol=0)
    torch.testing.assert_close(quarter.positions[..., 1], batch.positions[..., 0], atol=1e-4, rtol=0)
    # One angle per batch (GATraj) and rotation about the scene mean keep the mean fixed.
    one = RandomRotation(per_scene=False, seed=2)
    one(batch)
    assert torch.unique(one.last_angles).numel() == 1
    centred = RandomRotation(about="scene_mean", seed=3)(batch)
    torch.testing.assert_close(
        centred.positions[sel].mean((0, 1)), batch.positions[sel].mean((0, 1)), atol=1e-4, rtol=0
    )


# ------------------------------------------------------------------------------------------ protocol card
def test_protocol_card(data_root, tmp_path):
    ws = _load("univ", "test", data_root=data_root)
    card = card_for(
        ws,
        protocol="gatraj",
        subset="univ",
        split="test",
        data_root=data_root,
        best_of_k_rule=BEST_OF_K_PER_AGENT,
        k=20,
        notes=["custom note"],
    )
    assert (card.num_windows, card.num_agents, card.num_single_agent_windows) == (947, 24334, 0)
    assert (card.obs_len, card.pred_len, card.dt, card.k) == (8, 12, 0.4, 20)
    assert [f["name"] for f in card.files] == ["students001", "students003"]
    assert [(f["windows"], f["agents"]) for f in card.files] == [(425, 14295), (522, 10039)]
    assert card.files[0]["path"] == "eth_ucy_srlstm/ucy/univ/students001/true_pos_.csv"
    assert card.files[0]["sha256"] == "e7cfee575c7ac884a0bfb6575bed271f36c612576e8507b5627b552357b66282"
    assert card.skips == {"students001": 10, "students003": 10}
    assert NOTE_GATRAJ_RANDOM_WINDOW in card.notes and "custom note" in card.notes
    path = card.save(tmp_path / "cards" / "univ.json")
    assert json.loads(path.read_text())["num_agents"] == 24334
    assert ProtocolCard.load(path) == card
    md = card.to_markdown()
    assert "| windows | 947 |" in md and "per-agent" in md and "students003" in md
    eth = card_for(_load("eth", "test", data_root=data_root), protocol="gatraj", subset="eth", split="test")
    assert eth.skips == {"eth": 6} and eth.num_single_agent_windows == 301 and eth.best_of_k_rule is None


def test_a_card_of_data_from_the_environments_root_names_no_machine_path(data_root):
    """A DataSpec without ``data_root`` (a portable ``pns train`` command: the data from ``$PNS_DATA_ROOT``) still
    gets file paths relative to the root in its protocol card."""
    from pns_plugin.data.catalog import get_dataset
    from pns_plugin.data.spec import DataSpec

    spec = DataSpec(dataset="eth_ucy", subset="univ", protocol="gatraj", data_root=None)
    entry = get_dataset("eth_ucy")
    card = entry.full_card(spec, entry.load(spec, "test", False), "test", BEST_OF_K_PER_AGENT, 20)
    assert [f["path"] for f in card["files"]] == ["eth_ucy_srlstm/ucy/univ/students001/true_pos_.csv",
                                                   "eth_ucy_srlstm/ucy/univ/students003/true_pos_.csv"]


# ------------------------------------------------------------------------------------------ choices and roots
def test_unknown_choices_list_valid_ones(data_root):
    with pytest.raises(
        InvalidChoiceError, match=r"unknown subset 'zara3'.*'eth', 'hotel', 'zara1', 'zara2', 'univ'"
    ):
        _load("zara3", "test", data_root=data_root)
    with pytest.raises(InvalidChoiceError, match=r"unknown protocol 'trajectron'.*'gatraj', 'sgan'"):
        _load("eth", "test", "trajectron", data_root=data_root)
    with pytest.raises(
        InvalidChoiceError, match=r"unknown split 'val'.*'train', 'test'.*no validation split.*--val-fraction"
    ):
        _load("eth", "val", "gatraj", data_root=data_root)
    with pytest.raises(InvalidChoiceError, match=r"unknown split 'dev'.*'train', 'val', 'test'"):
        _load("eth", "dev", "sgan", data_root=data_root)
    assert issubclass(InvalidChoiceError, DataError) and issubclass(DataError, ValueError)


def test_data_root_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv("PNS_DATA_ROOT", raising=False)
    with pytest.raises(DataRootError, match=r"data_root=.*PNS_DATA_ROOT"):
        resolve_data_root(None)
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path))
    assert resolve_data_root(None) == tmp_path
    other = tmp_path / "other"
    other.mkdir()
    assert resolve_data_root(other) == other  # the argument wins over the environment
    with pytest.raises(DataRootError, match=re.escape(str(tmp_path / "missing")) + ".*does not exist"):
        resolve_data_root(tmp_path / "missing")
    with pytest.raises(DataRootError, match=r"eth_ucy_srlstm.*not found"):
        dataset_dir(tmp_path, "eth_ucy_srlstm")
    with pytest.raises(DataRootError, match="eth_ucy_srlstm"):
        split_files("eth", "test", "gatraj", data_root=tmp_path)
    assert dataset_dir(tmp_path, "other") == other


# ------------------------------------------------------------------------------------------ carved validation split
def test_cut_frame_hand_worked():
    from pns_plugin.data.pedestrian.eth_ucy import cut_frame

    table = np.array([[f, 1, 0.0, 0.0] for f in range(0, 100, 10)], dtype=np.float64)  # 10 distinct frames 0..90
    assert cut_frame(table, 0.1) == 90.0  # index floor(10 * 0.9) = 9: val = frame 90
    assert cut_frame(table, 0.25) == 70.0  # index floor(10 * 0.75) = 7: val = frames 70, 80, 90
    assert cut_frame(table, 0.999) == 10.0  # train keeps at least one frame
    assert cut_frame(table, 0.001) == 90.0  # val keeps at least one frame


def test_carved_val_split_is_disjoint_from_train_and_leaves_test_alone(data_root):
    from pns_plugin.data.pedestrian.eth_ucy import cut_frame, read_trajectory_file, split_files

    whole = _load("zara2", "train", data_root=data_root)
    train = _load("zara2", "train", data_root=data_root, val_fraction=0.1)
    val = _load("zara2", "val", data_root=data_root, val_fraction=0.1)
    test = _load("zara2", "test", data_root=data_root, val_fraction=0.1)
    assert test.num_windows == _load("zara2", "test", data_root=data_root).num_windows
    # windows lost at the cut only: none is in both, none is made up
    assert train.num_windows + val.num_windows < whole.num_windows
    assert val.num_windows > 0.05 * whole.num_windows
    # every train window ends before its file's cut; every val window starts at or after it
    cuts = {f.name: cut_frame(read_trajectory_file(f.path), 0.1)
            for f in split_files("zara2", "train", data_root=data_root)}
    for ws, before in ((train, True), (val, False)):
        names = [ws.file_names[j] for j in ws.source]
        firsts = ws.window_frames
        lasts = firsts + (ws.seq_len - 1) * np.asarray([ws.skips[j] for j in ws.source])
        for name, first, last in zip(names, firsts, lasts):
            assert (last < cuts[name]) if before else (first >= cuts[name]), (name, first, last, cuts[name])


def test_val_fraction_is_refused_where_it_does_not_apply(data_root):
    from pns_plugin.data.errors import DataError
    from pns_plugin.data.spec import DataSpec

    with pytest.raises(InvalidChoiceError, match="GATraj protocol only"):
        _load("zara2", "val", "sgan", data_root=data_root, val_fraction=0.1)
    with pytest.raises(DataError, match=r"val_fraction must lie in \(0, 1\), got 1.5"):
        _load("zara2", "val", data_root=data_root, val_fraction=1.5)
    with pytest.raises(DataError, match="eth_ucy's GATraj protocol only"):
        DataSpec("world", None, val_fraction=0.1)
    with pytest.raises(DataError, match=r"val_fraction must lie in \(0, 1\)"):
        DataSpec("eth_ucy", "zara2", val_fraction=0.0)
