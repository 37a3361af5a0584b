"""The fast training paths of issue 12 compute the same maths as before.

Two references:

- ``tests/data/training_reference.pt``, written by ``tests/make_training_reference.py`` at 33b4850 (before
  the optimisations): the plain backbones' training losses, gradients (per parameter: norm and the dot
  product with a fixed random vector) and evaluation outputs on stored real batches (ETH/UCY zara2,
  Argoverse 2), GATraj in both attention modes (the published one included);
- ``benchmarks/baseline_forwards.py``: frozen copies of the old forwards, put back on the classes to compare
  old and new on the *same* model, PnS attached (whose core may change under us: comparing at run time
  keeps this test about the backbones).

Plus the building blocks against ``nn.LSTM`` / ``nn.GRU`` / packed sequences and ``gradcheck``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from pns_backbones.common.recurrent import (
    gru_input_gates,
    gru_layers,
    gru_recurrence,
    lstm_input_gates,
    lstm_rollout,
    lstm_rollout_,
    lstm_weights,
)
from pns_backbones.gatraj import GATraj, LaplaceMDNDecoder
from pns_backbones.laformer import LAformer
from pns_backbones.laformer.encoder import masked_gru

import pns_plugin
from benchmarks.baseline_forwards import install_frozen
from benchmarks.baseline_forwards import masked_gru as packed_masked_gru
from pns_plugin.data.types import SceneBatch, VehicleBatch

REFERENCE = Path(__file__).resolve().parent / "data" / "training_reference.pt"


@pytest.fixture(scope="module")
def reference():
    return torch.load(REFERENCE, weights_only=True)


def _scene(d: dict) -> SceneBatch:
    return SceneBatch(d["positions"], d["batch"], d["num_scenes"], d["obs_len"])


def _build(key: str) -> torch.nn.Module:
    torch.manual_seed(0)
    if key.startswith("gatraj"):
        return GATraj(published_attention=key.endswith("True"))
    return LAformer(use_map="map=True" in key, refinement="refinement=True" in key)


def _batch(reference, key: str, split: str = "train"):
    if key.startswith("gatraj"):
        return _scene(reference["gatraj_batch" if split == "train" else "gatraj_eval_batch"])
    return VehicleBatch(**reference["laformer_batch"])


def _train_step(model, batch, seed: int = 123) -> dict:
    model.train()
    model.zero_grad(set_to_none=True)
    torch.manual_seed(seed)
    out = model(batch)
    out["loss"].backward()
    return out


def _grad_summary(model) -> dict[str, tuple[float, float]]:
    out = {}
    for i, (name, p) in enumerate(model.named_parameters()):
        g = p.grad if p.grad is not None else torch.zeros_like(p)
        probe = torch.randn(p.numel(), generator=torch.Generator().manual_seed(1000 + i), dtype=torch.float64)
        out[name] = (float(g.double().norm()), float(g.double().flatten() @ probe))
    return out


MODELS = ["gatraj_published=False", "gatraj_published=True", "laformer_map=False_refinement=False",
          "laformer_map=True_refinement=False", "laformer_map=False_refinement=True"]


@pytest.mark.parametrize("key", MODELS)
def test_training_step_equals_the_reference_commit(reference, key):
    """Loss parts equal to 1e-5 (relative), every parameter's gradient equal to float rounding."""
    ref = reference["models"][key]
    model = _build(key)
    out = _train_step(model, _batch(reference, key))
    for name, value in ref["losses"].items():
        assert abs(float(out[name].detach()) - value) <= 1e-5 * max(1.0, abs(value)), (name, float(out[name]), value)
    grads = _grad_summary(model)
    assert set(grads) == set(ref["grads"])
    scale = max(norm for norm, _ in ref["grads"].values())
    for name, (norm, proj) in grads.items():
        ref_norm, ref_proj = ref["grads"][name]
        assert abs(norm - ref_norm) <= 1e-5 * scale + 1e-4 * ref_norm, (name, norm, ref_norm)
        assert abs(proj - ref_proj) <= 1e-5 * scale + 1e-4 * ref_norm, (name, proj, ref_proj)


@pytest.mark.parametrize("key", MODELS)
def test_evaluation_outputs_equal_the_reference_commit(reference, key):
    ref = reference["models"][key]["eval"]
    model = _build(key).eval()
    with torch.no_grad():
        out = model(_batch(reference, key, "eval"))
    for name in ("loc", "scale", "pi"):
        torch.testing.assert_close(out[name], ref[name], rtol=1e-5, atol=2e-5)


def _all_grads(model) -> torch.Tensor:
    return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).flatten() for p in model.parameters()])


