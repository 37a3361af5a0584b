"""``attach`` / ``detach``: add PnS to a model in place (PEFT-style) and take it off again."""

from __future__ import annotations

import inspect
import os
from typing import Any

import torch
from torch import nn

from pns_plugin.adapter import AdapterError, Capture, ForwardContext, PnSAdapter, UnreadableOutputError
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.errors import PnSError
from pns_plugin.core.module import PnSInputs, PnSModule, PnSOutput
from pns_plugin.registry import find_adapter

__all__ = [
    "attach", "detach", "is_attached", "pns_output", "pns_loss_of", "pns_state_dict", "AttachError",
    "AdapterError", "UnreadableOutputError", "TRACE_CORE_ENV", "CallSignature", "forward_signature",
    "bind_arguments", "unbind_arguments",
]

#: Name of the PnS submodule on an attached model (``state_dict`` keys start with ``pns.``).
PREFIX = "pns"
_STATE = "_pns_attach_state"

#: ``PNS_TRACE_CORE=1`` (read at attach): let ``torch.compile`` trace into the PnS step instead of
#: running it as one eager call (the core's segment ops read sizes back to the host, so tracing
#: them costs about 30 graph breaks today).
TRACE_CORE_ENV = "PNS_TRACE_CORE"

_POSITIONAL_ONLY = int(inspect.Parameter.POSITIONAL_ONLY)
_POSITIONAL_OR_KEYWORD = int(inspect.Parameter.POSITIONAL_OR_KEYWORD)
_VAR_POSITIONAL = int(inspect.Parameter.VAR_POSITIONAL)
_KEYWORD_ONLY = int(inspect.Parameter.KEYWORD_ONLY)
_VAR_KEYWORD = int(inspect.Parameter.VAR_KEYWORD)


class AttachError(PnSError, RuntimeError):
    """Wrong use of ``attach``/``detach`` (double attach, detach of a plain model, name clash, a fusion
    site called outside the model's forward or twice in one forward)."""


class CallSignature:
    """The parameters of a module's ``forward`` (``inspect.signature`` without ``self``), as a plain tuple.

    :func:`bind_arguments` binds a call to it as ``Signature.bind`` + ``apply_defaults`` would, in plain
    Python that ``torch.compile`` traces without a graph break (the standard library's ``bind`` reads
    a ``mappingproxy`` that dynamo cannot always follow). A call that does not fit is handed to
    ``inspect.signature(...).bind`` for its exact ``TypeError``.

    Attributes:
        signature: the ``inspect.Signature``.
        params: ``((name, kind, has_default, default), ...)`` with ``kind`` as ``int(Parameter.kind)``.
    """

    def __init__(self, signature: inspect.Signature) -> None:
        self.signature = signature
        self.params = tuple(
            (p.name, int(p.kind), p.default is not inspect.Parameter.empty, p.default)
            for p in signature.parameters.values()
        )
        self.var_positional = any(kind == _VAR_POSITIONAL for _, kind, _, _ in self.params)
        self.names = tuple(name for name, _, _, _ in self.params)
        self.var_keyword = any(kind == _VAR_KEYWORD for _, kind, _, _ in self.params)

    def __str__(self) -> str:
        return str(self.signature)


def forward_signature(module: nn.Module) -> CallSignature:
    """The signature of ``type(module).forward`` bound to ``module`` (without ``self``)."""
    return CallSignature(inspect.signature(type(module).forward.__get__(module, type(module))))


def _misfit(sig: CallSignature, args: tuple, kwargs: dict) -> dict[str, Any]:
    bound = sig.signature.bind(*args, **kwargs)  # raises the TypeError the call itself would
    bound.apply_defaults()
    return dict(bound.arguments)


def bind_arguments(sig: CallSignature, args: tuple, kwargs: dict) -> dict[str, Any]:
    """``{name: value}`` of a call (``Signature.bind`` with the defaults applied); a call that does not
    fit the signature raises the ``TypeError`` the call itself would."""
    out: dict[str, Any] = {}
    rest = dict(kwargs)
    i, n = 0, len(args)
    for name, kind, has_default, default in sig.params:
        if kind == _POSITIONAL_ONLY or kind == _POSITIONAL_OR_KEYWORD:
            if i < n:
                if kind == _POSITIONAL_OR_KEYWORD and name in rest:
                    return _misfit(sig, args, kwargs)
                out[name] = args[i]
                i += 1
            elif kind == _POSITIONAL_OR_KEYWORD and name in rest:
                out[name] = rest.pop(name)
            elif has_default:
                out[name] = default
            else:
                return _misfit(sig, args, kwargs)
        elif kind == _VAR_POSITIONAL:
            out[name] = tuple(args[i:])
            i = n
        elif kind == _KEYWORD_ONLY:
            if name in rest:
                out[name] = rest.pop(name)
            elif has_default:
                out[name] = default
            else:
                return _misfit(sig, args, kwargs)
        else:  # **kwargs
            out[name] = rest
            rest = {}
    if i < n or rest:
        return _misfit(sig, args, kwargs)
    return out


