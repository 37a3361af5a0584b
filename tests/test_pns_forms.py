"""The PnS forms: ``PnSConfig.paper()`` (the paper read literally), ``paper_flat`` (the earlier reading) and the
extended default, each extension switchable."""

from __future__ import annotations

import pytest
import torch

import pns_plugin
from pns_plugin import CandidateEdges, PnSConfig, PnSInputs, PnSModule
from pns_plugin.core.aggregate import ConcatFusion, PredecessorConcat, StepFusion
from pns_plugin.core.errors import ConfigError

EXTENSIONS = ["relative_trace", "step_embedding", "attention_aggregation", "residual_fusion", "extra_injection",
              "multi_head_attention"]


# ------------------------------------------------------------------------------------------ config
def test_forms_and_their_extensions():
    paper, extended = PnSConfig.paper(), PnSConfig()
    assert paper.form == "paper" and paper.extensions() == []
    assert extended.form == "extended" and extended.extensions() == EXTENSIONS
    assert PnSConfig.from_form("paper") == paper and PnSConfig.from_form("extended") == extended
    assert PnSConfig.from_form("paper", top_k=3).top_k == 3 and PnSConfig.from_form("paper", top_k=3).form == "paper"
    # the paper's own options (K, λ, φ, the Table 10 filter) keep the paper form
    assert PnSConfig.paper(top_k=1, loss_weight=1.0, distance="l1", max_distance=20.0).form == "paper"
    with pytest.raises(ConfigError, match="unknown PnS form 'mixed'"):
        PnSConfig.from_form("mixed")
    with pytest.raises(ValueError, match="step_embedding=True needs aggregation='attention'"):
        PnSConfig.paper(step_embedding=True)
    assert PnSConfig.from_dict(paper.to_dict()) == paper
    assert (paper.encoder, paper.decoder_input) == ("own", "per_step")
    flat = PnSConfig.paper_flat()
    assert flat.form == "paper_flat" and flat.extensions() == [] and PnSConfig.from_form("paper_flat") == flat
    assert (flat.encoder, flat.decoder_input) == ("backbone", "initial_state")
    assert (extended.encoder, extended.decoder_input) == ("backbone", "initial_state")
    # a mixed reading is not the paper's
    assert PnSConfig.paper(decoder_input="initial_state").form == "paper_flat"
    with pytest.raises(ConfigError, match="decoder_input='per_step' .* needs aggregation='concat'"):
        PnSConfig.paper(aggregation="attention")


@pytest.mark.parametrize("base", ["paper", "paper_flat"])
@pytest.mark.parametrize("change, names", [
    ({"relative_trace": True}, ["relative_trace"]),
    ({"aggregation": "attention"}, ["attention_aggregation"]),
    ({"aggregation": "attention", "step_embedding": True}, ["step_embedding", "attention_aggregation"]),
    ({"fusion": "residual"}, ["residual_fusion"]),
    ({"extra_injection": True}, ["extra_injection"]),
    ({"num_heads": 2}, ["multi_head_attention"]),
    ({"label_max_distance": 3.0}, ["label_max_distance"]),
])
def test_each_extension_is_one_named_switch(base, change, names):
    if base == "paper" and ("aggregation" in change or "fusion" in change):
        change = {**change, "decoder_input": "initial_state"}  # one context for all steps: the initial state
    cfg = PnSConfig.from_form(base, **change)
    assert cfg.form == "extended" and cfg.extensions() == names


def test_an_old_checkpoint_dict_without_the_new_fields_is_the_extended_form():
    old = {k: v for k, v in PnSConfig().to_dict().items() if k not in ("aggregation", "fusion", "extra_injection")}
    assert PnSConfig.from_dict(old) == PnSConfig()


# ------------------------------------------------------------------------------------------ modules
def _counts(module):
    return {name: p.numel() for name, p in module.named_parameters()}


