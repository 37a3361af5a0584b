"""``PnSAdapter``: the interface a backbone implements so that ``attach`` can add PnS to it (contract v2)."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, NamedTuple

from torch import Tensor, nn

from pns_plugin.core.config import PnSConfig
from pns_plugin.core.errors import PnSError
from pns_plugin.core.module import PnSInputs, PnSOutput

__all__ = ["PnSAdapter", "AdapterInfo", "ForwardContext", "Capture", "AdapterError", "UnreadableOutputError",
           "CONTRACT_VERSION"]

#: The adapter contract this module defines. Contract v1 (``read_batch`` / ``build_inputs`` / ``inject`` on raw
#: ``(args, kwargs)``, ``ctx.captures[...]``) was removed: :meth:`PnSAdapter.contract_version` refuses it by name.
CONTRACT_VERSION = 2
#: The methods of the removed contract v1; an adapter that defines one of them is refused with the port to v2.
V1_METHODS = ("read_batch", "build_inputs", "inject")


class AdapterError(PnSError, TypeError):
    """An adapter does not fulfil the contract (a missing method, a wrong return type, an unknown argument)."""


class UnreadableOutputError(PnSError, RuntimeError):
    """:meth:`PnSAdapter.combine_loss` cannot find the loss in a training forward's output."""


@dataclass
class AdapterInfo:
    """One line of :func:`pns_plugin.list_adapters`.

    Attributes:
        name: short adapter name (``"gatraj"``).
        description: one sentence for humans.
        factory: optional zero-argument callable returning the adapter (for ``attach(adapter=name)``).
    """

    name: str
    description: str = ""
    factory: Callable[[], PnSAdapter] | None = None


class Capture(NamedTuple):
    """A module whose outputs a forward pass records, optionally converted to a typed value.

    Attributes:
        module: the submodule.
        into: ``None`` (record the output as it is), a ``NamedTuple`` class (a plain tuple output is
            unpacked into it: ``into(*output)``) or any callable (``into(output)``).
    """

    module: nn.Module
    into: Callable[..., Any] | None = None

    def convert(self, output: Any) -> Any:
        if self.into is None:
            return output
        if isinstance(output, tuple) and not hasattr(output, "_fields") and hasattr(self.into, "_fields"):
            return self.into(*output)
        return self.into(output)


class ForwardContext:
    """State of one forward pass of an attached model, handed to the adapter's methods.

    Attributes:
        inputs: the attached model's ``forward`` arguments by name (the call bound to the signature
            with ``inspect.signature(...).bind``, defaults applied), e.g. ``ctx.inputs["batch"]``.
        site: the fusion site's ``forward`` arguments by name, bound the same way, while the site
            runs; :meth:`PnSAdapter.inject_fused` writes into it and the site is called with it.
        config: the attached :class:`~pns_plugin.PnSConfig`.
        output: the :class:`~pns_plugin.PnSOutput` of this pass, once the fusion site has run.
        site_calls: how many times the fusion site was entered in this pass.
    """

    def __init__(
        self,
        inputs: Mapping[str, Any] | None = None,
        *,
        site: dict[str, Any] | None = None,
        config: PnSConfig | None = None,
        successor_argument: str | None = None,
        captures: dict[str, list[Any]] | None = None,
    ) -> None:
        self.inputs: Mapping[str, Any] = {} if inputs is None else inputs
        self.site: dict[str, Any] | None = site
        self.config = config
        self.successor_argument = successor_argument
        self.output: PnSOutput | None = None
        self.site_calls = 0
        self._captures: dict[str, list[Any]] = {} if captures is None else captures

    # ---------------------------------------------------------------------------------------- captures
    def record(self, name: str, value: Any) -> None:
        """Append one output of capture ``name`` (called by ``attach``'s patched modules)."""
        self._captures.setdefault(name, []).append(value)

    def last(self, name: str) -> Any:
        """The most recent output of capture ``name`` in this pass (typed when its :class:`Capture` says so).

        Raises:
            AdapterError: the capture has not run yet in this pass (the message names the ones that did).
        """
        outputs = self._captures.get(name)
        if not outputs:
            raise AdapterError(
                f"capture {name!r} has not produced an output yet in this forward pass (captures so far: "
                f"{sorted(self._captures) or 'none'}); the fusion site ran before it, or the adapter's "
                "capture_sites() does not name it"
            )
        return outputs[-1]

    def outputs(self, name: str) -> list[Any]:
        """Every output of capture ``name`` in this pass, in call order (``[]`` when it has not run)."""
        return list(self._captures.get(name, ()))

    # ---------------------------------------------------------------------------------------- successor
    @property
    def successor(self) -> Any:
        """The fusion site's argument named by :attr:`PnSAdapter.successor_argument` (``h^i``)."""
        if self.site is None:
            raise AdapterError("ForwardContext.successor is only defined while the fusion site runs")
        if self.successor_argument is None:
            raise AdapterError(
                "the adapter has no successor_argument; set it to the name of the fusion site's argument that "
                "carries the successor encodings, or read ctx.site yourself"
            )
        return self.site[self.successor_argument]


