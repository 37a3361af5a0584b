"""The dataset catalog: dataset name → :class:`DatasetEntry` (its loader and protocol defaults).

A dataset is one module that defines a ``DatasetEntry``; the built-in ones are listed in
:data:`BUILTIN` as ``"module:ATTRIBUTE"`` and imported only when used (no dataset module, and so
no pyarrow or devkit, is imported to validate a name). Add your own at run time with
:func:`register_dataset`, or from another package through the entry-point group
``pns_plugin.datasets`` (``name = "package.module:ENTRY"``).
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from pns_plugin.core.errors import InputError, InputTypeError

__all__ = ["DatasetEntry", "BUILTIN", "ENTRY_POINT_GROUP", "register_dataset", "get_dataset", "dataset_names"]

#: Built-in datasets: name → ``"module:ATTRIBUTE"`` of their :class:`DatasetEntry`.
BUILTIN: dict[str, str] = {
    "eth_ucy": "pns_plugin.data.pedestrian.eth_ucy:DATASET",
    "world": "pns_plugin.data.world.entries:WORLD",
    "world_targets": "pns_plugin.data.world.entries:WORLD_TARGETS",
    "argoverse1": "pns_plugin.data.vehicle.argoverse1:DATASET",
    "argoverse2": "pns_plugin.data.vehicle.argoverse2:DATASET",
    "av2_sensor": "pns_plugin.data.vehicle.av2_sensor:DATASET",
    "nuscenes": "pns_plugin.data.vehicle.nuscenes:DATASET",
    "nuscenes_scenarionet": "pns_plugin.data.vehicle.nuscenes_scenarionet:DATASET",
}
#: Entry-point group through which other packages add datasets.
ENTRY_POINT_GROUP = "pns_plugin.datasets"

_registered: dict[str, DatasetEntry] = {}


@dataclass(frozen=True)
class DatasetEntry:
    """What a registered dataset provides to :func:`pns_plugin.data.registry.build_loader`.

    Attributes:
        name: the ``DataSpec.dataset`` value.
        kind: ``"scene"`` (``load`` returns a ``WindowSet``; batches are ``SceneBatch``) or
            ``"vehicle"`` (``load`` returns ``(samples, LoadReport | None)``; batches are ``VehicleBatch``).
        load: ``load(spec, split, progress)`` → the split's windows or samples.
        horizon: ``horizon(spec)`` → ``(obs_len, pred_len)`` of the dataset's protocol.
        augmentation: the training augmentation of its protocol: ``"rotation"`` (GATraj),
            ``"flip"`` (LAformer) or ``None``.
        scene_dataset: scene data only: ``scene_dataset(windows, name)`` → the torch ``Dataset``
            (default: :class:`~pns_plugin.data.pedestrian.eth_ucy.SceneDataset`).
        card: ``card(spec)`` → extra protocol-card fields (rates, split rules, data sizes).
        full_card: optional ``full_card(spec, windows, split, best_of_k_rule, k)`` → the whole card
            (ETH/UCY: dataset version and file checksums), in place of the generic one.
        description: one line for ``pns train --help`` and the docs.
        default_map: the ``DataSpec.map`` a spec gets when it names none: ``"hd"`` (the data's own
            lanes, where it has them) or ``None`` (Argoverse 1: no HD map here).
    """

    name: str
    kind: Literal["scene", "vehicle"]
    load: Callable[..., Any]
    horizon: Callable[[Any], tuple[int, int]]
    augmentation: Literal["rotation", "flip"] | None = None
    scene_dataset: Callable[..., Any] | None = None
    card: Callable[[Any], dict[str, Any]] | None = None
    full_card: Callable[..., dict[str, Any]] | None = None
    description: str = ""
    default_map: Literal["hd", "osm_navmap"] | None = "hd"

    def __post_init__(self) -> None:
        if self.kind not in ("scene", "vehicle"):
            raise InputError(f"DatasetEntry {self.name!r}: kind must be 'scene' or 'vehicle', got {self.kind!r}")
        if self.augmentation not in ("rotation", "flip", None):
            raise InputError(f"DatasetEntry {self.name!r}: augmentation must be 'rotation', 'flip' or None")


def register_dataset(entry: DatasetEntry, *, replace: bool = False) -> None:
    """Make ``entry.name`` usable in ``DataSpec(dataset=...)`` and ``pns train --dataset``."""
    if not isinstance(entry, DatasetEntry):
        raise InputTypeError(f"register_dataset expects a DatasetEntry, got {type(entry).__name__}")
    if not replace and entry.name in dataset_names():
        raise InputError(f"dataset {entry.name!r} is already registered; pass replace=True to override it")
    _registered[entry.name] = entry


def _plugin_targets() -> dict[str, str]:
    return {ep.name: ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def dataset_names() -> list[str]:
    """Every dataset name: built-in, registered at run time and from entry points."""
    return sorted({*BUILTIN, *_registered, *_plugin_targets()})


def get_dataset(name: str) -> DatasetEntry:
    """The :class:`DatasetEntry` of ``name`` (its module is imported on first use)."""
    if name in _registered:
        return _registered[name]
    target = BUILTIN.get(name) or _plugin_targets().get(name)
    if target is None:
        from pns_plugin.data.errors import InvalidChoiceError

        raise InvalidChoiceError("dataset", name, dataset_names())
    module_name, _, attr = target.partition(":")
    entry = getattr(importlib.import_module(module_name), attr)
    if not isinstance(entry, DatasetEntry) or entry.name != name:
        raise InputTypeError(f"{target} must be a DatasetEntry named {name!r}, got {entry!r}")
    return entry
