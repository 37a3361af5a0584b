"""The PnS loss ``L_PnS = Σ_t CE(label_t, prob_t)`` (Eq. 7) and predecessor-tracing accuracy."""

from __future__ import annotations

import torch
from torch import Tensor

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.segment import segment_topk

__all__ = ["pns_loss", "tracing_accuracy"]


def pns_loss(log_probs: Tensor, labels: Tensor, reduction: str = "mean") -> Tensor:
    """Cross-entropy of the predecessor distribution against the true predecessor, summed over steps.

    For successor ``i``: ``L_i = Σ_{t labelled} −log \\hat{X}^{label_t}_t``; masked steps (label
    ``-1``) contribute nothing. The softmax is over candidates (Eq. 3), so this categorical CE is
    the paper's "binary cross-entropy" over true/false predecessors written for a softmax output.

    Args:
        log_probs: ``[E, T_f]`` log predecessor probabilities (segment log-softmax per successor).
        labels: ``[S, T_f]`` long edge index of the true predecessor, ``-1`` where masked.
        reduction: ``"mean"`` over successors with at least one labelled step, ``"sum"``, or
            ``"none"`` (``[S]``).

    Returns:
        A scalar (or ``[S]``); zero, still attached to the graph, when nothing is labelled.
    """
    if labels.dim() != 2:
        raise InputError(f"pns_loss: labels must be [S, T_f], got {tuple(labels.shape)}")
    if log_probs.dim() != 2 or (log_probs.shape[0] and log_probs.shape[1] != labels.shape[1]):
        raise InputError(
            f"pns_loss: log_probs must be [E, T_f={labels.shape[1]}], got {tuple(log_probs.shape)}"
        )
    valid = labels >= 0
    steps = torch.arange(labels.shape[1], device=labels.device).expand_as(labels)
    if log_probs.shape[0]:
        picked = log_probs[labels.clamp(min=0), steps]  # [S, T_f]
    else:
        picked = log_probs.new_zeros(labels.shape)
    per_successor = -(picked * valid).sum(dim=1)
    if reduction == "none":
        return per_successor
    if reduction == "sum":
        return per_successor.sum() + 0.0 * log_probs.sum()
    if reduction != "mean":
        raise InputError(f"pns_loss: reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
    has_label = valid.any(dim=1)
    count = has_label.sum()
    if int(count) == 0:
        return 0.0 * log_probs.sum()
    return per_successor[has_label].sum() / count


@torch.no_grad()
def tracing_accuracy(probs: Tensor, labels: Tensor, edges: CandidateEdges) -> tuple[int, int]:
    """How often the top-1 predecessor is the true one: ``(hits, labelled steps)``.

    Args:
        probs: ``[E, T_f]``.
        labels: ``[S, T_f]`` edge ids or ``-1``.
        edges: pairs behind ``probs``.
    """
    top, _ = segment_topk(probs, edges.successor_index, edges.num_successors, 1)
    valid = labels >= 0
    return int(((top[..., 0] == labels) & valid).sum()), int(valid.sum())
