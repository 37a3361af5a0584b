"""GATraj backbone: exact parameter count, shapes, loss, both attention modes worked by hand, invariances."""

import sys
from pathlib import Path

import pytest
import torch
from pns_backbones.gatraj import (
    PUBLISHED_NUM_PARAMETERS,
    GATraj,
    GATrajInteraction,
    LaplaceMDNDecoder,
    StateRefinementLayer,
    count_parameters,
)

from pns_plugin.data.types import SceneBatch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402


def scene_batch(counts=(1, 3, 5, 2), seed=0, spread=6.0, future=True):
    """Random-walk pedestrians, ``counts[b]`` agents in scene ``b``, 8 (+12) steps of 0.4 s."""
    g = torch.Generator().manual_seed(seed)
    n = sum(counts)
    steps = 20 if future else 8
    start = torch.randn(n, 1, 2, generator=g) * spread + 100.0
    velocity = torch.randn(n, 1, 2, generator=g) * 0.5 + torch.randn(n, steps, 2, generator=g) * 0.05
    positions = start + velocity.cumsum(1)
    batch = torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(counts))
    return SceneBatch(positions, batch, len(counts), obs_len=8)


# ---------------------------------------------------------------------------------------------- size
def test_published_parameter_count_is_exact():
    model = GATraj(published_attention=True)
    counts = count_parameters(model)
    assert counts["total"] == PUBLISHED_NUM_PARAMETERS == 293_131
    assert counts == {"encoder": 117_952, "interaction": 34_566, "decoder": 140_613, "total": 293_131}
    assert len(model.state_dict()) == 112  # tensors in the official checkpoints


def test_default_variant_drops_the_dead_layernorm_only():
    counts = count_parameters(GATraj())
    assert counts["total"] == 293_127  # WAr: Linear(192 -> 1) without LayerNorm(1), 2 passes x 2 params
    assert counts["interaction"] == 34_562
    layer = StateRefinementLayer(64, published_attention=False)
    assert sum(p.numel() for p in layer.parameters()) == 17_281
    assert sum(p.numel() for p in StateRefinementLayer(64, published_attention=True).parameters()) == 17_283


def test_block_sizes_match_the_official_layers():
    model = GATraj(published_attention=True)
    size = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    enc, dec, inter = model.encoder, model.decoder, model.interaction.layers[0]
    assert size(enc.conv) == 448 and size(enc.lstm) == 33_280 and size(enc.transformer) == 75_648
    assert size(enc.input_mlp) == size(enc.output_mlp) == 4_288
    assert size(dec.lstm) == 33_280 and size(dec.loc) == size(dec.scale) == 4_418
    assert size(dec.pi) == 12_737 and size(dec.mode_proj) == 85_760
    assert (size(inter.gate), size(inter.relative), size(inter.attention), size(inter.update_mlp)) == (
        12_480, 320, 195, 4_288,
    )


# ---------------------------------------------------------------------------------------------- forward
@pytest.mark.parametrize("published", [False, True])
def test_forward_shapes_loss_and_targets(published):
    torch.manual_seed(0)
    model = GATraj(published_attention=published)
    batch = scene_batch()
    out = model(batch)
    n = batch.num_agents
    assert out["loc"].shape == (n, 20, 12, 2) and out["scale"].shape == (n, 20, 12, 2)
    assert out["pi"].shape == (n, 20)
    assert out["target_mask"] is None
    assert torch.equal(out["scene"], batch.batch)
    assert torch.allclose(out["target"], batch.future - batch.current[:, None])
    assert (out["scale"] > 1e-3).all()
    for key in ("loss", "reg", "cls"):
        assert out[key].dim() == 0 and torch.isfinite(out[key])
    # the loss against the hand-written Eq. 8-9 (best-ADE mode's Laplace NLL, mean over steps, x + y; soft-target CE)
    target = batch.positions[:, 8:] - batch.positions[:, 7:8]
    expected = ref.mdn_terms(out["loc"].detach(), out["scale"].detach(), out["pi"].detach(), target)
    for key in ("loss", "reg", "cls"):
        assert torch.allclose(out[key], expected[key], atol=1e-5), key
    out["loss"].backward()
    grads = [p.grad for name, p in model.named_parameters() if "interaction" not in name or not published]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_batch_without_future_has_no_loss():
    model = GATraj().eval()
    out = model(scene_batch(future=False))
    assert out["target"] is None and "loss" not in out
    assert out["loc"].shape[2] == 12


