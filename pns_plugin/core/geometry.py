"""``RelativeTraceEncoder``: where a candidate's observed trace lies as seen from the successor."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pns_plugin.core.edges import CandidateEdges
from pns_plugin.core.labels import heading_from_trace, last_valid
from pns_plugin.core.tracer import mlp, reset_mlp

__all__ = ["to_successor_frame", "relative_trace_features", "RelativeTraceEncoder"]


def to_successor_frame(points: Tensor, origin: Tensor, heading: Tensor) -> Tensor:
    """Points in the frame centred on ``origin`` with ``+x`` along ``heading``.

    Args:
        points: ``[R, T, 2]``.
        origin: ``[R, 2]``.
        heading: ``[R]`` radians (0 = no rotation).

    Returns:
        ``[R, T, 2]``: ``Rot(-heading) (points - origin)``.
    """
    rel = points - origin[:, None]
    cos, sin = torch.cos(heading)[:, None], torch.sin(heading)[:, None]
    return torch.stack([cos * rel[..., 0] + sin * rel[..., 1], -sin * rel[..., 0] + cos * rel[..., 1]], dim=-1)


def relative_trace_features(
    edges: CandidateEdges,
    successor_trace: Tensor,
    candidate_trace: Tensor,
    successor_trace_mask: Tensor | None = None,
    candidate_trace_mask: Tensor | None = None,
    num_points: int = 4,
    scale: float = 10.0,
) -> Tensor:
    """The candidate's trace in the successor's frame, sampled at ``num_points`` points.

    The frame is centred on the successor's last valid position and rotated so that its heading
    (last observed displacement; no rotation when it is static) points along ``+x``. The points are
    taken evenly over the candidate's *valid* observations (masked steps are never read), and divided
    by ``scale``.

    Args:
        edges: pairs (``E``).
        successor_trace: ``[S, T_h, 2]``; candidate_trace: ``[C, T_h', 2]`` (same frame).
        successor_trace_mask, candidate_trace_mask: bool masks or ``None``.
        num_points: points per trace.
        scale: metres per unit.

    Returns:
        ``[E, 2 * num_points + 1]``: the points, then ``1`` (valid) or ``0`` (never observed).
    """
    origin = last_valid(successor_trace, successor_trace_mask)  # [S, 2]
    heading = torch.nan_to_num(heading_from_trace(successor_trace, successor_trace_mask), nan=0.0)
    c, t_h = candidate_trace.shape[:2]
    mask = candidate_trace_mask if candidate_trace_mask is not None else torch.ones(
        c, t_h, dtype=torch.bool, device=candidate_trace.device)
    rank = mask.long().cumsum(1) - 1  # rank of each valid step among the valid steps
    count = mask.sum(1)
    seen = count > 0
    frac = torch.linspace(0, 1, num_points, device=candidate_trace.device)
    want = (frac * (count.clamp(min=1) - 1)[:, None]).round().long()  # [C, P] ranks to sample
    hit = mask[:, None, :] & (rank[:, None, :] == want[:, :, None])  # [C, P, T_h]
    idx = hit.to(torch.uint8).argmax(-1)  # the valid step with that rank (never a masked step)
    points = candidate_trace.gather(1, idx[..., None].expand(-1, -1, 2))  # [C, P, 2]
    local = to_successor_frame(points[edges.candidate_index], origin[edges.successor_index],
                               heading[edges.successor_index])  # [E, P, 2]
    valid = seen[edges.candidate_index]
    local = torch.where(valid[:, None, None], local / scale, torch.zeros_like(local))
    return torch.cat([local.flatten(1), valid[:, None].to(local.dtype)], dim=1)


class RelativeTraceEncoder(nn.Module):
    """Embeds :func:`relative_trace_features` into a per-pair ``[E, D]`` added to ``h^p``.

    The paper scores predecessors from motion encodings ``h^p`` alone. Backbones whose encodings are
    translation-normalised (GATraj encodes each agent's own velocities) lose *where* a candidate's
    trace lies relative to the successor, which is exactly what following a predecessor needs; this
    encoder adds it back. It is on by default (``PnSConfig.relative_trace``) and can be switched
    off for the paper's exact formulation.

    Args:
        dim: ``D``.
        num_points: trace points used.
        scale: metres per unit of the input.
    """

    def __init__(self, dim: int, num_points: int = 4, scale: float = 10.0) -> None:
        super().__init__()
        self.num_points, self.scale = num_points, scale
        self.net = mlp(2 * num_points + 1, dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        reset_mlp(self.net)

    def forward(self, edges: CandidateEdges, successor_trace: Tensor, candidate_trace: Tensor,
                successor_trace_mask: Tensor | None = None, candidate_trace_mask: Tensor | None = None) -> Tensor:
        feats = relative_trace_features(edges, successor_trace, candidate_trace, successor_trace_mask,
                                        candidate_trace_mask, self.num_points, self.scale)
        return self.net(feats)
