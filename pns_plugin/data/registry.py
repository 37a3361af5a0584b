"""Loaders for a ``DataSpec``: the split of its registered dataset as a (sharded) ``DataLoader``."""

from __future__ import annotations

import warnings
from typing import Any

from torch.utils.data import DataLoader

from pns_plugin.data.catalog import get_dataset
from pns_plugin.data.errors import EmptySplitError
from pns_plugin.data.samplers import EvalShardSampler, SceneBatchSampler
from pns_plugin.data.spec import DataSpec

__all__ = ["build_loader", "load_split", "load_split_with_report", "skipped_fields", "backbone_horizon"]


def backbone_horizon(spec: DataSpec) -> tuple[int, int]:
    """``(obs_len, pred_len)`` of the dataset's protocol."""
    return get_dataset(spec.dataset).horizon(spec)


def load_split(spec: DataSpec, split: str, progress: bool = True) -> Any:
    """The split's windows (scene data) or samples (vehicle data): :func:`load_split_with_report` less its report."""
    return load_split_with_report(spec, split, progress)[0]


def load_split_with_report(spec: DataSpec, split: str, progress: bool = True) -> tuple[Any, Any]:
    """``(windows or samples, report)``: the split and the vehicle loader's
    :class:`~pns_plugin.data.vehicle.LoadReport` (``None`` for scene data and for loaders without one).

    Vehicle loaders' skips are announced with their counts (a warning naming the first one); a
    split left with no sample at all is an :class:`~pns_plugin.data.errors.EmptySplitError`.
    """
    entry = get_dataset(spec.dataset)
    if entry.kind == "scene":
        return entry.load(spec, split, progress), None
    samples, report = entry.load(spec, split, progress)
    if report is not None and report.num_skipped:
        first = next(iter(report.examples.values()), [""])[0]
        warnings.warn(f"{report.summary()}; first: {first}", stacklevel=2)
    if not samples:
        detail = "no usable sample"
        if report is not None:
            detail += f" ({report.summary()})"
            if report.num_skipped:
                detail += f"; first: {next(iter(report.examples.values()), [''])[0]}"
        raise EmptySplitError(detail, split=split)
    return samples, report


def skipped_fields(spec: DataSpec, report: Any) -> dict[str, dict]:
    """``{"skipped": {reason: count}, "skipped_inputs": {reason: [first names]}}`` of a split's load
    (names relative to the data root where they lie under it); both empty when nothing was skipped.

    Scene datasets skip nothing: the ETH/UCY readers raise on a bad file (it is never left out) and
    the generated world has no input files, so their report is ``None`` and both fields are empty.
    """
    if report is None:
        return {"skipped": {}, "skipped_inputs": {}}
    from pns_plugin.data.errors import DataRootError
    from pns_plugin.data.roots import resolve_data_root

    try:
        root = resolve_data_root(spec.data_root)
    except DataRootError:
        root = None
    return report.card_fields(root)


def build_loader(
    spec: DataSpec,
    split: str,
    train: bool = False,
    rank: int = 0,
    world_size: int = 1,
    progress: bool = True,
) -> DataLoader:
    """A DataLoader over one split; training loaders reshuffle per epoch (``set_epoch``) and shard
    across ``world_size`` ranks; evaluation loaders keep the order (and shard without padding).

    The loader carries ``split``, ``target_filter`` (``None``, or for a ``train`` split filtered
    by ``spec.min_target_displacement``: ``{"min_target_displacement", "span", "kept", "dropped"}``),
    ``skipped`` (``{reason: count}`` of the inputs the dataset's loader skipped) and ``skipped_inputs``
    (``{reason: [the first few input names]}``), see :func:`skipped_fields`.
    """
    entry = get_dataset(spec.dataset)
    data, report = load_split_with_report(spec, split, progress)
    target_filter = None
    if spec.min_target_displacement is not None:
        if entry.kind != "vehicle":
            from pns_plugin.data.errors import DataError

            raise DataError(f"min_target_displacement filters vehicle targets; {spec.dataset} is scene data")
        if split == "train":
            from pns_plugin.data.vehicle.moving import filter_moving_targets

            data, dropped = filter_moving_targets(data, float(spec.min_target_displacement),
                                                  spec.target_displacement_span)
            target_filter = {"min_target_displacement": float(spec.min_target_displacement),
                             "span": spec.target_displacement_span, "kept": len(data), "dropped": dropped}
            if not data:
                raise EmptySplitError(f"no training target moves >= {spec.min_target_displacement} m over the "
                                      f"{spec.target_displacement_span} ({dropped} dropped)", split=split)
    if entry.kind == "scene":
        from pns_plugin.data.pedestrian.eth_ucy import SceneDataset

        make = entry.scene_dataset or SceneDataset
        name = f"{spec.dataset}/{split}" if entry.scene_dataset else f"{spec.dataset}/{spec.subset}/{split}"
        dataset = make(data, name=name)
        collate = dataset.collate_fn
    else:
        from pns_plugin.data.vehicle.dataset import VehicleDataset, collate_vehicle

        dataset, collate = VehicleDataset(data), collate_vehicle
    if train:
        sampler = SceneBatchSampler(dataset, spec.batch_size, shuffle=True, seed=spec.seed,
                                    num_replicas=world_size, rank=rank)
    else:
        sampler = EvalShardSampler(len(dataset), spec.batch_size, rank, world_size)
    loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=collate, num_workers=spec.num_workers)
    if entry.kind == "scene":
        loader.windows = data  # type: ignore[attr-defined]
    loader.split = split  # type: ignore[attr-defined]
    loader.target_filter = target_filter  # type: ignore[attr-defined]
    fields = skipped_fields(spec, report)
    loader.skipped = fields["skipped"]  # type: ignore[attr-defined]
    loader.skipped_inputs = fields["skipped_inputs"]  # type: ignore[attr-defined]
    return loader