def test_wrong_window_lengths_are_rejected():
    with pytest.raises(ValueError, match="obs_len"):
        GATraj(obs_len=6)(scene_batch())
    with pytest.raises(ValueError, match="pred_len"):
        GATraj(pred_len=8)(scene_batch())


@pytest.mark.parametrize("published", [False, True])
def test_single_agent_scenes_are_predicted_as_if_alone_and_scored_by_the_reference(published):
    """Scenes of one agent have no neighbour: each agent's prediction equals its prediction in a batch of its own,
    and the loss is the hand-written Eq. 8-9 of those outputs (finite: no empty softmax, no 0/0)."""
    torch.manual_seed(0)
    model = GATraj(published_attention=published).eval()
    batch = scene_batch(counts=(1, 1, 1))
    with torch.no_grad():
        out = model(batch)
        for a in range(3):
            alone = model(SceneBatch(batch.positions[a : a + 1], torch.zeros(1, dtype=torch.long), 1))
            for key in ("loc", "scale", "pi"):
                assert torch.allclose(out[key][a], alone[key][0], atol=1e-5), (a, key)
    target = batch.positions[:, 8:] - batch.positions[:, 7:8]
    expected = ref.mdn_terms(out["loc"], out["scale"], out["pi"], target)
    for key in ("loss", "reg", "cls"):
        assert torch.isfinite(out[key]) and torch.allclose(out[key], expected[key], atol=1e-5), key


def test_deterministic_given_the_seed():
    outs = []
    for _ in range(2):
        torch.manual_seed(123)
        model = GATraj()
        outs.append(model(scene_batch())["loss"])  # train mode: dropout draws from the same seed
    assert torch.equal(outs[0], outs[1])


def test_scenes_do_not_interact_and_translation_does_not_matter():
    model = GATraj().eval()
    batch = scene_batch(counts=(4, 3), spread=3.0)
    with torch.no_grad():
        ref = model(batch)
        moved = batch.positions.clone()
        moved[5] += torch.tensor([0.8, -0.5])  # move one agent of scene 1: scene 1 changes, scene 0 not
        other = model(SceneBatch(moved, batch.batch, 2))
        shifted = model(SceneBatch(batch.positions + torch.tensor([250.0, -40.0]), batch.batch, 2))
    first = batch.batch == 0
    assert torch.equal(ref["loc"][first], other["loc"][first])
    assert not torch.allclose(ref["loc"][~first], other["loc"][~first])
    assert torch.allclose(ref["loc"], shifted["loc"], atol=1e-4)


@pytest.mark.parametrize("path", ["no_grad", "dense", "best_mode"])
def test_decoder_equals_a_hand_written_lstm_rollout_on_every_path(path):
    """``loc, scale, pi`` of each of the decoder's three code paths (no autograd; autograd on every mode; autograd
    on the best mode only, given the target) equal :func:`reference_maths.gatraj_decoder` (an LSTM cell loop and
    the MLPs written out, on the decoder's weights), in float64."""
    torch.manual_seed(0)
    dec = LaplaceMDNDecoder(16, 6, 5).double()
    g = torch.Generator().manual_seed(1)
    h, c, x = torch.randn(3, 4, 16, generator=g, dtype=torch.float64).unbind(0)
    u = torch.randn(4, 5, 16, generator=g, dtype=torch.float64)
    want = ref.gatraj_decoder(dec, h, c, x, u)
    if path == "no_grad":
        with torch.no_grad():
            got = dec(h, c, x, step_input=u)
    elif path == "dense":
        got = dec(h, c, x, step_input=u)
    else:
        got = dec(h, c, x, target=torch.randn(4, 5, 2, generator=g, dtype=torch.float64), step_input=u)
    for a, b in zip(got, want):
        assert a.shape == b.shape and torch.allclose(a, b, atol=1e-12, rtol=1e-10), (a - b).abs().max()