def _overrides(adapter: PnSAdapter, method: str) -> bool:
    return getattr(type(adapter), method) is not getattr(PnSAdapter, method)


class PnSAdapter(ABC):
    """Tells the PnS core where a backbone keeps the three things PnS needs (contract v2).

    ``attach`` patches the ``forward`` attribute of the model, of the fusion site and of the capture
    sites (not forward hooks, so backbones that call ``submodule.forward(...)`` are covered too). Every
    call is bound to its signature, so the adapter sees named arguments:
    ``ctx.inputs`` (the model's forward) and ``ctx.site`` (the fusion site's forward).

    A typical adapter is two class attributes and four short methods:

    - :attr:`successor_argument`: the name of the fusion site's argument that carries ``h^i``
      (read as ``ctx.successor``; by default replaced by the fused encoding);
    - :attr:`captures` (optional): ``{name: submodule path}`` of modules whose outputs the pass
      records, read with ``ctx.last(name)``; ``(path, NamedTupleClass)`` types them;
    - :meth:`encoding_dim` and :meth:`num_future_steps`: ``D`` and ``T_f``;
    - :meth:`fusion_site`: the submodule whose input carries ``h^i`` (usually the decoder);
    - :meth:`pns_inputs`: a :class:`PnSInputs` from ``ctx``.

    Optional: :meth:`capture_sites` (instead of :attr:`captures`, e.g. for :class:`Capture` converters),
    :meth:`inject_fused` (write the fused encoding somewhere else, or into more arguments),
    :meth:`inject_step_context` (hand the paper form's per-step decoder input to a recurrent decoder),
    :meth:`combine_loss` (how ``λ·L_PnS`` enters the model's output) and :attr:`repeated_site`.

    Contract v1 (``read_batch``, ``build_inputs``, ``inject`` on raw ``(args, kwargs)`` and
    ``ctx.captures[...]``) is gone: an adapter written for it is refused by :meth:`contract_version`
    with the port to v2.
    """

    #: Short name shown by ``list_adapters`` and stored in checkpoints.
    name: str = "adapter"

    #: Name of the fusion site's ``forward`` argument that carries the successor encodings ``h^i``.
    successor_argument: ClassVar[str | None] = None

    #: ``{capture name: submodule path or (path, NamedTuple class / converter)}`` (see :class:`Capture`).
    captures: ClassVar[Mapping[str, str | tuple[str, Callable[..., Any]]]] = {}

    #: What a second entry of the fusion site in one forward does: ``"error"`` (raise; the default),
    #: ``"first"`` (PnS runs on the first entry; later entries run unchanged, for an autoregressive
    #: decoder whose later calls carry its own state) or ``"reuse"`` (PnS runs once; every later entry
    #: gets the same fused encoding injected).
    repeated_site: ClassVar[Literal["error", "first", "reuse"]] = "error"

    @abstractmethod
    def encoding_dim(self, model: nn.Module) -> int:
        """Width ``D`` of the successor/candidate encodings."""

    @abstractmethod
    def num_future_steps(self, model: nn.Module) -> int:
        """Number of predicted steps ``T_f``."""

    @abstractmethod
    def fusion_site(self, model: nn.Module) -> nn.Module:
        """The submodule whose forward receives the successor encodings (patched by ``attach``)."""

    def capture_sites(self, model: nn.Module) -> dict[str, nn.Module | Capture]:
        """Submodules whose outputs the pass records (default: from :attr:`captures`)."""
        sites: dict[str, nn.Module | Capture] = {}
        for name, spec in self.captures.items():
            path, into = (spec, None) if isinstance(spec, str) else spec
            sites[name] = Capture(model.get_submodule(path), into)
        return sites

    def pns_inputs(self, model: nn.Module, ctx: ForwardContext) -> PnSInputs:
        """The :class:`PnSInputs` of this pass, on entry to the fusion site.

        ``ctx.successor`` is ``h^i`` (``ctx.site[successor_argument]``), ``ctx.inputs`` the model's
        arguments, ``ctx.last(name)`` a captured output. Mind the frame rule of :class:`PnSInputs`:
        traces and ground-truth future in one frame.
        """
        raise AdapterError(f"{type(self).__name__} must implement pns_inputs(model, ctx) -> PnSInputs")

    def inject_fused(self, model: nn.Module, ctx: ForwardContext, fused: Tensor) -> None:
        """Hand the fused encoding ``[S, D]`` to the fusion site: ``ctx.site[successor_argument] = fused``."""
        if self.successor_argument is None:
            raise AdapterError(
                f"{type(self).__name__} has no successor_argument; set it, or override inject_fused(model, ctx, fused)"
            )
        ctx.site[self.successor_argument] = fused

    def inject_step_context(self, model: nn.Module, ctx: ForwardContext, step_context: Tensor) -> bool:
        """Hand the paper form's per-step decoder input ``u [S, T_f, D]`` (``u_t = MLP([h^i ; X^K_t])``) to
        the decoder, so that it joins the decoder's input at future step ``t``; return whether it did.

        The default returns ``False``: the decoder has no per-step input the adapter knows of, and
        ``attach`` uses the documented fallback, ``h^i ← h^i + mean_t u_t`` through :meth:`inject_fused`
        (``PnSOutput.decoder_path == "initial_state_fallback"``). An adapter whose fusion site takes a
        per-step input writes it into ``ctx.site`` (e.g. ``ctx.site["step_input"] = step_context``) and
        returns ``True``. Called before :meth:`inject_fused`, only for configurations with
        ``decoder_input="per_step"``.
        """
        return False

    def combine_loss(self, model: nn.Module, output: Any, pns: PnSOutput) -> Any:
        """Add ``λ·L_PnS`` (``pns.weighted_loss``) to the loss inside the model's output.

        The default reads:

        - a 0-dim tensor (the output *is* the loss);
        - a dict with a tensor ``"loss"`` (it also adds ``"pns_loss"``, the unweighted ``L_PnS``);
        - a tuple or list whose first item is a 0-dim tensor, or that holds exactly one 0-dim
          tensor (``(loss, pred)``, ``(pred, loss)``), and a ``NamedTuple``/dataclass with a ``loss``;
        - outputs without any loss (a prediction tensor, a tuple of them, a dict without ``"loss"``
          and without scalar entries, ``None``) are returned unchanged: add
          :func:`pns_plugin.pns_loss_of` to the loss you compute outside ``forward``.

        Anything else (an unknown object, a non-tensor ``"loss"``, a dict of scalars without
        ``"loss"``, several scalars in a tuple) raises :class:`UnreadableOutputError` in training
        mode, naming this method; in eval mode the output is returned unchanged.
        """
        combined, problem = add_weighted_loss(output, pns)
        if problem is not None and model.training:
            raise UnreadableOutputError(
                f"{type(self).__name__}.combine_loss cannot add λ·L_PnS to the output of "
                f"{type(model).__name__}.forward: {problem}. Override {type(self).__name__}.combine_loss(model, "
                "output, pns) to add pns.weighted_loss to your loss, or attach with add_loss_to_output=False and "
                "add pns_plugin.pns_loss_of(model) to the loss yourself."
            )
        return combined

    def contract_version(self) -> int:
        """``2``, the one contract :func:`~pns_plugin.attach` drives (:meth:`pns_inputs` implemented).

        Raises:
            AdapterError: :meth:`pns_inputs` is not implemented; for an adapter of the removed contract v1
                (``read_batch`` / ``build_inputs`` / ``inject``), the message says how to port it.
        """
        if _overrides(self, "pns_inputs"):
            return 2
        v1 = [m for m in V1_METHODS if callable(getattr(type(self), m, None))]
        if v1:
            raise AdapterError(
                f"{type(self).__name__} implements the removed adapter contract v1 ({', '.join(v1)} on raw (args, "
                "kwargs)); port it to contract v2: name successor_argument (and captures), move build_inputs to "
                "pns_inputs(model, ctx) reading ctx.inputs / ctx.successor / ctx.last(name), and drop inject "
                "(the fused encoding replaces ctx.successor; override inject_fused to write it elsewhere) — "
                "docs/adapters.md, 'Writing an adapter'"
            )
        raise AdapterError(
            f"{type(self).__name__} does not implement pns_inputs(model, ctx) (contract v2); see 'Writing an "
            "adapter' in the pns_plugin docs (docs/adapters.md)"
        )


