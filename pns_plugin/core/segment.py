"""Segment operations over a flat edge list (softmax, log-softmax, top-k) in plain torch.

Successor→candidate pairs are stored as edges; the candidates of one successor form a *segment*
(``index[e]`` is the successor of edge ``e``). These helpers are the core's counterpart of
``torch_geometric.utils.softmax``; the core may not import PyG.

All of them work on a :class:`SegmentLayout`: the edges grouped by segment (a stable sort, skipped
when the index is already non-decreasing, as the adapters' edge lists are), each edge's *slot*
inside its segment, and a partition of the segments into *chunks* whose padded dense view
``[segments, width, *]`` stays below a cell budget. Inside a chunk an operation is one dense torch
op (``log_softmax``, ``topk``, ``min``) instead of a chain of scatters, and the chunking bounds the
temporary memory for any degree distribution (one huge segment gets a chunk of its own). Build the
layout once per edge list and pass it to every op (``layout=``); cost is linear in the number of
edges.
"""

from __future__ import annotations

from functools import cached_property

import torch
from torch import Tensor

from pns_plugin.core.errors import InputError

__all__ = [
    "SegmentLayout", "SegmentChunk", "segment_softmax", "segment_log_softmax", "segment_slots", "segment_topk",
    "segment_count",
]

#: Default cell budget of one chunk's dense view (``segments × width``; times the trailing size).
CHUNK_CELLS = 1 << 16


class SegmentChunk:
    """Segments ``[s0, s1)`` of a :class:`SegmentLayout`, i.e. the sorted edge positions ``[e0, e1)``.

    Attributes (lazy, cached):
        edge_ids: ``[n]`` ids of the chunk's edges (``None``: they are the contiguous ids ``e0 … e1-1``).
        row: ``[n]`` local segment (``index - s0``) of each of those edges; ``slot``: their slot.
        valid: ``[s1 - s0, width]`` bool, which dense cells hold an edge.
        edge_of_cell: ``[s1 - s0, width]`` the edge id in each cell (``-1`` for padding).
    """

    def __init__(self, layout: SegmentLayout, s0: int, s1: int, e0: int, e1: int, width: int) -> None:
        self.layout, self.s0, self.s1, self.e0, self.e1, self.width = layout, s0, s1, e0, e1, width

    @property
    def num_segments(self) -> int:
        return self.s1 - self.s0

    @property
    def whole(self) -> bool:
        """Whether the chunk is every edge in edge order (values need no gather/scatter)."""
        return self.layout.order is None and self.e0 == 0 and self.e1 == self.layout.num_edges

    @cached_property
    def edge_ids(self) -> Tensor | None:
        return None if self.layout.order is None else self.layout.order[self.e0 : self.e1]

    @cached_property
    def row(self) -> Tensor:
        r = self.layout.sorted_index[self.e0 : self.e1]
        return r - self.s0 if self.s0 else r

    @cached_property
    def slot(self) -> Tensor:
        return self.layout.sorted_slot[self.e0 : self.e1]

    @cached_property
    def valid(self) -> Tensor:
        counts = self.layout.counts[self.s0 : self.s1]
        return torch.arange(self.width, device=counts.device) < counts[:, None]

    @cached_property
    def edge_of_cell(self) -> Tensor:
        lay = self.layout
        pos = lay.starts[self.s0 : self.s1, None] + torch.arange(self.width, device=lay.counts.device)
        if lay.order is not None:
            pos = lay.order[pos.clamp(max=max(lay.num_edges - 1, 0))]
        return torch.where(self.valid, pos, torch.full_like(pos, -1))

    @cached_property
    def cell(self) -> Tensor:
        """``[n]`` flat dense cell (``row · width + slot``) of each of the chunk's edges."""
        return self.row * self.width + self.slot

    def take(self, values: Tensor) -> Tensor:
        """The chunk's rows of an edge-ordered ``values [E, *]``."""
        if self.edge_ids is None:
            return values if self.whole else values[self.e0 : self.e1]
        return values[self.edge_ids]

    def dense(self, values: Tensor, fill: float) -> Tensor:
        """``[s1 - s0, width, *]`` view of the chunk's edge values ``[n, *]`` (``fill`` in padding)."""
        out = values.new_full((self.num_segments * self.width, *values.shape[1:]), fill)
        return out.index_copy(0, self.cell, values).view(self.num_segments, self.width, *values.shape[1:])

    def sparse(self, dense: Tensor) -> Tensor:
        """Inverse of :meth:`dense`: ``[n, *]`` in the chunk's edge order."""
        return dense.reshape(self.num_segments * self.width, *dense.shape[2:]).index_select(0, self.cell)