def unbind_arguments(sig: CallSignature, arguments: dict[str, Any]) -> tuple[tuple, dict]:
    """The ``(args, kwargs)`` that call ``forward`` with ``arguments`` (keywords wherever allowed)."""
    args: list[Any] = []
    kwargs: dict[str, Any] = {}
    for name, kind, _, _ in sig.params:
        if name not in arguments:
            continue
        value = arguments[name]
        if kind == _VAR_POSITIONAL:
            args.extend(value)
        elif kind == _VAR_KEYWORD:
            kwargs.update(value)
        elif kind == _POSITIONAL_ONLY or (kind == _POSITIONAL_OR_KEYWORD and sig.var_positional):
            args.append(value)
        else:
            kwargs[name] = value
    return tuple(args), kwargs


def _pns_step(adapter: PnSAdapter, model: nn.Module, pns: PnSModule, ctx: ForwardContext) -> PnSOutput:
    """The adapter's inputs and the PnS module: the part of an attached forward that reads sizes on the host."""
    inputs = adapter.pns_inputs(model, ctx)
    if not isinstance(inputs, PnSInputs):
        raise AdapterError(f"{type(adapter).__name__}.pns_inputs returned {type(inputs).__name__}, expected PnSInputs")
    return pns(inputs)


def _combine(adapter: PnSAdapter, model: nn.Module, output: Any, result: PnSOutput) -> Any:
    return adapter.combine_loss(model, output, result)


#: Under ``torch.compile`` the PnS step runs as one eager call (one graph break, the rest of the model
#: compiled), and so does ``combine_loss`` (after a graph break elsewhere in the forward its one addition
#: would be a graph of its own). They are called through these wrappers always, not only while dynamo
#: traces: after an earlier break the wrapper's frame runs eagerly, and a plain call from there would be
#: compiled as a new frame (with all of the core's host reads). The wrappers cost about 1 µs each.
_pns_step_eager = torch.compiler.disable(_pns_step)
_combine_eager = torch.compiler.disable(_combine)


class _PatchedForward:
    """Replacement ``forward`` stored on a module instance; the class's forward is the original.

    A small object rather than a closure, so the model can still be deep-copied and pickled.
    """

    def __init__(self, module: nn.Module, owner: nn.Module, kind: str, site: str = "",
                 capture: Capture | None = None) -> None:
        self.module, self.owner, self.kind, self.site, self.capture = module, owner, kind, site, capture
        self._sig: CallSignature | None = forward_signature(module)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_sig": None}  # recomputed on first use (signatures may not copy)

    @property
    def signature(self) -> CallSignature:
        if self._sig is None:
            self._sig = forward_signature(self.module)
        return self._sig

    def original(self, *args: Any, **kwargs: Any) -> Any:
        return type(self.module).forward(self.module, *args, **kwargs)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        state: _AttachState = getattr(self.owner, _STATE)
        if self.kind == "model":
            return state.run_model(self, args, kwargs)
        if self.kind == "site":
            return state.run_site(self, args, kwargs)
        out = self.original(*args, **kwargs)
        if state.context is not None:
            state.context.record(self.site, out if self.capture is None else self.capture.convert(out))
        return out