def _is_scalar(value: Any) -> bool:
    return isinstance(value, Tensor) and value.dim() == 0


def add_weighted_loss(output: Any, pns: PnSOutput) -> tuple[Any, str | None]:
    """``(output with λ·L_PnS added, None)``, or ``(output unchanged, why it cannot be read)``.

    See :meth:`PnSAdapter.combine_loss` for the outputs that are read; an output without any loss
    comes back unchanged with ``None``.
    """
    extra = pns.weighted_loss
    if output is None:
        return output, None
    if isinstance(output, Tensor):
        return (output + extra, None) if output.dim() == 0 else (output, None)
    if isinstance(output, Mapping):
        if "loss" in output:
            if not isinstance(output["loss"], Tensor):
                return output, f"its 'loss' entry is a {type(output['loss']).__name__}, not a tensor"
            return {**output, "loss": output["loss"] + extra, "pns_loss": pns.loss}, None
        scalars = [k for k, v in output.items() if _is_scalar(v)]
        if scalars:
            return output, f"the dict has no 'loss' entry but scalar entries {scalars}"
        return output, None
    fields = getattr(output, "_fields", None)
    if isinstance(output, tuple) and fields is not None and "loss" in fields:  # NamedTuple with a loss field
        if not isinstance(output.loss, Tensor):
            return output, f"its loss field is a {type(output.loss).__name__}, not a tensor"
        return output._replace(loss=output.loss + extra), None
    if isinstance(output, (tuple, list)):
        scalars = [i for i, v in enumerate(output) if _is_scalar(v)]
        if not scalars:
            return output, None
        if scalars[0] != 0 and len(scalars) > 1:
            return output, f"items {scalars} of the {type(output).__name__} are all scalars (which is the loss?)"
        items = list(output)
        items[scalars[0]] = items[scalars[0]] + extra
        if fields is not None:
            return type(output)(*items), None
        return type(output)(items), None
    if dataclasses.is_dataclass(output) and not isinstance(output, type):
        names = {f.name for f in dataclasses.fields(output)}
        if "loss" in names:
            if output.loss is None:
                return output, None
            if isinstance(output.loss, Tensor):
                return dataclasses.replace(output, loss=output.loss + extra), None
            return output, f"its loss field is a {type(output.loss).__name__}, not a tensor"
        scalars = [f.name for f in dataclasses.fields(output) if _is_scalar(getattr(output, f.name))]
        if scalars:
            return output, f"the {type(output).__name__} has no loss field but scalar fields {scalars}"
        return output, None
    return output, f"an output of type {type(output).__module__}.{type(output).__qualname__} is not read by default"
