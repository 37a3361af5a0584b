"""Each equation of the paper against an independent reference (``tests/reference_maths.py``), in float64.

The reference re-does the maths with loops and hand-written activations, reading only the modules'
weights; the package's forward pass must agree to ~1e-12. One test per equation (see the table in
``docs/contributing.md``): Eq. 1 attention, Eq. 2 logits (+ Eq. 3), Eq. 4–5 the successor-frame
encoder, the paper form's whole tracing chain, Eq. 8 (best-mode Laplace NLL, GATraj's and LAformer's
reductions), Eq. 9 (``L_cls``) and Eq. 10 (the total loss with λ) on attached GATraj and LAformer.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_maths as ref  # noqa: E402

from pns_plugin import CandidateEdges, PnSConfig, PnSInputs, PnSModule  # noqa: E402
from pns_plugin.core.encoder import SuccessorFrameEncoder  # noqa: E402
from pns_plugin.core.tracer import PredecessorTracer  # noqa: E402

F64 = torch.float64
TOL = {"atol": 1e-12, "rtol": 1e-10}


def close(a, b, **tol) -> None:
    """``a == b`` to float64 rounding, with the largest difference in the message."""
    tol = tol or TOL
    assert a.shape == b.shape, (a.shape, b.shape)
    assert torch.allclose(a, b, **tol), f"max |diff| = {(a - b).abs().max().item():.3e}"


def scene(seed: int, groups=(0, 0, 0, 0, 1, 1, 2), t_h: int = 5, t_f: int = 4, dim: int = 8):
    """Random float64 scene: pairs within groups (agent 6 alone: no candidate), encodings, tokens, traces."""
    g = torch.Generator().manual_seed(seed)
    edges = CandidateEdges.within_groups(torch.tensor(groups))
    n = len(groups)
    return {
        "edges": edges,
        "h": torch.randn(n, dim, generator=g, dtype=F64),
        "tokens": torch.randn(n, t_h, dim, generator=g, dtype=F64),
        "token_mask": torch.rand(n, t_h, generator=g) > 0.3,
        "trace": torch.randn(n, t_h, 2, generator=g, dtype=F64).cumsum(1) * 2,
        "trace_mask": torch.rand(n, t_h, generator=g) > 0.25,
        "future": torch.randn(n, t_f, 2, generator=g, dtype=F64).cumsum(1) * 2,
        "t_f": t_f,
        "dim": dim,
    }


def randomise(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Every parameter drawn at random (non-zero biases, LayerNorm gains != 1), so no term can hide."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=p.dtype) * 0.5)
    return module


# ------------------------------------------------------------------------------------------ Eq. 1
@pytest.mark.parametrize("heads", [1, 2, 4])
@pytest.mark.parametrize("masked", [False, True])
def test_eq1_attention_equals_softmax_qk_over_sqrt_d_times_v(heads, masked):
    s = scene(heads)
    tracer = randomise(PredecessorTracer(s["dim"], s["t_f"], num_heads=heads).double(), heads)
    edges, mask = s["edges"], s["token_mask"].clone() if masked else None
    if masked:
        mask[1] = False  # a successor without any valid token: uniform weights (documented), not NaN
    h_p = s["h"][edges.candidate_index]
    got = tracer.attention(s["tokens"], h_p, edges, mask)
    want = ref.tracer_attention(tracer, s["tokens"], mask, h_p, edges.successor_index.tolist())
    close(got, want)


# ------------------------------------------------------------------------------------------ Eq. 2 (+ Eq. 3)
@pytest.mark.parametrize("heads", [1, 4])
def test_eq2_logits_are_the_mlp_of_h_i_h_p_and_s_and_eq3_their_softmax(heads):
    s = scene(10 + heads)
    tracer = randomise(PredecessorTracer(s["dim"], s["t_f"], num_heads=heads).double(), heads)
    edges = s["edges"]
    logits, log_probs = tracer(s["h"], s["h"], edges, s["tokens"], s["token_mask"])
    want = ref.tracer_logits(tracer, s["h"], s["h"], edges.successor_index, edges.candidate_index, s["tokens"],
                             s["token_mask"])
    close(logits, want)
    close(log_probs, ref.per_successor_log_softmax(want, edges.successor_index, edges.num_successors))


# ------------------------------------------------------------------------------------------ Eq. 4–5
@pytest.mark.parametrize("heads", [1, 2])
def test_eq4_5_successor_frame_encoder_equals_mlp_gru_selfatt_with_skip(heads):
    s = scene(20 + heads)
    trace, mask = s["trace"].clone(), s["trace_mask"].clone()
    mask[:, -1] = True
    mask[4] = False  # a candidate never observed
    mask[4, -1] = True
    trace[2, -2:] = trace[2, -3]  # a static successor: no rotation
    enc = randomise(SuccessorFrameEncoder(s["dim"], num_heads=heads).double(), 30 + heads)
    edges = s["edges"]
    got = enc(edges, trace, trace, mask, mask)
    want = ref.successor_frame_encoder(enc, edges.successor_index, edges.candidate_index, edges.num_successors,
                                       trace, trace, mask, mask)
    for name in ("successor", "candidates", "tokens"):
        close(getattr(got, name), want[name])


def test_eq4_5_with_a_shorter_candidate_horizon_and_a_successor_without_candidates():
    g = torch.Generator().manual_seed(3)
    succ = torch.randn(3, 6, 2, generator=g, dtype=F64).cumsum(1)
    cand = torch.randn(4, 4, 2, generator=g, dtype=F64).cumsum(1)
    c_mask = torch.rand(4, 4, generator=g) > 0.3
    edges = CandidateEdges(torch.tensor([0, 0, 2, 2, 2]), torch.tensor([1, 3, 0, 1, 2]), 3, 4)  # 1 has none
    enc = randomise(SuccessorFrameEncoder(8).double(), 4)
    got = enc(edges, succ, cand, None, c_mask)
    want = ref.successor_frame_encoder(enc, edges.successor_index, edges.candidate_index, 3, succ, cand, None,
                                       c_mask)
    for name in ("successor", "candidates", "tokens"):
        close(getattr(got, name), want[name])


# ------------------------------------------------------------------------------------------ paper form, Eq. 1–5
def test_paper_form_logits_are_the_reference_tracer_on_the_reference_encodings():
    """The whole chain of the paper form (Eq. 4–5 → Eq. 1 → Eq. 2 → Eq. 3) against the references chained."""
    s = scene(40)
    torch.manual_seed(0)
    module = randomise(PnSModule(s["dim"], s["t_f"], PnSConfig.paper()).double(), 41)
    edges, trace, mask = s["edges"], s["trace"], s["trace_mask"]
    mask[:, -1] = True
    out = module(PnSInputs(s["h"], s["h"], edges, trace, trace, successor_trace_mask=mask,
                           candidate_trace_mask=mask, successor_future=s["future"]))
    enc = ref.successor_frame_encoder(module.encoder, edges.successor_index, edges.candidate_index,
                                      edges.num_successors, trace, trace, mask, mask)
    # each pair is its own candidate row (its encoding depends on the successor's frame)
    logits = ref.tracer_logits(module.tracer, enc["successor"], enc["candidates"], edges.successor_index,
                               range(edges.num_edges), enc["tokens"], mask)
    close(out.logits, logits)
    close(out.log_probs, ref.per_successor_log_softmax(logits, edges.successor_index, edges.num_successors))


# ------------------------------------------------------------------------------------------ Eq. 8 / Eq. 9 (mdn_loss)
def random_mixture(seed: int, n: int = 6, m: int = 5, t: int = 7, masked: bool = True):
    g = torch.Generator().manual_seed(seed)
    loc = torch.randn(n, m, t, 2, generator=g, dtype=F64) * 2
    scale = torch.rand(n, m, t, 2, generator=g, dtype=F64) + 0.1
    pi = torch.randn(n, m, generator=g, dtype=F64)
    target = torch.randn(n, t, 2, generator=g, dtype=F64) * 2
    mask = torch.rand(n, t, generator=g) > 0.3 if masked else None
    if masked:
        mask[0] = False  # an agent without any valid step
    return loc, scale, pi, target, mask


@pytest.mark.parametrize("step_reduction", ["mean", "sum"])
@pytest.mark.parametrize("coord_reduction", ["sum", "mean"])
@pytest.mark.parametrize("masked", [False, True])
def test_eq8_best_mode_nll_and_eq9_soft_target_cls_equal_the_reference(step_reduction, coord_reduction, masked):
    from pns_backbones.common import mdn_loss

    loc, scale, pi, target, mask = random_mixture(50, masked=masked)
    got = mdn_loss(loc, scale, pi, target, mask, step_reduction=step_reduction, coord_reduction=coord_reduction)
    want = ref.mdn_terms(loc, scale, pi, target, mask, step_reduction, coord_reduction)
    for key in ("reg", "cls", "loss"):
        close(got[key], want[key])


def _double_scene_batch(batch):
    from pns_plugin.data.types import SceneBatch

    return SceneBatch(batch.positions.double(), batch.batch, batch.num_scenes, obs_len=batch.obs_len)


@pytest.mark.parametrize("reduction", ["sum_xy", "official"])
def test_gatraj_loss_is_the_reference_nll_and_cls_of_its_outputs(reduction):
    """GATraj's ``reg`` (Eq. 8, mean over the 12 steps; ``official`` halves it: mean over x, y) and ``cls`` (Eq. 9),
    recomputed from its ``loc, scale, pi`` and the ground truth (future minus last observed position)."""
    from pns_backbones.gatraj import GATraj
    from test_gatraj import scene_batch

    batch = _double_scene_batch(scene_batch())
    torch.manual_seed(0)
    model = GATraj(loss_reduction=reduction).double()
    out = model(batch)
    target = batch.positions[:, 8:] - batch.positions[:, 7:8]
    want = ref.mdn_terms(out["loc"], out["scale"], out["pi"], target, None, "mean",
                         "sum" if reduction == "sum_xy" else "mean")
    for key in ("reg", "cls", "loss"):
        close(out[key], want[key])


def _double_vehicle_batch(batch):
    return dataclasses.replace(batch, **{f.name: getattr(batch, f.name).double() for f in dataclasses.fields(batch)
                                         if isinstance(getattr(batch, f.name), torch.Tensor)
                                         and getattr(batch, f.name).is_floating_point()})


def test_laformer_loss_is_the_reference_nll_summed_over_valid_steps_and_cls():
    """LAformer's regression term: the best-mode Laplace NLL *summed* over the valid future steps (its effective
    reduction), x and y summed; ``cls`` as Eq. 9; masked future steps count nowhere."""
    from test_laformer import make_batch, small_model

    batch = make_batch(num_agents=(4, 1, 6, 3))
    batch.future_mask[1, 7:] = False
    batch.future_mask[3, :2] = False
    batch = _double_vehicle_batch(batch)
    model = small_model().double()
    out = model(batch)
    want = ref.mdn_terms(out["loc"], out["scale"], out["pi"], batch.future, batch.future_mask, "sum", "sum")
    for key in ("reg", "cls", "loss"):
        close(out[key], want[key])


# ------------------------------------------------------------------------------------------ Eq. 10
def _captured_inputs(model, batch):
    """Forward ``batch`` through an attached model, keeping the ``PnSInputs`` that ``model.pns`` received."""
    import pns_plugin

    seen = {}
    handle = model.pns.register_forward_pre_hook(lambda _m, args: seen.setdefault("inputs", args[0]))
    try:
        out = model(batch)
    finally:
        handle.remove()
    return out, seen["inputs"], pns_plugin.pns_output(model)


def _reference_pns_loss(inputs, trace, config) -> torch.Tensor:
    labels = ref.predecessor_labels(trace.edges.successor_index, trace.edges.candidate_index, inputs.successor_future,
                                    inputs.candidate_trace, inputs.candidate_trace_mask, inputs.future_mask,
                                    config.distance, config.label_max_distance)
    assert (labels >= 0).sum() > 0  # the check below has labelled steps to check
    assert torch.equal(trace.labels, labels)
    return ref.pns_loss(trace.logits, trace.edges.successor_index, trace.edges.num_successors, labels)


@pytest.mark.parametrize("form", ["paper", "extended"])
@pytest.mark.parametrize("lam", [0.5, 1.7])
def test_eq10_total_loss_of_gatraj_pns_is_lambda_pns_plus_cls_plus_nll(form, lam):
    """``L = λ L_PnS + L_cls + L_NLL``, each term recomputed by the references: NLL and cls from the model's
    mixture outputs, ``L_PnS`` from its logits with the labels brute-forced from the geometry."""
    from pns_backbones.gatraj import GATraj
    from test_gatraj import scene_batch

    import pns_plugin

    batch = _double_scene_batch(scene_batch(counts=(3, 5, 2, 1)))
    torch.manual_seed(0)
    model = pns_plugin.attach(GATraj().double(), form=form, loss_weight=lam)
    model.double()
    out, inputs, trace = _captured_inputs(model, batch)
    target = batch.positions[:, 8:] - batch.positions[:, 7:8]
    mdn = ref.mdn_terms(out["loc"], out["scale"], out["pi"], target, None, "mean", "sum")
    l_pns = _reference_pns_loss(inputs, trace, model.pns.config)
    close(out["pns_loss"], l_pns)
    close(out["loss"], lam * l_pns + mdn["cls"] + mdn["reg"])


@pytest.mark.parametrize("form", ["paper", "extended"])
def test_eq10_total_loss_of_laformer_pns(form):
    from test_laformer import make_batch, small_model

    import pns_plugin

    batch = make_batch(num_agents=(4, 2, 6, 3))
    batch.future_mask[2, 9:] = False
    batch = _double_vehicle_batch(batch)
    lam = 0.8
    model = pns_plugin.attach(small_model().double(), form=form, loss_weight=lam)
    model.double()
    out, inputs, trace = _captured_inputs(model, batch)
    mdn = ref.mdn_terms(out["loc"], out["scale"], out["pi"], batch.future, batch.future_mask, "sum", "sum")
    l_pns = _reference_pns_loss(inputs, trace, model.pns.config)
    close(out["loss"], lam * l_pns + mdn["cls"] + mdn["reg"])


# ------------------------------------------------------------------------------------------ the docs' table
def test_the_equation_table_of_the_contributing_docs_names_existing_tests():
    """Every ``tests/<file>.py::<test>`` (or ``::<test>`` of the file before it) of docs/contributing.md's equation
    table is a test function of that file, and every row says "yes"."""
    import ast
    import re

    repo = Path(__file__).resolve().parents[1]
    text = (repo / "docs" / "contributing.md").read_text()
    table = text[text.index("## The equation table"):text.index("## The skip policy")]
    rows = [line for line in table.splitlines() if line.startswith("| Eq.") or line.startswith("| the label")]
    assert len(rows) == 11 and all(line.split("|")[2].strip().startswith("yes") for line in rows)
    names, current = [], None
    for path, name in re.findall(r"`(tests/[\w/]+\.py)?::(\w+)", table):
        current = path or current
        names.append((current, name))
    assert len(names) >= 15
    defined: dict[str, set[str]] = {}
    for path, name in names:
        if path not in defined:
            tree = ast.parse((repo / path).read_text())
            defined[path] = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert name in defined[path], f"docs/contributing.md names {path}::{name}, which does not exist"
