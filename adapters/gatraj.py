"""PnS adapter for :class:`pns_backbones.gatraj.GATraj` (entry point ``gatraj`` of group ``pns_plugin``).

Where GATraj keeps what PnS needs:

- successors: every agent of every scene; the successor encoding ``h^i`` is the refined LSTM state
  ``h`` after the interaction module, i.e. the decoder's argument ``h`` (``model.decoder`` is the
  fusion site; the fused encoding replaces ``h``, the cell state ``c`` is kept, and ``x_encoded``
  gets the predecessor context only in the extended form, ``PnSConfig.extra_injection``);
- candidates: the same tensor (the pool is all agents of the batch); the candidates of ``i`` are its
  neighbours in the interaction graph of this forward pass (the L∞ box at the last observed step,
  within the scene, ``i`` itself excluded), captured from ``model.graph`` rather than recomputed and
  read with PyG's ``source_to_target`` flow (``edge_index[0]`` = candidate ``j``, ``[1]`` = successor ``i``);
- successor tokens for Eq. 1: the temporal encoder's per-step outputs ``[N, obs_len − 1, D]``,
  captured from ``model.encoder`` (its plain tuple typed as :class:`GATrajEncoding` by the capture);
- geometry: observed absolute positions ``[N, obs_len, 2]`` for successors and candidates and the
  absolute ground-truth future ``[N, pred_len, 2]``, all in the frame of the input batch (the paper
  form's own encoder re-expresses them in each successor's frame);
- per-step decoder input (the paper form): ``decoder(..., step_input=u)``, added to the LSTM's input
  beside the mode embedding at every step.

The plugin module imports nothing heavy at load time: the backbone is recognised by class name and
module, not by ``isinstance``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from torch import Tensor, nn

from pns_plugin import AdapterInfo, CandidateEdges, ForwardContext, PnSAdapter, PnSInputs, hookimpl

__all__ = ["GATrajAdapter", "GATrajEncoding", "pns_get_adapter", "pns_adapter_info", "is_gatraj"]


def is_gatraj(model: Any) -> bool:
    """Whether ``model`` is a :class:`pns_backbones.gatraj.GATraj` (checked without importing it)."""
    cls = type(model)
    return cls.__name__ == "GATraj" and cls.__module__.startswith("pns_backbones.gatraj")


class GATrajEncoding(NamedTuple):
    """The temporal encoder's output (a plain tuple in the backbone), typed for ``ctx.last("encoder")``."""

    tokens: Tensor  # [N, obs_len - 1, D] per-step outputs
    h: Tensor  # [N, D]
    c: Tensor  # [N, D]
    x_encoded: Tensor  # [N, D]


class GATrajAdapter(PnSAdapter):
    """Connects PnS to GATraj: fusion at ``model.decoder(h, c, x_encoded)``, graph and tokens captured.

    The loss needs no override: GATraj returns a dict with ``loss``, and the default
    :meth:`~pns_plugin.PnSAdapter.combine_loss` adds ``λ·L_PnS`` to it and stores the unweighted
    ``L_PnS`` as ``pns_loss``.
    """

    name = "gatraj"
    successor_argument = "h"
    captures = {"graph": "graph", "encoder": ("encoder", GATrajEncoding)}

    def encoding_dim(self, model: nn.Module) -> int:
        return int(model.hidden_dim)

    def num_future_steps(self, model: nn.Module) -> int:
        return int(model.pred_len)

    def fusion_site(self, model: nn.Module) -> nn.Module:
        return model.decoder

    def pns_inputs(self, model: nn.Module, ctx: ForwardContext) -> PnSInputs:
        batch = ctx.inputs["batch"]
        h = ctx.successor  # [N, D]
        obs = batch.obs  # absolute positions [N, obs_len, 2]: the frame of the traces and of the future
        return PnSInputs(
            successor=h,
            candidates=h,
            edges=CandidateEdges.from_edge_index(ctx.last("graph"), h.shape[0]),  # PyG source_to_target
            successor_trace=obs,
            candidate_trace=obs,
            successor_tokens=ctx.last("encoder").tokens,
            successor_future=batch.future if batch.pred_len > 0 else None,
        )

    def inject_step_context(self, model: nn.Module, ctx: ForwardContext, step_context: Tensor) -> bool:
        """The paper form's ``u_t = MLP([h^i ; X^K_t])`` joins the decoder LSTM's input at step ``t``,
        beside the mode embedding (``decoder(..., step_input=u)``)."""
        ctx.site["step_input"] = step_context
        return True

    def inject_fused(self, model: nn.Module, ctx: ForwardContext, fused: Tensor) -> None:
        """Replace ``h`` by the fused encoding; with ``extra_injection`` (extended form) also add the
        predecessor context ``fused − h`` to ``x_encoded``.

        GATraj's 20 mode embeddings are projected from ``x_encoded`` (the decoder's LSTM only starts
        from ``h``); as in LAformer, where the PnS context enters the embedding that the mode
        projection reads, the extension lets the predecessors steer the modes themselves. The paper's
        form (``extra_injection=False``) changes ``h`` only.
        """
        if ctx.config is not None and ctx.config.extra_injection:
            ctx.site["x_encoded"] = ctx.site["x_encoded"] + (fused - ctx.site["h"])
        ctx.site["h"] = fused


@hookimpl
def pns_get_adapter(model: Any) -> GATrajAdapter | None:
    return GATrajAdapter() if is_gatraj(model) else None


@hookimpl
def pns_adapter_info() -> AdapterInfo:
    return AdapterInfo(
        "gatraj",
        "GATraj (PyG scene graph, Laplace MDN): every agent a successor, its 10 m box neighbours the candidates",
        factory=GATrajAdapter,
    )
