"""``WorldDataset`` and ``collate_world``: world scenes to ``SceneBatch`` with the true predecessor ids."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from functools import partial
from typing import NamedTuple

import numpy as np
import torch

from pns_plugin.core.errors import InputTypeError
from pns_plugin.data.pedestrian.eth_ucy import SceneDataset, collate_scenes
from pns_plugin.data.types import SceneBatch
from pns_plugin.data.world.scene import World

__all__ = ["WorldItem", "WorldDataset", "collate_world"]


class WorldItem(NamedTuple):
    """One world scene: like ``SceneItem`` plus ``predecessor_ids [n_i, pred_len]`` (scene-local)."""

    positions: np.ndarray
    index: int
    scene_id: str
    predecessor_ids: np.ndarray


class WorldDataset(SceneDataset):
    """:class:`~pns_plugin.data.pedestrian.eth_ucy.SceneDataset` over a :class:`World` whose items also hold
    the scene-local predecessor ids; :attr:`collate_fn` is :func:`collate_world`. Its items are
    accepted by ``collate_scenes`` too (which ignores the ids)."""

    def __init__(self, world: World, name: str = "") -> None:
        if not isinstance(world, World):
            raise InputTypeError(f"WorldDataset needs a World, got {type(world).__name__}")
        super().__init__(world, name)

    def __getitem__(self, index: int) -> WorldItem:
        item = super().__getitem__(index)
        return WorldItem(
            item.positions, item.index, item.scene_id, self.windows.local_predecessor_ids(item.index)
        )

    @property
    def collate_fn(self):
        return partial(collate_world, obs_len=self.obs_len)


def collate_world(items: Sequence[WorldItem | tuple], obs_len: int = 8) -> SceneBatch:
    """``collate_scenes`` plus ``predecessor_ids`` (``[N, pred_len]`` long, batch-global, ``-1``
    for none) from the 4th element of each item (scene-local ids)."""
    batch = collate_scenes(items, obs_len=obs_len)
    parts, start = [], 0
    for it in items:
        n = np.asarray(it[0]).shape[0]
        ids = np.asarray(it[3], dtype=np.int64) if len(it) > 3 and it[3] is not None else None
        if ids is None:
            ids = np.full((n, batch.pred_len), -1, dtype=np.int64)
        parts.append(np.where(ids >= 0, ids + start, -1))
        start += n
    ids = torch.from_numpy(np.concatenate(parts, axis=0)) if parts else None
    return replace(batch, predecessor_ids=ids)




