"""Batch samplers shared by every dataset: shuffled, sharded training batches and in-order evaluation shards."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import torch
from torch.utils.data import Sampler

from pns_plugin.core.errors import InputError

__all__ = ["SceneBatchSampler", "EvalShardSampler"]


class SceneBatchSampler(Sampler[list[int]]):
    """Groups window indices into batches of ``batch_size`` scenes.

    The order is a permutation drawn from a ``torch.Generator`` seeded with ``seed + epoch`` (call
    :meth:`set_epoch` before each epoch); ``shuffle=False`` keeps the window order. With
    ``num_replicas > 1`` the permutation is padded (by wrapping around) to a multiple of
    ``num_replicas`` and replica ``rank`` takes every ``num_replicas``-th index, as
    ``torch.utils.data.DistributedSampler`` does, so all replicas get the same number of batches.
    Use it as ``DataLoader(dataset, batch_sampler=sampler, collate_fn=dataset.collate_fn)``.

    GATraj instead fixes one batch order for all epochs (``reshuffle_each_epoch=False`` gives that).
    """

    def __init__(
        self,
        data_source: Sequence | int,
        batch_size: int = 32,
        *,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
        num_replicas: int = 1,
        rank: int = 0,
        reshuffle_each_epoch: bool = True,
    ) -> None:
        if batch_size < 1:
            raise InputError(f"batch_size must be >= 1, got {batch_size}")
        if num_replicas < 1 or not 0 <= rank < num_replicas:
            raise InputError(
                f"need num_replicas >= 1 and 0 <= rank < num_replicas, got {num_replicas}, {rank}"
            )
        self.num_scenes = int(data_source) if isinstance(data_source, int) else len(data_source)
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self.seed = int(seed)
        self.drop_last = drop_last
        self.num_replicas = int(num_replicas)
        self.rank = int(rank)
        self.reshuffle_each_epoch = reshuffle_each_epoch
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    @property
    def num_samples(self) -> int:
        """Scenes this replica sees per epoch."""
        return math.ceil(self.num_scenes / self.num_replicas) if self.num_scenes else 0

    def _indices(self) -> list[int]:
        n = self.num_scenes
        if self.shuffle:
            g = torch.Generator()
            g.manual_seed(self.seed + (self.epoch if self.reshuffle_each_epoch else 0))
            order = torch.randperm(n, generator=g).tolist()
        else:
            order = list(range(n))
        if self.num_replicas > 1 and n:
            total = self.num_samples * self.num_replicas
            order = (order * math.ceil(total / n))[:total]
            order = order[self.rank : total : self.num_replicas]
        return order

    def __iter__(self) -> Iterator[list[int]]:
        order = self._indices()
        for i in range(0, len(order), self.batch_size):
            chunk = order[i : i + self.batch_size]
            if self.drop_last and len(chunk) < self.batch_size:
                return
            yield chunk

    def __len__(self) -> int:
        m = self.num_samples
        return m // self.batch_size if self.drop_last else math.ceil(m / self.batch_size)


class EvalShardSampler(Sampler[list[int]]):
    """In-order batches of this rank's share of the items; every item is seen exactly once overall."""

    def __init__(self, n: int, batch_size: int, rank: int = 0, world_size: int = 1) -> None:
        self.indices = list(range(rank, n, world_size))
        self.batch_size = batch_size

    def __iter__(self):
        for i in range(0, len(self.indices), self.batch_size):
            yield self.indices[i : i + self.batch_size]

    def __len__(self) -> int:
        return math.ceil(len(self.indices) / self.batch_size)