class _AttachState:
    """What ``attach`` keeps on the model: the adapter and the patched modules. The context of the running
    pass and the last :class:`PnSOutput` (graph tensors) are dropped on copy and pickle."""

    def __init__(self, adapter: PnSAdapter, trace_core: bool) -> None:
        self.adapter, self.trace_core = adapter, trace_core
        self.patched: list[nn.Module] = []
        self.context: ForwardContext | None = None
        self.last: PnSOutput | None = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "context": None, "last": None}

    def run_model(self, patch: _PatchedForward, args: tuple, kwargs: dict) -> Any:
        model = patch.module
        pns: PnSModule = model.get_submodule(PREFIX)
        outer = self.context
        ctx = ForwardContext(bind_arguments(patch.signature, args, kwargs), config=pns.config,
                             successor_argument=self.adapter.successor_argument)
        self.context = ctx
        try:
            output = patch.original(*args, **kwargs)
        finally:
            self.context = outer
        result = ctx.output
        if result is not None:
            self.last = result
            if pns.config.add_loss_to_output and result.weighted_loss is not None:
                output = (_combine if self.trace_core else _combine_eager)(self.adapter, model, output, result)
        return output

    def run_site(self, patch: _PatchedForward, args: tuple, kwargs: dict) -> Any:
        model = patch.owner
        ctx = self.context
        if ctx is None:
            raise AttachError(
                f"the PnS fusion site {type(patch.module).__name__} was called outside the forward of the "
                "attached model; PnS needs the model's batch. Call the model itself, or detach PnS first."
            )
        ctx.site_calls += 1
        adapter = self.adapter
        fused = None
        if ctx.site_calls > 1:
            mode = adapter.repeated_site
            if mode == "first":
                return patch.original(*args, **kwargs)
            if mode != "reuse":
                raise AttachError(
                    f"the PnS fusion site {type(patch.module).__name__} was entered {ctx.site_calls} times in one "
                    f"forward of {type(model).__name__} (a decoder cell called once per step?); PnS runs once per "
                    "forward. Make fusion_site() a module that is called once, or set "
                    f"{type(adapter).__name__}.repeated_site = 'first' (PnS on the first call, later calls "
                    "unchanged) or 'reuse' (the first call's fused encoding injected into every call)."
                )
            fused = ctx.output.fused
        ctx.site = bind_arguments(patch.signature, args, kwargs)
        if fused is None:
            pns: PnSModule = model.get_submodule(PREFIX)
            step = _pns_step if self.trace_core else _pns_step_eager
            ctx.output = step(adapter, model, pns, ctx)
            fused = ctx.output.fused
            if ctx.output.step_context is not None and not adapter.inject_step_context(
                    model, ctx, ctx.output.step_context):
                # the decoder has no per-step input: the documented fallback, the steps' mean into h^i
                fused = fused + ctx.output.step_context.mean(dim=1)
                ctx.output.fused, ctx.output.decoder_path = fused, "initial_state_fallback"
        elif ctx.output.decoder_path == "per_step":  # repeated_site="reuse": the same per-step input again
            adapter.inject_step_context(model, ctx, ctx.output.step_context)
        adapter.inject_fused(model, ctx, fused)
        args, kwargs = unbind_arguments(patch.signature, ctx.site)
        ctx.site = None
        return patch.original(*args, **kwargs)


def _patch(module: nn.Module, owner: nn.Module, kind: str, site: str = "", capture: Capture | None = None) -> None:
    if "forward" in module.__dict__:
        raise AttachError(
            f"{type(module).__name__}.forward is already overridden on the instance (another wrapper?); "
            "pns_plugin.attach patches instance forwards and will not stack on an unknown one"
        )
    module.forward = _PatchedForward(module, owner, kind, site, capture)


def _check_v2(adapter: PnSAdapter, site: nn.Module) -> None:
    """The v2 adapter's successor argument is a parameter of the fusion site's forward."""
    if adapter.repeated_site not in ("error", "first", "reuse"):
        raise AdapterError(
            f"{type(adapter).__name__}.repeated_site must be 'error', 'first' or 'reuse', got {adapter.repeated_site!r}"
        )
    name = adapter.successor_argument
    overrides_inject = type(adapter).inject_fused is not PnSAdapter.inject_fused
    if name is None:
        if not overrides_inject:
            raise AdapterError(
                f"{type(adapter).__name__}.successor_argument is not set: name the argument of "
                f"{type(site).__name__}.forward that carries the successor encodings (or override inject_fused)"
            )
        return
    sig = forward_signature(site)
    if name not in sig.names and not sig.var_keyword:
        raise AdapterError(
            f"{type(adapter).__name__}.successor_argument = {name!r} is not an argument of "
            f"{type(site).__name__}.forward{sig}"
        )


def is_attached(model: nn.Module) -> bool:
    """Whether PnS is attached to ``model``."""
    return hasattr(model, _STATE)


