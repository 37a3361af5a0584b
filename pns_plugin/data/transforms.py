"""Training augmentations of the datasets' protocols, drawn from torch's global RNG (re-seeded per step)."""

from __future__ import annotations

import math

import torch

__all__ = ["StepRotation", "StepFlip", "train_transform"]


class StepRotation:
    """Random rotation of each scene, drawn from torch's global RNG (which the trainer re-seeds
    per step, so resumed runs draw the same angles)."""

    def __init__(self, max_angle: float = math.pi) -> None:
        self.max_angle = max_angle

    def __call__(self, batch):
        from pns_plugin.data.pedestrian.eth_ucy import rotate_scenes

        angles = torch.rand(batch.num_scenes, dtype=torch.float64) * self.max_angle
        return rotate_scenes(batch, angles)


class StepFlip:
    """LAformer's augmentation: mirror 50 % of the samples (x → −x), drawn from the global RNG."""

    def __call__(self, batch):
        flip = torch.rand(batch.batch_size, device=batch.agents.device) < 0.5
        sign = torch.ones(batch.batch_size, 1, device=batch.agents.device)
        sign[flip] = -1.0
        batch.agents = batch.agents.clone()
        batch.agents[..., 0] *= sign[:, :, None]
        batch.future = batch.future.clone()
        batch.future[..., 0] *= sign
        if batch.lanes is not None:
            batch.lanes = batch.lanes.clone()
            batch.lanes[..., 0] *= sign[:, :, None]
        return batch


def train_transform(spec):
    """The training augmentation of the dataset's protocol (GATraj rotation / LAformer flip / none)."""
    from pns_plugin.data.catalog import get_dataset

    augmentation = get_dataset(spec.dataset).augmentation
    if augmentation == "rotation":
        return StepRotation(math.pi)
    if augmentation == "flip":
        return StepFlip()
    return None