# ---------------------------------------------------------------------------------------------- attention
def tiny_scene():
    """Scene 0: agents 0-3 (0<->1, 1<->2 on the 10 m boundary, 3 isolated); scene 1: one agent;
    scene 2: two agents 20 m apart (no edge)."""
    pos = torch.tensor(
        [[0.0, 0.0], [3.0, 4.0], [13.0, 4.0], [50.0, 50.0], [0.0, 0.0], [0.0, 0.0], [20.0, 0.0]]
    )
    batch = torch.tensor([0, 0, 0, 0, 1, 2, 2])
    return pos, batch


def randomized_layer(published):
    torch.manual_seed(1)
    layer = StateRefinementLayer(8, published_attention=published)
    with torch.no_grad():
        layer.update_mlp.net[1].bias.uniform_(-1.0, 1.0)  # make MLP(0) visibly non-zero
    return layer


def hand_message(layer, h, pos, i, j):
    z = torch.cat([layer.relative(pos[i] - pos[j]), h[i], h[j]])
    return torch.sigmoid(layer.gate(z)) * h[j]


def test_published_attention_is_uniform_over_the_scene_size():
    from pns_backbones.gatraj import SceneGraph

    pos, batch = tiny_scene()
    edge_index = SceneGraph(10.0)(pos, batch)
    assert sorted(zip(*edge_index.tolist())) == [(0, 1), (1, 0), (1, 2), (2, 1)]
    layer = randomized_layer(published=True)
    module = GATrajInteraction(8, pass_time=1, published_attention=True)
    module.layers[0] = layer
    g = torch.Generator().manual_seed(2)
    h, c = torch.randn(7, 8, generator=g), torch.randn(7, 8, generator=g)
    new_h, new_c, (alpha,) = module(h, c, pos, edge_index, batch, 3, return_attention=True)
    assert torch.equal(alpha, torch.full_like(alpha, 0.25))  # 1 / N_scene, not 1 / degree
    with torch.no_grad():
        expect = {
            0: hand_message(layer, h, pos, 0, 1) / 4,
            1: (hand_message(layer, h, pos, 1, 0) + hand_message(layer, h, pos, 1, 2)) / 4,
            2: hand_message(layer, h, pos, 2, 1) / 4,
            3: torch.zeros(8),  # isolated agent of a scene with edges: the constant MLP(0)
        }
        for i, m in expect.items():
            big_c = layer.update_mlp(m[None])[0] + c[i]
            assert torch.allclose(new_c[i], big_c, atol=1e-6)
            assert torch.allclose(new_h[i], h[i] + torch.tanh(big_c), atol=1e-6)
    assert not torch.allclose(new_h[3], h[3])
    # the 1-agent scene and the scene without edges skip the module
    assert torch.equal(new_h[4:], h[4:]) and torch.equal(new_c[4:], c[4:])


def test_published_attention_logits_are_dead():
    layer = StateRefinementLayer(8, published_attention=True)
    pos, batch = tiny_scene()
    from pns_backbones.gatraj import SceneGraph

    edge_index = SceneGraph(10.0)(pos, batch)
    h, c = torch.randn(7, 8), torch.randn(7, 8)
    scene_size = torch.bincount(batch)[batch].float()
    new_h, new_c = layer(h, c, pos, edge_index, scene_size)
    (new_h.sum() + new_c.sum()).backward()
    for p in layer.attention.parameters():  # like the official WAr: zero gradient, never moves
        assert p.grad is not None and torch.count_nonzero(p.grad) == 0
    assert torch.count_nonzero(layer.gate.net[0].weight.grad) > 0


