"""Laplace mixture-density loss shared by GATraj and LAformer (HiVT-style winner-takes-all).

Layout everywhere in this project: ``loc, scale [N, M, T, 2]`` (agent, mode, step, xy) and mode
logits ``pi [N, M]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from pns_plugin.core.errors import InputError

__all__ = ["laplace_nll", "best_mode", "soft_target_cross_entropy", "mdn_loss"]


def laplace_nll(loc: Tensor, scale: Tensor, target: Tensor) -> Tensor:
    """Per-step negative log-likelihood of independent x/y Laplace distributions.

    ``-log p(y | μ, b) = Σ_xy [log(2b) + |y − μ| / b]``.

    Args:
        loc: ``[..., T, 2]``.
        scale: ``[..., T, 2]`` (> 0).
        target: ``[..., T, 2]``.

    Returns:
        ``[..., T]``.
    """
    return (torch.log(2 * scale) + (target - loc).abs() / scale).sum(-1)


def _masked_mean_l2(loc: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
    err = (loc - target[:, None]).norm(dim=-1)  # [N, M, T]
    if mask is None:
        return err.mean(-1)
    m = mask[:, None].to(err.dtype)
    return (err * m).sum(-1) / m.sum(-1).clamp(min=1)


def best_mode(loc: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """``[N]`` index of the mode with the smallest average L2 error (ADE) to the ground truth."""
    return _masked_mean_l2(loc, target, mask).argmin(dim=1)


def soft_target_cross_entropy(pi: Tensor, target_probs: Tensor) -> Tensor:
    """``[N]`` cross-entropy ``−Σ_m q_m log softmax(π)_m`` with a soft target ``q``."""
    return -(target_probs * F.log_softmax(pi, dim=-1)).sum(-1)


def mdn_loss(
    loc: Tensor,
    scale: Tensor,
    pi: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    step_reduction: str = "mean",
    coord_reduction: str = "sum",
) -> dict[str, Tensor]:
    """``L_NLL + L_cls`` of the paper (Eq. 8–9 context, HiVT's recipe).

    The regression term is the Laplace NLL of the best mode ``m*`` (minimum ADE); the
    classification term is a soft-target CE with ``q = softmax(−ADE_m)`` (detached).

    Args:
        loc: ``[N, M, T, 2]``.
        scale: ``[N, M, T, 2]``.
        pi: ``[N, M]`` mode logits.
        target: ``[N, T, 2]``.
        mask: ``[N, T]`` bool valid steps, or ``None``.
        step_reduction: ``"mean"`` over valid steps (paper's ``1/t_f Σ_t``, GATraj) or ``"sum"``
            (LAformer's effective reduction).
        coord_reduction: ``"sum"`` of the per-coordinate NLL over ``(x, y)`` (HiVT, our default) or
            ``"mean"`` over them (the official GATraj ``mdn_loss``: the NLL averaged over
            ``N × T × 2``, so its regression term is half of ``"sum"``'s).

    Returns:
        dict with ``reg`` and ``cls`` (means over agents) and ``loss = reg + cls``.
    """
    n = loc.shape[0]
    ade = _masked_mean_l2(loc.detach(), target, mask)  # [N, M]
    best = ade.argmin(dim=1)
    idx = torch.arange(n, device=loc.device)
    nll = laplace_nll(loc[idx, best], scale[idx, best], target)  # [N, T]
    if mask is None:
        mask = torch.ones(nll.shape, dtype=torch.bool, device=nll.device)
    m = mask.to(nll.dtype)
    if step_reduction == "mean":
        reg = (nll * m).sum(-1) / m.sum(-1).clamp(min=1)
    elif step_reduction == "sum":
        reg = (nll * m).sum(-1)
    else:
        raise InputError(f"step_reduction must be 'mean' or 'sum', got {step_reduction!r}")
    if coord_reduction == "mean":
        reg = reg / 2
    elif coord_reduction != "sum":
        raise InputError(f"coord_reduction must be 'sum' or 'mean', got {coord_reduction!r}")
    cls = soft_target_cross_entropy(pi, F.softmax(-ade, dim=-1))
    reg, cls = reg.mean() if n else loc.sum() * 0, cls.mean() if n else pi.sum() * 0
    return {"reg": reg, "cls": cls, "loss": reg + cls}