def attach(
    model: nn.Module,
    config: PnSConfig | None = None,
    *,
    adapter: str | PnSAdapter | None = None,
    form: str | None = None,
    **overrides: Any,
) -> nn.Module:
    """Add PnS predecessor tracing to ``model`` in place and return the same object.

    The :class:`PnSModule` becomes the submodule ``model.pns`` (so ``parameters()``, ``state_dict()``
    under the ``pns.`` prefix, ``.to()``, optimizers and DDP see it), the adapter's fusion site gets
    the fused encodings, and — when the model returns a loss — ``λ·L_PnS`` is added to it (see
    :meth:`PnSAdapter.combine_loss`).

    Under ``torch.compile`` the PnS step (the adapter's :meth:`~PnSAdapter.pns_inputs` and the PnS
    module) and ``combine_loss`` run as eager calls, so the attached model has at most two graph
    breaks more than the plain one (the fusion site's remainder and the rest of the model's forward
    resume as separate graphs); set ``PNS_TRACE_CORE=1`` before attaching to let the compiler trace
    into the core instead (about 30 breaks today: its segment ops read sizes back to the host).

    Args:
        model: the backbone (an ``nn.Module`` with an MDN decoder that some adapter claims).
        config: a :class:`PnSConfig`; keyword ``overrides`` (e.g. ``top_k=3``, ``loss_weight=0.1``)
            are applied on top of it.
        adapter: an adapter instance or registered adapter name; by default the plugin manager asks
            every registered plugin (entry-point group ``pns_plugin``) to claim the model.
        form: ``"paper"`` (:meth:`PnSConfig.paper`, the paper read literally: its own encoder and
            ``X^K_t`` into the decoder at step ``t``), ``"paper_flat"`` (the earlier reading) or
            ``"extended"`` (the default); instead of ``config``.

    Raises:
        UnknownModelError: no adapter claims the model (the message lists the registered ones).
        AttachError: PnS is already attached, or the model already has an attribute ``pns``.
        AdapterError: the adapter does not fulfil the contract.
    """
    if is_attached(model):
        raise AttachError(
            f"PnS is already attached to this {type(model).__name__}; call pns_plugin.detach(model) first"
        )
    if hasattr(model, PREFIX):
        raise AttachError(f"{type(model).__name__} already has an attribute {PREFIX!r}; cannot add the PnS module")
    if form is not None:
        if config is not None:
            raise AttachError("attach: give either config or form, not both")
        config = PnSConfig.from_form(form, **overrides)
    else:
        config = config or PnSConfig()
        if overrides:
            config = PnSConfig.from_dict({**config.to_dict(), **overrides})
    if adapter is None or isinstance(adapter, str):
        adapter = find_adapter(model, adapter)
    adapter.contract_version()  # 2, or an AdapterError (a v1 adapter is told how to port it)
    site = adapter.fusion_site(model)
    if site is model:
        raise AttachError("the adapter's fusion_site must be a submodule of the model, not the model itself")
    _check_v2(adapter, site)
    param = next(model.parameters(), None)
    pns = PnSModule(adapter.encoding_dim(model), adapter.num_future_steps(model), config)
    if param is not None:
        pns.to(device=param.device, dtype=param.dtype)
    pns.train(model.training)
    model.add_module(PREFIX, pns)
    trace_core = os.environ.get(TRACE_CORE_ENV, "") not in ("", "0")
    state = _AttachState(adapter, trace_core)
    object.__setattr__(model, _STATE, state)
    try:
        for name, spec in adapter.capture_sites(model).items():
            capture = spec if isinstance(spec, Capture) else Capture(spec)
            _patch(capture.module, model, "capture", name, capture if capture.into is not None else None)
            state.patched.append(capture.module)
        _patch(site, model, "site")
        state.patched.append(site)
        _patch(model, model, "model")
        state.patched.append(model)
    except Exception:
        detach(model)
        raise
    return model


def detach(model: nn.Module) -> nn.Module:
    """Remove PnS from ``model`` in place; the model then computes exactly what it did before attach."""
    state: _AttachState | None = getattr(model, _STATE, None)
    if state is None:
        raise AttachError(f"PnS is not attached to this {type(model).__name__}")
    for module in state.patched:
        if isinstance(module.__dict__.get("forward"), _PatchedForward):
            del module.__dict__["forward"]
    if PREFIX in model._modules:
        del model._modules[PREFIX]
    object.__delattr__(model, _STATE)
    return model


def pns_output(model: nn.Module) -> PnSOutput | None:
    """The :class:`PnSOutput` of the last forward pass of an attached model (``None`` before any).

    It lives on the model only until the next forward, and is not carried by ``copy.deepcopy``,
    ``pickle`` or ``torch.save`` (its tensors belong to an autograd graph).
    """
    state: _AttachState | None = getattr(model, _STATE, None)
    if state is None:
        raise AttachError(f"PnS is not attached to this {type(model).__name__}")
    return state.last


def pns_loss_of(model: nn.Module):
    """``λ·L_PnS`` of the last forward pass (``None`` when no ground truth was given)."""
    out = pns_output(model)
    return None if out is None else out.weighted_loss


def pns_state_dict(model: nn.Module) -> dict:
    """Only the PnS parameters and buffers, keyed as in ``model.state_dict()`` (``pns.*``)."""
    if not is_attached(model):
        raise AttachError(f"PnS is not attached to this {type(model).__name__}")
    return {f"{PREFIX}.{k}": v for k, v in model.get_submodule(PREFIX).state_dict().items()}
