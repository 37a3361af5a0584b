"""PnS adapter for :class:`pns_backbones.gatraj.GATraj` (entry point ``gatraj`` of group ``pns_plugin``).

Where GATraj keeps what PnS needs:

- successors: every agent of every scene; the successor encoding ``h^i`` is the refined LSTM state
  ``h`` after the interaction module, i.e. the decoder's first argument (``model.decoder`` is the
  fusion site; the fused encoding replaces ``h``, the cell state ``c`` and ``x_encoded`` are kept);
- candidates: the same tensor (the pool is all agents of the batch); the candidates of ``i`` are its
  neighbours in the interaction graph of this forward pass (the L∞ box at the last observed step,
  within the scene, ``i`` itself excluded), captured from ``model.graph`` rather than recomputed;
- successor tokens for Eq. 1: the temporal encoder's per-step outputs ``[N, obs_len − 1, D]``,
  captured from ``model.encoder``;
- geometry: observed absolute positions ``[N, obs_len, 2]`` for successors and candidates and the
  absolute ground-truth future ``[N, pred_len, 2]``, all in the frame of the input batch.

The plugin module imports nothing heavy at load time: the backbone is recognised by class name and
module, not by ``isinstance``.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from pns_plugin import AdapterInfo, CandidateEdges, ForwardContext, PnSAdapter, PnSInputs, hookimpl

__all__ = ["GATrajAdapter", "pns_get_adapter", "pns_adapter_info", "is_gatraj"]


def is_gatraj(model: Any) -> bool:
    """Whether ``model`` is a :class:`pns_backbones.gatraj.GATraj` (checked without importing it)."""
    cls = type(model)
    return cls.__name__ == "GATraj" and cls.__module__.startswith("pns_backbones.gatraj")


def _successor_arg(args: tuple, kwargs: dict) -> Tensor:
    if args:
        return args[0]
    if "h" in kwargs:
        return kwargs["h"]
    raise TypeError("GATraj decoder called without its successor encoding h (first argument)")


class GATrajAdapter(PnSAdapter):
    """Connects PnS to GATraj: fusion at ``model.decoder``, graph and tokens captured in the pass.

    The loss needs no override: GATraj returns a dict with ``loss``, and the core's default
    :meth:`~pns_plugin.PnSAdapter.combine_loss` adds ``λ·L_PnS`` to it and stores the unweighted
    ``L_PnS`` as ``pns_loss``.
    """

    name = "gatraj"

    def encoding_dim(self, model: nn.Module) -> int:
        return int(model.hidden_dim)

    def num_future_steps(self, model: nn.Module) -> int:
        return int(model.pred_len)

    def fusion_site(self, model: nn.Module) -> nn.Module:
        return model.decoder

    def capture_sites(self, model: nn.Module) -> dict[str, nn.Module]:
        return {"graph": model.graph, "encoder": model.encoder}

    def read_batch(self, model: nn.Module, args: tuple, kwargs: dict) -> Any:
        if args:
            return args[0]
        if "batch" in kwargs:
            return kwargs["batch"]
        raise TypeError("GATraj.forward expects a SceneBatch as its first argument (or batch=...)")

    def build_inputs(self, model: nn.Module, ctx: ForwardContext, args: tuple, kwargs: dict) -> PnSInputs:
        batch = ctx.batch
        h = _successor_arg(args, kwargs)
        n = h.shape[0]
        if not ctx.captures.get("graph") or not ctx.captures.get("encoder"):
            raise RuntimeError(
                "GATraj adapter: the decoder ran before the scene graph and the temporal encoder of this "
                "forward pass; PnS needs both (call the model, not the decoder)"
            )
        edge_index = ctx.captures["graph"][-1]
        tokens = ctx.captures["encoder"][-1][0]
        # PyG convention: edge_index[0] = neighbour j (candidate), edge_index[1] = receiver i (successor)
        edges = CandidateEdges(edge_index[1], edge_index[0], n, n)
        obs = batch.obs
        future = batch.future if batch.pred_len > 0 else None
        return PnSInputs(
            successor=h,
            candidates=h,
            edges=edges,
            successor_trace=obs,
            candidate_trace=obs,
            successor_tokens=tokens,
            successor_future=future,
        )

    def inject(self, model: nn.Module, fused: Tensor, args: tuple, kwargs: dict) -> tuple[tuple, dict]:
        """Replace ``h`` by the fused encoding and add the same predecessor context to ``x_encoded``.

        GATraj's 20 mode embeddings are projected from ``x_encoded`` (the decoder's LSTM only
        starts from ``h``); as in LAformer, where the PnS context enters the embedding that the
        mode projection reads, the context ``fused − h`` is added to ``x_encoded`` too, so the
        predecessors can steer the modes themselves.
        """
        names = ("h", "c", "x_encoded")
        values = {**dict(zip(names, args)), **kwargs}
        delta = fused - values["h"]
        values["h"] = fused
        values["x_encoded"] = values["x_encoded"] + delta
        return (), values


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
