"""PnS adapter for ``pns_backbones.laformer.LAformer`` (entry point ``laformer`` of the ``pns_plugin`` group).

Loading the plugin imports only the PnS core (no backbone): models are claimed by class name and module.

Where PnS plugs into LAformer:

- **successor** ``h^i`` = the target's global embedding ``g`` (row 0 after the global graph), i.e. the
  ``global_embed [B, D]`` argument of ``model.decoder`` (the fusion site);
- **candidates** ``h^p`` = every other agent row of the same sample after the global graph: the pool is
  ``agent_states.reshape(B · A, D)`` (captured from ``model.global_graph``) and the pairs come from
  :meth:`CandidateEdges.from_dense_mask` over ``valid agents ∧ not the target`` (padding and the target
  itself are never candidates);
- **successor tokens** (keys/values of Eq. 1) = the target's per-step top-layer GRU outputs over the
  observed steps ``[B, T_h, D]`` with their mask (``EncoderOutput.agent_steps``, captured from ``model.encoder``);
- **geometry** (target frame): successor trace = the target's observed positions ``[B, T_h, 2]``,
  candidate traces = ``batch.agents.reshape(B · A, T_h, 2)`` with their masks (the core judges the
  optional distance / field-of-view filter at each neighbour's last *valid* observation), ground truth
  = ``batch.future`` / ``batch.future_mask``;
- **inject** (the default of contract v2, ``successor_argument = "global_embed"``):
  ``global_embed ← fuse(g, context)`` (same width ``D``; with the map the decoder still concatenates the
  lane context ``g_att`` after it). Nothing else is injected, in either PnS form;
- **per-step decoder input** (the paper form, ``decoder_input="per_step"``): ``u_t = MLP([h^i ; X^K_t])``
  goes to ``decoder(..., step_input=u)`` and joins the decoder GRU's input at step ``t`` (every mode);
  ``global_embed`` is then left as it is;
- **loss**: the core default: ``loss += λ · L_PnS`` and ``pns_loss = L_PnS`` (unweighted).

``python -m pns_adapters.laformer`` prints the parameter counts of the paper's four configurations.
"""

from __future__ import annotations

from typing import Any

import torch

from pns_plugin import hookimpl
from pns_plugin.adapter import AdapterInfo, ForwardContext, PnSAdapter
from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.module import PnSInputs

__all__ = [
    "LAformerAdapter", "pns_get_adapter", "pns_adapter_info", "is_laformer",
    "parameter_counts", "print_parameter_counts",
]

_BACKBONE_MODULE = "pns_backbones.laformer"


def is_laformer(model: Any) -> bool:
    """Whether ``model`` is a ``pns_backbones.laformer.LAformer`` (checked by name: no import needed)."""
    cls = type(model)
    return cls.__name__ == "LAformer" and (
        cls.__module__ == _BACKBONE_MODULE or cls.__module__.startswith(_BACKBONE_MODULE + ".")
    )


