"""The paper form read literally: PnS's own encoder in the successor's frame (Eq. 4–5) and ``X^K_t`` into the
decoder at step ``t`` (Eq. 6 and the decoder text), checked against hand-worked and brute-force answers."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

import pns_plugin
from pns_plugin import CandidateEdges, PnSConfig, PnSInputs, PnSModule
from pns_plugin.core.encoder import SuccessorFrameEncoder
from pns_plugin.core.geometry import to_successor_frame

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402


# ------------------------------------------------------------------------------------------ Eq. 4–5
def test_successor_frame_by_hand():
    # origin (1, 1), heading +90°: a point 1 m ahead (north) is (1, 0); 1 m to the east is (0, -1)
    pts = torch.tensor([[[1.0, 2.0], [2.0, 1.0]]])
    out = to_successor_frame(pts, torch.tensor([[1.0, 1.0]]), torch.tensor([math.pi / 2]))
    assert torch.allclose(out, torch.tensor([[[1.0, 0.0], [0.0, -1.0]]]), atol=1e-6)


def _scene(g, n=5, t=6):
    trace = torch.randn(n, t, 2, generator=g).cumsum(1) + torch.tensor([0.5, 0.0]) * torch.arange(t)[:, None]
    edges = CandidateEdges.within_groups(torch.tensor([0, 0, 0, 1, 1]))
    return trace, edges


def test_encodings_do_not_depend_on_where_the_scene_is_or_how_it_is_turned():
    """The successor's frame: a rotated and shifted copy of the scene gives the same encodings."""
    g = torch.Generator().manual_seed(0)
    trace, edges = _scene(g)
    torch.manual_seed(0)
    enc = SuccessorFrameEncoder(8).eval()
    a = enc(edges, trace, trace)
    angle = 0.7
    rot = torch.tensor([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = trace @ rot.T + torch.tensor([30.0, -12.0])
    b = enc(edges, moved, moved)
    for name in ("successor", "candidates", "tokens"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-4), name
    assert a.successor.shape == (5, 8) and a.candidates.shape == (edges.num_edges, 8) and a.tokens.shape == (5, 6, 8)


def test_masked_steps_and_other_successors_are_never_read():
    g = torch.Generator().manual_seed(1)
    trace, edges = _scene(g)
    mask = torch.ones(5, 6, dtype=torch.bool)
    mask[2, :3] = False  # agent 2 not observed at the first three steps
    torch.manual_seed(0)
    enc = SuccessorFrameEncoder(8).eval()
    a = enc(edges, trace, trace, mask, mask)
    changed = trace.clone()
    changed[2, :3] = 1e3  # garbage where the mask says unobserved
    changed[3:] += 5.0  # the other group (agents 3, 4) moves: group 0's encodings must not see it
    b = enc(edges, changed, changed, mask, mask)
    group0 = edges.successor_index < 3
    assert torch.allclose(a.successor[:3], b.successor[:3], atol=1e-5)
    assert torch.allclose(a.candidates[group0], b.candidates[group0], atol=1e-5)
    assert torch.isfinite(a.successor).all() and torch.isfinite(a.candidates).all()


def test_a_successor_without_candidates_is_encoded_alone_and_a_shorter_horizon_is_left_padded():
    g = torch.Generator().manual_seed(2)
    succ, cand = torch.randn(2, 6, 2, generator=g), torch.randn(3, 4, 2, generator=g)
    edges = CandidateEdges(torch.tensor([0, 0]), torch.tensor([1, 2]), 2, 3)  # successor 1 has none
    torch.manual_seed(0)
    enc = SuccessorFrameEncoder(8).eval()
    out = enc(edges, succ, cand)
    assert out.tokens.shape == (2, 6, 8) and out.candidates.shape == (2, 8)
    # both horizons end now: the 4-step traces are the 6-step ones with two unobserved steps in front
    padded = torch.cat([torch.full((3, 2, 2), 7.0), cand], dim=1)  # values under the mask are never read
    padded_mask = torch.cat([torch.zeros(3, 2, dtype=torch.bool), torch.ones(3, 4, dtype=torch.bool)], dim=1)
    same = enc(edges, succ, padded, None, padded_mask)
    for name in ("successor", "candidates", "tokens"):
        assert torch.allclose(getattr(out, name), getattr(same, name), atol=1e-6), name
    # successor 1 without candidates attends to itself only: as if it were alone in an empty scene
    none = CandidateEdges(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long), 1, 0)
    alone = enc(none, succ[1:], cand[:0])
    assert torch.allclose(out.successor[1], alone.successor[0], atol=1e-6)
    assert torch.allclose(out.tokens[1], alone.tokens[0], atol=1e-6)
    assert not torch.allclose(out.successor[0], enc(none, succ[:1], cand[:0]).successor[0], atol=1e-3)  # 0 sees some


# ------------------------------------------------------------------------------------------ Eq. 6 + decoder input
def test_step_context_is_the_mlp_of_h_i_and_x_k_t_against_the_reference():
    """``u_t = MLP([h^i ; X^K_t])`` with ``X^K_t = [(h^p, prob)]`` of the top-K by probability (Eq. 6), every term
    from the references: encodings (Eq. 4–5), probabilities (Eq. 1–3), the top-K by sorting, the MLP written out."""
    g = torch.Generator().manual_seed(0)
    d, t_f, k, n = 4, 3, 2, 5
    edges = CandidateEdges.within_groups(torch.tensor([0, 0, 0, 1, 2]))  # agent 4 has no candidate, 3 has one
    h = torch.randn(n, d, generator=g, dtype=torch.float64)
    trace = torch.randn(n, 6, 2, generator=g, dtype=torch.float64).cumsum(1)
    future = torch.randn(n, t_f, 2, generator=g, dtype=torch.float64)
    torch.manual_seed(0)
    module = PnSModule(d, t_f, PnSConfig.paper(top_k=k)).double()
    with torch.no_grad():
        module.fusion.net[-1].weight.normal_()  # a trained-looking output layer (it starts at zero)
    out = module(PnSInputs(h, h, edges, trace, trace, successor_future=future))
    assert torch.equal(out.fused, h)  # the paper form leaves h^i to the backbone; X^K goes in per step
    enc = ref.successor_frame_encoder(module.encoder, edges.successor_index, edges.candidate_index, n, trace, trace)
    logits = ref.tracer_logits(module.tracer, enc["successor"], enc["candidates"], edges.successor_index,
                               range(edges.num_edges), enc["tokens"])
    probs = ref.per_successor_log_softmax(logits, edges.successor_index, n).exp()
    for s in range(n):
        mine = (edges.successor_index == s).nonzero().flatten().tolist()
        for t in range(t_f):
            ranked = sorted(mine, key=lambda e: -float(probs[e, t]))[:k]
            parts = []
            for j in range(k):
                parts += [enc["candidates"][ranked[j]], probs[ranked[j], t : t + 1]] if j < len(ranked) else \
                    [torch.zeros(d, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)]
            expected = ref.mlp(torch.cat([enc["successor"][s], *parts]), module.fusion.net)
            assert torch.allclose(out.step_context[s, t], expected, atol=1e-12), (s, t)
    assert out.decoder_path == "per_step"


def test_interventions_change_what_reaches_the_decoder():
    g = torch.Generator().manual_seed(0)
    d, t_f, n = 4, 3, 6
    edges = CandidateEdges.within_groups(torch.tensor([0, 0, 0, 1, 1, 1]))
    h = torch.randn(n, d, generator=g)
    trace, future = torch.randn(n, 6, 2, generator=g).cumsum(1), torch.randn(n, t_f, 2, generator=g).cumsum(1)
    torch.manual_seed(0)
    module = PnSModule(d, t_f, PnSConfig.paper())
    with torch.no_grad():
        module.fusion.net[-1].weight.normal_()
    inputs = PnSInputs(h, h, edges, trace, trace, successor_future=future)
    plain = module(inputs)
    module.intervention = "oracle"
    oracle = module(inputs)
    labelled = oracle.labels >= 0
    assert torch.equal(oracle.top_edges[..., 0][labelled], oracle.labels[labelled])
    assert (oracle.top_edges[..., 0] != oracle.top_edges[..., 1]).all()  # no predecessor twice
    seen = []
    module.fusion.register_forward_pre_hook(lambda mod, args: seen.append(args[1]))  # X^K as the fusion reads it
    module.intervention = None
    module(inputs)
    module.intervention = "mean"
    module(inputs)
    assert torch.allclose(seen[-1], seen[0].mean(0, keepdim=True).expand_as(seen[0]))
    module.intervention = "shuffle"
    shuffled = module(inputs)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    assert torch.equal(seen[-1], seen[0][perm]) and not torch.equal(perm, torch.arange(n))
    assert not torch.allclose(shuffled.step_context, plain.step_context)
    module.intervention = "bogus"
    with pytest.raises(pns_plugin.PnSError, match="intervention must be None or one of"):
        module(inputs)


# ------------------------------------------------------------------------------------------ backbones
def test_gatraj_decoder_step_input_matches_an_explicit_lstm_on_every_path():
    from pns_backbones.gatraj.decoder import LaplaceMDNDecoder

    torch.manual_seed(0)
    n, m, d, t = 3, 4, 8, 5
    dec = LaplaceMDNDecoder(d, m, t)
    h, c, x, u = torch.randn(n, d), torch.randn(n, d), torch.randn(n, d), torch.randn(n, t, d)
    with torch.no_grad():
        assert torch.allclose(dec(h, c, x, step_input=torch.zeros(n, t, d)).loc, dec(h, c, x).loc, atol=1e-6)
        ref = nn.LSTM(d, d, batch_first=True)
        ref.load_state_dict({k: v for k, v in dec.lstm.state_dict().items()})
        mode = dec.mode_proj(x).view(n, m, d)
        steps = (mode[:, :, None] + u[:, None]).reshape(n * m, t, d)
        out, _ = ref(steps, (h.repeat_interleave(m, 0)[None], c.repeat_interleave(m, 0)[None]))
        expected = dec.loc(out).view(n, m, t, 2)
        no_grad = dec(h, c, x, step_input=u).loc
    assert torch.allclose(no_grad, expected, atol=1e-5)
    dense = dec(h, c, x, step_input=u.requires_grad_()).loc  # autograd, every mode
    target = torch.randn(n, t, 2)
    best = dec(h, c, x, target=target, step_input=u).loc  # autograd on the best mode only
    assert torch.allclose(dense, expected, atol=1e-5) and torch.allclose(best, expected, atol=1e-5)
    best.sum().backward()
    assert u.grad is not None and u.grad.abs().sum() > 0
    with pytest.raises(pns_plugin.PnSError, match=r"step_input must be \[N, T_f, D\]"):
        dec(h, c, x, step_input=torch.zeros(n, t + 1, d))


def test_laformer_decoder_step_input_matches_an_explicit_gru():
    from pns_backbones.laformer.decoder import LaplaceGRUDecoder

    torch.manual_seed(0)
    b, f, d, t = 2, 3, 8, 4
    dec = LaplaceGRUDecoder(d, f, t).eval()
    local, glob, u = torch.randn(b, d), torch.randn(b, d), torch.randn(b, t, d)
    with torch.no_grad():
        out = dec(local, glob, step_input=u)
        steps = (out.mode_input[:, :, None] + u[:, None]).reshape(b * f, t, d)
        hidden, _ = dec.gru(steps, local[:, None].expand(b, f, d).reshape(1, b * f, d).contiguous())
        assert torch.allclose(out.loc, dec.loc_head(hidden.view(b, f, t, d)), atol=1e-5)
        assert torch.allclose(dec(local, glob, step_input=torch.zeros(b, t, d)).loc, dec(local, glob).loc, atol=1e-6)


def _world_pair(backbone: str):
    from pns_plugin.data.registry import backbone_horizon, build_loader
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.models import ModelSpec, build_model

    data = DataSpec("world" if backbone == "gatraj" else "world_targets", world={"num_scenes": 8})
    obs, pred = backbone_horizon(data)
    kwargs = {"hidden_dim": 16, "num_modes": 6, "obs_len": obs, "pred_len": pred}
    plain = build_model(ModelSpec(backbone, kwargs, None))
    attached = build_model(ModelSpec(backbone, kwargs, PnSConfig.paper().to_dict()))
    plain.load_state_dict({k: v for k, v in attached.state_dict().items() if not k.startswith("pns.")})
    return plain.eval(), attached.eval(), next(iter(build_loader(data, "test", train=False)))


@pytest.mark.parametrize("backbone", ["gatraj", "laformer"])
def test_attached_paper_form_starts_as_the_plain_model(backbone):
    """The step fusion's output layer starts at zero: outputs equal the plain model's within 1e-6."""
    plain, attached, batch = _world_pair(backbone)
    with torch.no_grad():
        a, b = plain(batch), attached(batch)
    assert (a["loc"] - b["loc"]).abs().max() <= 1e-6 and (a["pi"] - b["pi"]).abs().max() <= 1e-6
    assert pns_plugin.pns_output(attached).decoder_path == "per_step"


def test_a_decoder_without_per_step_input_gets_the_documented_fallback():
    """A foreign adapter (the README example) needs no new method: h^i + mean_t u_t, and the path says so."""
    from test_attach import batch, example_module

    ex = example_module()
    pns_plugin.register(ex["TinyPlugin"](), name="tiny_paper_fallback")
    try:
        torch.manual_seed(0)
        model = pns_plugin.attach(ex["TinyPredictor"](), form="paper")
        with torch.no_grad():
            model.pns.fusion.net[-1].weight.normal_()
        obs, mask, future = batch()
        seen = {}
        head = type(model.decoder)
        real = head.forward
        model.eval()
        try:
            head.forward = lambda self, h: (seen.update(h=h), real(self, h))[1]  # what the decoder receives
            with torch.no_grad():
                model(obs, mask, future)
        finally:
            head.forward = real
        out = pns_plugin.pns_output(model)
        assert out.decoder_path == "initial_state_fallback"
        _, h_all = model.encoder(obs.reshape(-1, 8, 2))
        h = h_all[-1].view(3, 4, -1)[:, 0]
        assert torch.allclose(seen["h"], h + out.step_context.mean(1), atol=1e-5)
        assert torch.equal(seen["h"], out.fused)
    finally:
        pns_plugin.unregister(name="tiny_paper_fallback")


# ------------------------------------------------------------------------------------------ can PnS be used at all?
@pytest.fixture(scope="module")
def tiny_trained_paper_form(tmp_path_factory):
    """The paper form trained briefly on a tiny predecessor world (96 scenes, 12 epochs of 12 batches, D = 16)."""
    from dataclasses import replace

    from pns_plugin.apps.demo import DemoConfig, ablation_specs
    from pns_plugin.apps.plot_sample import load_model
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.run import run_training

    cfg = DemoConfig(out=str(tmp_path_factory.mktemp("tiny")), progress=False, threads=1, seed=0, scenes=96,
                     test_scenes=19, epochs=12, hidden_dim=16, batch_size=8)
    data, train, specs, _ = ablation_specs(cfg)
    res = run_training(data, specs["GATraj+PnS (paper form)"], replace(train, progress=False, device="cpu"),
                       cfg.out, ks=(20, 1))
    model, _, _ = load_model(res["checkpoint"])
    return model, build_loader(data, "test", train=False), res["checkpoint"]


def test_the_trained_decoder_reads_x_k_and_the_tracer_beats_chance(tiny_trained_paper_form):
    """Measured at this budget: shuffling X^K across successors moves minFDE_20 by 0.4 % and the most probable
    mode's endpoint by 7.5 cm on average; the tracer's top-1 accuracy is 0.74 against a chance level of 0.17. The
    thresholds (0.1 %, 1 cm, twice chance) leave room for float rounding across machines."""
    from pns_plugin.apps.interventions import INTERVENTION_ROWS, run_interventions

    model, loader, _ = tiny_trained_paper_form
    rows = {r["intervention"]: r["metrics"] for r in run_interventions(model, loader, (20, 1))}
    assert [label for label, _ in INTERVENTION_ROWS][0] == "as trained" and set(rows) == {None, "shuffle", "mean",
                                                                                         "oracle"}
    base, shuffled = rows[None]["minFDE_20"], rows["shuffle"]["minFDE_20"]
    assert abs(shuffled - base) / base > 1e-3
    batch = next(iter(loader))
    with torch.no_grad():
        plain = model(batch)
        model.pns.intervention = "shuffle"
        moved = model(batch)
        model.pns.intervention = None
    best = plain["pi"].argmax(-1)
    rows_ = torch.arange(best.shape[0])
    shift = (plain["loc"][rows_, best, -1] - moved["loc"][rows_, best, -1]).norm(dim=-1).mean()
    assert shift > 0.01
    model(batch)  # labels and the candidate counts of this batch
    trace = pns_plugin.pns_output(model)
    degree = torch.bincount(trace.edges.successor_index, minlength=trace.edges.num_successors).float()
    labelled = trace.labels >= 0
    chance = (1.0 / degree.clamp(min=1))[:, None].expand_as(trace.labels)[labelled].mean()
    assert rows[None]["pns_top1_acc"] > 2 * float(chance)


def test_pns_interventions_command_prints_the_four_rows(tiny_trained_paper_form, tmp_path, capsys):
    import json

    from pns_plugin.apps.cli import main
    from pns_plugin.apps.interventions import INTERVENTION_ROWS

    _, _, checkpoint = tiny_trained_paper_form
    out = tmp_path / "interventions.json"
    assert main(["interventions", checkpoint, "--device", "cpu", "--threads", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "paper form" in printed and all(label in printed for label, _ in INTERVENTION_ROWS)
    saved = json.loads(out.read_text())
    assert [r["row"] for r in saved["rows"]] == [label for label, _ in INTERVENTION_ROWS]
    assert saved["pns_form"] == "paper"