class SegmentLayout:
    """Edges grouped by segment, for the dense segment ops (see the module docstring).

    Args:
        index: ``[E]`` long segment of each edge.
        num_segments: ``S``.

    Attributes:
        order: ``[E]`` edge ids sorted by segment (stable), or ``None`` when ``index`` is non-decreasing.
        sorted_index, sorted_slot: ``[E]`` segment and slot of the edges in sorted order.
        counts, starts: ``[S]`` edges per segment and the sorted position of each segment's first edge.
        width: the largest segment (``0`` without edges).
    """

    def __init__(self, index: Tensor, num_segments: int) -> None:
        if index.dim() != 1:
            raise InputError(f"SegmentLayout: index must be 1-D, got {tuple(index.shape)}")
        self.index, self.num_segments, self.num_edges = index, int(num_segments), int(index.numel())
        n = self.num_edges
        self.counts = segment_count(index, self.num_segments)
        self.starts = torch.cumsum(self.counts, 0) - self.counts
        self.order: Tensor | None = None
        if n > 1 and not bool((index[1:] >= index[:-1]).all()):
            self.order = torch.argsort(index, stable=True)
        self.sorted_index = index if self.order is None else index[self.order]
        self.sorted_slot = torch.arange(n, device=index.device) - self.starts[self.sorted_index]
        self.width = int(self.counts.max()) if n else 0
        self._chunks: dict[int, list[SegmentChunk]] = {}

    @cached_property
    def slot(self) -> Tensor:
        """``[E]`` slot of each edge in edge order."""
        if self.order is None:
            return self.sorted_slot
        slot = torch.empty_like(self.sorted_slot)
        slot[self.order] = self.sorted_slot
        return slot

    def chunks(self, max_cells: int = CHUNK_CELLS) -> list[SegmentChunk]:
        """Consecutive segment ranges whose dense view ``segments × width`` stays within ``max_cells``
        (a segment wider than that gets a chunk of its own). No chunk when there is no edge."""
        if max_cells in self._chunks:
            return self._chunks[max_cells]
        s, n = self.num_segments, self.num_edges
        if n == 0:
            out: list[SegmentChunk] = []
        elif s * self.width <= max_cells:
            out = [SegmentChunk(self, 0, s, 0, n, self.width)]
        else:
            out = []
            counts = self.counts.tolist()
            s0, e0, width = 0, 0, 0
            for i, c in enumerate(counts):
                w = max(width, c)
                if i > s0 and (i + 1 - s0) * w > max_cells:
                    out.append(SegmentChunk(self, s0, i, e0, e0 + sum(counts[s0:i]), width))
                    e0 += sum(counts[s0:i])
                    s0, w = i, c
                width = w
            out.append(SegmentChunk(self, s0, s, e0, n, width))
            out = [ch for ch in out if ch.e1 > ch.e0]
        self._chunks[max_cells] = out
        return out


def _layout(index: Tensor, num_segments: int, layout: SegmentLayout | None) -> SegmentLayout:
    if layout is None:
        return SegmentLayout(index, num_segments)
    if layout.num_edges != index.numel() or layout.num_segments != num_segments:
        raise InputError("segment op: the layout was built for another edge list")
    return layout


def _assemble(parts: list[tuple[SegmentChunk, Tensor]], like: Tensor, shape: tuple) -> Tensor:
    """Edge-ordered ``[E, *]`` from per-chunk results (no copy for a single whole chunk)."""
    if len(parts) == 1 and parts[0][0].whole:
        return parts[0][1]
    out = like.new_empty(shape)
    for ch, vals in parts:
        if ch.edge_ids is None:
            out[ch.e0 : ch.e1] = vals
        else:
            out[ch.edge_ids] = vals
    return out