def test_proper_attention_is_a_softmax_over_the_neighbours():
    pos, batch = tiny_scene()
    from pns_backbones.gatraj import SceneGraph

    edge_index = SceneGraph(10.0)(pos, batch)
    layer = randomized_layer(published=False)
    g = torch.Generator().manual_seed(3)
    h, c = torch.randn(7, 8, generator=g), torch.randn(7, 8, generator=g)
    new_h, new_c, alpha = layer(h, c, pos, edge_index, return_attention=True)
    sums = torch.zeros(7).index_add_(0, edge_index[1], alpha)
    assert torch.allclose(sums[:3], torch.ones(3)) and torch.equal(sums[3:], torch.zeros(4))
    a10 = alpha[(edge_index[1] == 1) & (edge_index[0] == 0)]
    a12 = alpha[(edge_index[1] == 1) & (edge_index[0] == 2)]
    assert not torch.allclose(a10, a12)  # the logits are not constant
    with torch.no_grad():
        m1 = a10 * hand_message(layer, h, pos, 1, 0) + a12 * hand_message(layer, h, pos, 1, 2)
        big_c = layer.update_mlp(m1[None])[0] + c[1]
    assert torch.allclose(new_h[1], h[1] + torch.tanh(big_c), atol=1e-6)
    # agents without neighbours (any scene) get the update with an empty message sum
    with torch.no_grad():
        iso_c = layer.update_mlp(torch.zeros(1, 8))[0] + c[3:]
    assert torch.allclose(new_c[3:], iso_c, atol=1e-6)


def test_model_uses_the_box_graph_at_the_last_observed_step():
    model = GATraj(published_attention=True).eval()
    batch = scene_batch(counts=(3,), spread=0.0)
    positions = batch.positions.clone()
    positions[2, :7] += 500.0  # far away during the first 7 steps, close at t = 7 and after
    positions[2, 7:] = positions[1, 7:] + 1.0
    with torch.no_grad():
        far = positions.clone()
        far[2, 7:] += 40.0  # same velocities, but now outside the box at t = 7
        near_out = model(SceneBatch(positions, batch.batch, 1))
        far_out = model(SceneBatch(far, batch.batch, 1))
    edges = model.graph(positions[:, 7], batch.batch)
    assert edges.shape[1] == 6
    assert not torch.allclose(near_out["loc"][0], far_out["loc"][0])  # agent 2 was a neighbour of 0


# ---------------------------------------------------------------------------------------------- loss reduction
def test_official_loss_reduction_averages_the_nll_over_agents_steps_and_coordinates():
    """The official ``mdn_loss`` averages the per-coordinate Laplace NLL over N x T x 2 (brute force)."""
    torch.manual_seed(0)
    batch = scene_batch()
    ours = GATraj(loss_reduction="sum_xy").eval()
    official = GATraj(loss_reduction="official").eval()
    official.load_state_dict(ours.state_dict())
    a, b = ours(batch), official(batch)
    assert torch.equal(a["loc"], b["loc"]) and torch.allclose(a["cls"], b["cls"])
    # brute force: best mode by ADE, then the per-coordinate NLL averaged over every (agent, step, coordinate)
    loc, scale, target = b["loc"], b["scale"], b["target"]
    ade = (loc - target[:, None]).norm(dim=-1).mean(-1)
    best = ade.argmin(1)
    terms = []
    for i in range(loc.shape[0]):
        for t in range(loc.shape[2]):
            for d in range(2):
                s, mu, y = scale[i, best[i], t, d], loc[i, best[i], t, d], target[i, t, d]
                terms.append(torch.log(2 * s) + (y - mu).abs() / s)
    assert torch.allclose(b["reg"], torch.stack(terms).mean(), atol=1e-5)
    assert torch.allclose(a["reg"], 2 * b["reg"], atol=1e-5)  # the measured 2.000 ratio of the issue


def test_unknown_loss_reduction_is_a_config_error():
    from pns_plugin.core.errors import ConfigError

    with pytest.raises(ConfigError, match="loss_reduction"):
        GATraj(loss_reduction="mean")
