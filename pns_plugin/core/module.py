"""``PnSModule``: filter → trace → select → aggregate → fuse, plus labels and loss, in one module."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from pns_plugin.core.aggregate import (
    ConcatFusion,
    PredecessorAggregator,
    PredecessorConcat,
    PredecessorFusion,
    StepFusion,
    select_top_k,
)
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.encoder import SuccessorFrameEncoder
from pns_plugin.core.errors import ConfigError, InputError
from pns_plugin.core.geometry import RelativeTraceEncoder
from pns_plugin.core.labels import filter_candidates, heading_from_trace, last_valid, predecessor_labels
from pns_plugin.core.loss import pns_loss
from pns_plugin.core.segment import (
    CHUNK_CELLS,
    SegmentChunk,
    SegmentLayout,
    _assemble,
    segment_log_softmax,
    segment_topk,
)
from pns_plugin.core.tracer import PredecessorTracer

__all__ = ["PnSInputs", "PnSOutput", "PnSModule", "NoSuccessorTokensWarning", "INTERVENTIONS", "DECODER_PATHS"]

#: What :attr:`PnSModule.intervention` may be (analysis only; ``None`` in training and evaluation):
#: ``"shuffle"`` gives every successor another successor's ``X^K`` (a fixed permutation of the batch),
#: ``"mean"`` replaces ``X^K`` by its batch mean, ``"oracle"`` puts the true predecessor (the label) in the
#: first slot of every labelled step.
INTERVENTIONS = ("shuffle", "mean", "oracle")

#: :attr:`PnSOutput.decoder_path` values: ``X^K_t`` entered the decoder at step ``t`` (``per_step``); the
#: backbone's decoder has no per-step input, so the steps' mean was added to ``h^i`` (``initial_state_fallback``);
#: or the configuration feeds the decoder's initial state (``initial_state``).
DECODER_PATHS = ("per_step", "initial_state_fallback", "initial_state")


def _check_shape(name: str, t: Tensor | None, shape: tuple, where: str = "PnSInputs") -> None:
    """``shape`` entries: int (exact), None (any); raises naming the field and both shapes."""
    if t is None:
        return
    ok = t.dim() == len(shape) and all(s is None or t.shape[i] == s for i, s in enumerate(shape))
    if not ok:
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise InputError(f"{where}.{name}: expected shape {want}, got {list(t.shape)}")


class NoSuccessorTokensWarning(UserWarning):
    """PnS was given fewer than two key/value tokens per successor, so Eq. 1's query and key cannot learn."""


