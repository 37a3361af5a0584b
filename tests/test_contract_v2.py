"""Adapter contract v2 (named arguments, typed captures, PyG edges) and its sharp edges closed.

Deep copies and pickles after a training forward, outputs ``combine_loss`` cannot read, a fusion site
entered twice, no host reads under ``torch.compile`` (graph breaks counted), contract v1 refused with its port.
"""

from __future__ import annotations

import copy
import importlib.util
import io
import pickle
import pydoc
import re
import sys
import warnings
from pathlib import Path

import pytest
import torch
from torch import nn

import pns_plugin
from pns_plugin import (
    AdapterError,
    AttachError,
    CandidateEdges,
    PnSAdapter,
    PnSError,
    PnSInputs,
    UnknownModelError,
    UnreadableOutputError,
)
from pns_plugin.core.module import NoSuccessorTokensWarning

ROOT = Path(__file__).resolve().parents[1]


def load(name: str, path: Path):
    """A file imported as a real module (so its classes pickle)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


example = load("custom_adapter", ROOT / "examples" / "custom_adapter.py")


def batch(b=3, a=4):
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(b, a, 8, 2, generator=g).cumsum(2)
    future = torch.randn(b, 12, 2, generator=g).cumsum(1)
    mask = torch.ones(b, a, dtype=torch.bool)
    mask[1, 1:] = False
    mask[0, 3] = False
    return obs, mask, future


def attached(model=None, adapter=None, **config):
    torch.manual_seed(0)
    return pns_plugin.attach(model if model is not None else example.TinyPredictor(),
                             adapter=adapter or example.TinyAdapter(), **config)


class Recording(example.TinyAdapter):
    """The README adapter, keeping what it saw."""

    def pns_inputs(self, model, ctx):
        self.seen = {"inputs": dict(ctx.inputs), "site": dict(ctx.site), "encoder": ctx.last("encoder")}
        return super().pns_inputs(model, ctx)


# ------------------------------------------------------------------------------------------ named arguments
def test_calls_are_bound_to_their_signatures_positional_or_keyword():
    obs, mask, future = batch()
    adapter = Recording()
    model = attached(adapter=adapter)
    positional = model(obs, mask, future)["loss"]
    assert set(adapter.seen["inputs"]) == {"obs", "agent_mask", "future"}
    assert adapter.seen["inputs"]["future"] is future and set(adapter.seen["site"]) == {"h"}
    keyword = model(future=future, agent_mask=mask, obs=obs)["loss"]
    assert torch.equal(positional, keyword)
    model(obs, mask)  # the default is bound too: no future, no labels
    assert adapter.seen["inputs"]["future"] is None and pns_plugin.pns_output(model).labels is None
    steps, last = adapter.seen["encoder"]  # ctx.last: the GRU's latest output
    assert steps.shape == (12, 8, 32) and last.shape == (1, 12, 32)


def test_v2_adapter_is_four_methods_and_its_fused_encoding_reaches_the_decoder():
    obs, mask, future = batch()
    model = attached()
    seen = {}
    model.decoder.loc.register_forward_pre_hook(lambda m, args: seen.update(h=args[0]))  # what the MDN reads
    out = model(obs, mask, future)
    assert torch.equal(seen["h"], pns_plugin.pns_output(model).fused)
    defined = {k for k, v in vars(example.TinyAdapter).items() if callable(v) and not k.startswith("__")}
    assert defined == {"encoding_dim", "num_future_steps", "fusion_site", "pns_inputs"}
    out["loss"].backward()


class Signatures(nn.Module):
    def plain(self, a, b=2):
        return a, b

    def starred(self, a, /, b, *rest, c, d=4, **extra):
        return a, b, rest, c, d, extra

    def keywords(self, *, a, b=None):
        return a, b


@pytest.mark.parametrize("method, args, kwargs", [
    ("plain", (1,), {}), ("plain", (1, 3), {}), ("plain", (), {"a": 1, "b": 5}), ("plain", (1,), {"b": 5}),
    ("starred", (1, 2, 3, 4), {"c": 5}), ("starred", (1,), {"b": 2, "c": 3, "z": 9}), ("starred", (1, 2), {"c": 3}),
    ("keywords", (), {"a": 1}), ("keywords", (), {"b": 2, "a": 1}),
])
def test_binding_agrees_with_inspect_and_round_trips(method, args, kwargs):
    import inspect

    from pns_plugin.attach import CallSignature, bind_arguments, unbind_arguments

    fn = getattr(Signatures(), method)
    sig = CallSignature(inspect.signature(fn))
    bound = inspect.signature(fn).bind(*args, **kwargs)
    bound.apply_defaults()
    assert bind_arguments(sig, args, kwargs) == dict(bound.arguments)
    call_args, call_kwargs = unbind_arguments(sig, bind_arguments(sig, args, kwargs))
    assert fn(*call_args, **call_kwargs) == fn(*args, **kwargs)


@pytest.mark.parametrize("method, args, kwargs", [
    ("plain", (), {}), ("plain", (1, 2, 3), {}), ("plain", (1,), {"a": 2}), ("plain", (1,), {"c": 3}),
    ("starred", (1, 2), {}), ("keywords", (1,), {"a": 1}),
])
def test_a_call_that_does_not_fit_raises_the_same_type_error_as_the_call(method, args, kwargs):
    import inspect

    from pns_plugin.attach import CallSignature, bind_arguments

    fn = getattr(Signatures(), method)
    with pytest.raises(TypeError) as expected:
        inspect.signature(fn).bind(*args, **kwargs)
    with pytest.raises(TypeError, match=re.escape(str(expected.value))):
        bind_arguments(CallSignature(inspect.signature(fn)), args, kwargs)


def test_typed_captures_gatraj_encoder_is_a_named_tuple():
    from pns_adapters.gatraj import GATrajAdapter, GATrajEncoding
    from pns_backbones.gatraj import GATraj
    from test_gatraj_adapter import scene_batch

    class Spy(GATrajAdapter):
        def pns_inputs(self, model, ctx):
            self.encoding = ctx.last("encoder")
            return super().pns_inputs(model, ctx)

    spy = Spy()
    torch.manual_seed(0)
    model = pns_plugin.attach(GATraj(hidden_dim=16, num_heads=2, encoder_layers=1), adapter=spy).eval()
    with torch.no_grad():
        model(scene_batch())
    assert isinstance(spy.encoding, GATrajEncoding) and spy.encoding.tokens.shape == (11, 7, 16)


def test_a_capture_that_has_not_run_is_a_clear_error():
    class Late(example.TinyAdapter):
        captures = {"encoder": "encoder", "never": "decoder.pi"}  # decoder.pi runs after the fusion site

        def pns_inputs(self, model, ctx):
            ctx.last("never")

    obs, mask, future = batch()
    model = attached(adapter=Late())
    with pytest.raises(AdapterError, match=r"capture 'never' has not produced an output yet.*\['encoder'\]"):
        model(obs, mask, future)


def test_contract_violations_are_adapter_errors_naming_the_fix():
    class NoSuccessorArgument(example.TinyAdapter):
        successor_argument = "hidden"

    with pytest.raises(AdapterError, match=r"successor_argument = 'hidden' is not an argument of MDNHead.forward\(h\)"):
        attached(adapter=NoSuccessorArgument())

    class Nothing(PnSAdapter):
        def encoding_dim(self, model):
            return 32

        def num_future_steps(self, model):
            return 12

        def fusion_site(self, model):
            return model.decoder

    with pytest.raises(AdapterError, match=r"does not implement pns_inputs\(model, ctx\) \(contract v2\)"):
        attached(adapter=Nothing())

    class WrongReturn(example.TinyAdapter):
        def pns_inputs(self, model, ctx):
            return {"successor": ctx.successor}

    obs, mask, future = batch()
    with pytest.raises(AdapterError, match="returned dict, expected PnSInputs"):
        attached(adapter=WrongReturn())(obs, mask, future)


# ------------------------------------------------------------------------------------------ contract v1
def test_a_contract_v1_adapter_is_refused_with_the_port_to_v2():
    """Contract v1 (read_batch / build_inputs / inject on raw (args, kwargs)) was removed: attaching an adapter
    written for it is one AdapterError that names its v1 methods and the v2 replacements, and the model is left
    untouched."""

    class V1Adapter(PnSAdapter):
        def encoding_dim(self, model):
            return 32

        def num_future_steps(self, model):
            return 12

        def fusion_site(self, model):
            return model.decoder

        def build_inputs(self, model, ctx, args, kwargs):
            raise AssertionError("never called")

        def inject(self, model, fused, args, kwargs):
            raise AssertionError("never called")

    model = example.TinyPredictor()
    with pytest.raises(AdapterError, match=r"removed adapter contract v1 \(build_inputs, inject on raw") as err:
        pns_plugin.attach(model, adapter=V1Adapter())
    assert "pns_inputs(model, ctx)" in str(err.value) and "successor_argument" in str(err.value)
    assert not pns_plugin.is_attached(model) and not hasattr(model, "pns")
    assert "forward" not in model.__dict__ and "forward" not in model.decoder.__dict__


# ------------------------------------------------------------------------------------------ PyG edges
def test_from_edge_index_follows_pyg_flow_and_drops_self_loops():
    edge_index = torch.tensor([[0, 1, 2, 2, 3], [1, 0, 2, 0, 3]])  # j -> i; (2, 2) and (3, 3) are self loops
    edges = CandidateEdges.from_edge_index(edge_index, 4)
    assert edges.successor_index.tolist() == [1, 0, 0] and edges.candidate_index.tolist() == [0, 1, 2]
    assert edges.num_successors == edges.num_candidates == 4
    swapped = CandidateEdges.from_edge_index(edge_index, 4, flow="target_to_source")
    assert swapped.successor_index.tolist() == [0, 1, 2] and swapped.candidate_index.tolist() == [1, 0, 0]
    with pytest.raises(ValueError, match=r"expects edge_index \[2, E\]"):
        CandidateEdges.from_edge_index(edge_index.t(), 4)
    with pytest.raises(ValueError, match="flow must be"):
        CandidateEdges.from_edge_index(edge_index, 4, flow="both")


def test_from_edge_index_agrees_with_a_pyg_message_passing_layer():
    """A PyG ``MessagePassing`` sum at node i over its edges j → i equals the sum over i's candidates."""
    pyg = pytest.importorskip("torch_geometric", reason="torch-geometric is the optional 'pyg' extra")
    from torch_geometric.nn import MessagePassing

    class Sum(MessagePassing):
        def __init__(self):
            super().__init__(aggr="add")  # flow="source_to_target" (PyG's default)

        def forward(self, x, edge_index):
            return self.propagate(edge_index, x=x)

        def message(self, x_j):
            return x_j

    g = torch.Generator().manual_seed(1)
    x = torch.randn(6, 3, generator=g)
    edge_index = torch.randint(0, 6, (2, 20), generator=g)
    edges = CandidateEdges.from_edge_index(edge_index, 6)
    no_loops = pyg.utils.remove_self_loops(edge_index)[0]
    expected = Sum()(x, no_loops)
    got = torch.zeros(6, 3).index_add_(0, edges.successor_index, x[edges.candidate_index])
    assert torch.allclose(got, expected)
    assert not bool((edges.successor_index == edges.candidate_index).any())


