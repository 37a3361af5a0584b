"""Specs checked before anything is built: a checkpoint's specs (types, ranges), the model's size, the world's memory.

Three checks, each cheap and allocation-free:

- :func:`estimate_parameters` / :func:`check_model_size`: the model of a :class:`~pns_plugin.engine.models.
  ModelSpec` is constructed on torch's ``meta`` device (shapes only: no storage is allocated and no random
  number is drawn), its parameters counted, and a model above :data:`PARAMETER_CEILING` refused with the
  field that makes it so large (``pns.top_k = 10**9`` makes the paper form's fusion layer 4·10^12 weights).
- :func:`estimate_world_bytes` / :func:`check_world_size`: the generated world's memory from its
  ``WorldConfig`` (scenes × the most agents a scene can hold × steps × :data:`WORLD_BYTES_PER_AGENT_STEP`),
  refused above :data:`WORLD_BYTES_CEILING`.
- :func:`checked_checkpoint_specs`: a checkpoint payload's ``model_spec`` / ``data_spec`` / ``model``
  entries validated (types, ranges, then the two bounds above) before a model or a world is built; every
  problem is a :class:`~pns_plugin.engine.checkpoint.CheckpointError` naming the file and the field.
"""

from __future__ import annotations

import os
from typing import Any

from pns_plugin.core.errors import ConfigError, PnSError

__all__ = ["PARAMETER_CEILING", "TRAINING_BYTES_PER_PARAMETER", "WORLD_BYTES_CEILING", "WORLD_BYTES_PER_AGENT_STEP",
           "estimate_parameters", "check_model_size", "estimate_world_bytes", "check_world_size",
           "checked_checkpoint_specs"]

#: The largest model (parameters) built from a spec: 250 M, about 1,000 times the bundled models at their
#: published sizes (GATraj 293 K, LAformer+HD 482 K); 4 GB of float32 weights, 16 GB to train.
PARAMETER_CEILING = 250_000_000
#: Bytes per parameter while training: the float32 weight, its gradient and Adam's two moments.
TRAINING_BYTES_PER_PARAMETER = 16
#: Generator memory per agent and step of a generated world (measured peak: about 185 bytes with the default
#: ``WorldConfig``; this bound is applied to the most agents a scene can hold, not the mean).
WORLD_BYTES_PER_AGENT_STEP = 200
#: The largest generated world (all splits together) a spec may ask for: 16 GiB.
WORLD_BYTES_CEILING = 16 * 2**30


def _gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB"


def estimate_parameters(spec) -> int | None:
    """The number of parameters of ``build_model(spec)``, counted on the ``meta`` device (nothing allocated,
    no random number drawn). ``None`` when the model cannot be constructed there (a backbone whose
    constructor needs real tensors); the arguments are validated first (:class:`ConfigError`)."""
    import torch

    from pns_plugin.engine.models import build_model

    try:
        with torch.device("meta"):
            model = build_model(spec)
    except PnSError:
        raise
    except Exception:  # noqa: BLE001 - a constructor that does not run on meta: no estimate
        return None
    return int(sum(p.numel() for p in model.parameters()))