@dataclass
class PnSInputs:
    """What an adapter hands the PnS module for one forward pass.

    **One frame for all geometry.** ``successor_trace``, ``candidate_trace`` and ``successor_future``
    must be in the *same* frame (same origin, orientation and units, e.g. the scene's world frame or
    the target-centred frame of a sample): the labels (Eq. 8) compare the successor's ground-truth
    position ``Y_t`` with the candidates' observed positions, and the optional filters and the
    relative-trace extension measure distances between the traces. A backbone that predicts in an
    agent-centred frame (offsets from each agent's last position) must pass the future in the traces'
    frame here (``offsets + current position``), not its own normalised target.

    **Successor tokens.** Eq. 1 attends from each candidate (query ``W_Q h^p``) over the successor's
    tokens (keys/values ``W_K, W_V`` of ``h^i_t``), e.g. its per-step motion encodings over the
    observed horizon. Without them (or with a single token) the softmax runs over one key, ``s`` is
    ``W_V h^i`` whatever ``h^p`` is, and ``W_Q``/``W_K`` get exactly zero gradient; the module warns
    (:class:`NoSuccessorTokensWarning`, once per module).

    Attributes:
        successor: ``[S, D]`` successor encodings ``h^i`` (after interaction modelling).
        candidates: ``[C, D]`` candidate-predecessor encodings ``h^p`` (the candidate pool).
        edges: successor→candidate pairs over those two index spaces.
        successor_trace: ``[S, T_h, 2]`` successor's observed positions (last step = now).
        candidate_trace: ``[C, T_h', 2]`` candidates' observed positions, same frame.
        successor_tokens: ``[S, L, D]`` key/value tokens for Eq. 1 (``L >= 2``; see above).
        token_mask: ``[S, L]`` bool, optional.
        successor_trace_mask: ``[S, T_h]`` bool, optional.
        candidate_trace_mask: ``[C, T_h']`` bool, optional.
        successor_future: ``[S, T_f, 2]`` ground truth in the traces' frame, when known (training /
            evaluation).
        future_mask: ``[S, T_f]`` bool, optional.
    """

    successor: Tensor
    candidates: Tensor
    edges: CandidateEdges
    successor_trace: Tensor
    candidate_trace: Tensor
    successor_tokens: Tensor | None = None
    token_mask: Tensor | None = None
    successor_trace_mask: Tensor | None = None
    candidate_trace_mask: Tensor | None = None
    successor_future: Tensor | None = None
    future_mask: Tensor | None = None

    def validate(self, dim: int, num_steps: int) -> None:
        s, c = self.edges.num_successors, self.edges.num_candidates
        _check_shape("successor", self.successor, (s, dim))
        _check_shape("candidates", self.candidates, (c, dim))
        _check_shape("successor_trace", self.successor_trace, (s, None, 2))
        _check_shape("candidate_trace", self.candidate_trace, (c, None, 2))
        if self.successor_tokens is not None:
            _check_shape("successor_tokens", self.successor_tokens, (s, None, dim))
            _check_shape("token_mask", self.token_mask, (s, self.successor_tokens.shape[1]))
        _check_shape("successor_trace_mask", self.successor_trace_mask, (s, self.successor_trace.shape[1]))
        _check_shape("candidate_trace_mask", self.candidate_trace_mask, (c, self.candidate_trace.shape[1]))
        _check_shape("successor_future", self.successor_future, (s, num_steps, 2))
        _check_shape("future_mask", self.future_mask, (s, num_steps))


@dataclass
class PnSOutput:
    """Everything PnS computed in the last forward pass (for the loss, metrics and plots).

    Attributes:
        fused: ``[S, D]`` successor encodings with the predecessor context, for the decoder.
        edges: the pairs actually scored (after the optional filter).
        logits: ``[E, T_f]``; ``probs``/``log_probs``: the same after the per-successor softmax.
        top_edges: ``[S, T_f, K]`` selected edge ids (``-1`` = none); ``top_probs``: their probs.
        labels: ``[S, T_f]`` true-predecessor edge ids (``-1`` masked), when the future was given.
        loss: ``L_PnS`` (unweighted), when labels exist; ``weighted_loss``: ``λ·L_PnS``.
        hit_count, label_count: 0-dim long tensors of the top-1 tracing accuracy counts (kept on the
            device: the forward never reads them back); :attr:`hits` / :attr:`labelled` are their
            Python ints (reading them syncs).
        step_context: ``[S, T_f, D]`` the per-step decoder input ``MLP([h^i ; X^K_t])`` of the paper's
            form (``decoder_input="per_step"``), else ``None``.
        decoder_path: which way ``X^K`` reached the decoder (:data:`DECODER_PATHS`); ``attach`` sets
            ``"initial_state_fallback"`` when the adapter's decoder has no per-step input.
    """

    fused: Tensor
    edges: CandidateEdges
    logits: Tensor
    log_probs: Tensor
    top_edges: Tensor
    top_probs: Tensor
    labels: Tensor | None = None
    loss: Tensor | None = None
    weighted_loss: Tensor | None = None
    hit_count: Tensor | None = None
    label_count: Tensor | None = None
    step_context: Tensor | None = None
    decoder_path: str = "initial_state"

    @property
    def hits(self) -> int:
        """Top-1 hits (``0`` without labels)."""
        return 0 if self.hit_count is None else int(self.hit_count)

    @property
    def labelled(self) -> int:
        """Labelled successor-steps (``0`` without labels)."""
        return 0 if self.label_count is None else int(self.label_count)

    @property
    def probs(self) -> Tensor:
        return self.log_probs.exp()

    @property
    def accuracy(self) -> float:
        return self.hits / self.labelled if self.labelled else float("nan")

    def top_candidates(self) -> Tensor:
        """``[S, T_f, K]`` candidate-pool indices of the selected predecessors (``-1`` = none)."""
        cand = self.edges.candidate_index[self.top_edges.clamp(min=0)] if self.edges.num_edges else self.top_edges
        return torch.where(self.top_edges >= 0, cand, torch.full_like(self.top_edges, -1))