def test_the_paper_form_has_its_encoder_tracer_and_step_fusion_only():
    d, t_f, k = 8, 3, 2
    paper = PnSModule(d, t_f, PnSConfig.paper())
    names = set(_counts(paper))
    assert {n.split(".")[0] for n in names} == {"encoder", "tracer", "fusion"}
    assert paper.trace_encoder is None and isinstance(paper.aggregator, PredecessorConcat)
    assert not list(paper.aggregator.parameters()) and isinstance(paper.fusion, StepFusion)
    assert paper.tracer.num_heads == 1 and paper.encoder.attend.num_heads == 1
    encoder = (3 * d + d) + 2 * d + (d * d + d)  # Eq. 4's MLP: Linear(3 → D), LayerNorm, Linear(D → D)
    encoder += 2 * (3 * d * d + 3 * d)  # Eq. 4's GRU: W_ih, W_hh and their biases
    encoder += (3 * d * d + 3 * d) + (d * d + d) + 2 * d  # Eq. 5's self-attention and its LayerNorm
    tracer = 4 * (d * d + d) + (3 * d * d + d) + 2 * d + (d * t_f + t_f)  # Q, K, V, W_O; Eq. 2's MLP
    step = (d + k * (d + 1)) * d + d + 2 * d + (d * d + d)  # u_t = MLP([h^i ; X^K_t])
    assert sum(_counts(paper).values()) == encoder + tracer + step


def test_the_flat_reading_has_none_of_the_extension_modules_or_parameters():
    d, t_f, k = 8, 3, 2
    flat = PnSModule(d, t_f, PnSConfig.paper_flat())
    names = set(_counts(flat))
    assert {n.split(".")[0] for n in names} == {"tracer", "fusion"}
    assert flat.trace_encoder is None and flat.encoder is None and isinstance(flat.aggregator, PredecessorConcat)
    assert not list(flat.aggregator.parameters()) and isinstance(flat.fusion, ConcatFusion)
    assert not any(part in n for n in names for part in ("step", "empty", "attend", "net", "trace_encoder"))
    assert flat.tracer.num_heads == 1
    tracer = 4 * (d * d + d) + (3 * d * d + d) + 2 * d + (d * t_f + t_f)  # Q, K, V, W_O; Eq. 2's MLP
    fusion = d * (d + t_f * k * (d + 1)) + d  # W [h_i ; X^K] + b
    assert sum(_counts(flat).values()) == tracer + fusion
    extended = set(_counts(PnSModule(d, t_f, PnSConfig())))
    for part in ("trace_encoder.", "aggregator.step.", "aggregator.empty", "aggregator.attend.", "fusion.net."):
        assert any(n.startswith(part) for n in extended), part


def test_paper_concatenation_and_fusion_by_hand():
    """Eq. 6 and the fusion on a 2-D example worked out by hand."""
    candidates = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    edges = CandidateEdges(torch.tensor([0, 0, 1]), torch.tensor([0, 1, 2]), 2, 3)
    top_edges = torch.tensor([[[1, 0]], [[2, -1]]])  # T_f = 1, K = 2; successor 1 has one candidate
    top_probs = torch.tensor([[[0.7, 0.3]], [[1.0, 0.0]]])
    successor = torch.tensor([[0.5, -1.0], [2.0, 0.0]])
    context = PredecessorConcat(2, 1, 2)(successor, candidates, top_edges, top_probs, edges)
    # X^K = ConCat[(h^p, prob)]: the most probable first, a missing predecessor is the zero token
    assert torch.allclose(context, torch.tensor([[3, 4, 0.7, 1, 2, 0.3], [5, 6, 1.0, 0, 0, 0]]))
    fusion = ConcatFusion(2, 6)
    with torch.no_grad():
        fusion.linear.weight.copy_(torch.tensor([[1.0, 1, 1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 10, 0, 0, 10]]))
        fusion.linear.bias.copy_(torch.tensor([0.1, -0.1]))
    fused = fusion(successor, context)
    # row 0: 0.5 - 1 + 3 + 0.1 = 2.6 and 10·0.7 + 10·0.3 - 0.1 = 9.9; row 1: 2 + 0 + 5 + 0.1 and 10·1 - 0.1
    assert torch.allclose(fused, torch.tensor([[2.6, 9.9], [7.1, 9.9]]))
    identity = ConcatFusion(2, 6, zero_init=True)
    assert torch.equal(identity(successor, context), successor)


