"""``attach`` / ``detach``: add PnS to a model in place (PEFT-style) and take it off again."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from torch import nn

from pns_plugin.adapter import ForwardContext, PnSAdapter
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.module import PnSModule, PnSOutput
from pns_plugin.registry import find_adapter

__all__ = ["attach", "detach", "is_attached", "pns_output", "pns_loss_of", "pns_state_dict", "AttachError"]

#: Name of the PnS submodule on an attached model (``state_dict`` keys start with ``pns.``).
PREFIX = "pns"
_STATE = "_pns_attach_state"


class AttachError(RuntimeError):
    """Wrong use of ``attach``/``detach`` (double attach, detach of a plain model, name clash)."""


class _PatchedForward:
    """Replacement ``forward`` stored on a module instance; the class's forward is the original.

    A small object rather than a closure, so the model can still be deep-copied and pickled.
    """

    def __init__(self, module: nn.Module, owner: nn.Module, kind: str, site: str = "") -> None:
        self.module, self.owner, self.kind, self.site = module, owner, kind, site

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
            state.context.captures.setdefault(self.site, []).append(out)
        return out


@dataclass
class _AttachState:
    adapter: PnSAdapter
    patched: list[nn.Module] = field(default_factory=list)
    context: ForwardContext | None = None
    last: PnSOutput | None = None

    def run_model(self, patch: _PatchedForward, args: tuple, kwargs: dict) -> Any:
        model = patch.module
        outer = self.context
        self.context = ForwardContext(batch=self.adapter.read_batch(model, args, kwargs))
        try:
            output = patch.original(*args, **kwargs)
            result = self.context.output
        finally:
            self.context = outer
        if result is not None:
            self.last = result
            config = model.get_submodule(PREFIX).config
            if config.add_loss_to_output and result.weighted_loss is not None:
                output = self.adapter.combine_loss(model, output, result)
        return output

    def run_site(self, patch: _PatchedForward, args: tuple, kwargs: dict) -> Any:
        model = patch.owner
        if self.context is None:
            raise AttachError(
                f"the PnS fusion site {type(patch.module).__name__} was called outside the forward of the "
                "attached model; PnS needs the model's batch. Call the model itself, or detach PnS first."
            )
        pns: PnSModule = model.get_submodule(PREFIX)
        inputs = self.adapter.build_inputs(model, self.context, args, kwargs)
        result = pns(inputs)
        self.context.output = result
        args, kwargs = self.adapter.inject(model, result.fused, args, kwargs)
        return patch.original(*args, **kwargs)


def _patch(module: nn.Module, owner: nn.Module, kind: str, site: str = "") -> None:
    if "forward" in module.__dict__:
        raise AttachError(
            f"{type(module).__name__}.forward is already overridden on the instance (another wrapper?); "
            "pns_plugin.attach patches instance forwards and will not stack on an unknown one"
        )
    module.forward = _PatchedForward(module, owner, kind, site)


def is_attached(model: nn.Module) -> bool:
    """Whether PnS is attached to ``model``."""
    return hasattr(model, _STATE)


def attach(
    model: nn.Module,
    config: PnSConfig | None = None,
    *,
    adapter: str | PnSAdapter | None = None,
    **overrides: Any,
) -> nn.Module:
    """Add PnS predecessor tracing to ``model`` in place and return the same object.

    The :class:`PnSModule` becomes the submodule ``model.pns`` (so ``parameters()``, ``state_dict()``
    under the ``pns.`` prefix, ``.to()``, optimizers and DDP see it), the adapter's fusion site gets
    the fused encodings, and — when the model returns a loss — ``λ·L_PnS`` is added to it.

    Args:
        model: the backbone (an ``nn.Module`` with an MDN decoder that some adapter claims).
        config: a :class:`PnSConfig`; keyword ``overrides`` (e.g. ``top_k=3``, ``loss_weight=0.1``)
            are applied on top of it.
        adapter: an adapter instance or registered adapter name; by default the plugin manager asks
            every registered plugin (entry-point group ``pns_plugin``) to claim the model.

    Raises:
        UnknownModelError: no adapter claims the model (the message lists the registered ones).
        AttachError: PnS is already attached, or the model already has an attribute ``pns``.
    """
    if is_attached(model):
        raise AttachError(
            f"PnS is already attached to this {type(model).__name__}; call pns_plugin.detach(model) first"
        )
    if hasattr(model, PREFIX):
        raise AttachError(f"{type(model).__name__} already has an attribute {PREFIX!r}; cannot add the PnS module")
    config = config or PnSConfig()
    if overrides:
        config = PnSConfig.from_dict({**config.to_dict(), **overrides})
    if adapter is None or isinstance(adapter, str):
        adapter = find_adapter(model, adapter)
    site = adapter.fusion_site(model)
    if site is model:
        raise AttachError("the adapter's fusion_site must be a submodule of the model, not the model itself")
    param = next(model.parameters(), None)
    pns = PnSModule(adapter.encoding_dim(model), adapter.num_future_steps(model), config)
    if param is not None:
        pns.to(device=param.device, dtype=param.dtype)
    pns.train(model.training)
    model.add_module(PREFIX, pns)
    state = _AttachState(adapter)
    object.__setattr__(model, _STATE, state)
    try:
        for name, module in adapter.capture_sites(model).items():
            _patch(module, model, "capture", name)
            state.patched.append(module)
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
    """The :class:`PnSOutput` of the last forward pass of an attached model (``None`` before any)."""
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
