"""Argoverse 1 with ``targets="all"`` (every complete track a training target, evaluation on the AGENT)
and ``map="osm_navmap"`` (OpenStreetMap road centre lines, not lanes, cut around each target)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data_root, require_dataset
from hypothesis import given
from hypothesis import strategies as st

from pns_plugin.data.errors import DataError, DataFormatError, DataRootError
from pns_plugin.data.types import AGENT_TYPES
from pns_plugin.data.vehicle import argoverse1 as av1
from pns_plugin.data.vehicle import osm_navmap as osm

HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n"


def _root() -> Path:
    """The data root holding both folders (skip only without a data root; a missing folder fails: conftest)."""
    require_dataset(av1.DATASET_DIR)
    require_dataset(osm.NAVMAP_DIR)
    return require_data_root()


def _csv(path: Path, tracks: dict[str, tuple[str, range]], city: str = "PIT") -> Path:
    """A synthetic sequence: ``tracks[id] = (OBJECT_TYPE, steps)``; track k drives along +x at y = 4k. Rows in
    time order (as Argoverse 1 writes them; a file running backwards in time is refused), tracks in the
    order given within a timestamp."""
    rows = []
    for k, (tid, (otype, steps)) in enumerate(tracks.items()):
        for t in steps:
            rows.append((t, k, f"{t * 0.1:.1f},{tid},{otype},{1000.0 + 1.5 * t:.3f},{500.0 + 4.0 * k:.3f},{city}\n"))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(HEADER + "".join(row for _, _, row in sorted(rows)))
    return path


# ---------------------------------------------------------------------------------------------
# targets = "all"
# ---------------------------------------------------------------------------------------------


def test_every_complete_track_is_a_target_in_its_own_frame(tmp_path):
    path = _csv(tmp_path / "7.csv", {"a": ("OTHERS", range(50)), "ag": ("AGENT", range(50)),
                                     "short": ("OTHERS", range(10, 50)), "av": ("AV", range(50))})
    seq = av1.read_argoverse1_csv(path)
    rows = av1.complete_tracks(seq)
    assert [seq.track_ids[r] for r in rows] == ["ag", "a", "av"]  # AGENT first, then by first appearance
    samples, _ = av1.sequence_samples(seq, 10, None, "all")
    assert [s.sample_id for s in samples] == ["7", "7_a", "7_av"]
    focal, _ = av1.sequence_samples(seq, 10, None, "focal")
    assert len(focal) == 1 and np.array_equal(focal[0].agents, samples[0].agents)
    for s, row in zip(samples, rows, strict=True):
        assert np.array_equal(s.agents[0, -1], [0.0, 0.0]) and s.agent_type[0] == AGENT_TYPES["vehicle"]
        assert np.allclose(s.to_global(s.future), seq.positions[row, 20:50], atol=1e-6)
        assert np.allclose(s.future[:, 0], 0.0, atol=1e-6) and (np.diff(s.future[:, 1]) > 0).all()  # heading +y
        assert s.num_agents == 4  # everybody else is a neighbour
    # the AV comes first among the neighbours of a non-AV target (y = 500 + 4 * 3; row 2 of the file's first
    # appearances a, ag, av, short: "short" starts at step 10)
    assert list(seq.track_ids) == ["a", "ag", "av", "short"]
    assert np.allclose(samples[1].to_global(samples[1].agents[1, -1]), [1028.5, 512.0], atol=1e-6)
    assert np.allclose(seq.positions[2, 19], [1028.5, 512.0])


def test_no_complete_track_is_a_counted_skip_and_eval_stays_on_the_agent(tmp_path):
    root = tmp_path / "root" / av1.DATASET_DIR / "data"
    _csv(root / "1.csv", {"ag": ("AGENT", range(50)), "o": ("OTHERS", range(50))})
    _csv(root / "2.csv", {"ag": ("AGENT", range(5, 50)), "o": ("OTHERS", range(3))})
    samples, report = av1.load_argoverse1("all", tmp_path / "root", progress=False, use_cache=False, targets="all")
    assert [s.sample_id for s in samples] == ["1", "1_o"] and report.skipped == {"no_complete_track": 1}
    assert av1.effective_targets("train", "all") == "all" and av1.effective_targets("val", "all") == "focal"
    assert av1.effective_targets("test", "all", eval_targets="all") == "all"
    with pytest.raises(DataError, match="unknown targets 'some'"):
        av1.effective_targets("train", "some")


def test_split_counts_with_every_complete_track():
    """The exact counts of the module docstring (reading only; the full build is the next test's job)."""
    folder = av1.argoverse1_dir(_root())
    names = [p.name for p in folder.glob("*.csv")]
    counts = {split: sum(len(av1.complete_tracks(av1.read_argoverse1_csv(folder / n)))
                         for n in av1.split_files(names, split)) for split in ("train", "val", "test")}
    assert counts == av1.SUBSET_ALL_TARGET_COUNTS
    assert sum(counts.values()) == 18_024


def test_loader_all_targets_eval_focal_and_cache_keyed_by_targets(tmp_path):
    root = _root()
    train_all, rep = av1.load_argoverse1("train", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=40,
                                         targets="all")
    train_focal, _ = av1.load_argoverse1("train", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=40)
    assert len(train_focal) == 40 and len(train_all) > 5 * 40 and rep.num_skipped == 0
    assert {s.sample_id for s in train_focal} < {s.sample_id for s in train_all}
    assert all(s.agents.shape[1:] == (5, 2) and s.future.shape == (6, 2) and s.future_mask.all() for s in train_all)
    val_all, _ = av1.load_argoverse1("val", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=20,
                                     targets="all")
    val_focal, _ = av1.load_argoverse1("val", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=20)
    assert [s.sample_id for s in val_all] == [s.sample_id for s in val_focal]  # evaluation on the AGENT
    val_every, _ = av1.load_argoverse1("val", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=20,
                                       targets="all", eval_targets="all")
    assert len(val_every) > len(val_focal)
    files = sorted(p.name for p in tmp_path.glob("*.npz"))
    assert len(files) == 4 and any("_all_" in f for f in files)  # val with targets="all" reuses the focal cache
    again, rep2 = av1.load_argoverse1("train", root, rate_hz=2, cache_dir=tmp_path, progress=False, limit=40,
                                      targets="all")
    assert rep2.from_cache and [s.sample_id for s in again] == [s.sample_id for s in train_all]


def test_dataspec_targets_reach_the_loader_and_the_default_map_is_none(tmp_path, monkeypatch):
    from pns_plugin.data.registry import load_split
    from pns_plugin.data.spec import DataSpec

    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path))
    spec = DataSpec("argoverse1", None, rate_hz=2, limit=10, targets="all", data_root=str(_root()))
    assert spec.map is None and DataSpec("argoverse1").map is None and DataSpec("nuscenes").map == "hd"
    assert len(load_split(spec, "train", progress=False)) > 10
    assert len(load_split(spec, "test", progress=False)) == 10
    card = av1.DATASET.card(spec)
    assert card["targets"] == {"train": "all", "val": "focal", "test": "focal"}
    hd = DataSpec("argoverse1", None, map="hd", data_root=str(_root()))
    with pytest.raises(DataError, match="argoverse1 has no HD map here.*osm_navmap"):
        load_split(hd, "train", progress=False)
    with pytest.raises(DataError, match="no HD map"):
        av1.load_argoverse1("train", _root(), map_source="hd")


