"""The generated world as two catalog datasets: ``world`` (scene batches, GATraj) and ``world_targets``
(one target-centric sample per agent, LAformer)."""

from __future__ import annotations

from pns_plugin.data.catalog import DatasetEntry
from pns_plugin.data.errors import DataError, InvalidChoiceError
from pns_plugin.data.world.config import WorldConfig
from pns_plugin.data.world.dataset import WorldDataset
from pns_plugin.data.world.generator import make_world_splits
from pns_plugin.data.world.scene import World

__all__ = ["world_split", "WORLD", "WORLD_TARGETS"]


def world_split(spec, split: str) -> World:
    """The generated world's split of ``spec`` (``world`` and ``world_targets``): the training split has
    ``WorldConfig.num_scenes`` scenes, val and test ``spec.eval_scenes`` (default a fifth of that)."""
    try:
        cfg = WorldConfig(**{"seed": spec.seed, **spec.world})
    except (TypeError, ValueError) as exc:
        raise DataError(f"generated world: {exc}") from exc
    if split not in ("train", "val", "test"):
        raise InvalidChoiceError("split", split, ("train", "val", "test"), "the generated world")
    size = cfg.num_scenes if split == "train" else int(spec.eval_scenes or max(1, cfg.num_scenes // 5))
    return make_world_splits(cfg, sizes={split: size})[split]


def _horizon(spec) -> tuple[int, int]:
    return spec.world.get("obs_len", 8), spec.world.get("pred_len", 12)


def _target_samples(spec, split: str, progress: bool):
    from pns_plugin.data.world.targets import world_target_samples

    return world_target_samples(world_split(spec, split)), None


def _card(spec) -> dict:
    return {"generator": spec.world or "defaults", "seed": spec.seed}


#: ``DataSpec(dataset="world")``: scene batches of the generated world (GATraj). The world has a frame
#: (corridors are drawn in it), so no augmentation: rotating it would only slow learning down.
WORLD = DatasetEntry(
    name="world", kind="scene", load=lambda spec, split, progress: world_split(spec, split), horizon=_horizon,
    scene_dataset=WorldDataset, card=_card, description="the generated predecessor world (no download)",
)
#: ``DataSpec(dataset="world_targets")``: the same world as one target-centric sample per agent (LAformer).
WORLD_TARGETS = DatasetEntry(
    name="world_targets", kind="vehicle", load=_target_samples, horizon=_horizon, card=_card,
    description="the generated world as one target-centric sample per agent (LAformer)",
)
