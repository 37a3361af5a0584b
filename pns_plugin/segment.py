"""Segment operations over a flat edge list (softmax, log-softmax, top-k) in plain torch.

Successor→candidate pairs are stored as edges; the candidates of one successor form a *segment*
(``index[e]`` is the successor of edge ``e``). These helpers are the core's counterpart of
``torch_geometric.utils.softmax``; the core may not import PyG, so they use ``scatter_reduce``.
Cost is linear in the number of edges.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["segment_softmax", "segment_log_softmax", "segment_slots", "segment_topk", "segment_count"]


def _check(values: Tensor, index: Tensor) -> None:
    if index.dim() != 1 or values.shape[0] != index.shape[0]:
        raise ValueError(
            f"segment op: values {tuple(values.shape)} and index {tuple(index.shape)} must agree on dim 0"
        )


def segment_count(index: Tensor, num_segments: int) -> Tensor:
    """``[S]`` number of edges in each segment."""
    return torch.bincount(index, minlength=num_segments)[:num_segments]


def _segment_max(values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    shape = (num_segments,) + tuple(values.shape[1:])
    out = values.new_full(shape, float("-inf"))
    idx = index.view(-1, *([1] * (values.dim() - 1))).expand_as(values)
    return out.scatter_reduce(0, idx, values, reduce="amax", include_self=True)


def segment_log_softmax(values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """Log-softmax of ``values`` over the edges of each segment.

    Args:
        values: ``[E, *]`` logits.
        index: ``[E]`` long, segment (successor) of each edge.
        num_segments: number of segments ``S``.

    Returns:
        ``[E, *]`` log-probabilities; each segment's ``exp`` sums to 1 along dim 0.
    """
    _check(values, index)
    if values.shape[0] == 0:
        return values.clone()
    seg_max = _segment_max(values.detach(), index, num_segments)[index]
    shifted = values - seg_max
    idx = index.view(-1, *([1] * (values.dim() - 1))).expand_as(values)
    denom = values.new_zeros((num_segments,) + tuple(values.shape[1:]))
    denom = denom.scatter_add(0, idx, shifted.exp())
    return shifted - denom[index].log()


def segment_softmax(values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """Softmax of ``values`` over the edges of each segment (``[E, *]`` → ``[E, *]``)."""
    return segment_log_softmax(values, index, num_segments).exp()


def segment_slots(index: Tensor, num_segments: int) -> tuple[Tensor, int]:
    """Position of each edge inside its segment, in edge order.

    Returns:
        ``(slot [E], max_count)`` where ``slot[e]`` counts the earlier edges of the same segment.
    """
    if index.numel() == 0:
        return index.new_zeros(0), 0
    order = torch.argsort(index, stable=True)
    counts = segment_count(index, num_segments)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.empty_like(index)
    slot[order] = torch.arange(index.numel(), device=index.device) - starts[index[order]]
    return slot, int(counts.max())


def segment_topk(values: Tensor, index: Tensor, num_segments: int, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` largest entries of each segment, independently for every column.

    Args:
        values: ``[E, T]`` scores (for PnS: predecessor probabilities per future step).
        index: ``[E]`` long, segment of each edge.
        num_segments: ``S``.
        k: number to select; segments with fewer edges are padded.

    Returns:
        ``(edge_index [S, T, k], top_values [S, T, k])``: the selected edge ids in descending order
        of value, ``-1`` (and value ``-inf``) where a segment has fewer than ``k`` edges.
    """
    _check(values, index)
    if values.dim() != 2:
        raise ValueError(f"segment_topk expects values [E, T], got {tuple(values.shape)}")
    num_cols = values.shape[1]
    slot, width = segment_slots(index, num_segments)
    if width == 0:
        empty = index.new_full((num_segments, num_cols, k), -1)
        return empty, values.new_full((num_segments, num_cols, k), float("-inf"))
    dense = values.new_full((num_segments, width, num_cols), float("-inf"))
    dense[index, slot] = values
    edge_of_slot = index.new_full((num_segments, width), -1)
    edge_of_slot[index, slot] = torch.arange(index.numel(), device=index.device)
    kk = min(k, width)
    top_values, top_slot = dense.topk(kk, dim=1)  # [S, kk, T]
    top_edges = torch.gather(edge_of_slot.unsqueeze(-1).expand(-1, -1, num_cols), 1, top_slot)
    top_edges = torch.where(torch.isneginf(top_values), torch.full_like(top_edges, -1), top_edges)
    top_edges, top_values = top_edges.transpose(1, 2), top_values.transpose(1, 2)  # [S, T, kk]
    if kk < k:
        pad = k - kk
        top_edges = torch.cat([top_edges, top_edges.new_full((num_segments, num_cols, pad), -1)], -1)
        top_values = torch.cat(
            [top_values, top_values.new_full((num_segments, num_cols, pad), float("-inf"))], -1
        )
    return top_edges, top_values