class PnSModule(nn.Module):
    """The predecessor-tracing plug-in: one ``nn.Module`` that an adapter calls at the fusion site.

    Submodules: ``encoder`` (Eq. 4–5, :class:`~pns_plugin.core.encoder.SuccessorFrameEncoder`, with
    ``encoder="own"``), ``tracer`` (Eq. 1–3), ``aggregator`` (Eq. 6: :class:`PredecessorConcat` in the
    paper's forms, :class:`PredecessorAggregator` with ``aggregation="attention"``), ``fusion`` (paper:
    :class:`StepFusion`, the per-step decoder input; ``paper_flat``: :class:`ConcatFusion`;
    ``fusion="residual"``: :class:`PredecessorFusion`) and, with ``relative_trace``, ``trace_encoder``.

    ``intervention`` (analysis only, default ``None``): one of :data:`INTERVENTIONS`, applied to ``X^K``
    before it reaches the decoder (``pns interventions`` uses it to ask whether the decoder reads ``X^K``).

    Args:
        dim: the backbone's encoding width ``D``.
        num_steps: future steps ``T_f``.
        config: :class:`PnSConfig` (default: the extended form).
    """

    def __init__(self, dim: int, num_steps: int, config: PnSConfig | None = None) -> None:
        super().__init__()
        self.config = config or PnSConfig()
        self.dim, self.num_steps = dim, num_steps
        cfg = self.config
        self.encoder = SuccessorFrameEncoder(dim, cfg.num_heads, dropout=cfg.dropout,
                                             packed=cfg.packed_encoder_attention) if cfg.encoder == "own" else None
        self.tracer = PredecessorTracer(dim, num_steps, cfg.num_heads, cfg.hidden_dim, cfg.dropout)
        if cfg.aggregation == "attention":
            self.aggregator = PredecessorAggregator(
                dim, num_steps, cfg.top_k, cfg.num_heads, cfg.hidden_dim, cfg.step_embedding, cfg.dropout
            )
        else:
            self.aggregator = PredecessorConcat(dim, num_steps, cfg.top_k)
        if cfg.decoder_input == "per_step":
            self.fusion = StepFusion(dim, cfg.top_k * (dim + 1), dim, cfg.dropout)
        elif cfg.fusion == "residual":
            self.fusion = PredecessorFusion(dim, cfg.zero_init_fusion, self.aggregator.out_dim)
        else:
            self.fusion = ConcatFusion(dim, self.aggregator.out_dim, cfg.zero_init_fusion)
        self.trace_encoder = RelativeTraceEncoder(dim) if cfg.relative_trace else None
        self._warned_tokens = False
        self.intervention: str | None = None

    def reset_parameters(self) -> None:
        if self.encoder is not None:
            self.encoder.reset_parameters()
        if self.trace_encoder is not None:
            self.trace_encoder.reset_parameters()
        self.tracer.reset_parameters()
        self.aggregator.reset_parameters()
        self.fusion.reset_parameters()

    def filtered_edges(self, inputs: PnSInputs) -> CandidateEdges:
        cfg = self.config
        if cfg.max_distance is None and cfg.field_of_view is None:
            return inputs.edges
        heading = heading_from_trace(inputs.successor_trace, inputs.successor_trace_mask)
        return filter_candidates(
            inputs.edges, last_valid(inputs.successor_trace, inputs.successor_trace_mask),
            last_valid(inputs.candidate_trace, inputs.candidate_trace_mask), heading,
            cfg.max_distance, cfg.field_of_view,
        )

    def _edge_features(self, inputs: PnSInputs, edges: CandidateEdges) -> Tensor:
        return self.trace_encoder(edges, inputs.successor_trace, inputs.candidate_trace,
                                  inputs.successor_trace_mask, inputs.candidate_trace_mask)

    def forward(self, inputs: PnSInputs) -> PnSOutput:
        """Eq. 1–9 for every successor of ``inputs`` (labels, loss and accuracy when the future is given).

        One :class:`~pns_plugin.core.segment.SegmentLayout` of the pairs is built per call and shared by the
        tracer, the softmax, the top-K, the labels and the accuracy. A scene with more pairs than one
        chunk holds (thousands of agents) is processed chunk by chunk of successors, the per-pair
        features included, so the memory stays bounded; every realistic batch is a single chunk.
        """
        inputs.validate(self.dim, self.num_steps)
        if self.intervention is not None and self.intervention not in INTERVENTIONS:
            raise ConfigError(
                f"PnSModule.intervention must be None or one of {INTERVENTIONS}, got {self.intervention!r}")
        edges = self.filtered_edges(inputs)
        layout = SegmentLayout(edges.successor_index, edges.num_successors)
        chunks = layout.chunks(CHUNK_CELLS)
        if self.encoder is not None:  # Eq. 4–5: PnS's own encodings, each pair in its successor's frame
            enc = self.encoder(edges, inputs.successor_trace, inputs.candidate_trace, inputs.successor_trace_mask,
                               inputs.candidate_trace_mask, layout=layout)
            successor, candidates, tokens, token_mask = enc.successor, enc.candidates, enc.tokens, enc.token_mask
            # each pair is its own candidate row in the pool (same edge order, same layout)
            pool_edges = CandidateEdges(edges.successor_index, torch.arange(edges.num_edges, device=successor.device),
                                        edges.num_successors, edges.num_edges)
        else:
            self._warn_tokens(inputs)
            successor, candidates = inputs.successor, inputs.candidates
            tokens = inputs.successor_tokens if inputs.successor_tokens is not None else successor[:, None]
            token_mask, pool_edges = inputs.token_mask, edges
        edge_features = None
        chunked_features = self.trace_encoder is not None and len(chunks) > 1
        if not chunked_features:
            if self.trace_encoder is not None:
                edge_features = self._edge_features(inputs, edges)
            logits = self.tracer.edge_logits(successor, candidates, pool_edges, tokens, token_mask, edge_features,
                                             layout)
        else:
            keys = self.tracer.successor_keys(tokens, token_mask)
            parts = []
            for ch in chunks:
                features = self._edge_features(inputs, _chunk_edges(edges, ch))
                parts.append((ch, self.tracer.chunk_logits(ch, successor, candidates, pool_edges, keys, features)))
            logits = _assemble(parts, successor, (edges.num_edges, self.num_steps))
        log_probs = segment_log_softmax(logits, edges.successor_index, edges.num_successors, layout)
        top_edges, top_probs = select_top_k(log_probs.exp(), edges, self.config.top_k, layout)
        labels = None
        if inputs.successor_future is not None:
            labels = predecessor_labels(
                edges, inputs.successor_future, inputs.candidate_trace, inputs.candidate_trace_mask,
                inputs.future_mask, self.config.distance, self.config.label_max_distance, layout=layout,
                trace=self.config.label_trace,
            )
        if self.intervention == "oracle":
            top_edges, top_probs = _oracle_first(top_edges, top_probs, labels, log_probs)
        agg_edges, top_sel = pool_edges, top_edges  # the pairs (and selected ids) the aggregator reads
        if chunked_features:  # the features of the selected pairs only
            chosen = top_edges >= 0
            picked, local = torch.unique(top_edges[chosen], return_inverse=True)
            top_sel = torch.full_like(top_edges, -1)
            top_sel[chosen] = local
            sub = CandidateEdges(edges.successor_index[picked], edges.candidate_index[picked], edges.num_successors,
                                 edges.num_candidates)
            edge_features = self._edge_features(inputs, sub)
            agg_edges = CandidateEdges(edges.successor_index[picked], pool_edges.candidate_index[picked],
                                       edges.num_successors, pool_edges.num_candidates)
        step_context = None
        if self.config.decoder_input == "per_step":
            x_k = self.aggregator.step_tokens(successor, candidates, top_sel, top_probs, agg_edges, edge_features)
            step_context = self.fusion(successor, self._intervene(x_k))  # [S, T_f, D]
            fused, path = inputs.successor, "per_step"
        else:
            context = self.aggregator(successor, candidates, top_sel, top_probs, agg_edges, edge_features)
            fused, path = self.fusion(inputs.successor, self._intervene(context)), "initial_state"
        out = PnSOutput(fused, edges, logits, log_probs, top_edges, top_probs, step_context=step_context,
                        decoder_path=path)
        if labels is not None:
            out.labels = labels
            out.loss = pns_loss(log_probs, out.labels)
            out.weighted_loss = self.config.loss_weight * out.loss
            # = loss.tracing_accuracy(log_probs, labels, edges), sharing the layout
            top1 = segment_topk(log_probs.detach(), edges.successor_index, edges.num_successors, 1, layout)[0][..., 0]
            valid = out.labels >= 0
            out.hit_count, out.label_count = ((top1 == out.labels) & valid).sum(), valid.sum()
        return out

    def _warn_tokens(self, inputs: PnSInputs) -> None:
        if not self._warned_tokens and (inputs.successor_tokens is None or inputs.successor_tokens.shape[1] < 2):
            self._warned_tokens = True
            warnings.warn(
                "PnSInputs.successor_tokens has fewer than 2 tokens per successor (None or [S, 1, D]): Eq. 1 then "
                "attends over a single key, its output is W_V h_i for every candidate, and the tracer's query and "
                "key projections get zero gradient. Pass the successor's per-step encodings [S, L, D], L >= 2 "
                "(e.g. the encoder's outputs over the observed steps).",
                NoSuccessorTokensWarning, stacklevel=3,
            )

    def _intervene(self, x_k: Tensor) -> Tensor:
        """``X^K`` (``[S, T_f, K (D + 1)]`` per step, or the flat ``[S, *]`` context) under :attr:`intervention`."""
        if self.intervention == "shuffle" and x_k.shape[0] > 1:
            perm = torch.randperm(x_k.shape[0], generator=torch.Generator().manual_seed(0)).to(x_k.device)
            return x_k[perm]
        if self.intervention == "mean":
            return x_k.mean(dim=0, keepdim=True).expand_as(x_k)
        return x_k

    def extra_repr(self) -> str:
        return (f"dim={self.dim}, steps={self.num_steps}, top_k={self.config.top_k}, λ={self.config.loss_weight}, "
                f"form={self.config.form}")