# ---------------------------------------------------------------------------------------------
# The OSM road graph
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("city", "nodes", "edges"), [("MIA", 3940, 6544), ("PIT", 9476, 16093)])
def test_road_graph_matches_the_manifest_and_the_grid_query_is_exact(city, nodes, edges):
    graph = osm.load_road_graph(osm.navmap_dir(_root()) / f"{city}.json")
    assert graph.nodes.shape == (nodes, 2) and graph.num_edges == edges
    assert osm.load_road_graph(osm.navmap_dir(_root()) / f"{city}.json") is graph  # one index per city
    seg = graph.segments
    rng = np.random.default_rng(0)
    lo, hi = graph.nodes.min(axis=0), graph.nodes.max(axis=0)
    for center in rng.uniform(lo, hi, size=(25, 2)):
        for radius in (5.0, 94.3, 250.0):
            a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
            t = np.clip(np.einsum("ij,ij->i", center - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1)
            brute = np.flatnonzero(np.hypot(*(a + t[:, None] * d - center).T) <= radius)
            assert np.array_equal(graph.edges_near(center, radius), brute)


def test_navmap_chunks_and_tracks_lie_on_the_roads(tmp_path):
    root = _root()
    samples, report = av1.load_argoverse1("val", root, rate_hz=10, cache_dir=tmp_path, progress=False, limit=60,
                                          map_source="osm_navmap")
    assert report.num_skipped == 0 and len(samples) == 60
    gaps = []
    for s in samples:
        assert s.lanes.shape[1:] == (10, 2) and (s.lane_attrs == 0).all() and s.num_lanes > 0
        pts = s.lanes[s.lane_mask]
        assert np.all(np.abs(pts[:, 0]) <= 50 + 1e-3) and np.all((pts[:, 1] >= -20 - 1e-3) & (pts[:, 1] <= 80 + 1e-3))
        steps = np.hypot(*np.diff(s.lanes, axis=1).transpose(2, 0, 1))[s.lane_mask[:, 1:]]
        assert np.all(steps <= 1.5 + 1e-3)  # ~1 m resampling (length / round(length))
        track = np.concatenate([s.agents[0], s.future])
        gaps.append(np.median(np.hypot(*(track[:, None] - pts[None]).transpose(2, 0, 1)).min(axis=1)))
    assert np.median(gaps) < 4.0  # the MANIFEST: AGENT points ~2 m from the road centre lines
    # the control: the same tracks shifted by (137, 211) m in the city are far from the roads there
    folder, maps = av1.argoverse1_dir(root), osm.navmap_dir(root)
    shifted = []
    for s in samples[:25]:
        seq = av1.read_argoverse1_csv(folder / f"{s.sample_id}.csv")
        graph = osm.load_road_graph(osm.city_graph_path(maps, seq.city))
        same, _ = av1.sequence_to_sample(seq, 10, road_graph=graph)
        assert np.array_equal(same.lanes, s.lanes)
        seq.positions = seq.positions + np.array([137.0, 211.0])
        far, _ = av1.sequence_to_sample(seq, 10, road_graph=graph)
        track = np.concatenate([far.agents[0], far.future])
        pts = far.lanes[far.lane_mask]
        shifted.append(np.inf if len(pts) == 0 else
                       np.median(np.hypot(*(track[:, None] - pts[None]).transpose(2, 0, 1)).min(axis=1)))
    assert np.median(shifted) > 2.5 * np.median(gaps)


def test_navmap_setup_errors_and_counted_skips(tmp_path):
    root = tmp_path / "root"
    data = root / av1.DATASET_DIR / "data"
    _csv(data / "1.csv", {"ag": ("AGENT", range(50))}, city="")
    with pytest.raises(DataRootError, match="no Argoverse 1 road graphs"):
        av1.load_argoverse1("all", root, progress=False, use_cache=False, map_source="osm_navmap")
    maps = root / osm.NAVMAP_DIR
    maps.mkdir(parents=True)
    (maps / "MIA.json").write_text(json.dumps({"directed": True, "nodes": [{"id": 0, "x": 0.0, "y": 0.0},
                                                                        {"id": 1, "x": 1100.0, "y": 500.0}],
                                               "adjacency": [[{"id": 1}], []]}))
    _csv(data / "2.csv", {"ag": ("AGENT", range(50))}, city="MIA")
    samples, report = av1.load_argoverse1("all", root, progress=False, use_cache=False, map_source="osm_navmap")
    assert [s.sample_id for s in samples] == ["2"] and report.skipped == {"no_city": 1}
    assert samples[0].num_lanes > 0  # the one road passes the target
    _csv(data / "3.csv", {"ag": ("AGENT", range(50))}, city="PIT")
    with pytest.raises(DataRootError, match=r"PIT\.json not found for city 'PIT'"):
        av1.load_argoverse1("all", root, progress=False, use_cache=False, map_source="osm_navmap")


def _graph(**changes):
    obj = {"directed": True, "multigraph": False, "graph": [],
           "nodes": [{"id": 0, "x": 0.0, "y": 0.0}, {"id": 1, "x": 10.0, "y": 0.0}, {"id": 2, "x": 10.0, "y": 10.0}],
           "adjacency": [[{"id": 1}], [{"id": 2}, {"id": 0}], []]}
    obj.update(changes)
    return obj


@pytest.mark.parametrize(
    ("text", "field", "match"),
    [
        ('{"nodes": [', None, "invalid JSON"),
        (json.dumps(_graph(nodes=None)), "nodes", "expected a list"),
        (json.dumps({"nodes": []}), "adjacency", "missing key 'adjacency'"),
        (json.dumps(_graph(adjacency=[[], []])), "adjacency", "2 adjacency lists for 3 nodes"),
        (json.dumps(_graph(nodes=[{"id": 0, "x": 0.0, "y": 0.0}, {"id": 1, "x": float("nan"), "y": 0.0},
                                  {"id": 2, "x": 1.0, "y": 1.0}])), "nodes[1].x", "expected finite metres"),
        (json.dumps(_graph(nodes=[{"id": 0, "x": 0.0, "y": 0.0}, {"id": 0, "x": 1.0, "y": 0.0},
                                  {"id": 2, "x": 1.0, "y": 1.0}])), "nodes[1].id", r"also at nodes\[0\]"),
        (json.dumps(_graph(nodes=[{"id": 0, "x": 0.0}, {"id": 1, "x": 1.0, "y": 0.0},
                                  {"id": 2, "x": 1.0, "y": 1.0}])), "nodes[0].y", "missing key 'y'"),
        (json.dumps(_graph(adjacency=[[{"id": 7}], [], []])), "adjacency[0][0].id", "is not a node id"),
        (json.dumps(_graph(nodes=[{"id": 0, "x": "3", "y": 0.0}, {"id": 1, "x": 1.0, "y": 0.0},
                                  {"id": 2, "x": 1.0, "y": 1.0}])), "nodes[0].x", "is not a number"),
    ],
)
def test_bad_road_graphs_name_the_file_and_field(tmp_path, text, field, match):
    path = tmp_path / "MIA.json"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=match) as info:
        osm.read_road_graph(path)
    assert info.value.path == str(path) and info.value.field == field
    if field is None:
        assert info.value.line == 1