# ------------------------------------------------------------------------------------------ tokens
def test_without_successor_tokens_pns_warns_and_query_key_get_no_gradient():
    g = torch.Generator().manual_seed(0)
    d, steps = 8, 3
    edges = CandidateEdges.within_groups(torch.tensor([0, 0, 0, 1, 1]))
    h, trace = torch.randn(5, d, generator=g), torch.randn(5, 4, 2, generator=g)
    tokens = torch.randn(5, 4, d, generator=g)
    future = torch.randn(5, steps, 2, generator=g)

    def grads(with_tokens):
        torch.manual_seed(0)
        module = pns_plugin.PnSModule(d, steps, pns_plugin.PnSConfig(num_heads=2))
        inputs = PnSInputs(h, h, edges, trace, trace, successor_tokens=tokens if with_tokens else None,
                           successor_future=future)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = module(inputs)
            module(inputs)  # warned once per module
        (out.loss + out.fused.square().sum()).backward()
        q, k = module.tracer.query.weight.grad, module.tracer.key.weight.grad
        return [w for w in caught if issubclass(w.category, NoSuccessorTokensWarning)], q, k

    warned, q, k = grads(False)
    assert len(warned) == 1 and "zero gradient" in str(warned[0].message)
    assert torch.count_nonzero(q) == 0 and torch.count_nonzero(k) == 0  # why the warning exists
    warned, q, k = grads(True)
    assert not warned and torch.count_nonzero(q) > 0 and torch.count_nonzero(k) > 0