def test_the_flat_reading_computes_eq_6_and_the_fusion_of_its_own_selection():
    g = torch.Generator().manual_seed(0)
    d, t_f, k, n = 4, 3, 2, 5
    edges = CandidateEdges.within_groups(torch.tensor([0, 0, 0, 1, 2]))  # agent 4 has no candidate
    h, tokens = torch.randn(n, d, generator=g), torch.randn(n, 6, d, generator=g)
    trace, future = torch.randn(n, 6, 2, generator=g), torch.randn(n, t_f, 2, generator=g)
    torch.manual_seed(0)
    module = PnSModule(d, t_f, PnSConfig.paper_flat(top_k=k))
    out = module(PnSInputs(h, h, edges, trace, trace, successor_tokens=tokens, successor_future=future))
    probs = out.probs
    w, b = module.fusion.linear.weight, module.fusion.linear.bias
    for s in range(n):
        parts = []
        mine = (edges.successor_index == s).nonzero().flatten().tolist()
        for t in range(t_f):
            ranked = sorted(mine, key=lambda e: -float(probs[e, t].detach()))[:k]
            assert out.top_edges[s, t, : len(ranked)].tolist() == ranked  # the K most probable, descending
            for j in range(k):
                if j < len(ranked):
                    e = ranked[j]
                    parts += [h[edges.candidate_index[e]], probs[e, t : t + 1]]
                else:
                    parts += [torch.zeros(d), torch.zeros(1)]
        expected = w @ torch.cat([h[s], *parts]) + b
        assert torch.allclose(out.fused[s], expected, atol=1e-5), s
    (out.loss + out.fused.square().sum()).backward()  # L_PnS and a stand-in for the decoder's loss
    for name, p in module.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name


# ------------------------------------------------------------------------------------------ adapters
@pytest.mark.parametrize("form", ["paper", "paper_flat", "extended"])
def test_gatraj_injects_x_encoded_only_in_the_extended_form(form, monkeypatch):
    from pns_backbones.gatraj import GATraj
    from test_gatraj_adapter import scene_batch

    torch.manual_seed(0)
    model = pns_plugin.attach(GATraj(hidden_dim=16, num_heads=2, encoder_layers=1), form=form).eval()
    seen = {}
    model.encoder.register_forward_hook(lambda m, i, o: seen.update(encoded=o[3], h=None))
    decoder_cls = type(model.decoder)
    real = decoder_cls.forward

    def spy(self, h, c, x_encoded, *args, **kwargs):
        seen.update(h=h, x_encoded=x_encoded, step_input=kwargs.get("step_input"))
        return real(self, h, c, x_encoded, *args, **kwargs)

    monkeypatch.setattr(decoder_cls, "forward", spy)
    with torch.no_grad():
        model(scene_batch())
    out = pns_plugin.pns_output(model)
    assert torch.equal(seen["h"], out.fused)
    if form == "paper":  # h untouched; X^K_t reaches the LSTM's input at every step
        assert out.decoder_path == "per_step" and torch.equal(seen["step_input"], out.step_context)
        assert torch.equal(seen["x_encoded"], seen["encoded"])
    else:
        assert seen["step_input"] is None and out.decoder_path == "initial_state"
    if form in ("paper", "paper_flat"):
        assert torch.equal(seen["x_encoded"], seen["encoded"])  # nothing injected that the paper does not describe
    else:
        assert not torch.equal(seen["x_encoded"], seen["encoded"])
    assert model.pns.config.form == form


def test_laformer_paper_form_trains_every_pns_parameter():
    from test_laformer import make_batch, small_model

    model = pns_plugin.attach(small_model(False), form="paper")
    assert model.pns.config.extensions() == []
    batch = make_batch()
    model(batch)["loss"].backward()
    # the step fusion's output layer starts at zero: only it gets gradient on the first step ...
    zero_start = {"fusion.net.0.weight", "fusion.net.0.bias", "fusion.net.1.weight", "fusion.net.1.bias"}
    for name, p in model.pns.named_parameters():
        assert p.grad is not None and (p.grad.abs().sum() > 0) != (name in zero_start), name
    torch.optim.SGD(model.parameters(), lr=0.1).step()
    model.zero_grad()
    model(batch)["loss"].backward()  # ... and after one update every parameter does
    for name, p in model.pns.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_pns_train_pns_form_flag():
    from pns_plugin.apps.cli import build_parser, train_specs

    for argv, expected in ((["--pns-form", "paper"], PnSConfig.paper()), ([], PnSConfig()),
                           (["--pns-form", "paper", "--top-k", "3"], PnSConfig.paper(top_k=3))):
        args = build_parser().parse_args(["train", "--dataset", "world", *argv])
        assert train_specs(args)[1].pns == expected.to_dict()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--pns-form", "mixed"])
