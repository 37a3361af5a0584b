"""Eq. 1–3 (tracer), Eq. 5 (top-K), Eq. 7 (loss) and the PnS module's invariants."""

import math
import sys
from pathlib import Path

import pytest
import torch

from pns_plugin import CandidateEdges, PnSConfig, PnSInputs, PnSModule, pns_loss
from pns_plugin.core.aggregate import select_top_k
from pns_plugin.core.segment import segment_log_softmax, segment_softmax, segment_topk
from pns_plugin.core.tracer import PredecessorTracer

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402

D, T_F, T_H = 16, 6, 5


def scene(num_agents=7, groups=(0, 0, 0, 0, 1, 1, 2), seed=0):
    g = torch.Generator().manual_seed(seed)
    group = torch.tensor(groups[:num_agents])
    edges = CandidateEdges.within_groups(group)
    h = torch.randn(num_agents, D, generator=g)
    tokens = torch.randn(num_agents, T_H, D, generator=g)
    trace = torch.randn(num_agents, T_H, 2, generator=g)
    future = torch.randn(num_agents, T_F, 2, generator=g)
    return edges, h, tokens, trace, future


def test_segment_softmax_brute_force():
    g = torch.Generator().manual_seed(1)
    index = torch.tensor([2, 0, 2, 2, 0, 3])
    values = torch.randn(6, 4, generator=g) * 10
    got = segment_softmax(values, index, 5)
    for s in range(5):
        sel = index == s
        if sel.any():
            assert torch.allclose(got[sel], values[sel].softmax(0), atol=1e-6)
    assert torch.allclose(segment_log_softmax(values, index, 5).exp(), got)


def test_segment_topk_brute_force_and_padding():
    g = torch.Generator().manual_seed(2)
    index = torch.tensor([1, 1, 0, 1, 3, 3])
    values = torch.rand(6, 3, generator=g)
    edges, vals = segment_topk(values, index, 4, k=2)
    assert edges.shape == (4, 3, 2)
    for s in range(4):
        ids = (index == s).nonzero().flatten().tolist()
        for t in range(3):
            ranked = sorted(ids, key=lambda e: -float(values[e, t]))[:2]
            ranked += [-1] * (2 - len(ranked))
            assert edges[s, t].tolist() == ranked
    assert (edges[2] == -1).all() and torch.isneginf(vals[2]).all()  # segment 2 has no edge
    assert (edges[0, :, 1] == -1).all()  # one candidate: K clamped, padded


def test_tracer_probabilities_sum_to_one_per_successor_and_step():
    edges, h, tokens, _, _ = scene()
    tracer = PredecessorTracer(D, T_F, num_heads=4)
    _, log_probs = tracer(h, h, edges, tokens)
    sums = torch.zeros(h.shape[0], T_F).index_add_(0, edges.successor_index, log_probs.exp())
    has = edges.degree() > 0
    assert torch.allclose(sums[has], torch.ones_like(sums[has]), atol=1e-5)
    assert (sums[~has] == 0).all()


def test_tracer_is_permutation_equivariant_over_candidates():
    edges, h, tokens, _, _ = scene()
    tracer = PredecessorTracer(D, T_F).eval()
    _, lp = tracer(h, h, edges, tokens)
    perm = torch.randperm(edges.num_edges, generator=torch.Generator().manual_seed(3))
    permuted = CandidateEdges(edges.successor_index[perm], edges.candidate_index[perm], 7, 7)
    _, lp2 = tracer(h, h, permuted, tokens)
    assert torch.allclose(lp[perm], lp2, atol=1e-6)
    # relabelling the candidate pool (moving rows) changes nothing either
    pool_perm = torch.randperm(7, generator=torch.Generator().manual_seed(4))
    inverse = torch.argsort(pool_perm)
    relabelled = CandidateEdges(edges.successor_index, inverse[edges.candidate_index], 7, 7)
    _, lp3 = tracer(h, h[pool_perm], relabelled, tokens)
    assert torch.allclose(lp, lp3, atol=1e-6)


def test_tracer_ignores_padding_rows_of_a_dense_batch():
    g = torch.Generator().manual_seed(5)
    b, a = 3, 4
    pool = torch.randn(b * a, D, generator=g)
    mask = torch.tensor([[False, True, True, False], [False, True, False, False], [False, False, False, False]])
    edges = CandidateEdges.from_dense_mask(mask)
    succ = torch.randn(b, D, generator=g)
    tracer = PredecessorTracer(D, T_F).eval()
    _, lp = tracer(succ, pool, edges)
    pool2 = pool.clone()
    pool2.view(b, a, D)[~mask] = 1e4  # garbage in padded rows
    _, lp2 = tracer(succ, pool2, edges)
    assert torch.equal(lp, lp2)


