"""The maths of ``pns probe``: nearest-trace distance d*, trivial tracers, and the cross-scene null pairing.

Everything here works on the flat successor→candidate pairs of :class:`~pns_plugin.core.edges.CandidateEdges`
with the geometry the PnS module gets (one frame per successor and its candidates), and calls the package's
own label code (:func:`~pns_plugin.core.labels.predecessor_labels`), so a probe measures what training uses.

Shapes: ``S`` successors, ``C`` candidate traces, ``E`` pairs, ``T_h`` observed and ``T_f`` future steps.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.errors import InputError
from pns_plugin.core.geometry import to_successor_frame
from pns_plugin.core.labels import last_valid, predecessor_labels, trace_distances

__all__ = [
    "nearest_trace_distance", "constant_velocity_future", "nearest_now", "nearest_ahead", "cv_eq8",
    "chance_hits", "label_stability", "null_partners", "cross_scene_pairs", "first_minimum",
]


def first_minimum(values: Tensor, edges: CandidateEdges) -> tuple[Tensor, Tensor]:
    """Per successor, the smallest of ``values [E, T]`` over its edges and the earliest edge attaining it.

    Returns:
        ``(minimum [S, T], edge [S, T])``: ``+inf`` and ``-1`` for a successor without a finite value.
    """
    if values.dim() == 1:
        m, e = first_minimum(values[:, None], edges)
        return m[:, 0], e[:, 0]
    num_succ, steps = edges.num_successors, values.shape[1]
    succ = edges.successor_index[:, None].expand(-1, steps)
    minimum = values.new_full((num_succ, steps), float("inf")).scatter_reduce_(0, succ, values, "amin")
    winner = (values == minimum.gather(0, succ)) & torch.isfinite(values)
    ids = torch.arange(edges.num_edges, device=values.device)[:, None].expand(-1, steps)
    big = torch.iinfo(torch.long).max
    first = torch.full((num_succ, steps), big, dtype=torch.long, device=values.device).scatter_reduce_(
        0, succ, torch.where(winner, ids, torch.full_like(ids, big)), "amin")
    return minimum, first.masked_fill(first == big, -1)


def nearest_trace_distance(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    distance: str = "l2",
    trace: str = "vertices",
) -> Tensor:
    """``d*[i, t] = min_p φ(Y_t^i, trace^p)``: the distance behind Eq. 8's label (the label is its arg-min).

    Args:
        edges, successor_future ``[S, T_f, 2]``, candidate_trace ``[C, T_h, 2]``, candidate_trace_mask
        ``[C, T_h]``: as for :func:`~pns_plugin.core.labels.trace_distances`.
        distance: φ, ``"l2"`` or ``"l1"``.
        trace: ``"vertices"`` (the paper's rule) or ``"polyline"`` (the extension).

    Returns:
        ``[S, T_f]``, ``+inf`` for a successor without a candidate.
    """
    d = trace_distances(edges, successor_future, candidate_trace, candidate_trace_mask, distance, trace)
    return first_minimum(d, edges)[0]


def constant_velocity_future(trace: Tensor, trace_mask: Tensor | None, num_steps: int) -> Tensor:
    """``[S, T_f, 2]`` the constant-velocity extrapolation of each observed trace ``[S, T_h, 2]``.

    ``Ŷ_t = X_last + t · v`` (``t = 1 … T_f``) with ``X_last`` the last valid observation and ``v`` the last
    observed displacement per step: ``(X_last − X_prev) / (steps between them)`` for the two last valid
    observations, zero with fewer than two. A trace with no valid observation gives NaN.
    """
    s, t_h = trace.shape[:2]
    mask = torch.ones(s, t_h, dtype=torch.bool, device=trace.device) if trace_mask is None else trace_mask.bool()
    steps = torch.arange(t_h, device=trace.device).expand(s, -1)
    last = torch.where(mask, steps, torch.full_like(steps, -1)).amax(1)
    prev = torch.where(mask & (steps < last[:, None]), steps, torch.full_like(steps, -1)).amax(1)
    rows = torch.arange(s, device=trace.device)
    here = last_valid(trace, mask)
    before = trace[rows, prev.clamp(min=0)]
    gap = (last - prev).clamp(min=1).to(trace.dtype)[:, None]
    velocity = torch.where((prev >= 0)[:, None], (here - before) / gap, torch.zeros_like(here))
    t = torch.arange(1, num_steps + 1, device=trace.device, dtype=trace.dtype)
    return here[:, None] + t[None, :, None] * velocity[:, None]


def _current_distance(edges: CandidateEdges, successor_position: Tensor, candidate_position: Tensor) -> Tensor:
    """``[E]`` L2 distance between the pairs' current positions, ``+inf`` where a position is NaN."""
    rel = candidate_position[edges.candidate_index] - successor_position[edges.successor_index]
    d = rel.norm(dim=-1)
    return torch.where(torch.isnan(d), torch.full_like(d, float("inf")), d)


def nearest_now(edges: CandidateEdges, successor_position: Tensor, candidate_position: Tensor) -> Tensor:
    """``[S]`` trivial tracer: the edge of the candidate nearest to the successor *now* (L2 between the
    current positions ``[S, 2]`` and ``[C, 2]``; ties: earliest edge; ``-1`` without a candidate)."""
    return first_minimum(_current_distance(edges, successor_position, candidate_position), edges)[1]


def nearest_ahead(edges: CandidateEdges, successor_position: Tensor, successor_heading: Tensor,
                  candidate_position: Tensor) -> Tensor:
    """``[S]`` trivial tracer: the nearest candidate *ahead* along the successor's heading.

    A candidate is ahead when its current position has a positive component along the heading
    (``successor_heading [S]`` radians). A successor with no candidate ahead, or no heading (NaN: it
    stands still), gets :func:`nearest_now`'s answer.
    """
    rel = candidate_position[edges.candidate_index] - successor_position[edges.successor_index]
    h = successor_heading[edges.successor_index]
    along = rel[:, 0] * torch.cos(h) + rel[:, 1] * torch.sin(h)
    d = _current_distance(edges, successor_position, candidate_position)
    ahead = torch.where(along > 0, d, torch.full_like(d, float("inf")))
    chosen = first_minimum(ahead, edges)[1]
    return torch.where(chosen >= 0, chosen, nearest_now(edges, successor_position, candidate_position))


def cv_eq8(edges: CandidateEdges, successor_trace: Tensor, successor_trace_mask: Tensor | None,
           candidate_trace: Tensor, candidate_trace_mask: Tensor | None, num_steps: int, distance: str = "l2",
           trace: str = "vertices", max_distance: float | None = None) -> Tensor:
    """``[S, T_f]`` trivial tracer "CV-Eq.8": Eq. 8 (:func:`~pns_plugin.core.labels.predecessor_labels`,
    the package's label code) applied to the successor's constant-velocity extrapolation
    (:func:`constant_velocity_future`) instead of its true future; observed data only."""
    cv = constant_velocity_future(successor_trace, successor_trace_mask, num_steps)
    cv = torch.nan_to_num(cv, nan=float("inf"))  # a successor never observed: no label
    return predecessor_labels(edges, cv, candidate_trace, candidate_trace_mask, None, distance, max_distance,
                              trace=trace)


def chance_hits(edges: CandidateEdges, labels: Tensor) -> tuple[float, int]:
    """``(expected hits, labelled steps)`` of the chance tracer: a labelled step of successor ``i`` is hit
    with probability ``1 / deg(i)`` (``labels [S, T_f]``, ``-1`` = unlabelled)."""
    degree = edges.degree().to(torch.float64)
    labelled = labels >= 0
    per = torch.where(degree > 0, 1.0 / degree.clamp(min=1), torch.zeros_like(degree))
    return float((labelled.sum(1).to(torch.float64) * per).sum()), int(labelled.sum())


def label_stability(labels: Tensor) -> tuple[int, int]:
    """``(same, counted)``: of the successors with at least two labelled steps (``labels [S, T_f]``), how many
    have the same label at their last labelled step as at their first (the last and first future steps
    when every step is labelled)."""
    labelled = labels >= 0
    steps = torch.arange(labels.shape[1], device=labels.device).expand_as(labels)
    first = torch.where(labelled, steps, torch.full_like(steps, labels.shape[1])).amin(1)
    last = torch.where(labelled, steps, torch.full_like(steps, -1)).amax(1)
    counted = labelled.sum(1) >= 2
    rows = torch.arange(labels.shape[0], device=labels.device)
    a = labels[rows, first.clamp(max=labels.shape[1] - 1)] if labels.shape[1] else labels.new_zeros(0)
    b = labels[rows, last.clamp(min=0)] if labels.shape[1] else labels.new_zeros(0)
    return int((counted & (a == b)).sum()), int(counted.sum())


def null_partners(scene: Tensor, eligible: Tensor, shift: int | None = None) -> Tensor:
    """``[S]`` a deterministic partner for each eligible successor, from *another* scene; ``-1`` for the rest.

    The ``M`` eligible successors (``eligible [S]`` bool), in their order, are paired ``k → (k + shift) mod M``
    (default ``shift = M // 2``); a partner from the successor's own scene (``scene [S]`` long) is replaced
    by the next eligible successor that is not, in the same cyclic order. ``-1`` when every eligible
    successor shares the scene. No random number is drawn: the same inputs give the same pairs.
    """
    if scene.shape != eligible.shape:
        raise InputError(f"null_partners: scene {list(scene.shape)} and eligible {list(eligible.shape)} differ")
    idx = eligible.nonzero(as_tuple=True)[0]
    m = idx.numel()
    partner = torch.full_like(scene, -1, dtype=torch.long)
    if m < 2:
        return partner
    shift = (m // 2 if shift is None else int(shift)) % m or 1
    own = scene[idx]
    chosen = torch.full((m,), -1, dtype=torch.long, device=scene.device)
    k = torch.arange(m, device=scene.device)
    for extra in range(m):  # usually one pass: a partner half the data away is almost never in the same scene
        open_ = chosen < 0
        if not bool(open_.any()):
            break
        cand = (k + shift + extra) % m
        ok = open_ & (own[cand] != own) & (cand != k)
        chosen = torch.where(ok, cand, chosen)
    partner[idx] = torch.where(chosen >= 0, idx[chosen.clamp(min=0)], torch.full_like(chosen, -1))
    return partner


def cross_scene_pairs(
    edges: CandidateEdges,
    partner: Tensor,
    origin: Tensor,
    heading: Tensor,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
) -> tuple[CandidateEdges, Tensor, Tensor, Tensor | None]:
    """The null of ``pns probe``: each successor's future with its *partner's* candidates, both in their own
    heading-aligned frames.

    Successor ``i``'s frame is centred on ``origin[i]`` with ``+x`` along ``heading[i]``
    (:func:`~pns_plugin.core.geometry.to_successor_frame`). The future of ``i`` is moved into ``i``'s frame,
    the candidates of ``j = partner[i]`` into ``j``'s, and ``i`` gets them as its candidates: the same
    "agents around you" as ``j`` saw, without the arrangement of ``i``'s own scene.

    Args:
        edges: the real pairs (``S`` successors, ``C`` candidates).
        partner: ``[S]`` long (``-1``: no partner; the successor gets no pair).
        origin: ``[S, 2]``; heading: ``[S]`` radians (finite).
        successor_future: ``[S, T_f, 2]``; candidate_trace ``[C, T_h, 2]``; candidate_trace_mask ``[C, T_h]``.

    Returns:
        ``(pairs, future [S, T_f, 2], traces [P, T_h, 2], masks [P, T_h] | None)``: ``pairs`` from the ``S``
        successors to ``P`` per-pair traces (each pair its own trace row, already in the frame).
    """
    order = torch.argsort(edges.successor_index, stable=True)
    succ_sorted, cand_sorted = edges.successor_index[order], edges.candidate_index[order]
    degree = edges.degree()
    start = torch.cumsum(degree, 0) - degree
    has = partner >= 0
    part = partner.clamp(min=0)
    count = torch.where(has, degree[part], torch.zeros_like(degree))  # pairs of each successor
    total = int(count.sum())
    succ = torch.arange(edges.num_successors, device=partner.device).repeat_interleave(count, output_size=total)
    offset = torch.arange(total, device=partner.device) - (torch.cumsum(count, 0) - count).repeat_interleave(
        count, output_size=total)
    source = cand_sorted[start[part[succ]] + offset]  # the partner's candidates, in its edge order
    del succ_sorted
    future = to_successor_frame(successor_future, origin, heading)
    j = part[succ]
    traces = to_successor_frame(candidate_trace[source], origin[j], heading[j])
    masks = candidate_trace_mask[source] if candidate_trace_mask is not None else None
    pairs = CandidateEdges(succ, torch.arange(total, device=partner.device), edges.num_successors, total)
    return pairs, future, traces, masks
