"""Ground-truth predecessor labels (paper Eq. 8–9) and the candidate filter of appendix Table 10."""

from __future__ import annotations

import torch
from torch import Tensor

from .edges import CandidateEdges

__all__ = ["trace_distances", "predecessor_labels", "filter_candidates", "heading_from_trace", "last_valid"]


def _pairwise(diff: Tensor, distance: str) -> Tensor:
    if distance == "l2":
        return diff.norm(dim=-1)
    if distance == "l1":
        return diff.abs().sum(dim=-1)
    raise ValueError(f"distance must be 'l2' or 'l1', got {distance!r}")


def trace_distances(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    distance: str = "l2",
) -> Tensor:
    """φ between each future position of the successor and each candidate's observed trace.

    ``d[e, t] = min_τ φ(Y_t^i − X_τ^p)`` over the candidate's valid observed steps ``τ`` (the trace
    is the set of observed positions, as in LAformer's nearest-vertex rule).

    Args:
        edges: successor→candidate pairs.
        successor_future: ``[S, T_f, 2]`` ground-truth future positions ``Y``.
        candidate_trace: ``[C, T_h, 2]`` observed positions ``X̂`` (same frame as ``Y``).
        candidate_trace_mask: ``[C, T_h]`` bool valid observations, or ``None`` (all valid).
        distance: ``"l2"`` or ``"l1"``.

    Returns:
        ``[E, T_f]`` distances, ``+inf`` for a candidate with no valid observation.
    """
    y = successor_future[edges.successor_index]  # [E, T_f, 2]
    x = candidate_trace[edges.candidate_index]  # [E, T_h, 2]
    d = _pairwise(y[:, :, None, :] - x[:, None, :, :], distance)  # [E, T_f, T_h]
    if candidate_trace_mask is not None:
        valid = candidate_trace_mask[edges.candidate_index][:, None, :]
        d = d.masked_fill(~valid, float("inf"))
    return d.amin(dim=-1) if d.shape[-1] else d.new_full(d.shape[:2], float("inf"))


@torch.no_grad()
def predecessor_labels(
    edges: CandidateEdges,
    successor_future: Tensor,
    candidate_trace: Tensor,
    candidate_trace_mask: Tensor | None = None,
    future_mask: Tensor | None = None,
    distance: str = "l2",
    max_distance: float | None = None,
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

    Returns:
        ``[S, T_f]`` long: the *edge index* of the true predecessor, or ``-1`` where the step is
        masked (no candidate, invalid future step, or beyond ``max_distance``).
    """
    num_steps = successor_future.shape[1]
    if edges.num_edges == 0:
        return successor_future.new_full((edges.num_successors, num_steps), -1, dtype=torch.long)
    d = trace_distances(edges, successor_future, candidate_trace, candidate_trace_mask, distance)  # [E, T_f]
    succ = edges.successor_index[:, None].expand_as(d)
    seg_min = d.new_full((edges.num_successors, num_steps), float("inf"))
    seg_min = seg_min.scatter_reduce(0, succ, d, reduce="amin", include_self=True)  # [S, T_f]
    edge_id = torch.arange(edges.num_edges, device=d.device)[:, None].expand_as(d)
    is_min = (d == seg_min[edges.successor_index]) & torch.isfinite(d)
    big = edges.num_edges
    candidates = torch.where(is_min, edge_id, torch.full_like(edge_id, big))
    labels = torch.full((edges.num_successors, num_steps), big, dtype=torch.long, device=d.device)
    labels = labels.scatter_reduce(0, succ, candidates, reduce="amin", include_self=True)
    labels = labels.masked_fill(labels == big, -1)
    if max_distance is not None:
        labels = labels.masked_fill(seg_min > max_distance, -1)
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
            raise ValueError("filter_candidates: field_of_view needs successor_heading [S]")
        heading = successor_heading[edges.successor_index]
        bearing = torch.atan2(rel[:, 1], rel[:, 0])
        offset = torch.remainder(bearing - heading + torch.pi, 2 * torch.pi) - torch.pi
        inside = offset.abs() <= field_of_view / 2 + 1e-9
        keep &= inside | torch.isnan(heading) | (rel.norm(dim=-1) == 0)
    return edges.select(keep)