def _check(values: Tensor, index: Tensor) -> None:
    if index.dim() != 1 or values.shape[0] != index.shape[0]:
        raise InputError(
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


def segment_log_softmax(values: Tensor, index: Tensor, num_segments: int,
                        layout: SegmentLayout | None = None) -> Tensor:
    """Log-softmax of ``values`` over the edges of each segment.

    Args:
        values: ``[E, *]`` logits.
        index: ``[E]`` long, segment (successor) of each edge.
        num_segments: number of segments ``S``.
        layout: the :class:`SegmentLayout` of ``index`` (built here when not given).

    Returns:
        ``[E, *]`` log-probabilities; each segment's ``exp`` sums to 1 along dim 0.
    """
    _check(values, index)
    if values.shape[0] == 0:
        return values.clone()
    layout = _layout(index, num_segments, layout)
    trailing = max(1, values[0].numel())
    parts = []
    for ch in layout.chunks(max(CHUNK_CELLS // trailing, 1)):
        dense = ch.dense(ch.take(values), float("-inf")).log_softmax(dim=1)
        parts.append((ch, ch.sparse(dense)))
    return _assemble(parts, values, tuple(values.shape))


def segment_softmax(values: Tensor, index: Tensor, num_segments: int, layout: SegmentLayout | None = None) -> Tensor:
    """Softmax of ``values`` over the edges of each segment (``[E, *]`` → ``[E, *]``)."""
    return segment_log_softmax(values, index, num_segments, layout).exp()


def segment_slots(index: Tensor, num_segments: int, layout: SegmentLayout | None = None) -> tuple[Tensor, int]:
    """Position of each edge inside its segment, in edge order.

    Returns:
        ``(slot [E], max_count)`` where ``slot[e]`` counts the earlier edges of the same segment.
    """
    if index.numel() == 0:
        return index.new_zeros(0), 0
    layout = _layout(index, num_segments, layout)
    return layout.slot, layout.width


def segment_topk(values: Tensor, index: Tensor, num_segments: int, k: int,
                 layout: SegmentLayout | None = None) -> tuple[Tensor, Tensor]:
    """The ``k`` largest entries of each segment, independently for every column.

    Args:
        values: ``[E, T]`` scores (for PnS: predecessor probabilities per future step).
        index: ``[E]`` long, segment of each edge.
        num_segments: ``S``.
        k: number to select; segments with fewer edges are padded.
        layout: the :class:`SegmentLayout` of ``index`` (built here when not given).

    Returns:
        ``(edge_index [S, T, k], top_values [S, T, k])``: the selected edge ids in descending order
        of value, ``-1`` (and value ``-inf``) where a segment has fewer than ``k`` edges.
    """
    _check(values, index)
    if values.dim() != 2:
        raise InputError(f"segment_topk expects values [E, T], got {tuple(values.shape)}")
    num_cols = values.shape[1]
    empty_edges = index.new_full((num_segments, num_cols, k), -1)
    empty_values = values.new_full((num_segments, num_cols, k), float("-inf"))
    if index.numel() == 0:
        return empty_edges, empty_values
    layout = _layout(index, num_segments, layout)
    chunks = layout.chunks(max(CHUNK_CELLS // max(num_cols, 1), 1))
    if len(chunks) == 1 and chunks[0].num_segments == num_segments:
        return _chunk_topk(chunks[0], values, k)
    top_edges, top_values = empty_edges, empty_values
    for ch in chunks:
        e, v = _chunk_topk(ch, values, k)
        top_edges[ch.s0 : ch.s1], top_values[ch.s0 : ch.s1] = e, v
    return top_edges, top_values


def _chunk_topk(ch: SegmentChunk, values: Tensor, k: int) -> tuple[Tensor, Tensor]:
    num_cols = values.shape[1]
    dense = ch.dense(ch.take(values), float("-inf"))  # [s, width, T]
    kk = min(k, ch.width)
    top_values, top_slot = dense.topk(kk, dim=1)  # [s, kk, T]
    top_edges = torch.gather(ch.edge_of_cell.unsqueeze(-1).expand(-1, -1, num_cols), 1, top_slot)
    top_edges = torch.where(torch.isneginf(top_values), torch.full_like(top_edges, -1), top_edges)
    top_edges, top_values = top_edges.transpose(1, 2), top_values.transpose(1, 2)  # [s, T, kk]
    if kk < k:
        pad = k - kk
        top_edges = torch.cat([top_edges, top_edges.new_full((ch.num_segments, num_cols, pad), -1)], -1)
        top_values = torch.cat(
            [top_values, top_values.new_full((ch.num_segments, num_cols, pad), float("-inf"))], -1
        )
    return top_edges, top_values
