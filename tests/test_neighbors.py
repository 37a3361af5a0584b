"""The pure-torch neighbour graphs (box and radius) against brute force, edge cases and a large scene."""

import pytest
import torch
from pns_backbones.common import neighbors
from pns_backbones.common.neighbors import box_graph, grid_candidate_pairs, radius_graph


def brute_force(pos, batch, keep, loop=False):
    """Set of (source j, target i) pairs of the same scene with keep(pos_i - pos_j) true."""
    diff = pos[:, None] - pos[None]  # [i, j]
    ok = keep(diff) & (batch[:, None] == batch[None])
    if not loop:
        ok.fill_diagonal_(False)
    i, j = ok.nonzero(as_tuple=True)
    return set(zip(j.tolist(), i.tolist()))


def box_rule(w):
    return lambda d: (d.abs() <= w).all(-1)


def radius_rule(r):
    return lambda d: d.pow(2).sum(-1) < r * r


def as_set(edge_index):
    assert edge_index.dtype == torch.long and edge_index.dim() == 2 and edge_index.shape[0] == 2
    pairs = list(zip(*edge_index.tolist()))
    assert len(pairs) == len(set(pairs)), "duplicate edges"
    return set(pairs)


def random_scenes(n, scenes, extent, seed, integer=False):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n, 2, generator=g) * extent
    if integer:  # many exact ties on the box boundary
        pos = pos.round()
    batch = torch.randint(0, scenes, (n,), generator=g)  # scenes interleaved, not sorted
    return pos, batch


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("loop", [False, True])
def test_box_graph_matches_brute_force(seed, loop):
    pos, batch = random_scenes(400, 5, 40.0, seed, integer=seed != 2)
    w = 10.0 if seed != 1 else 3.0
    edge_index = box_graph(pos, batch, w, loop=loop)
    assert as_set(edge_index) == brute_force(pos, batch, box_rule(w), loop)
    # sorted by (target, source)
    key = edge_index[1] * pos.shape[0] + edge_index[0]
    assert torch.all(key[1:] > key[:-1])


def test_box_graph_boundary_is_inclusive():
    pos = torch.tensor([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [-10.0, -10.0], [10.001, 0.0], [0.0, -10.0001]])
    edge_index = box_graph(pos, torch.zeros(6, dtype=torch.long), 10.0)
    nbrs_of_0 = set(edge_index[0][edge_index[1] == 0].tolist())
    assert nbrs_of_0 == {1, 2, 3}  # on the boundary: in; just beyond: out
    assert as_set(edge_index) == brute_force(pos, torch.zeros(6, dtype=torch.long), box_rule(10.0))


def test_box_graph_never_crosses_scenes():
    pos = torch.zeros(4, 2)  # all at the same point
    batch = torch.tensor([0, 1, 1, 2])
    assert as_set(box_graph(pos, batch, 10.0)) == {(1, 2), (2, 1)}


def test_empty_and_single_agent():
    empty = torch.zeros(0, 2)
    none = torch.zeros(0, dtype=torch.long)
    for fn in (lambda p, b, **k: box_graph(p, b, 10.0, **k), lambda p, b, **k: radius_graph(p, 10.0, b, **k)):
        assert fn(empty, none).shape == (2, 0)
        one = torch.tensor([[3.0, 4.0]])
        assert fn(one, torch.zeros(1, dtype=torch.long)).shape == (2, 0)
        assert fn(one, torch.zeros(1, dtype=torch.long), loop=True).tolist() == [[0], [0]]
    assert box_graph(torch.zeros(3, 2)).shape == (2, 6)  # batch=None: one scene


def test_zero_half_width_and_far_apart_extents():
    pos = torch.tensor([[1.0, 1.0], [1.0, 1.0], [1.0, 1.5], [1e6, -1e6], [1e6, -1e6 + 0.5]], dtype=torch.float64)
    batch = torch.zeros(5, dtype=torch.long)
    assert as_set(box_graph(pos, batch, 0.0)) == {(0, 1), (1, 0)}
    assert as_set(box_graph(pos, batch, 0.5)) == brute_force(pos, batch, box_rule(0.5))


