"""GATraj + PnS through the real ``gatraj`` entry point: wiring, gradients, detach, and training on real data."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import require_dataset
from pns_adapters.gatraj import GATrajAdapter, is_gatraj, pns_adapter_info, pns_get_adapter
from pns_backbones.gatraj import GATraj, count_parameters
from torch import nn

import pns_plugin
from pns_plugin.attach import bind_arguments, forward_signature, unbind_arguments
from pns_plugin.data.types import SceneBatch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402


def scene_batch(counts=(1, 3, 5, 2), seed=0, spread=5.0):
    g = torch.Generator().manual_seed(seed)
    n = sum(counts)
    start = torch.randn(n, 1, 2, generator=g) * spread
    velocity = torch.randn(n, 1, 2, generator=g) * 0.5 + torch.randn(n, 20, 2, generator=g) * 0.05
    batch = torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(counts))
    return SceneBatch(start + velocity.cumsum(1), batch, len(counts), obs_len=8)


def attached(published=False, seed=0, **config):
    torch.manual_seed(seed)
    return pns_plugin.attach(GATraj(published_attention=published), **config)


# ---------------------------------------------------------------------------------------------- plugin
def test_found_through_the_real_entry_point():
    manager = pns_plugin.get_plugin_manager()
    import pns_adapters.gatraj

    assert manager.get_plugin("gatraj") is pns_adapters.gatraj  # registered by load_setuptools_entrypoints
    assert "gatraj" in [info.name for info in pns_plugin.list_adapters()]
    assert isinstance(pns_plugin.find_adapter(GATraj()), GATrajAdapter)
    assert isinstance(pns_plugin.find_adapter(None, "gatraj"), GATrajAdapter)
    assert pns_adapter_info().factory is GATrajAdapter


def test_claims_only_gatraj():
    assert pns_get_adapter(nn.Linear(2, 2)) is None
    impostor = type("GATraj", (nn.Module,), {})()  # same name, other module
    assert not is_gatraj(impostor) and pns_get_adapter(impostor) is None
    assert isinstance(pns_get_adapter(GATraj()), GATrajAdapter)


def test_plugin_import_is_light():
    code = ("import sys, pns_adapters.gatraj; "
            "print('pns_backbones.gatraj' in sys.modules, 'torch_geometric' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


# ---------------------------------------------------------------------------------------------- wiring
def test_forward_backward_and_every_pns_parameter_gets_a_gradient():
    model = attached()
    model.train()
    out = model(scene_batch())
    assert torch.allclose(out["loss"], out["reg"] + out["cls"] + 0.5 * out["pns_loss"])
    assert torch.equal(out["pns_loss"], pns_plugin.pns_output(model).loss)
    out["loss"].backward()
    for name, p in model.pns.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all() and torch.count_nonzero(p.grad) > 0, name
    counts = count_parameters(model)
    assert counts["total"] == 293_127 + counts["pns"]


def test_inputs_are_the_refined_encodings_box_neighbours_and_absolute_geometry(monkeypatch):
    import pns_backbones.gatraj.interaction as interaction

    calls = []
    original = interaction.box_graph
    monkeypatch.setattr(interaction, "box_graph", lambda *a, **k: calls.append(1) or original(*a, **k))
    model = attached().eval()
    seen = {}
    model.interaction.register_forward_hook(lambda m, i, o: seen.update(refined=o[0]))  # hooks return None
    model.encoder.register_forward_hook(lambda m, i, o: seen.update(tokens=o[0]))
    real_forward = model.pns.forward

    def spy(inputs):
        seen["inputs"] = inputs
        return real_forward(inputs)

    monkeypatch.setattr(model.pns, "forward", spy)
    batch = scene_batch()
    with torch.no_grad():
        model(batch)
    assert len(calls) == 1  # the graph of the pass is reused, not recomputed
    inputs = seen["inputs"]
    h_refined = seen["refined"]
    assert torch.equal(inputs.successor, h_refined) and inputs.candidates is inputs.successor
    assert torch.equal(inputs.successor_tokens, seen["tokens"]) and inputs.successor_tokens.shape == (11, 7, 64)
    assert torch.equal(inputs.successor_trace, batch.obs) and torch.equal(inputs.candidate_trace, batch.obs)
    assert torch.equal(inputs.successor_future, batch.future)
    edge_index = original(batch.current, batch.batch, 10.0)
    edges = inputs.edges
    assert torch.equal(edges.successor_index, edge_index[1]) and torch.equal(edges.candidate_index, edge_index[0])
    assert bool((edges.successor_index != edges.candidate_index).all())
    assert bool((batch.batch[edges.successor_index] == batch.batch[edges.candidate_index]).all())


def test_detach_restores_the_original_outputs_exactly():
    torch.manual_seed(0)
    model = GATraj().eval()
    batch = scene_batch()
    keys = set(model.state_dict())
    with torch.no_grad():
        before = model(batch)
    pns_plugin.attach(model)
    new_keys = set(model.state_dict()) - keys
    assert new_keys and all(k.startswith("pns.") for k in new_keys)
    assert set(pns_plugin.pns_state_dict(model)) == new_keys
    with torch.no_grad():
        with_pns = model(batch)
    assert not torch.allclose(with_pns["loc"], before["loc"])  # PnS changes the decoder input
    pns_plugin.detach(model)
    assert set(model.state_dict()) == keys
    with torch.no_grad():
        after = model(batch)
    for key in ("loc", "scale", "pi", "loss", "reg", "cls"):
        assert torch.equal(before[key], after[key]), key
    assert "pns_loss" not in after


@pytest.mark.parametrize("published", [False, True])
def test_single_agent_scenes_have_no_pairs_no_labels_and_a_zero_pns_term(published):
    """An agent alone in its scene has no candidate: no pair, no label, no selected predecessor, and it adds
    nothing to ``L_PnS`` (exactly 0 for a batch of lone agents); the losses stay finite and backpropagate."""
    model = attached(published)
    for counts in ((1,), (1, 1, 5)):
        batch = scene_batch(counts)
        out = model(batch)
        trace = pns_plugin.pns_output(model)
        alone = torch.bincount(batch.batch, minlength=len(counts))[batch.batch] == 1  # [N] agents alone
        paired = torch.zeros(batch.num_agents, dtype=torch.bool)
        paired[trace.edges.successor_index] = True
        paired[trace.edges.candidate_index] = True
        assert not (paired & alone).any(), counts
        assert (trace.labels[alone] == -1).all() and (trace.top_edges[alone] == -1).all()
        if alone.all():
            assert out["pns_loss"].item() == 0.0 and trace.labelled == 0
        else:  # the lone agents add nothing: L_PnS is the reference over the paired agents' labelled steps
            assert trace.labelled > 0
            want = ref.pns_loss(trace.logits.detach(), trace.edges.successor_index, batch.num_agents, trace.labels)
            assert torch.allclose(out["pns_loss"], want, atol=1e-6) and want > 0
        lam = model.pns.config.loss_weight
        assert torch.allclose(out["loss"], out["reg"] + out["cls"] + lam * out["pns_loss"])
        for key in ("loc", "scale", "pi", "loss", "pns_loss"):
            assert torch.isfinite(out[key]).all(), (counts, key)
        out["loss"].backward()
        assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_decoder_positional_and_keyword_calls_are_fused():
    """``h`` becomes the fused encoding and ``x_encoded`` (the mode embeddings' input) gets the same
    predecessor context ``fused − h``; ``c`` is untouched."""
    adapter = GATrajAdapter()
    h, c, x = torch.ones(2, 4), torch.full((2, 4), 2.0), torch.full((2, 4), 5.0)
    fused = torch.zeros(2, 4)
    signature = forward_signature(GATraj().decoder)  # contract v2: the call is bound to the decoder's signature
    for args, kwargs in (((), {"h": h, "c": c, "x_encoded": x}), ((h, c, x), {}), ((h,), {"c": c, "x_encoded": x})):
        ctx = pns_plugin.ForwardContext(site=bind_arguments(signature, args, kwargs), config=pns_plugin.PnSConfig())
        adapter.inject_fused(None, ctx, fused)
        new_args, new_kwargs = unbind_arguments(signature, ctx.site)
        assert new_args == () and new_kwargs["h"] is fused and new_kwargs["c"] is c
        assert torch.equal(new_kwargs["x_encoded"], x + (fused - h))


# ---------------------------------------------------------------------------------------------- real data
def real_batch(num_scenes=8, min_agents=3):
    """Real zara1 test scenes (skip only without a data root; a missing eth_ucy_srlstm/ fails: tests/conftest.py)."""
    from pns_plugin.data.pedestrian.eth_ucy import SRLSTM_DIR, SceneDataset, collate_scenes, load_eth_ucy

    root = require_dataset(SRLSTM_DIR).parent
    windows = load_eth_ucy("zara1", "test", protocol="gatraj", data_root=root, use_cache=False, progress=False)
    dataset = SceneDataset(windows, "zara1")
    sizes = windows.offsets[1:] - windows.offsets[:-1]
    chosen = [i for i in range(len(dataset)) if sizes[i] >= min_agents][::40][:num_scenes]
    return collate_scenes([dataset[i] for i in chosen])


def test_training_on_real_eth_ucy_windows_lowers_the_loss():
    batch = real_batch()
    assert batch.num_scenes == 8 and batch.num_agents >= 24
    model = attached(seed=0)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses, pns_losses, backbone = [], [], []
    for _ in range(30):
        out = model(batch)
        optimizer.zero_grad()
        out["loss"].backward()
        optimizer.step()
        losses.append(out["loss"].item())
        pns_losses.append(out["pns_loss"].item())
        backbone.append((out["reg"] + out["cls"]).item())
    first, last = losses[0], sum(losses[-5:]) / 5
    assert last < 0.8 * first, losses
    assert sum(backbone[-5:]) / 5 < 0.8 * backbone[0], backbone
    assert sum(pns_losses[-5:]) / 5 < 0.95 * pns_losses[0], pns_losses