@pytest.mark.parametrize("key", MODELS[:4])
def test_attached_model_equals_the_frozen_old_computation(reference, key):
    """With PnS attached: the loss (λ·L_PnS included) and every gradient equal the old forwards'."""
    model = _build(key)
    pns_plugin.attach(model)
    batch = _batch(reference, key)
    new = _train_step(model, batch)
    new_loss, new_grads = float(new["loss"].detach()), _all_grads(model)
    with install_frozen():
        old = _train_step(model, batch)
    old_loss, old_grads = float(old["loss"].detach()), _all_grads(model)
    assert abs(new_loss - old_loss) <= 1e-5 * max(1.0, abs(old_loss))
    new_pns, old_pns = float(new["pns_loss"].detach()), float(old["pns_loss"].detach())
    assert new_pns == pytest.approx(old_pns, rel=1e-5)
    torch.testing.assert_close(new_grads, old_grads, rtol=1e-4, atol=1e-5 * float(old_grads.abs().max()))
    model.eval()
    with torch.no_grad():
        new_eval = model(batch)
        with install_frozen():
            old_eval = model(batch)
    for name in ("loc", "scale", "pi"):
        torch.testing.assert_close(new_eval[name], old_eval[name], rtol=1e-5, atol=2e-5)


# --------------------------------------------------------------------------------------------- GATraj decoder
def _decoder_inputs(n=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(n, 64, generator=g) for _ in range(3)] + [torch.randn(n, 12, 2, generator=g)]


def test_decoder_without_target_keeps_the_dense_graph_of_every_mode():
    """A loss over every mode's loc/scale gets the old (dense) gradient when no target is given."""
    torch.manual_seed(0)
    dec = LaplaceMDNDecoder()
    h, c, x, _ = _decoder_inputs()
    grads = []
    for frozen in (False, True):
        dec.zero_grad(set_to_none=True)
        if frozen:
            with install_frozen():
                loc, scale, pi = dec(h, c, x)
        else:
            loc, scale, pi = dec(h, c, x)
        (loc.square().sum() + scale.log().sum() + pi.sum()).backward()
        grads.append(torch.cat([p.grad.flatten() for p in dec.parameters()]))
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=1e-5)