def test_invalid_inputs():
    with pytest.raises(ValueError):
        box_graph(torch.zeros(3, 2), torch.zeros(2, dtype=torch.long), 1.0)
    with pytest.raises(ValueError):
        box_graph(torch.zeros(3, 2), None, -1.0)
    with pytest.raises(ValueError):
        box_graph(torch.tensor([[0.0, float("nan")]]), None, 1.0)
    with pytest.raises(ValueError):
        radius_graph(torch.zeros(3, 2), 0.0)


def test_chunked_expansion_equals_one_shot(monkeypatch):
    pos, batch = random_scenes(600, 2, 30.0, seed=3)
    full = box_graph(pos, batch, 5.0)
    monkeypatch.setattr(neighbors, "CHUNK_PAIRS", 8000)  # several chunks, split inside agent ranges
    assert torch.equal(box_graph(pos, batch, 5.0), full)


def test_grid_candidates_cover_every_pair():
    pos, batch = random_scenes(300, 3, 20.0, seed=4)
    source, target = grid_candidate_pairs(pos, batch, 2.0)
    cand = set(zip(source.tolist(), target.tolist()))
    assert brute_force(pos, batch, box_rule(2.0), loop=True) <= cand


@pytest.mark.parametrize("seed", [0, 1])
def test_radius_graph_fallback_matches_brute_force(seed):
    pos, batch = random_scenes(400, 4, 30.0, seed, integer=True)  # integer ties: distance exactly r is out
    edge_index = radius_graph(pos, 5.0, batch, use_pyg=False)
    assert as_set(edge_index) == brute_force(pos, batch, radius_rule(5.0))
    assert as_set(radius_graph(pos, 5.0, batch, loop=True, use_pyg=False)) == brute_force(
        pos, batch, radius_rule(5.0), loop=True
    )


def test_radius_graph_automatic_choice_works_without_pyg_kernels():
    pos, batch = random_scenes(200, 2, 20.0, seed=5)
    assert as_set(radius_graph(pos, 4.0, batch)) == brute_force(pos, batch, radius_rule(4.0))


def test_radius_graph_max_num_neighbors_keeps_the_nearest():
    pos, batch = random_scenes(300, 1, 10.0, seed=6)
    k = 5
    edge_index = radius_graph(pos, 3.0, batch, max_num_neighbors=k, use_pyg=False)
    full = radius_graph(pos, 3.0, batch, use_pyg=False)
    source, target = edge_index
    assert torch.bincount(target, minlength=300).max() <= k
    for i in range(0, 300, 37):  # messages flow j -> i: the k neighbours of target i are its nearest
        all_j = full[0][full[1] == i]
        d = (pos[all_j] - pos[i]).norm(dim=-1)
        expected = set(all_j[torch.argsort(d, stable=True)[:k]].tolist())
        assert set(source[target == i].tolist()) == expected
    assert as_set(edge_index) <= as_set(full)


def test_radius_graph_higher_dimension():
    g = torch.Generator().manual_seed(7)
    pos = torch.rand(200, 3, generator=g) * 10
    batch = torch.zeros(200, dtype=torch.long)
    assert as_set(radius_graph(pos, 2.0, batch, use_pyg=False)) == brute_force(pos, batch, radius_rule(2.0))


def test_ten_thousand_agents_in_one_scene():
    pos, _ = random_scenes(10_000, 1, 1000.0, seed=8)
    batch = torch.zeros(10_000, dtype=torch.long)
    edge_index = box_graph(pos, batch, 10.0)
    # chunked brute force: targets 0..N in blocks
    expected = set()
    for start in range(0, 10_000, 2000):
        d = (pos[start : start + 2000, None] - pos[None]).abs()
        ok = (d <= 10.0).all(-1)
        i, j = ok.nonzero(as_tuple=True)
        i = i + start
        keep = i != j
        expected |= set(zip(j[keep].tolist(), i[keep].tolist()))
    assert as_set(edge_index) == expected
    assert as_set(radius_graph(pos, 10.0, batch, use_pyg=False)) <= expected