def _size_fields(spec) -> list[tuple[str, str, Any]]:
    """``(label, section, key)`` of the integer fields of ``spec`` (backbone arguments and PnS settings)."""
    def integer(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    out = [(f"kwargs.{k}", "kwargs", k) for k, v in spec.kwargs.items() if integer(v)]
    if spec.pns is not None:
        out += [(f"pns.{k}", "pns", k) for k, v in spec.pns.items() if integer(v)]
    return out


def _culprits(spec, ceiling: int) -> list[str]:
    """The integer fields of ``spec`` that alone bring the model under ``ceiling`` when put back to their
    default (the fields that make it too large), as ``"pns.top_k = 1000000000"``."""
    import dataclasses

    from pns_plugin.core.config import PnSConfig
    from pns_plugin.engine.models import ModelSpec

    names = []
    for label, section, key in _size_fields(spec):
        value = getattr(spec, section)[key]
        if value <= 64:
            continue
        if section == "pns":
            default = {f.name: f.default for f in dataclasses.fields(PnSConfig)}.get(key)
            if not isinstance(default, int):
                default = None
            trial = ModelSpec(spec.backbone, dict(spec.kwargs), {**spec.pns, key: default})
        else:
            kwargs = {k: v for k, v in spec.kwargs.items() if k != key}
            trial = ModelSpec(spec.backbone, kwargs, spec.pns)
        try:
            smaller = estimate_parameters(trial)
        except PnSError:
            continue
        if smaller is not None and smaller <= ceiling:
            names.append(f"{label} = {value}")
    return names


def check_model_size(spec, ceiling: int = PARAMETER_CEILING) -> int | None:
    """Raise :class:`ConfigError` when the model of ``spec`` has more than ``ceiling`` parameters, naming the
    field that makes it so; returns the estimate (``None``: not estimable, not checked)."""
    n = estimate_parameters(spec)
    if n is None or n <= ceiling:
        return n
    culprits = _culprits(spec, ceiling)
    why = f" ({', '.join(culprits)})" if culprits else ""
    raise ConfigError(
        f"model {spec.label} would have {n:,} parameters{why}, {_gib(n * TRAINING_BYTES_PER_PARAMETER)} to train "
        f"({_gib(n * 4)} of float32 weights): above the ceiling of {ceiling:,} parameters "
        "(pns_plugin.engine.spec_checks.PARAMETER_CEILING)")


def _hi(value: Any) -> Any:
    return max(value) if isinstance(value, (list, tuple)) and value else value


def estimate_world_bytes(data) -> int | None:
    """A bound on the memory of the generated world of ``data`` (``world`` / ``world_targets``), all three
    splits; ``None`` for other datasets and for an invalid ``WorldConfig`` (refused by the data layer)."""
    if getattr(data, "dataset", None) not in ("world", "world_targets"):
        return None
    from pns_plugin.data.world.config import WorldConfig

    try:
        cfg = WorldConfig(**{"seed": data.seed, **dict(data.world)})
    except (TypeError, ValueError):
        return None  # an invalid world: the data layer names the field when it is built (before generating)
    scenes = int(cfg.num_scenes)
    eval_scenes = int(data.eval_scenes) if data.eval_scenes is not None else max(1, scenes // 5)
    agents = int(_hi(cfg.corridors_per_scene)) * int(_hi(cfg.agents_per_corridor)) + int(_hi(cfg.distractors))
    per_scene = agents * cfg.seq_len * WORLD_BYTES_PER_AGENT_STEP
    if data.dataset == "world_targets":  # one target-centric sample per agent, each holding the scene's agents
        per_scene *= 1 + agents
    return (scenes + 2 * eval_scenes) * per_scene


def check_world_size(data, ceiling: int = WORLD_BYTES_CEILING) -> int | None:
    """Raise :class:`ConfigError` when the generated world of ``data`` would need more than ``ceiling`` bytes
    (naming ``world.num_scenes`` / ``eval_scenes``); returns the estimate (``None`` for recorded data)."""
    n = estimate_world_bytes(data)
    if n is None or n <= ceiling:
        return n
    scenes = data.world.get("num_scenes", "default")
    also = f" and eval_scenes = {data.eval_scenes}" if data.eval_scenes is not None else ""
    raise ConfigError(
        f"data_spec.world.num_scenes = {scenes}{also}: the generated world would need about {_gib(n)}, "
        f"above the ceiling of {_gib(ceiling)} (pns_plugin.engine.spec_checks.WORLD_BYTES_CEILING)")


def _type_name(value: Any) -> str:
    return type(value).__name__


def checked_checkpoint_specs(path: str | os.PathLike, payload: dict[str, Any], weights: bool = True):
    """``(ModelSpec, DataSpec)`` of a ``pns train`` checkpoint payload, validated before anything is built.

    Checks, in order: ``model_spec`` and ``data_spec`` are present dicts; ``model_spec.backbone`` is a known
    backbone name, ``kwargs`` a dict of valid values (:func:`~pns_plugin.engine.models.check_backbone_kwargs`),
    ``pns`` ``None`` or valid ``PnSConfig`` fields; ``data_spec`` valid ``DataSpec`` fields; the model's size
    (:func:`check_model_size`) and the generated world's memory (:func:`check_world_size`); with ``weights``,
    ``model`` is a dict of tensors.

    Raises:
        CheckpointError: naming ``path`` and the field.
    """
    import torch

    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.checkpoint import CheckpointError
    from pns_plugin.engine.models import BACKBONES, ModelSpec, check_backbone_kwargs

    def fail(field: str, problem: str) -> CheckpointError:
        return CheckpointError(f"{path}: {field} {problem}")

    for key in ("model_spec", "data_spec"):
        if key not in payload:
            raise fail(key, "is missing: the checkpoint has no model/data spec (not written by `pns train`)")
        if not isinstance(payload[key], dict):
            raise fail(key, f"must be a dict, got a {_type_name(payload[key])}")
    ms = payload["model_spec"]
    backbone = ms.get("backbone")
    if not isinstance(backbone, str):
        raise fail("model_spec.backbone", f"must be a backbone name, got {backbone!r}")
    if backbone not in BACKBONES:
        raise fail("model_spec.backbone", f"names an unknown backbone {backbone!r}; available: {sorted(BACKBONES)}")
    kwargs = ms.get("kwargs") or {}
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise fail("model_spec.kwargs", f"must be a dict of argument name -> value, got {kwargs!r:.200}")
    try:
        check_backbone_kwargs(backbone, kwargs)
    except ConfigError as exc:
        raise fail("model_spec.kwargs", f"is invalid: {exc}") from None
    pns = ms.get("pns")
    if pns is not None:
        if not isinstance(pns, dict):
            raise fail("model_spec.pns", f"must be a dict of PnSConfig fields or None, got a {_type_name(pns)}")
        try:
            PnSConfig.from_dict(pns)
        except (PnSError, TypeError, ValueError) as exc:
            raise fail("model_spec.pns", f"is invalid: {' '.join(str(exc).split())}") from None
    spec = ModelSpec(backbone, dict(kwargs), pns)
    try:
        data = DataSpec.from_dict(payload["data_spec"])
    except (PnSError, TypeError, ValueError) as exc:
        raise fail("data_spec", f"is invalid: {' '.join(str(exc).split())}") from None
    if data.dataset in ("world", "world_targets"):
        from pns_plugin.data.world.config import WorldConfig

        try:
            WorldConfig(**{"seed": data.seed, **dict(data.world)})
        except (PnSError, TypeError, ValueError) as exc:
            raise fail("data_spec.world", f"is invalid: {' '.join(str(exc).split())}") from None
    try:
        check_world_size(data)
        check_model_size(spec)
    except ConfigError as exc:
        raise CheckpointError(f"{path}: {' '.join(str(exc).split())}") from None
    if weights:
        state = payload.get("model")
        if state is None:
            raise fail("model", "is missing: the checkpoint holds no weights")
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise fail("model", f"must be a state dict (parameter name -> tensor), got a {_type_name(state)}")
    return spec, data
