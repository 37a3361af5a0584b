"""The opt-in ``PnSConfig.packed_encoder_attention`` (issue 38): the same maths as the dense Eq. 5, less work.

Not bit-identical (other GEMM shapes), so it is off by default and left out of the config's dict (no run
record's key changes). Checked here: on real batches (GATraj zara2, LAformer Argoverse 1) the packed encoder
gives the dense encoder's outputs and gradients to float rounding, from the same parameters; on a hand-made
scene with a pair last observed before the current step (the per-pair path) as well.
"""

from __future__ import annotations

import pytest
import torch

from pns_plugin import PnSConfig
from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.encoder import SuccessorFrameEncoder


def test_packed_field_is_off_by_default_and_out_of_the_key():
    assert PnSConfig().packed_encoder_attention is False and PnSConfig.paper().packed_encoder_attention is False
    assert "packed_encoder_attention" not in PnSConfig.paper().to_dict()
    assert "packed_encoder_attention" not in PnSConfig().to_dict()
    on = PnSConfig.paper(packed_encoder_attention=True)
    assert on.to_dict()["packed_encoder_attention"] is True and on.form == "paper" and on.extensions() == []
    assert PnSConfig.from_dict(on.to_dict()) == on
    with pytest.raises(Exception, match="packed_encoder_attention"):
        PnSConfig.paper(packed_encoder_attention="yes")


def _pair(dim=16, heads=1):
    torch.manual_seed(0)
    dense = SuccessorFrameEncoder(dim, heads).double()
    packed = SuccessorFrameEncoder(dim, heads, packed=True).double()
    packed.load_state_dict(dense.state_dict())
    return dense, packed


def _compare(dense, packed, args):
    outs = []
    for enc in (dense, packed):
        enc.zero_grad()
        res = enc(*args)
        loss = (res.successor.sin().sum() + res.candidates.cos().sum() + (res.tokens ** 2).sum())
        loss.backward()
        outs.append((res, {n: p.grad.clone() for n, p in enc.named_parameters() if p.grad is not None}))
    (a, ga), (b, gb) = outs
    for field in ("successor", "candidates", "tokens"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape
        assert torch.allclose(x, y, atol=1e-10, rtol=1e-9), (field, (x - y).abs().max())
    assert set(ga) == set(gb)
    for n in ga:
        assert torch.allclose(ga[n], gb[n], atol=1e-9, rtol=1e-8), (n, (ga[n] - gb[n]).abs().max())


@pytest.mark.parametrize("heads", [1, 4])
def test_packed_equals_dense_on_a_hand_made_scene(heads):
    """Three successors, uneven degrees, a candidate missing at the current step (its pair is read at an
    earlier step) and a successor without candidates; float64, so only rounding can differ."""
    dense, packed = _pair(16, heads)
    g = torch.Generator().manual_seed(1)
    trace = torch.cumsum(torch.randn(6, 5, 2, generator=g, dtype=torch.float64), dim=1)
    mask = torch.ones(6, 5, dtype=torch.bool)
    mask[4, -1] = False  # candidate 4 last seen one step before now
    mask[5, :2] = False
    edges = CandidateEdges(torch.tensor([0, 0, 0, 1, 1]), torch.tensor([3, 4, 5, 4, 0]), 3, 6)
    _compare(dense, packed, (edges, trace[:3], trace, mask[:3], mask))


@pytest.mark.usefixtures("data_root")
@pytest.mark.parametrize("name", ["gatraj_zara2", "laformer_av1"])
def test_packed_matches_dense_on_real_batches(name, data_root):
    """The PnS inputs of a real training forward (captured from the paper form; its first 48 successors with
    all their pairs), float64."""
    from test_speedups_bit_identical import MODELS, _batches

    from pns_plugin.engine.models import ModelSpec, build_model

    backbone, kwargs, _ = MODELS[name]
    torch.manual_seed(0)
    model = build_model(ModelSpec(backbone, dict(kwargs), PnSConfig.paper().to_dict()))
    captured = {}
    original = model.pns.encoder.forward

    def capture(*args, **kw):
        captured["args"], captured["kw"] = args, kw
        return original(*args, **kw)

    model.pns.encoder.forward = capture
    model.train()
    model(_batches(name, data_root)[0])
    dense, packed = _pair(64, 1)
    args = [a.double() if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in captured["args"]]
    edges, s_trace, c_trace, s_mask, c_mask = args  # edges, the two traces, the two masks
    n = min(48, edges.num_successors)  # the first successors and all their pairs (a few seconds in float64)
    keep = edges.successor_index < n
    sub = CandidateEdges(edges.successor_index[keep], edges.candidate_index[keep], n, edges.num_candidates)
    assert sub.num_edges > n
    _compare(dense, packed, (sub, s_trace[:n], c_trace, None if s_mask is None else s_mask[:n], c_mask))
