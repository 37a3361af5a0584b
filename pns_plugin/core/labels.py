"""Ground-truth predecessor labels (paper Eq. 8–9) and the candidate filter of appendix Table 10."""

from __future__ import annotations

import torch
from torch import Tensor

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.segment import SegmentLayout

__all__ = ["trace_distances", "predecessor_labels", "filter_candidates", "heading_from_trace", "last_valid",
           "polyline_distances", "TRACE_FORMS"]

#: What "the candidate's observed trace" of Eq. 8 is: its valid observed positions (``"vertices"``, the
#: paper's rule and LAformer's nearest-vertex rule, the default) or the polyline through them
#: (``"polyline"``, an extension: the segments between consecutive valid observations, so that at 2 Hz a
#: car's trace is not a row of points metres apart).
TRACE_FORMS = ("vertices", "polyline")


def _check_trace_form(trace: str) -> None:
    if trace not in TRACE_FORMS:
        raise InputError(f"trace must be one of {list(TRACE_FORMS)}, got {trace!r}")


def _pairwise(diff: Tensor, distance: str) -> Tensor:
    if distance == "l2":
        return diff.norm(dim=-1)
    if distance == "l1":
        return diff.abs().sum(dim=-1)
    raise InputError(f"distance must be 'l2' or 'l1', got {distance!r}")


def _distances(succ: Tensor, cand: Tensor, successor_future: Tensor, candidate_trace: Tensor,
               candidate_trace_mask: Tensor | None, distance: str) -> Tensor:
    """``[n, T_f]`` nearest-trace-vertex distances of the pairs ``(succ[n], cand[n])``.

    The coordinates are handled as separate planes (no reduction over a size-2 axis), and for L2 the
    minimum is taken over squared distances with one square root at the end (same order, as the
    root is monotone).
    """
    if distance not in ("l2", "l1"):
        raise InputError(f"distance must be 'l2' or 'l1', got {distance!r}")
    y = successor_future[succ]  # [n, T_f, 2]
    x = candidate_trace[cand]  # [n, T_h, 2]
    dx = y[:, :, None, 0] - x[:, None, :, 0]  # [n, T_f, T_h]
    dy = y[:, :, None, 1] - x[:, None, :, 1]
    d = torch.addcmul(dx * dx, dy, dy) if distance == "l2" else dx.abs() + dy.abs()
    if candidate_trace_mask is not None:
        d = d.masked_fill_(~candidate_trace_mask[cand][:, None, :], float("inf"))
    if not d.shape[-1]:
        return d.new_full(d.shape[:2], float("inf"))
    d = d.amin(dim=-1)
    return d.sqrt() if distance == "l2" else d


def _compact_trace(trace: Tensor, mask: Tensor | None) -> tuple[Tensor, Tensor]:
    """``(vertices [n, T_h, 2], count [n])``: each trace's valid vertices first, in their order, the rest
    filled with the last valid vertex (so the segments past it have length zero); ``count`` valid ones."""
    n, t_h = trace.shape[:2]
    if mask is None:
        return trace, torch.full((n,), t_h, dtype=torch.long, device=trace.device)
    mask = mask.bool()
    count = mask.sum(1)
    order = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)  # valid steps first, in order
    steps = torch.arange(t_h, device=trace.device).expand(n, -1)
    order = order.gather(1, torch.minimum(steps, (count - 1).clamp(min=0)[:, None]))  # repeat the last valid
    return trace.gather(1, order[..., None].expand(-1, -1, 2)), count


def _segment_distance(px: Tensor, py: Tensor, ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor,
                      distance: str) -> Tensor:
    """φ from the points ``p`` to the segments ``[a, b]`` (all broadcast together; a zero-length segment is
    its point). L2: the orthogonal projection clamped to the segment. L1: the L1 distance along a segment is
    convex and piecewise linear in the segment parameter ``s``, so its minimum is at ``s = 0``, ``s = 1`` or
    where one coordinate difference vanishes (clamped to ``[0, 1]``)."""
    wx, wy = bx - ax, by - ay
    ux, uy = px - ax, py - ay
    if distance == "l2":
        length2 = wx * wx + wy * wy
        s = torch.where(length2 > 0, (ux * wx + uy * wy) / torch.where(length2 > 0, length2, 1.0), 0.0).clamp(0, 1)
        dx, dy = ux - s * wx, uy - s * wy
        return torch.sqrt(dx * dx + dy * dy)
    best = None
    for s in (torch.zeros_like(wx), torch.ones_like(wx),
              torch.where(wx != 0, ux / torch.where(wx != 0, wx, 1.0), 0.0).clamp(0, 1),
              torch.where(wy != 0, uy / torch.where(wy != 0, wy, 1.0), 0.0).clamp(0, 1)):
        d = (ux - s * wx).abs() + (uy - s * wy).abs()
        best = d if best is None else torch.minimum(best, d)
    return best