def _chunk_edges(edges: CandidateEdges, chunk: SegmentChunk) -> CandidateEdges:
    """The pairs of one chunk (in the chunk's order) as a :class:`CandidateEdges` over the same pools."""
    return CandidateEdges(chunk.take(edges.successor_index), chunk.take(edges.candidate_index), edges.num_successors,
                          edges.num_candidates)


def _oracle_first(top_edges: Tensor, top_probs: Tensor, labels: Tensor | None,
                  log_probs: Tensor) -> tuple[Tensor, Tensor]:
    """The true predecessor (``labels [S, T_f]``) in slot 1 of every labelled step, with its own probability;
    a label already in another slot swaps with slot 1 (so no predecessor appears twice)."""
    if labels is None:
        raise InputError("PnSModule.intervention='oracle' needs the successor's future (the labels)")
    labelled = labels >= 0
    if not bool(labelled.any()):
        return top_edges, top_probs
    top_edges, top_probs = top_edges.clone(), top_probs.clone()
    steps = torch.arange(labels.shape[1], device=labels.device).expand_as(labels)
    label_prob = log_probs[labels.clamp(min=0), steps].exp()
    same = (top_edges == labels[..., None]) & labelled[..., None]  # where the label already sits
    first_edge, first_prob = top_edges[..., 0].clone(), top_probs[..., 0].clone()
    top_edges = torch.where(same, first_edge[..., None], top_edges)
    top_probs = torch.where(same, first_prob[..., None], top_probs)
    top_edges[..., 0] = torch.where(labelled, labels, top_edges[..., 0])
    top_probs[..., 0] = torch.where(labelled, label_prob, top_probs[..., 0])
    return top_edges, top_probs