def test_select_top_k_clamps_and_orders():
    edges, h, tokens, _, _ = scene()
    _, lp = PredecessorTracer(D, T_F)(h, h, edges, tokens)
    top, prob = select_top_k(lp.exp(), edges, k=5)
    deg = edges.degree()
    for s in range(7):
        assert int((top[s, 0] >= 0).sum()) == min(5, int(deg[s]))
        assert (prob[s, :, :-1] >= prob[s, :, 1:]).all()
        valid = top[s] >= 0
        assert (edges.successor_index[top[s][valid]] == s).all()


def test_pns_loss_hand_worked():
    # successor 0 with two candidates at two steps; successor 1 with none.
    log_probs = torch.log(torch.tensor([[0.25, 0.5], [0.75, 0.5]]))
    labels = torch.tensor([[1, 0], [-1, -1]])
    want = -(math.log(0.75) + math.log(0.5))
    assert pns_loss(log_probs, labels).item() == pytest.approx(want)
    assert pns_loss(log_probs, labels, "none").tolist() == pytest.approx([want, 0.0])
    labels[0, 1] = -1
    assert pns_loss(log_probs, labels).item() == pytest.approx(-math.log(0.75))
    zero = pns_loss(log_probs.requires_grad_(), torch.full((2, 2), -1))
    assert zero.item() == 0.0 and zero.requires_grad


def test_module_zero_candidates_is_finite():
    module = PnSModule(D, T_F)
    empty = CandidateEdges(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long), 3, 3)
    h = torch.randn(3, D)
    out = module(PnSInputs(h, h, empty, torch.randn(3, T_H, 2), torch.randn(3, T_H, 2),
                           successor_future=torch.randn(3, T_F, 2)))
    assert torch.isfinite(out.fused).all() and out.loss.item() == 0.0
    assert (out.top_edges == -1).all() and out.labelled == 0
    # no candidate pool at all
    none = CandidateEdges(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long), 2, 0)
    out = module(PnSInputs(h[:2], h[:0], none, torch.randn(2, T_H, 2), torch.zeros(0, T_H, 2)))
    assert torch.isfinite(out.fused).all()