# ------------------------------------------------------------------------------------------ copies
def test_deepcopy_pickle_and_torch_save_after_a_training_forward():
    obs, mask, future = batch()
    model = attached().train()
    out = model(obs, mask, future)  # the last PnSOutput holds graph tensors
    assert pns_plugin.pns_output(model).loss.requires_grad
    twin = copy.deepcopy(model)
    assert pns_plugin.pns_output(twin) is None and pns_plugin.pns_output(model) is not None
    out["loss"].backward()
    copy.deepcopy(model)
    restored = pickle.loads(pickle.dumps(model))
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=False)
    model.eval(), twin.eval(), restored.eval(), loaded.eval()
    reference = model(obs, mask)["loc"]
    for other in (twin, restored, loaded):
        assert pns_plugin.is_attached(other)
        assert torch.equal(other(obs, mask)["loc"], reference)
        other.train()
        other(obs, mask, future)["loss"].backward()  # the copies train too
        pns_plugin.detach(other)


# ------------------------------------------------------------------------------------------ loss outputs
class Returns(nn.Module):
    """TinyPredictor with another output structure."""

    def __init__(self, kind):
        super().__init__()
        self.inner, self.kind = example.TinyPredictor(), kind
        self.encoder, self.decoder = self.inner.encoder, self.inner.decoder

    def forward(self, obs, agent_mask, future=None):
        out = self.inner.forward(obs, agent_mask, future)
        if self.kind == "pred_loss":
            return out["loc"], out["loss"]
        if self.kind == "loss":
            return out["loss"]
        if self.kind == "object":
            return type("Prediction", (), {"loc": out["loc"], "loss": out["loss"]})()
        if self.kind == "scalars":
            return {"loc": out["loc"], "nll": out["loss"]}
        return out["loc"], out["loss"], out["loss"].detach()  # two scalars, neither first


