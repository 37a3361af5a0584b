"""Process set-up of a run: the device, global seeding, per-step seeds and unwrapping DDP."""

from __future__ import annotations

import os
import random

import numpy as np
import torch
from torch import nn

__all__ = ["resolve_device", "seed_everything", "unwrap"]


def resolve_device(device: str = "auto") -> torch.device:
    """``"auto"`` → the local CUDA device when available, else CPU. ``"auto"`` and a bare ``"cuda"``
    are ``LOCAL_RANK`` aware (under torchrun each process takes its own GPU)."""
    if device == "auto":
        if not torch.cuda.is_available():
            return torch.device("cpu")
        device = "cuda"
    dev = torch.device(device)
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return dev


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def step_seed(seed: int, step: int, rank: int = 0) -> int:
    """Seed of global step ``step``; ranks of a DDP run draw different augmentations (rank 0 = the
    single-process seed)."""
    return (seed * 1_000_003 + step * 7919 + 12345 + rank * 1_000_000_007) % (2**63 - 1)


def unwrap(model: nn.Module) -> nn.Module:
    """The user's model inside a DistributedDataParallel wrapper (or the model itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model