#: (pair, step, segment) distances computed at once by :func:`polyline_distances`.
POLYLINE_CHUNK_CELLS = 1 << 21


def polyline_distances(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    distance: str = "l2",
) -> Tensor:
    """φ between each future position and each candidate's trace *as a polyline* (the extension of
    :data:`TRACE_FORMS`).

    ``d[e, t] = min_k φ(Y_t^i, [X̂_k^p, X̂_{k+1}^p])`` over the segments between consecutive *valid*
    observations (a masked step is skipped: its neighbours are joined); a candidate with one valid
    observation is that point, one with none is ``+inf``.

    Args:
        edges: successor→candidate pairs (``E``).
        successor_future: ``[S, T_f, 2]``.
        candidate_trace: ``[C, T_h, 2]``; candidate_trace_mask: ``[C, T_h]`` bool or ``None``.
        distance: ``"l2"`` or ``"l1"``.

    Returns:
        ``[E, T_f]`` distances (never below the vertex form's: every vertex lies on the polyline).
    """
    if distance not in ("l2", "l1"):
        raise InputError(f"distance must be 'l2' or 'l1', got {distance!r}")
    num_steps, t_h = successor_future.shape[1], candidate_trace.shape[1]
    out = successor_future.new_full((edges.num_edges, num_steps), float("inf"))
    if not edges.num_edges or not num_steps or not t_h:
        return out
    vertices, count = _compact_trace(candidate_trace, candidate_trace_mask)  # [C, T_h, 2], [C]
    if t_h == 1:
        vertices = torch.cat([vertices, vertices], 1)  # one zero-length segment per trace
    a, b = vertices[:, :-1], vertices[:, 1:]  # [C, T_h - 1, 2] segments
    per = max(1, POLYLINE_CHUNK_CELLS // max(1, num_steps * a.shape[1]))
    for e0 in range(0, edges.num_edges, per):
        succ = edges.successor_index[e0 : e0 + per]
        cand = edges.candidate_index[e0 : e0 + per]
        y = successor_future[succ][:, :, None]  # [n, T_f, 1, 2]
        sa, sb = a[cand][:, None], b[cand][:, None]  # [n, 1, T_h - 1, 2]
        d = _segment_distance(y[..., 0], y[..., 1], sa[..., 0], sa[..., 1], sb[..., 0], sb[..., 1], distance)
        d = d.amin(dim=-1)  # [n, T_f]
        out[e0 : e0 + per] = torch.where((count[cand] > 0)[:, None], d, torch.full_like(d, float("inf")))
    return out


def trace_distances(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    distance: str = "l2",
    trace: str = "vertices",
) -> Tensor:
    """φ between each future position of the successor and each candidate's observed trace.

    ``d[e, t] = min_τ φ(Y_t^i − X_τ^p)`` over the candidate's valid observed steps ``τ`` (the trace
    is the set of observed positions, as in LAformer's nearest-vertex rule); with
    ``trace="polyline"`` (extension) the distance to the segments between them
    (:func:`polyline_distances`).

    Args:
        edges: successor→candidate pairs.
        successor_future: ``[S, T_f, 2]`` ground-truth future positions ``Y``.
        candidate_trace: ``[C, T_h, 2]`` observed positions ``X̂`` (same frame as ``Y``).
        candidate_trace_mask: ``[C, T_h]`` bool valid observations, or ``None`` (all valid).
        distance: ``"l2"`` or ``"l1"``.
        trace: one of :data:`TRACE_FORMS`.

    Returns:
        ``[E, T_f]`` distances, ``+inf`` for a candidate with no valid observation.
    """
    _check_trace_form(trace)
    if trace == "polyline":
        return polyline_distances(edges, successor_future, candidate_trace, candidate_trace_mask, distance)
    return _distances(edges.successor_index, edges.candidate_index, successor_future, candidate_trace,
                      candidate_trace_mask, distance)


def _polyline_labels(edges: CandidateEdges, successor_future: Tensor, candidate_trace: Tensor,
                     candidate_trace_mask: Tensor | None, distance: str, max_distance: float | None) -> Tensor:
    """``[S, T_f]`` Eq. 8 with the polyline trace: the earliest edge attaining each (successor, step)'s
    minimum of :func:`polyline_distances`, ``-1`` without a finite one (or beyond ``max_distance``)."""
    num_succ, num_steps = successor_future.shape[:2]
    d = polyline_distances(edges, successor_future, candidate_trace, candidate_trace_mask, distance)  # [E, T_f]
    succ = edges.successor_index[:, None].expand(-1, num_steps)
    nearest = d.new_full((num_succ, num_steps), float("inf")).scatter_reduce_(0, succ, d, "amin")
    winner = (d == nearest.gather(0, succ)) & torch.isfinite(d)
    edge = torch.arange(edges.num_edges, device=d.device)[:, None].expand(-1, num_steps)
    big = torch.iinfo(torch.long).max
    first = torch.full((num_succ, num_steps), big, dtype=torch.long, device=d.device).scatter_reduce_(
        0, succ, torch.where(winner, edge, torch.full_like(edge, big)), "amin")
    keep = torch.isfinite(nearest) & (first < big)
    if max_distance is not None:
        keep &= nearest <= max_distance
    return first.masked_fill(~keep, -1)


#: Dense cells (successors × widest successor) handled at once by :func:`predecessor_labels`; each
#: temporary is ``T_f`` times that.
LABEL_CHUNK_PAIRS = 1 << 15
#: Chunks with at most this many (pair, step, vertex) distances skip the bounds (fewer, larger ops).
SMALL_LABEL_PROBLEM = 1 << 20
#: Relative slack of the pruning test (bounds computed in float32 may differ from the exact distance
#: by an ulp; a larger slack only keeps more pairs for the exact test).
_PRUNE_SLACK = 1e-5


@torch.no_grad()
def predecessor_labels(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    future_mask: Tensor | None = None,
    distance: str = "l2",
    max_distance: float | None = None,
    layout: SegmentLayout | None = None,
    trace: str = "vertices",
) -> Tensor:
    """The true predecessor of each successor at each future step (Eq. 8).

    ``label[i, t] = argmin_{p ∈ candidates(i)} φ(Y_t^i, X̂^p)``; ties go to the earliest edge.

    Args:
        edges: successor→candidate pairs (the successor itself must not be among its candidates).
        successor_future: ``[S, T_f, 2]``.
        candidate_trace: ``[C, T_h, 2]``.
        candidate_trace_mask: ``[C, T_h]`` bool or ``None``.
        future_mask: ``[S, T_f]`` bool valid future steps, or ``None``.
        distance: φ, ``"l2"`` or ``"l1"``.
        max_distance: optional: steps whose closest trace is farther than this get no label.
        layout: the :class:`~pns_plugin.core.segment.SegmentLayout` of ``edges.successor_index`` (optional).
        trace: one of :data:`TRACE_FORMS`: ``"vertices"`` (the paper's rule, the default, computed as
            below) or ``"polyline"`` (extension: the nearest *segment* of the trace,
            :func:`polyline_distances`, all pairs exhaustively; same tie and masking rules).

    Returns:
        ``[S, T_f]`` long: the *edge index* of the true predecessor, or ``-1`` where the step is
        masked (no candidate, invalid future step, or beyond ``max_distance``).

    Exact, but most ``(pair, step)`` never meet the ``T_h`` trace vertices (branch and bound, all
    vectorised, chunk by chunk of successors):

    1. per candidate, the bounding box of its valid trace vertices and one vertex (the last valid);
    2. per (pair, step): a lower bound of φ, the distance from ``Y_t`` to the box (no vertex can be
       closer), and an upper bound, φ to that one vertex; per (successor, step) the smallest upper
       bound, which the true predecessor's φ cannot exceed;
    3. only the (pair, step) whose lower bound does not exceed it get the exact
       ``min_τ φ(Y_t − X_τ)``; the label is the earliest edge attaining the minimum among them.
       Every pair that attains the minimum survives step 2 (its lower bound is at most its φ, which
       is at most the bound), so the result, ties included, is that of the exhaustive computation.

    So the cost is about ``T_f`` per pair plus ``T_h`` per surviving (pair, step), instead of
    ``T_f · T_h`` per pair. A chunk with at most :data:`SMALL_LABEL_PROBLEM` distances in all (a
    training batch: thousands of pairs) computes them all instead, in ``[T_f, T_h, pairs]`` blocks:
    at that size the number of torch calls, not the arithmetic, sets the time (measured in
    ``benchmarks/label_building``). Squared distances are compared for L2 (same order).
    """
    num_succ, num_steps = successor_future.shape[0], successor_future.shape[1]
    labels = successor_future.new_full((num_succ, num_steps), -1, dtype=torch.long)
    if edges.num_edges and distance not in ("l2", "l1"):
        raise InputError(f"distance must be 'l2' or 'l1', got {distance!r}")
    if trace != "vertices":
        _check_trace_form(trace)
        if edges.num_edges and candidate_trace.shape[1] and num_steps:
            labels = _polyline_labels(edges, successor_future, candidate_trace, candidate_trace_mask, distance,
                                      max_distance)
    elif edges.num_edges and candidate_trace.shape[1] and num_steps:
        l2 = distance == "l2"
        layout = layout or SegmentLayout(edges.successor_index, num_succ)
        inf = float("inf")
        trace = candidate_trace
        mask = candidate_trace_mask.bool() if candidate_trace_mask is not None else None
        if mask is not None:  # a masked vertex moves to +inf: its distance is inf, as masking gives
            trace = torch.where(mask[..., None], trace, torch.full_like(trace, inf))
        fx, fy = successor_future.permute(2, 1, 0).contiguous()  # [T_f, S] each: pairs innermost below
        tx, ty = trace.permute(2, 0, 1).contiguous()  # [C, T_h] each
        txt, tyt = tx.t().contiguous(), ty.t().contiguous()  # [T_h, C] each
        # 1. per-candidate box of the valid vertices and one valid vertex (a candidate without any: inf)
        prune = edges.num_edges * num_steps * trace.shape[1] > SMALL_LABEL_PROBLEM
        if prune:
            if mask is None:
                lo, hi, rep = candidate_trace.amin(1), candidate_trace.amax(1), candidate_trace[:, -1]
            else:
                lo = trace.amin(1)
                hi = torch.where(mask[..., None], candidate_trace, torch.full_like(candidate_trace, -inf)).amax(1)
                steps = torch.arange(mask.shape[1], device=mask.device).expand_as(mask)
                last = torch.where(mask, steps, torch.full_like(steps, -1)).amax(1)
                rep = trace[torch.arange(trace.shape[0], device=trace.device), last.clamp(min=0)]  # inf when none
            lox, loy, hix, hiy, rx, ry = torch.cat([lo, hi, rep], 1).t().contiguous()  # [C] each
        big = torch.iinfo(torch.long).max
        for ch in layout.chunks(LABEL_CHUNK_PAIRS):
            succ, cand = ch.take(edges.successor_index), ch.take(edges.candidate_index)
            local = succ - ch.s0 if ch.s0 else succ  # successor within the chunk
            s, n = ch.num_segments, succ.numel()
            yx, yy = fx[:, ch.s0 : ch.s1].index_select(1, local), fy[:, ch.s0 : ch.s1].index_select(1, local)
            if not prune or n * num_steps * tx.shape[1] <= SMALL_LABEL_PROBLEM:  # all distances: fewer ops
                dx = yx[:, None, :] - txt.index_select(1, cand)[None]  # [T_f, T_h, n]: pairs innermost
                dy = yy[:, None, :] - tyt.index_select(1, cand)[None]
                d = (dx.mul_(dx).addcmul_(dy, dy) if l2 else dx.abs_().add_(dy.abs_())).amin(dim=1)  # [T_f, n]
                nearest, cell = ch.dense(d.t(), inf).min(dim=1)  # [s, T_f]: the first minimum = earliest edge
                first = ch.edge_of_cell.gather(1, cell)
            else:
                # 2. bounds, [T_f, n]
                ux, uy = yx - rx[cand], yy - ry[cand]
                upper = ux.mul_(ux).addcmul_(uy, uy) if l2 else ux.abs_().add_(uy.abs_())
                bx = torch.clamp(yx, lox[cand], hix[cand]).sub_(yx)  # ± the distance to the box along x
                by = torch.clamp(yy, loy[cand], hiy[cand]).sub_(yy)
                lower = bx.mul_(bx).addcmul_(by, by) if l2 else bx.abs_().add_(by.abs_())
                bound = upper.new_full((num_steps, s), inf).scatter_reduce_(
                    1, local.expand(num_steps, -1), upper, "amin")  # [T_f, s]: the true minimum is <= this
                bound = bound.mul_(1 + _PRUNE_SLACK).add_(1e-12)
                step, pair = (lower <= bound.index_select(1, local)).nonzero(as_tuple=True)
                # 3. exact distances of the surviving (step, pair)
                near = cand[pair]
                dx = yx[step, pair][:, None] - tx.index_select(0, near)  # [k, T_h]
                dy = yy[step, pair][:, None] - ty.index_select(0, near)
                exact = (dx.mul_(dx).addcmul_(dy, dy) if l2 else dx.abs_().add_(dy.abs_())).amin(dim=1)  # [k]
                edge = pair + ch.e0 if ch.edge_ids is None else ch.edge_ids[pair]
                cell = step * s + local[pair]  # (step, successor) of each survivor
                # the first minimum of each (step, successor): the earliest edge among the minima
                nearest = exact.new_full((num_steps * s,), inf).scatter_reduce_(0, cell, exact, "amin")
                winner = exact == nearest[cell]
                first = torch.full((num_steps * s,), big, dtype=torch.long, device=edge.device).scatter_reduce_(
                    0, cell[winner], edge[winner], "amin").view(num_steps, s).t()
                nearest = nearest.view(num_steps, s).t()  # [s, T_f]
            keep = torch.isfinite(nearest)
            if max_distance is not None:
                keep &= (nearest.sqrt() if l2 else nearest) <= max_distance
            lab = first.masked_fill(~keep, -1)
            if s == num_succ:
                labels = lab.contiguous()
            else:
                labels[ch.s0 : ch.s1] = lab
    if future_mask is not None:
        labels = labels.masked_fill(~future_mask.bool(), -1)
    return labels


def last_valid(trace: Tensor, trace_mask: Tensor | None = None) -> Tensor:
    """``[S, 2]`` the last *valid* observed position of each trace (the last step when unmasked).

    A trace with no valid step at all gets NaN, so no distance rule can accept it.
    """
    if trace_mask is None:
        return trace[:, -1]
    steps = torch.arange(trace.shape[1], device=trace.device).expand(trace.shape[0], -1)
    last = torch.where(trace_mask, steps, torch.full_like(steps, -1)).amax(dim=1)
    pos = trace[torch.arange(trace.shape[0], device=trace.device), last.clamp(min=0)]
    return torch.where((last >= 0)[:, None], pos, torch.full_like(pos, float("nan")))


def heading_from_trace(trace: Tensor, trace_mask: Tensor | None = None, min_speed: float = 1e-3) -> Tensor:
    """``[S]`` heading (radians) from the last valid observed displacement; NaN when static."""
    if trace_mask is None:
        trace_mask = torch.ones(trace.shape[:2], dtype=torch.bool, device=trace.device)
    step_valid = trace_mask[:, 1:] & trace_mask[:, :-1]
    disp = trace[:, 1:] - trace[:, :-1]
    # last valid displacement: index of the last True per row
    idx = torch.arange(disp.shape[1], device=trace.device).expand_as(step_valid)
    last = torch.where(step_valid, idx, torch.full_like(idx, -1)).amax(dim=1)
    chosen = disp[torch.arange(disp.shape[0], device=trace.device), last.clamp(min=0)]
    heading = torch.atan2(chosen[:, 1], chosen[:, 0])
    moving = (last >= 0) & (chosen.norm(dim=-1) > min_speed)
    return torch.where(moving, heading, torch.full_like(heading, float("nan")))


def filter_candidates(
    edges: CandidateEdges,
    successor_position: Tensor,
    candidate_position: Tensor,
    successor_heading: Tensor | None = None,
    max_distance: float | None = None,
    field_of_view: float | None = None,
) -> CandidateEdges:
    """Keep the candidates within ``max_distance`` and within the successor's field of view.

    Appendix Table 10: candidates within 20 m (L2) and ``[-90°, 90°]`` of the successor's heading.
    A static successor (heading NaN) has no field of view: only the distance rule applies to it.

    Args:
        edges: pairs to filter.
        successor_position: ``[S, 2]`` current positions.
        candidate_position: ``[C, 2]`` current positions.
        successor_heading: ``[S]`` radians (NaN = unknown), needed when ``field_of_view`` is set.
        max_distance: metres, or ``None``.
        field_of_view: full opening angle in radians (``math.pi`` for ``[-90°, 90°]``), or ``None``.
    """
    if max_distance is None and field_of_view is None:
        return edges
    rel = candidate_position[edges.candidate_index] - successor_position[edges.successor_index]
    keep = ~torch.isnan(rel).any(dim=-1)  # a candidate never observed has no position
    if max_distance is not None:
        keep &= rel.norm(dim=-1) <= max_distance
    if field_of_view is not None:
        if successor_heading is None:
            raise InputError("filter_candidates: field_of_view needs successor_heading [S]")
        heading = successor_heading[edges.successor_index]
        bearing = torch.atan2(rel[:, 1], rel[:, 0])
        offset = torch.remainder(bearing - heading + torch.pi, 2 * torch.pi) - torch.pi
        inside = offset.abs() <= field_of_view / 2 + 1e-9
        keep &= inside | torch.isnan(heading) | (rel.norm(dim=-1) == 0)
    return edges.select(keep)
