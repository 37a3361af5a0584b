"""``PnSAdapter``: the interface a backbone implements so that ``attach`` can add PnS to it."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor, nn

from pns_plugin.core.module import PnSInputs, PnSOutput

__all__ = ["PnSAdapter", "AdapterInfo", "ForwardContext"]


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


@dataclass
class ForwardContext:
    """State of one forward pass of an attached model, handed to the adapter's methods.

    Attributes:
        batch: whatever :meth:`PnSAdapter.read_batch` returned for this call.
        captures: outputs of the modules named by :meth:`PnSAdapter.capture_sites`, in call order.
        output: the :class:`PnSOutput` of this pass, once the fusion site has run.
    """

    batch: Any = None
    captures: dict[str, list[Any]] = field(default_factory=dict)
    output: PnSOutput | None = None


class PnSAdapter(ABC):
    """Tells the PnS core where a backbone keeps the three things PnS needs.

    ``attach`` wraps the model's ``forward`` (to call :meth:`read_batch` and :meth:`combine_loss`)
    and the ``forward`` of the module returned by :meth:`fusion_site` (to run PnS on that module's
    inputs and hand the fused encodings on). It patches the modules' ``forward`` attributes, not
    forward hooks, so backbones that call ``submodule.forward(...)`` directly are covered too.

    A new backbone needs five short methods:

    - :meth:`encoding_dim` and :meth:`num_future_steps`: ``D`` and ``T_f``;
    - :meth:`fusion_site`: the submodule whose input carries the successor encodings (usually the
      decoder);
    - :meth:`read_batch`: pick the geometry out of the model's forward arguments;
    - :meth:`build_inputs`: make :class:`PnSInputs` from the fusion site's arguments and the batch;
    - :meth:`inject`: put the fused encodings back into the fusion site's arguments.

    Optional: :meth:`capture_sites` (record other modules' outputs during the pass) and
    :meth:`combine_loss` (add ``λ·L_PnS`` to a loss the model returns; the default handles a
    ``dict`` with a ``"loss"`` entry and a ``(loss, ...)`` tuple whose first item is a scalar).
    """

    #: Short name shown by ``list_adapters`` and stored in checkpoints.
    name: str = "adapter"

    @abstractmethod
    def encoding_dim(self, model: nn.Module) -> int:
        """Width ``D`` of the successor/candidate encodings."""

    @abstractmethod
    def num_future_steps(self, model: nn.Module) -> int:
        """Number of predicted steps ``T_f``."""

    @abstractmethod
    def fusion_site(self, model: nn.Module) -> nn.Module:
        """The submodule whose forward receives the successor encodings (patched by ``attach``)."""

    def capture_sites(self, model: nn.Module) -> dict[str, nn.Module]:
        """Submodules whose outputs should be recorded in ``ForwardContext.captures``."""
        return {}

    @abstractmethod
    def read_batch(self, model: nn.Module, args: tuple, kwargs: dict) -> Any:
        """Called on entry to ``model.forward(*args, **kwargs)``; returns what ``build_inputs`` needs."""

    @abstractmethod
    def build_inputs(self, model: nn.Module, ctx: ForwardContext, args: tuple, kwargs: dict) -> PnSInputs:
        """Called on entry to the fusion site with that site's arguments."""

    @abstractmethod
    def inject(self, model: nn.Module, fused: Tensor, args: tuple, kwargs: dict) -> tuple[tuple, dict]:
        """Return the fusion site's arguments with the successor encodings replaced by ``fused``."""

    def combine_loss(self, model: nn.Module, output: Any, pns: PnSOutput) -> Any:
        """Add ``λ·L_PnS`` (``pns.weighted_loss``) to the loss inside the model's output.

        The default handles a dict with a scalar ``"loss"`` (it also adds ``"pns_loss"``, the
        unweighted ``L_PnS``) and a tuple whose first item is a scalar loss; other outputs are left
        unchanged (the loss is still available through :func:`pns_plugin.pns_output`).
        """
        if isinstance(output, dict) and isinstance(output.get("loss"), Tensor):
            return {**output, "loss": output["loss"] + pns.weighted_loss, "pns_loss": pns.loss}
        if isinstance(output, tuple) and output and isinstance(output[0], Tensor) and output[0].dim() == 0:
            return (output[0] + pns.weighted_loss, *output[1:])
        return output
