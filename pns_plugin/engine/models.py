"""Build a backbone (± PnS) from a plain, serialisable spec; the bundled backbones load lazily."""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass, field
from typing import Any

from torch import nn

from pns_plugin.attach import attach
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.errors import InputError

__all__ = ["ModelSpec", "BACKBONES", "build_model", "register_backbone", "run_label"]

#: name → ``"module:Class"``; imported only when a model is built (the core never imports PyG).
BACKBONES: dict[str, str] = {
    "gatraj": "pns_backbones.gatraj:GATraj",
    "laformer": "pns_backbones.laformer:LAformer",
}


def register_backbone(name: str, target: str) -> None:
    """Make ``name`` buildable by the CLI and checkpoints (``target`` is ``"package.module:Class"``)."""
    if ":" not in target:
        raise InputError(f"backbone target must look like 'package.module:Class', got {target!r}")
    BACKBONES[name] = target


@dataclass
class ModelSpec:
    """Everything needed to rebuild a model: stored in every checkpoint.

    Attributes:
        backbone: a key of :data:`BACKBONES`.
        kwargs: constructor arguments of the backbone.
        pns: ``PnSConfig`` fields when PnS is attached, ``None`` for the plain backbone.
    """

    backbone: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    pns: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelSpec:
        return cls(values["backbone"], dict(values.get("kwargs") or {}), values.get("pns"))

    @property
    def label(self) -> str:
        name = {"gatraj": "GATraj", "laformer": "LAformer"}.get(self.backbone, self.backbone)
        if self.kwargs.get("use_map"):
            name += "+HD"
        return name + ("+PnS" if self.pns is not None else "")


def backbone_class(name: str) -> type[nn.Module]:
    if name not in BACKBONES:
        raise InputError(f"unknown backbone {name!r}; available: {sorted(BACKBONES)}")
    module_name, _, cls_name = BACKBONES[name].partition(":")
    return getattr(importlib.import_module(module_name), cls_name)


def build_model(spec: ModelSpec) -> nn.Module:
    """Construct the backbone and, when ``spec.pns`` is set, attach PnS with that config."""
    cls = backbone_class(spec.backbone)
    try:
        model = cls(**spec.kwargs)
    except TypeError as exc:
        raise InputError(f"cannot build {spec.backbone} with {spec.kwargs}: {exc}") from exc
    if spec.pns is not None:
        attach(model, PnSConfig.from_dict(spec.pns))
    return model


def run_label(spec: ModelSpec, data=None) -> str:
    """``spec.label`` with the map named for what it is: ``+road map`` (not ``+HD``) when the data's map
    is the OpenStreetMap road graph (``DataSpec.map == "osm_navmap"``: road centre lines, not lanes)."""
    label = spec.label
    if data is not None and getattr(data, "map", None) == "osm_navmap":
        label = label.replace("+HD", "+road map")
    return label