def test_gradients_reach_every_pns_parameter():
    edges, h, tokens, trace, future = scene()
    module = PnSModule(D, T_F)
    out = module(PnSInputs(h, h, edges, trace, trace, successor_tokens=tokens, successor_future=future))
    # λ·L_PnS plus a stand-in for the decoder's loss on the fused encodings
    (out.weighted_loss + out.fused.pow(2).mean()).backward()
    missing = [n for n, p in module.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == []


def test_filtered_module_keeps_exactly_the_candidates_within_max_distance():
    edges, h, tokens, trace, future = scene()
    far = trace.clone()
    far[1:] += 100.0  # agent 0 is 100 m from everybody; the others keep their relative positions (a few metres)
    far[5] = far[4] + torch.tensor([0.0, 21.0])  # agent 5 walks 21 m beside agent 4 (its only neighbour)
    module = PnSModule(D, T_F, PnSConfig(max_distance=20.0))
    out = module(PnSInputs(h, h, edges, far, far, successor_tokens=tokens, successor_future=future))
    want = set()
    for i, j in zip(edges.successor_index.tolist(), edges.candidate_index.tolist()):
        dx, dy = (far[j, -1] - far[i, -1]).tolist()  # judged at the last observed positions
        if math.hypot(dx, dy) <= 20.0:
            want.add((i, j))
    kept = set(zip(out.edges.successor_index.tolist(), out.edges.candidate_index.tolist()))
    assert kept == want
    assert not any(i == 0 or j == 0 for i, j in kept)  # agent 0 is far from every candidate
    assert {(1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)} == kept  # the near pairs are kept, 0's and 4-5 dropped
    assert torch.isfinite(out.fused).all()


def test_wrong_shapes_are_named():
    edges, h, tokens, trace, future = scene()
    module = PnSModule(D, T_F)
    with pytest.raises(ValueError, match=r"PnSInputs.successor: expected shape \[7, 16\], got \[7, 8\]"):
        module(PnSInputs(h[:, :8], h, edges, trace, trace))
    with pytest.raises(ValueError, match=r"successor_future: expected shape \[7, 6, 2\], got \[7, 12, 2\]"):
        module(PnSInputs(h, h, edges, trace, trace, successor_future=torch.zeros(7, 12, 2)))
    with pytest.raises(ValueError, match="candidate_index must lie in"):
        CandidateEdges(torch.tensor([0]), torch.tensor([9]), 7, 7)


def test_config_validation():
    with pytest.raises(ValueError, match="top_k"):
        PnSConfig(top_k=0)
    with pytest.raises(ValueError, match="distance"):
        PnSConfig(distance="cosine")
    with pytest.raises(TypeError, match="unknown PnSConfig field"):
        PnSConfig.from_dict({"topk": 2})
    cfg = PnSConfig.paper_thresholds()
    assert cfg.max_distance == 20.0 and cfg.field_of_view == pytest.approx(math.pi)
    assert PnSConfig().top_k == 2 and PnSConfig().loss_weight == 0.5 and PnSConfig().distance == "l2"


def test_relative_trace_features_hand_worked():
    from pns_plugin.core.geometry import relative_trace_features

    # successor walks along +y and stands at (0, 0); candidate trace from (1, 2) to (1, 5)
    succ = torch.tensor([[[0.0, -2.0], [0.0, -1.0], [0.0, 0.0]]])
    cand = torch.tensor([[[1.0, 2.0], [1.0, 3.5], [1.0, 5.0]]])
    trace = torch.cat([succ, cand])
    edges = CandidateEdges(torch.tensor([0]), torch.tensor([1]), 2, 2)
    f = relative_trace_features(edges, trace, trace, num_points=3, scale=1.0)
    # in the successor's frame (+x = heading = world +y): forward distance, then left offset
    assert f[0].tolist() == pytest.approx([2.0, -1.0, 3.5, -1.0, 5.0, -1.0, 1.0], abs=1e-5)
    mask = torch.ones(2, 3, dtype=torch.bool)
    mask[1] = False
    g = relative_trace_features(edges, trace, trace, mask, mask, num_points=3, scale=1.0)
    assert g[0].tolist() == [0.0] * 7  # never observed: zeros and the flag off


def test_without_relative_trace_the_logits_are_eq2_of_the_backbone_encodings_alone():
    """``relative_trace=False``: no trace encoder, and the tracer scores ``(h^i, h^p, s^{i,p})`` of the backbone's
    encodings only (no per-pair feature is added to ``h^p``): the logits equal the reference Eq. 1-2."""
    edges, h, tokens, trace, future = scene()
    torch.manual_seed(0)
    module = PnSModule(D, T_F, PnSConfig(relative_trace=False)).double()
    assert module.trace_encoder is None
    h, tokens, trace, future = h.double(), tokens.double(), trace.double(), future.double()
    out = module(PnSInputs(h, h, edges, trace, trace, successor_tokens=tokens, successor_future=future))
    want = ref.tracer_logits(module.tracer, h, h, edges.successor_index, edges.candidate_index, tokens)
    assert torch.allclose(out.logits, want, atol=1e-12)
    assert torch.isfinite(out.fused).all()


def test_folded_aggregation_equals_the_direct_computation():
    """The aggregator's fast path (projections folded to the successor side) == token MLP + MHA."""
    from pns_plugin.core.aggregate import PredecessorAggregator

    edges, h, tokens, trace, _ = scene()
    torch.manual_seed(0)
    agg = PredecessorAggregator(D, T_F, top_k=2).eval()
    _, lp = PredecessorTracer(D, T_F)(h, h, edges, tokens)
    top, prob = select_top_k(lp.exp(), edges, 2)
    feats = torch.randn(edges.num_edges, D)
    fast = agg(h, h, top, prob, edges, feats)
    direct = agg.reference_forward(h, h, top, prob, edges, feats)
    assert agg._foldable() and torch.allclose(fast, direct, atol=1e-5)


def test_relative_trace_features_never_read_masked_steps():
    from pns_plugin.core.geometry import relative_trace_features

    edges, _, _, trace, _ = scene()
    mask = torch.rand(trace.shape[:2], generator=torch.Generator().manual_seed(7)) > 0.4
    mask[:, -1] = True
    junk = torch.where(mask[..., None], trace, torch.full_like(trace, 1e4))
    a = relative_trace_features(edges, trace, trace, mask, mask)
    b = relative_trace_features(edges, junk, junk, mask, mask)
    assert torch.allclose(a, b)