def test_small_graph_query_and_polylines(tmp_path):
    path = tmp_path / "g.json"
    path.write_text(json.dumps(_graph()))
    graph = osm.read_road_graph(path, cell=3.0)
    assert graph.edges.tolist() == [[0, 1], [1, 2], [1, 0]]  # the two-way edge appears in both directions
    assert graph.edges_near([5.0, 1.0], 1.0).tolist() == [0, 2]
    assert graph.edges_near([12.0, 5.0], 2.0).tolist() == [1]
    assert graph.edges_near([50.0, 50.0], 5.0).tolist() == []
    lines, attrs = graph.polylines_near([5.0, 1.0], 1.0)
    assert [line.tolist() for line in lines] == [[[0, 0], [10, 0]], [[10, 0], [0, 0]]] and attrs.shape == (2, 3)
    assert osm.extent_radius(None) == 100.0 and osm.extent_radius(av1.DEFAULT_EXTENT) == pytest.approx(94.34, 1e-3)


_TMP = Path(tempfile.mkdtemp(prefix="pns_osm_fuzz_"))
_JSON = st.recursive(st.none() | st.booleans() | st.integers(-3, 5) | st.floats(allow_nan=True) | st.text(max_size=2),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.sampled_from(["id", "x", "y"]), kids,
                                                                                max_size=3), max_leaves=8)


@given(st.sampled_from(["nodes", "adjacency"]), st.integers(0, 2), st.sampled_from(["id", "x", "y", None]), _JSON)
def test_fuzzed_road_graphs_load_or_raise_a_format_error(key, index, sub, value):
    obj = _graph()
    if sub is None or not isinstance(obj[key][index], dict):
        obj[key][index] = value
    else:
        obj[key][index][sub] = value
    path = _TMP / "fuzz.json"
    path.write_text(json.dumps(obj))
    try:
        graph = osm.read_road_graph(path)
    except DataFormatError as exc:
        assert str(path) in str(exc)
        return
    assert np.isfinite(graph.nodes).all() and graph.edges.min(initial=0) >= 0
    graph.edges_near([5.0, 5.0], 20.0)