def test_decoder_with_target_equals_dense_for_the_mdn_loss():
    from pns_backbones.common import mdn_loss

    torch.manual_seed(0)
    dec = LaplaceMDNDecoder()
    h, c, x, target = _decoder_inputs()
    results = []
    for kwargs in ({"target": target}, {}):
        dec.zero_grad(set_to_none=True)
        inputs = [t.clone().requires_grad_() for t in (h, c, x)]
        loc, scale, pi = dec(*inputs, **kwargs)
        loss = mdn_loss(loc, scale, pi, target)["loss"]
        loss.backward()
        results.append((loss.detach(), loc.detach(), torch.cat([p.grad.flatten() for p in dec.parameters()]),
                        torch.cat([t.grad.flatten() for t in inputs])))
    (l1, loc1, g1, i1), (l0, loc0, g0, i0) = results
    torch.testing.assert_close(l1, l0, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(loc1, loc0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(g1, g0, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(i1, i0, rtol=1e-4, atol=1e-6)


def test_decoder_chunks_over_agents_without_changing_outputs(monkeypatch):
    import pns_backbones.gatraj.decoder as decoder

    torch.manual_seed(0)
    dec = LaplaceMDNDecoder().eval()
    h, c, x, _ = _decoder_inputs(n=11)
    with torch.no_grad():
        whole = dec(h, c, x)
        monkeypatch.setattr(decoder, "DECODER_CHUNK_ROWS", 3 * dec.num_modes)  # 4 chunks of 3, 3, 3, 2 agents
        chunked = dec(h, c, x)
        single = dec(h[:1], c[:1], x[:1])  # one agent: its 20 modes share one state
    for a, b, one in zip(whole, chunked, single):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(one, a[:1], rtol=1e-5, atol=1e-6)
    assert isinstance(whole, tuple) and len(whole) == 3 and whole.loc is whole[0]


# --------------------------------------------------------------------------------------------- recurrences
def test_lstm_rollouts_equal_nn_lstm_on_the_expanded_input():
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(16, 16, batch_first=True)
    for p in lstm.parameters():
        torch.nn.init.normal_(p, std=0.3)
    group, n, steps = 3, 5, 7
    x, h0, c0 = torch.randn(n * group, 16), torch.randn(n, 16), torch.randn(n, 16)
    h_rows, c_rows = h0.repeat_interleave(group, 0), c0.repeat_interleave(group, 0)
    expected, _ = lstm(x[:, None].expand(-1, steps, -1), (h_rows[None], c_rows[None]))
    with torch.no_grad():
        fast = lstm_rollout_(lstm_weights(lstm), x, h0, c0, steps, group=group)
    grad = lstm_rollout(lstm_input_gates(lstm_weights(lstm), x), h_rows, c_rows, lstm.weight_hh_l0, steps)
    torch.testing.assert_close(fast.transpose(0, 1), expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grad.transpose(0, 1), expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(RuntimeError, match="no_grad"):
        lstm_rollout_(lstm_weights(lstm), x, h0, c0, steps, group=group)


@pytest.mark.parametrize("constant, masked", [(False, False), (True, False), (False, True)])
def test_gru_recurrence_backward_passes_gradcheck(constant, masked):
    torch.manual_seed(0)
    r, d, steps = 4, 3, 5
    gates = torch.randn(r, 3 * d) if constant else torch.randn(steps, r, 3 * d)
    args = [t.double().requires_grad_() for t in (gates, torch.randn(r, d), torch.randn(3 * d, d) * 0.5,
                                                   torch.randn(3 * d))]
    mask = (torch.rand(steps, r) > 0.4) if masked else None
    assert torch.autograd.gradcheck(lambda *a: gru_recurrence(*a, steps, mask=mask), args)
    if masked:  # a skipped step carries the state
        out = gru_recurrence(*[a.detach() for a in args], steps, mask=mask)
        t, i = (~mask[1:]).nonzero()[0].tolist()
        assert torch.equal(out[t + 1, i], out[t, i])


def test_gru_layers_equal_nn_gru_with_and_without_constant_input():
    torch.manual_seed(0)
    gru = torch.nn.GRU(8, 16, 2, batch_first=True)
    x = torch.randn(3, 7, 8)
    expected, _ = gru(x)
    torch.testing.assert_close(gru_layers(gru, x.transpose(0, 1)).transpose(0, 1), expected, rtol=1e-5, atol=1e-6)
    one = torch.nn.GRU(8, 8, batch_first=True)
    h0, inp = torch.randn(3, 8), torch.randn(3, 8)
    expected, _ = one(inp[:, None].expand(-1, 6, -1), h0[None])
    got = gru_recurrence(gru_input_gates(one, inp), h0, one.weight_hh_l0, one.bias_hh_l0, 6)
    torch.testing.assert_close(got.transpose(0, 1), expected, rtol=1e-5, atol=1e-6)


def test_masked_gru_equals_packed_sequences_including_gaps_and_empty_rows():
    torch.manual_seed(0)
    gru = torch.nn.GRU(6, 8, 2, batch_first=True)
    x = torch.randn(7, 9, 6, requires_grad=True)
    mask = torch.rand(7, 9) > 0.4
    mask[2] = False  # a row without any valid step
    mask[3] = True  # a complete row
    outs, grads = [], []
    for fn in (masked_gru, packed_masked_gru):
        x.grad = None
        gru.zero_grad()
        steps, last = fn(gru, x, mask)
        (steps.sin().sum() + last.cos().sum()).backward()
        outs.append((steps.detach(), last.detach()))
        grads.append(torch.cat([x.grad.flatten()] + [p.grad.flatten() for p in gru.parameters()]))
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=1e-6)
    assert outs[0][0][2].abs().sum() == 0 and outs[0][1][2].abs().sum() == 0


@pytest.mark.parametrize("published", [False, True])
def test_interaction_chunks_over_edges_between_receivers(monkeypatch, published):
    """Inference computes the messages a few edges at a time, cutting only between receivers (so the
    attention over each receiver's neighbours is unchanged), for edges in any order."""
    import pns_backbones.gatraj.interaction as interaction
    from pns_backbones.common.neighbors import box_graph
    from pns_backbones.gatraj import GATrajInteraction

    torch.manual_seed(0)
    n = 40
    pos = torch.rand(n, 2) * 15
    batch = torch.repeat_interleave(torch.arange(3), torch.tensor([25, 10, 5]))
    edge_index = box_graph(pos, batch, 10.0)
    edge_index = edge_index[:, torch.randperm(edge_index.shape[1])]  # not in receiver order
    h, c = torch.randn(n, 64), torch.randn(n, 64)
    module = GATrajInteraction(64, 2, published_attention=published).eval()
    with torch.no_grad():
        whole = module(h, c, pos, edge_index, batch, 3, return_attention=True)
        monkeypatch.setattr(interaction, "EDGE_CHUNK", 37)
        chunked = module(h, c, pos, edge_index, batch, 3, return_attention=True)
    for a, b in zip(whole[:2], chunked[:2]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    for a, b in zip(whole[2], chunked[2]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
