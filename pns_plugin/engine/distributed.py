"""torch.distributed helpers: process group set-up, barriers, reductions of sums and counts, epochs."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import torch

from pns_plugin.core.errors import InputError


def dist_module():
    import torch.distributed as dist

    return dist if dist.is_available() and dist.is_initialized() else None


def init_distributed(device: torch.device) -> tuple[int, int]:
    """Initialise ``torch.distributed`` from torchrun's environment (NCCL for a CUDA ``device``, gloo
    otherwise); ``(rank, world_size)``. A group that is already initialised is reused."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if device.type == "cuda":
        torch.cuda.set_device(device)  # NCCL collectives (and object broadcasts) use the current device
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size()


def cleanup_distributed() -> None:
    """Wait for every rank, then destroy the process group (no-op outside ``torch.distributed``)."""
    dist = dist_module()
    if dist is not None:
        dist.barrier()
        dist.destroy_process_group()


def barrier() -> None:
    dist = dist_module()
    if dist is not None and dist.get_world_size() > 1:
        dist.barrier()


def reduce_device() -> torch.device:
    dist = dist_module()
    if dist is not None and dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def reduce_sums(sums: dict[str, float], count: int) -> tuple[dict[str, float], int]:
    """Sum ``sums`` (over the union of the ranks' keys) and ``count`` across ranks."""
    dist = dist_module()
    if dist is None or dist.get_world_size() == 1:
        return dict(sums), count
    gathered: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, sorted(sums))
    names = sorted({k for keys in gathered for k in keys})
    packed = torch.tensor([sums.get(k, 0.0) for k in names] + [float(count)], dtype=torch.float64,
                          device=reduce_device())
    dist.all_reduce(packed)
    values = packed.tolist()
    return dict(zip(names, values[:-1])), int(round(values[-1]))


def agreed_num_batches(loader: Iterable, cap: int | None) -> int | None:
    """Batches every rank takes this epoch: ``min(len(loader), cap)``, then the minimum over ranks
    (so no rank waits in a collective for a step the others never take)."""
    n = loader_length(loader)
    if cap is not None:
        n = cap if n is None else min(n, cap)
    dist = dist_module()
    if dist is None or dist.get_world_size() == 1:
        return n
    if n is None:
        raise InputError("distributed training needs a loader with a length (or --max-steps-per-epoch)")
    t = torch.tensor([n], dtype=torch.int64, device=reduce_device())
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return int(t.item())


def set_epoch(loader: Iterable, epoch: int) -> None:
    for obj in (getattr(loader, "batch_sampler", None), getattr(loader, "sampler", None), loader):
        if obj is not None and hasattr(obj, "set_epoch"):
            obj.set_epoch(epoch)
            return


def loader_length(loader: Iterable) -> int | None:
    """``len(loader)``, or ``None`` for a loader without a length."""
    try:
        return len(loader)  # type: ignore[arg-type]
    except TypeError:
        return None
