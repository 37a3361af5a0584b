"""Displacement metrics (minADE_K, minFDE_K, miss rates) as batched tensors, with DDP-safe sums.

Best-of-K rules, stated on every protocol card:

- ``"per_agent"`` (GATraj, Trajectron++/AgentFormer tables): for each agent, ADE and FDE are
  each minimised independently over the K modes.
- ``"per_agent_fde"`` (HiVT/QCNet): one mode per agent, chosen by FDE; its ADE is reported.
- ``"per_scene"`` (Social-GAN): one mode index for the whole scene, the one minimising the sum of
  the scene's agents' errors (modes must be aligned across agents).

For nuScenes-style evaluation the top-K modes are first taken by predicted probability.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from pns_plugin.core.errors import InputError

__all__ = ["displacement_errors", "top_k_modes", "MetricAccumulator", "BEST_OF_K_RULES"]

BEST_OF_K_RULES = {
    "per_agent": "per agent, ADE and FDE minimised independently over the K modes (GATraj and LAformer rule)",
    "per_agent_fde": "per agent, the mode with the lowest FDE; its ADE reported (HiVT/QCNet)",
    "per_scene": "per scene, one mode index minimising the scene's summed error (Social-GAN)",
}


def top_k_modes(modes: Tensor, probs: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` most probable modes: ``[N, M, T, 2]``, ``[N, M]`` → ``[N, k, T, 2]``, ``[N, k]``."""
    k = min(k, modes.shape[1])
    order = probs.argsort(dim=1, descending=True, stable=True)[:, :k]
    idx = order[:, :, None, None].expand(-1, -1, *modes.shape[2:])
    return modes.gather(1, idx), probs.gather(1, order)


def displacement_errors(
    modes: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    rule: str = "per_agent",
    scene: Tensor | None = None,
    miss_threshold: float = 2.0,
) -> dict[str, Tensor]:
    """Per-agent best-of-K errors.

    Args:
        modes: ``[N, K, T, 2]`` predicted trajectories.
        target: ``[N, T, 2]`` ground truth.
        mask: ``[N, T]`` bool valid steps (the final step is the last valid one), or ``None``.
        rule: one of :data:`BEST_OF_K_RULES`.
        scene: ``[N]`` scene index of each agent, needed for ``"per_scene"``.
        miss_threshold: metres, for the miss rates.

    Returns:
        dict of ``[N]`` tensors: ``ade``, ``fde``, ``miss_fde`` (min final error > threshold,
        Argoverse-style), ``miss_max`` (every mode's max-over-time error ≥ threshold, nuScenes devkit).
        A NaN error counts as a miss in both.
    """
    bad = modes.dim() != 4 or target.dim() != 3
    if bad or modes.shape[0] != target.shape[0] or modes.shape[2:] != target.shape[1:]:
        raise InputError(
            f"displacement_errors: modes must be [N, K, T, 2] and target [N, T, 2], got "
            f"{list(modes.shape)} and {list(target.shape)}"
        )
    n, _, t, _ = modes.shape
    err = (modes - target[:, None]).norm(dim=-1)  # [N, K, T]
    if mask is None:
        mask = torch.ones(n, t, dtype=torch.bool, device=modes.device)
    m = mask[:, None].to(err.dtype)
    ade_k = (err * m).sum(-1) / m.sum(-1).clamp(min=1)  # [N, K]
    last = (torch.arange(t, device=modes.device) * mask).argmax(dim=1)  # last valid step
    fde_k = err.gather(2, last[:, None, None].expand(-1, err.shape[1], 1))[..., 0]  # [N, K]
    max_k = err.masked_fill(~mask[:, None], 0).amax(-1)  # [N, K]
    if rule == "per_agent":
        ade, fde = ade_k.amin(1), fde_k.amin(1)
    elif rule == "per_agent_fde":
        best = fde_k.argmin(1, keepdim=True)
        ade, fde = ade_k.gather(1, best)[:, 0], fde_k.gather(1, best)[:, 0]
    elif rule == "per_scene":
        if scene is None:
            raise InputError("displacement_errors: rule 'per_scene' needs the scene index [N]")
        num_scenes = int(scene.max()) + 1 if n else 0
        scene_ade = torch.zeros(num_scenes, ade_k.shape[1], device=modes.device, dtype=ade_k.dtype)
        scene_fde = torch.zeros_like(scene_ade)
        scene_ade.index_add_(0, scene, ade_k)
        scene_fde.index_add_(0, scene, fde_k)
        ade = ade_k.gather(1, scene_ade.argmin(1)[scene][:, None])[:, 0]
        fde = fde_k.gather(1, scene_fde.argmin(1)[scene][:, None])[:, 0]
    else:
        raise InputError(f"unknown best-of-K rule {rule!r}; valid: {sorted(BEST_OF_K_RULES)}")
    # Written as "not within the threshold" so that a NaN error is a miss, never a hit (``nan > t`` is False);
    # for finite errors ``~(x <= t)`` is ``x > t`` exactly.
    return {
        "ade": ade,
        "fde": fde,
        "miss_fde": (~(fde_k.amin(1) <= miss_threshold)).to(ade.dtype),
        "miss_max": (~(max_k.amin(1) < miss_threshold)).to(ade.dtype),
    }


@dataclass
class MetricAccumulator:
    """Sums of errors and counts over an evaluation, reducible across processes.

    ``update(name, values [N])`` adds ``values.sum()`` and ``N``; ``compute()`` divides. Under
    ``torch.distributed`` call :meth:`all_reduce` before ``compute`` (sums, not means of means).
    """

    sums: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def update(self, name: str, values: Tensor) -> None:
        values = values.detach()
        self.sums[name] = self.sums.get(name, 0.0) + float(values.double().sum())
        self.counts[name] = self.counts.get(name, 0) + int(values.numel())

    def add(self, name: str, total: float, count: int) -> None:
        self.sums[name] = self.sums.get(name, 0.0) + float(total)
        self.counts[name] = self.counts.get(name, 0) + int(count)

    def all_reduce(self) -> None:
        import torch.distributed as dist

        if not (dist.is_available() and dist.is_initialized()):
            return
        # The union of every rank's names: a rank whose shard is empty (or never saw a key) still
        # takes part with zeros instead of sending a tensor of another shape.
        gathered: list = [None] * dist.get_world_size()
        dist.all_gather_object(gathered, sorted(self.sums))
        names = sorted({k for keys in gathered for k in keys})
        for k in names:
            self.sums.setdefault(k, 0.0)
            self.counts.setdefault(k, 0)
        backend = dist.get_backend()
        device = torch.device("cuda", torch.cuda.current_device()) if backend == "nccl" else torch.device("cpu")
        packed = torch.tensor([[self.sums[k], self.counts[k]] for k in names], dtype=torch.float64, device=device)
        dist.all_reduce(packed)
        for k, (s, c) in zip(names, packed.tolist()):
            self.sums[k], self.counts[k] = s, int(round(c))

    def compute(self) -> dict[str, float]:
        return {k: self.sums[k] / self.counts[k] if self.counts[k] else float("nan") for k in sorted(self.sums)}