@pytest.mark.parametrize("kind", ["pred_loss", "loss"])
def test_pred_loss_tuples_and_bare_losses_get_the_pns_term(kind):
    obs, mask, future = batch()
    model = attached(Returns(kind), loss_weight=0.0)
    base = model(obs, mask, future)
    model.pns.config = pns_plugin.PnSConfig(loss_weight=0.7)
    out = model(obs, mask, future)
    trace = pns_plugin.pns_output(model)
    loss, base_loss = (out[1], base[1]) if kind == "pred_loss" else (out, base)
    assert torch.allclose(loss - base_loss, 0.7 * trace.loss, atol=1e-5)


@pytest.mark.parametrize("kind", ["object", "scalars", "ambiguous"])
def test_an_unreadable_output_raises_on_the_first_training_forward(kind):
    obs, mask, future = batch()
    model = attached(Returns(kind))
    model.eval()
    model(obs, mask, future)  # evaluation: returned unchanged
    model.train()
    with pytest.raises(UnreadableOutputError, match=r"Override TinyAdapter.combine_loss\(model, output, pns\)"):
        model(obs, mask, future)
    model.pns.config = pns_plugin.PnSConfig(add_loss_to_output=False)
    model(obs, mask, future)  # the documented way out


# ------------------------------------------------------------------------------------------ re-entered site
class TwoCalls(nn.Module):
    """Calls its decoder twice per forward (as a per-step cell would)."""

    def __init__(self):
        super().__init__()
        self.inner = example.TinyPredictor()
        self.encoder, self.decoder = self.inner.encoder, self.inner.decoder

    def forward(self, obs, agent_mask, future=None):
        b, a, t, _ = obs.shape
        _, h = self.encoder(obs.reshape(b * a, t, 2))
        first = self.decoder(h[-1].view(b, a, -1)[:, 0])
        second = self.decoder(h[-1].view(b, a, -1)[:, 0] * 2)
        return {"first": first[0], "second": second[0]}


def test_a_fusion_site_entered_twice_raises_or_follows_the_documented_mode():
    obs, mask, future = batch()
    with pytest.raises(AttachError, match=r"entered 2 times in one forward.*repeated_site = 'first'"):
        attached(TwoCalls())(obs, mask, future)

    class First(example.TinyAdapter):
        repeated_site = "first"

    class Reuse(example.TinyAdapter):
        repeated_site = "reuse"

    model = attached(TwoCalls(), First())
    calls = []
    real = model.pns.forward
    model.pns.forward = lambda inputs: calls.append(1) or real(inputs)
    out = model(obs, mask, future)
    plain = pns_plugin.detach(model)(obs, mask, future)
    assert len(calls) == 1 and torch.equal(out["second"], plain["second"])  # later calls untouched
    assert not torch.equal(out["first"], plain["first"])
    model = attached(TwoCalls(), Reuse())
    out = model(obs, mask, future)
    assert torch.equal(out["first"], out["second"])  # the same fused encoding in both calls


