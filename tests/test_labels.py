"""Eq. 8–9 (ground-truth predecessor labels) and the Table 10 filter against brute-force loops."""

import math
import sys
from pathlib import Path

import pytest
import torch

from pns_plugin import CandidateEdges, filter_candidates, predecessor_labels
from pns_plugin.core.labels import heading_from_trace

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402


def brute_force_labels(succ_idx, cand_idx, future, future_mask, trace, trace_mask, distance, max_distance=None):
    """Plain Python: for each successor and step, the candidate whose trace vertex is nearest."""
    num_succ, num_steps = future.shape[:2]
    labels = [[-1] * num_steps for _ in range(num_succ)]
    for i in range(num_succ):
        for t in range(num_steps):
            if future_mask is not None and not bool(future_mask[i, t]):
                continue
            best, best_d = -1, math.inf
            for e in range(len(succ_idx)):
                if int(succ_idx[e]) != i:
                    continue
                c = int(cand_idx[e])
                for tau in range(trace.shape[1]):
                    if trace_mask is not None and not bool(trace_mask[c, tau]):
                        continue
                    dx = float(future[i, t, 0] - trace[c, tau, 0])
                    dy = float(future[i, t, 1] - trace[c, tau, 1])
                    d = math.hypot(dx, dy) if distance == "l2" else abs(dx) + abs(dy)
                    if d < best_d:
                        best, best_d = e, d
            if max_distance is not None and best_d > max_distance:
                best = -1
            labels[i][t] = best
    return torch.tensor(labels, dtype=torch.long).view(num_succ, num_steps)


def random_scene(seed, num_agents=9, num_groups=3, t_h=5, t_f=6, masked=True):
    g = torch.Generator().manual_seed(seed)
    group = torch.randint(0, num_groups, (num_agents,), generator=g)
    edges = CandidateEdges.within_groups(group)
    # drop a random subset of pairs to make degrees uneven (and some successors empty)
    keep = torch.rand(edges.num_edges, generator=g) > 0.3
    edges = edges.select(keep)
    future = torch.randn(num_agents, t_f, 2, generator=g) * 5
    trace = torch.randn(num_agents, t_h, 2, generator=g) * 5
    trace_mask = torch.rand(num_agents, t_h, generator=g) > 0.3 if masked else None
    future_mask = torch.rand(num_agents, t_f, generator=g) > 0.2 if masked else None
    return edges, future, future_mask, trace, trace_mask


@pytest.mark.parametrize("distance", ["l2", "l1"])
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("masked", [False, True])
def test_labels_equal_brute_force(distance, seed, masked):
    edges, future, future_mask, trace, trace_mask = random_scene(seed, masked=masked)
    got = predecessor_labels(edges, future, trace, trace_mask, future_mask, distance)
    want = brute_force_labels(edges.successor_index, edges.candidate_index, future, future_mask, trace,
                              trace_mask, distance)
    assert torch.equal(got, want)


def test_labels_max_distance_masks_far_steps():
    edges, future, future_mask, trace, trace_mask = random_scene(3, masked=False)
    got = predecessor_labels(edges, future, trace, distance="l2", max_distance=4.0)
    want = brute_force_labels(edges.successor_index, edges.candidate_index, future, None, trace, None, "l2", 4.0)
    assert torch.equal(got, want)
    assert (got == -1).any()


def test_labels_hand_worked_l1_vs_l2():
    # successor 0 with candidates 1 and 2; target future point at (3, 3).
    edges = CandidateEdges(torch.tensor([0, 0]), torch.tensor([1, 2]), 3, 3)
    future = torch.zeros(3, 1, 2)
    future[0, 0] = torch.tensor([3.0, 3.0])
    trace = torch.zeros(3, 2, 2)
    trace[1] = torch.tensor([[0.0, 3.0], [0.0, 3.0]])  # L2 = 3, L1 = 3
    trace[2] = torch.tensor([[5.0, 5.0], [5.0, 5.0]])  # L2 = 2.83, L1 = 4
    assert predecessor_labels(edges, future, trace, distance="l2")[0, 0] == 1  # edge 1 → candidate 2
    assert predecessor_labels(edges, future, trace, distance="l1")[0, 0] == 0  # edge 0 → candidate 1


def test_labels_empty_and_fully_masked_cases():
    empty = CandidateEdges(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long), 4, 4)
    labels = predecessor_labels(empty, torch.randn(4, 12, 2), torch.randn(4, 8, 2))
    assert labels.shape == (4, 12) and (labels == -1).all()
    edges = CandidateEdges(torch.tensor([0]), torch.tensor([1]), 2, 2)
    no_obs = torch.zeros(2, 8, dtype=torch.bool)
    labels = predecessor_labels(edges, torch.randn(2, 12, 2), torch.randn(2, 8, 2), no_obs)
    assert (labels == -1).all()