class LAformerAdapter(PnSAdapter):
    """Tells the PnS core where LAformer keeps the successor, the candidates and the decoder input.

    ``ctx.last("encoder")`` is the backbone's typed ``EncoderOutput`` and ``ctx.last("global_graph")``
    the agents (and lanes) after the global graph ``[B, A (+ M), D]``.
    """

    name = "laformer"
    successor_argument = "global_embed"

    #: ``ForwardContext`` capture names.
    GLOBAL_GRAPH = "global_graph"
    ENCODER = "encoder"
    captures = {GLOBAL_GRAPH: "global_graph", ENCODER: "encoder"}

    def encoding_dim(self, model) -> int:
        return model.hidden_dim

    def num_future_steps(self, model) -> int:
        return model.pred_len

    def fusion_site(self, model):
        return model.decoder

    def pns_inputs(self, model, ctx: ForwardContext) -> PnSInputs:
        batch = ctx.inputs["batch"]
        successor = ctx.successor  # [B, D]
        b, a, t_h, _ = batch.agents.shape
        d = successor.shape[-1]
        candidates = ctx.last(self.GLOBAL_GRAPH)[:, :a].reshape(b * a, d)  # [B·A, D]
        tokens = ctx.last(self.ENCODER).agent_steps[:, 0]  # [B, T_h, D], the target's per-step GRU outputs
        agent_mask = batch.agent_mask.bool()
        token_mask = agent_mask[:, 0].clone()
        token_mask[:, -1] = True  # the encoder always treats the target as observed now
        is_candidate = agent_mask.any(dim=-1)
        is_candidate[:, 0] = False  # the successor is never its own predecessor
        candidate_trace = batch.agents.reshape(b * a, t_h, 2)  # target frame; the successor's trace is row 0
        return PnSInputs(
            successor=successor,
            candidates=candidates,
            edges=CandidateEdges.from_dense_mask(is_candidate),
            successor_trace=batch.agents[:, 0],
            candidate_trace=candidate_trace,
            successor_tokens=tokens,
            token_mask=token_mask,
            successor_trace_mask=token_mask,
            candidate_trace_mask=agent_mask.reshape(b * a, t_h),
            successor_future=batch.future,  # target frame, as the traces
            future_mask=batch.future_mask.bool() if batch.future_mask is not None else torch.ones(
                batch.future.shape[:2], dtype=torch.bool, device=batch.future.device),
        )

    def inject_step_context(self, model, ctx: ForwardContext, step_context) -> bool:
        """``u [B, T_f, D]`` into the decoder GRU's per-step input (``decoder(..., step_input=u)``)."""
        ctx.site["step_input"] = step_context
        return True


@hookimpl
def pns_get_adapter(model: Any) -> PnSAdapter | None:
    """Claim ``pns_backbones.laformer.LAformer`` models."""
    return LAformerAdapter() if is_laformer(model) else None


@hookimpl
def pns_adapter_info() -> AdapterInfo:
    return AdapterInfo(
        "laformer",
        "LAformer (map-free or +HD): the target's global embedding is the successor, the other agents after "
        "the global graph are the candidates, PnS fuses into the decoder input.",
        factory=LAformerAdapter,
    )


# ---------------------------------------------------------------------------------------------
# Parameter counts of the paper's four configurations (Table 2 / appendix Table 9)
# ---------------------------------------------------------------------------------------------


def parameter_counts(
    hidden_dim: int = 64,
    num_modes: int = 5,
    obs_len: int = 5,
    pred_len: int = 12,
    lane_top_k: int = 2,
    refinement: bool = False,
    **pns_config: Any,
) -> dict[str, dict[str, int]]:
    """Per-block counts (:func:`pns_backbones.laformer.count_parameters`) of the four configurations.

    Defaults are the nuScenes setting (``D = 64``, 5 modes, 5 + 12 steps, top-2 lanes). ``pns_config``
    goes to :func:`pns_plugin.attach` for the +PnS configurations.
    """
    from pns_backbones.laformer import LAformer, count_parameters

    from pns_plugin import attach

    out: dict[str, dict[str, int]] = {}
    for name, use_map, with_pns in (
        ("LAformer", False, False),
        ("LAformer+PnS", False, True),
        ("LAformer+HD", True, False),
        ("LAformer+HD+PnS", True, True),
    ):
        model = LAformer(hidden_dim, num_modes, obs_len, pred_len, use_map=use_map, lane_top_k=lane_top_k,
                         refinement=refinement)
        if with_pns:
            attach(model, adapter=LAformerAdapter(), **pns_config)
        out[name] = count_parameters(model)
    return out


def print_parameter_counts(**kwargs: Any) -> str:
    """Print (and return) the four configurations' totals, stage one and with the stage-two refinement."""
    paper = {"LAformer+PnS": "377K", "LAformer+HD": "482K"}
    stage_one = parameter_counts(refinement=False, **kwargs)
    stage_two = parameter_counts(refinement=True, **kwargs)
    lines = [f"{'configuration':<18}{'stage one':>12}{'+refinement':>14}{'PnS part':>10}{'paper':>8}"]
    for name, counts in stage_one.items():
        lines.append(
            f"{name:<18}{counts['total']:>12,}{stage_two[name]['total']:>14,}{counts.get('pns', 0):>10,}"
            f"{paper.get(name, '-'):>8}"
        )
    text = "\n".join(lines)
    print(text)
    return text


if __name__ == "__main__":  # pragma: no cover
    print_parameter_counts()