# ------------------------------------------------------------------------------------------ host reads
def test_edge_range_checks_skip_under_compile_unless_pns_debug(monkeypatch):
    bad = (torch.tensor([0]), torch.tensor([9]), 7, 7)
    with pytest.raises(ValueError, match="candidate_index must lie in"):
        CandidateEdges(*bad)  # eager CPU: checked (no device to sync)
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
    CandidateEdges(*bad)  # traced: no host read
    monkeypatch.setenv("PNS_DEBUG", "1")
    with pytest.raises(ValueError, match="candidate_index must lie in"):
        CandidateEdges(*bad)


def test_accuracy_counts_stay_tensors_in_the_forward():
    obs, mask, future = batch()
    model = attached()
    model(obs, mask, future)
    trace = pns_plugin.pns_output(model)
    assert isinstance(trace.hit_count, torch.Tensor) and isinstance(trace.label_count, torch.Tensor)
    assert trace.labelled == int(trace.label_count) > 0 and 0 <= trace.hits <= trace.labelled


class StepEncoder(nn.Module):
    """A per-step Linear encoder with the GRU's output layout (dynamo traces it; it skips ``nn.GRU`` frames)."""

    def __init__(self, dim=32):
        super().__init__()
        self.hidden_size = dim
        self.step, self.pool = nn.Linear(2, dim), nn.Linear(dim, dim)

    def forward(self, x):
        steps = torch.relu(self.step(x))  # [N, T_h, D]
        return steps, self.pool(steps.mean(1))[None]  # and [1, N, D]


class Traceable(example.TinyPredictor):
    """TinyPredictor that ``torch.compile`` captures in one graph (the README adapter fits it unchanged)."""

    def __init__(self):
        super().__init__()
        self.encoder = StepEncoder()


def test_torch_compile_of_an_attached_model_adds_at_most_two_graph_breaks():
    dynamo = pytest.importorskip("torch._dynamo", reason="torch.compile (dynamo) is not available in this torch")
    obs, mask, future = batch()
    torch.manual_seed(0)
    model = Traceable()
    # only a platform dynamo does not support (torch says so) skips; any error of explain itself fails the test
    if not dynamo.is_dynamo_supported():
        pytest.skip("torch._dynamo is not supported on this platform / Python (torch._dynamo.is_dynamo_supported)")
    plain = dynamo.explain(model)(obs, mask, future)
    dynamo.reset()
    assert plain.graph_break_count == 0  # the whole plain forward is one graph
    pns_plugin.attach(model, adapter=example.TinyAdapter())
    eager = model(obs, mask, future)["loss"]
    explained = dynamo.explain(model)(obs, mask, future)
    dynamo.reset()
    assert explained.graph_break_count <= plain.graph_break_count + 2, explained.break_reasons
    captured = sum(len(g.graph.nodes) for g in explained.graphs)
    assert captured >= sum(len(g.graph.nodes) for g in plain.graphs) - 8  # the backbone is still compiled
    compiled = torch.compile(model, backend="eager")(obs, mask, future)["loss"]
    dynamo.reset()
    assert torch.allclose(compiled, eager)


# ------------------------------------------------------------------------------------------ errors, help
def test_contract_errors_are_pns_errors_with_their_builtin_bases():
    from pns_plugin.core.errors import ConfigError, InputError
    from pns_plugin.registry import RegistrationError

    for cls, builtin in ((AttachError, RuntimeError), (UnknownModelError, TypeError), (AdapterError, TypeError),
                         (UnreadableOutputError, RuntimeError), (RegistrationError, ValueError),
                         (ConfigError, ValueError), (InputError, ValueError)):
        assert issubclass(cls, PnSError) and issubclass(cls, builtin), cls
    with pytest.raises(PnSError):
        pns_plugin.attach(nn.Linear(2, 2))
    with pytest.raises(PnSError):
        pns_plugin.PnSConfig(aggregation="mean")


def test_help_of_hookspecs_shows_the_hooks_and_the_list_answer():
    text = pydoc.render_doc(pns_plugin.hookspecs, renderer=pydoc.plaintext)
    assert "pns_get_adapter(model" in text and "pns_adapter_info()" in text
    assert "or a list of them" in text and "firstresult" in text