def test_filter_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    n = 30
    group = torch.randint(0, 2, (n,), generator=g)
    edges = CandidateEdges.within_groups(group)
    pos = torch.rand(n, 2, generator=g) * 60 - 30
    heading = torch.rand(n, generator=g) * 2 * math.pi - math.pi
    heading[0] = float("nan")  # a static successor: distance rule only
    kept = filter_candidates(edges, pos, pos, heading, max_distance=20.0, field_of_view=math.pi)
    want = set()
    for e in range(edges.num_edges):
        i, j = int(edges.successor_index[e]), int(edges.candidate_index[e])
        dx, dy = (pos[j] - pos[i]).tolist()
        if math.hypot(dx, dy) > 20.0:
            continue
        if not math.isnan(float(heading[i])):
            off = (math.atan2(dy, dx) - float(heading[i]) + math.pi) % (2 * math.pi) - math.pi
            if abs(off) > math.pi / 2 + 1e-9:
                continue
        want.add((i, j))
    got = set(zip(kept.successor_index.tolist(), kept.candidate_index.tolist()))
    assert got == want and 0 < len(got) < edges.num_edges


def test_heading_from_trace_uses_last_valid_step():
    trace = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, True], [True, True, True]])
    h = heading_from_trace(trace, mask)
    assert h[0] == pytest.approx(math.pi / 2) and math.isnan(float(h[1]))
    mask[0, 2] = False
    assert heading_from_trace(trace, mask)[0] == pytest.approx(0.0)


def test_filter_uses_last_valid_observation_not_padding():
    """A neighbour not observed at the last step must be judged where it was last seen."""
    from pns_plugin import PnSConfig, PnSInputs, PnSModule

    edges = CandidateEdges(torch.tensor([0, 0]), torch.tensor([1, 2]), 3, 3)
    trace = torch.zeros(3, 4, 2)
    trace[0] = torch.tensor([[0.0, -3.0], [0.0, -2.0], [0.0, -1.0], [0.0, 0.0]])  # successor heading +y
    trace[1, :2] = torch.tensor([[0.0, 500.0], [0.0, 501.0]])  # far away, then unobserved (padding 0, 0)
    trace[2] = torch.tensor([[0.0, 5.0], [0.0, 6.0], [0.0, 7.0], [0.0, 8.0]])  # near, ahead
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[1, 2:] = False
    module = PnSModule(8, 2, PnSConfig(max_distance=20.0))
    h = torch.randn(3, 8)
    out = module(PnSInputs(h, h, edges, trace, trace, successor_trace_mask=mask, candidate_trace_mask=mask))
    assert out.edges.candidate_index.tolist() == [2]


@pytest.mark.parametrize("distance", ["l2", "l1"])
@pytest.mark.parametrize("seed", range(6))
def test_pruned_labels_equal_a_plain_loop_on_crowds_with_ties(monkeypatch, distance, seed):
    """The bounds only skip work: clustered crowds, static candidates (a box that is a point), exact
    duplicate traces (ties: the earliest edge), masked vertices, a candidate never observed, chunks. The
    expected labels come from :func:`reference_maths.predecessor_labels`, a plain-float loop over every
    (successor, step, candidate, vertex) that shares no code with the package (``trace_distances`` included)."""
    import pns_plugin.core.labels as labels_mod

    g = torch.Generator().manual_seed(seed)
    n, t_h, t_f = 60, 8, 12
    group = torch.randint(0, 3, (n,), generator=g)
    edges = CandidateEdges.within_groups(group)
    edges = edges.select(torch.rand(edges.num_edges, generator=g) > 0.2)
    if seed % 2:  # pairs not grouped by successor
        perm = torch.randperm(edges.num_edges, generator=g)
        edges = CandidateEdges(edges.successor_index[perm], edges.candidate_index[perm], n, n)
    start = torch.randn(n, 1, 2, generator=g) * 4 + 100.0  # far from the origin, as in metres of a map
    trace = start + (torch.randn(n, 1, 2, generator=g) * 0.4).expand(n, t_h, 2).cumsum(1)
    trace[:5] = trace[:5, -1:].expand(5, t_h, 2).clone()  # static agents
    trace[5:8] = trace[8:11].clone()  # duplicates of other agents' traces
    future = trace[:, -1:] + (torch.randn(n, 1, 2, generator=g) * 0.4).expand(n, t_f, 2).cumsum(1)
    trace_mask = torch.rand(n, t_h, generator=g) > 0.25
    trace_mask[11] = False  # never observed
    future_mask = torch.rand(n, t_f, generator=g) > 0.1
    for kwargs in ({}, {"trace_mask": trace_mask, "future_mask": future_mask}, {"max_distance": 1.5}):
        want = ref.predecessor_labels(edges.successor_index, edges.candidate_index, future, trace,
                                      kwargs.get("trace_mask"), kwargs.get("future_mask"), distance,
                                      kwargs.get("max_distance"))
        for chunk, small in ((1 << 15, 0), (7, 0), (1 << 15, 1 << 30), (7, 1 << 30)):  # pruned, then exhaustive
            monkeypatch.setattr(labels_mod, "LABEL_CHUNK_PAIRS", chunk)
            monkeypatch.setattr(labels_mod, "SMALL_LABEL_PROBLEM", small)
            got = predecessor_labels(edges, future, trace, kwargs.get("trace_mask"), kwargs.get("future_mask"),
                                     distance, kwargs.get("max_distance"))
            assert torch.equal(got, want), (kwargs.keys(), chunk, small)
