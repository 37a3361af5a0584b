"""Build a backbone (± PnS) from a plain, serialisable spec; the bundled backbones load lazily."""

from __future__ import annotations

import importlib
import inspect
import math
import numbers
from dataclasses import asdict, dataclass, field
from typing import Any

from torch import nn

from pns_plugin.attach import attach
from pns_plugin.core.config import PnSConfig
from pns_plugin.core.errors import ConfigError, InputError
from pns_plugin.core.flags import flag

__all__ = ["ModelSpec", "BACKBONES", "KWARG_RULES", "BackboneOptions", "DERIVED_KWARGS", "build_model",
           "register_backbone", "run_label", "check_backbone_kwargs", "model_num_modes"]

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


@dataclass
class BackboneOptions:
    """The backbone constructor arguments ``pns train`` sets, each with its flag (the rest keep the backbone's
    defaults). An option applies to the backbones its flag names; ``obs_len`` / ``pred_len`` come from the data
    (:data:`DERIVED_KWARGS`). ``None`` leaves the argument out of the model's kwargs."""

    hidden_dim: int = field(default=64, metadata=flag("--hidden-dim", "backbone width D"))
    num_modes: int | None = field(default=None, metadata=flag(
        "--num-modes", "modes (GATraj 20, LAformer 5 or 10)", backbone_default={"gatraj": 20, "laformer": 5}))
    published_attention: bool = field(default=False, metadata=flag(
        "--published-attention", "GATraj: reproduce the official degenerate interaction attention",
        backbones=("gatraj",)))
    loss_reduction: str | None = field(default=None, metadata=flag(
        "--loss-reduction", "GATraj: the Laplace NLL summed over x, y (sum_xy, the default) or averaged over agents x "
        "steps x (x, y) as the official code (official: half the regression weight)", choices=("sum_xy", "official"),
        backbones=("gatraj",)))
    use_map: bool = field(default=False, metadata=flag("--use-map", "LAformer: lanes + lane-aware module (+HD)",
                                                       backbones=("laformer",)))
    refinement: bool = field(default=False, metadata=flag("--refinement", "LAformer: stage-two motion refinement",
                                                          backbones=("laformer",)))
    lane_top_k: int | None = field(default=None, metadata=flag(
        "--lane-top-k", "LAformer+HD: lane segments kept per mode by the lane-aware scorer (default: the backbone's)",
        backbones=("laformer",)))


#: Backbone kwargs derived from the data (``backbone_horizon``), never flags.
DERIVED_KWARGS = ("obs_len", "pred_len")


#: Range rules of backbone constructor arguments, by argument name, for every backbone (the bundled ones and
#: those registered with :func:`register_backbone` that use the same names): ``("int", lo, hi)`` an integer
#: in ``[lo, hi]``; ``("float", lo, hi, lo_open)`` a finite number in ``[lo, hi]`` (``(lo, hi]`` when
#: ``lo_open``); ``("bool",)`` a bool. The upper bounds only keep nonsense (``hidden_dim`` 10**12) from
#: reaching torch; the parameter ceiling (:mod:`pns_plugin.engine.spec_checks`) bounds the model as a whole.
KWARG_RULES: dict[str, tuple] = {
    "hidden_dim": ("int", 1, 65536),
    "num_modes": ("int", 1, 10000),
    "obs_len": ("int", 1, 10000),
    "pred_len": ("int", 1, 10000),
    "num_heads": ("int", 1, 4096),
    "encoder_layers": ("int", 1, 1000),
    "pass_time": ("int", 1, 1000),
    "lane_top_k": ("int", 1, 4096),
    "lane_heads": ("int", 1, 4096),
    "map_layers": ("int", 1, 1000),
    "lane_attr_dim": ("int", 0, 4096),
    "noise_seed": ("int", 0, 2**63 - 1),
    "neighbor_threshold": ("float", 0.0, math.inf, True),
    "dropout": ("float", 0.0, 1.0, False),
    "lane_loss_weight": ("float", 0.0, math.inf, False),
    "published_attention": ("bool",),
    "use_map": ("bool",),
    "refinement": ("bool",),
}


def check_backbone_kwargs(backbone: str, kwargs: dict[str, Any]) -> None:
    """Raise :class:`ConfigError` naming the argument when a value of ``kwargs`` breaks :data:`KWARG_RULES`
    (a wrong type, a value out of range, NaN or infinity). Arguments without a rule are left to the
    backbone's constructor."""
    if not isinstance(kwargs, dict):
        raise ConfigError(f"{backbone} arguments must be a dict of name -> value, got {type(kwargs).__name__}")
    for name, value in kwargs.items():
        rule = KWARG_RULES.get(name)
        if rule is None:
            continue
        kind = rule[0]
        if kind == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{backbone} argument {name} must be true or false, got {value!r}")
            continue
        if kind == "int":
            _, lo, hi = rule
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
                raise ConfigError(f"{backbone} argument {name} must be an integer in [{lo}, {hi}], got {value!r}")
            continue
        _, lo, hi, lo_open = rule
        number = isinstance(value, numbers.Real) and not isinstance(value, bool)
        if not number or not math.isfinite(value) or not (lo < value if lo_open else lo <= value) or value > hi:
            where = f"({lo:g}, {hi:g}]" if lo_open else f"[{lo:g}, {hi:g}]"
            raise ConfigError(f"{backbone} argument {name} must be a finite number in {where}, got {value!r}")


def model_num_modes(spec: ModelSpec) -> int | None:
    """The number of modes the model of ``spec`` predicts: its ``num_modes`` argument, else the backbone
    constructor's default; ``None`` for a backbone without such an argument."""
    if "num_modes" in spec.kwargs:
        return int(spec.kwargs["num_modes"])
    try:
        default = inspect.signature(backbone_class(spec.backbone)).parameters["num_modes"].default
    except (KeyError, TypeError, ValueError):
        return None
    return int(default) if isinstance(default, int) and not isinstance(default, bool) else None


def backbone_class(name: str) -> type[nn.Module]:
    if name not in BACKBONES:
        raise InputError(f"unknown backbone {name!r}; available: {sorted(BACKBONES)}")
    module_name, _, cls_name = BACKBONES[name].partition(":")
    return getattr(importlib.import_module(module_name), cls_name)


def build_model(spec: ModelSpec) -> nn.Module:
    """Construct the backbone and, when ``spec.pns`` is set, attach PnS with that config.

    The arguments are checked first (:func:`check_backbone_kwargs`, then ``PnSConfig``'s validation), so a
    bad value is a :class:`ConfigError` naming it, not an error from deep inside torch."""
    cls = backbone_class(spec.backbone)
    check_backbone_kwargs(spec.backbone, spec.kwargs)
    pns = PnSConfig.from_dict(spec.pns) if spec.pns is not None else None
    try:
        model = cls(**spec.kwargs)
    except TypeError as exc:
        raise InputError(f"cannot build {spec.backbone} with {spec.kwargs}: {exc}") from exc
    if pns is not None:
        attach(model, pns)
    return model


def run_label(spec: ModelSpec, data=None) -> str:
    """``spec.label`` with the map named for what it is: ``+road map`` (not ``+HD``) when the data's map
    is the OpenStreetMap road graph (``DataSpec.map == "osm_navmap"``: road centre lines, not lanes)."""
    label = spec.label
    if data is not None and getattr(data, "map", None) == "osm_navmap":
        label = label.replace("+HD", "+road map")
    return label
