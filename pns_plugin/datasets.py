"""Dataset registry for the commands: one ``DataSpec`` → loaders, augmentation and a protocol card."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch.utils.data import DataLoader

__all__ = ["DataSpec", "DATASETS", "build_loader", "world_split", "train_transform", "protocol_card",
           "backbone_horizon"]

#: dataset name → the batch type its loaders produce.
DATASETS = {
    "eth_ucy": "scene",
    "world": "scene",
    "world_targets": "vehicle",
    "argoverse1": "vehicle",
    "argoverse2": "vehicle",
    "nuscenes": "vehicle",
}


@dataclass
class DataSpec:
    """Which data a run uses; stored in checkpoints so ``pns eval`` rebuilds the same split.

    Args:
        dataset: a key of :data:`DATASETS`.
        subset: ETH/UCY held-out scene (``eth``, ``hotel``, ``zara1``, ``zara2``, ``univ``).
        protocol: ETH/UCY protocol, ``"gatraj"`` (SR-LSTM files, leave-one-out) or ``"sgan"``.
        data_root: data folder (default ``$PNS_DATA_ROOT``).
        batch_size: scenes (pedestrians) or samples (vehicles) per batch.
        min_agents: ETH/UCY: 1 keeps single-agent windows (GATraj), 2 drops them.
        rate_hz: Argoverse 1 sampling rate, 10 (native) or 2 (nuScenes-like).
        limit: use at most this many sequences per split (vehicle data; quick runs).
        world: overrides of the generated world's ``WorldConfig`` (``world``: scene batches for
            GATraj; ``world_targets``: the same world as one target-centric sample per agent, for
            LAformer).
        eval_scenes: scenes of the generated world's val and test splits (default: a fifth of the
            training scenes; more scenes measure a short run's metrics with less noise).
        nuscenes_version: nuScenes table version (``v1.0-trainval`` / ``v1.0-mini``).
        num_workers: DataLoader workers.
        seed: shuffling seed.
    """

    dataset: str = "eth_ucy"
    subset: str | None = "zara2"
    protocol: str = "gatraj"
    data_root: str | None = None
    batch_size: int = 32
    min_agents: int = 1
    rate_hz: int = 10
    limit: int | None = None
    world: dict[str, Any] = field(default_factory=dict)
    eval_scenes: int | None = None
    nuscenes_version: str = "v1.0-trainval"
    num_workers: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.dataset not in DATASETS:
            from .data.errors import InvalidChoiceError  # a DataError, hence also a ValueError

            raise InvalidChoiceError("dataset", self.dataset, sorted(DATASETS))
        if int(self.batch_size) < 1:
            from .data.errors import DataError

            raise DataError(f"batch size must be >= 1, got {self.batch_size}")
        if self.eval_scenes is not None and int(self.eval_scenes) < 1:
            from .data.errors import DataError

            raise DataError(f"eval_scenes must be >= 1, got {self.eval_scenes}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> DataSpec:
        return cls(**values)

    @property
    def kind(self) -> str:
        return DATASETS[self.dataset]


def backbone_horizon(spec: DataSpec) -> tuple[int, int]:
    """``(obs_len, pred_len)`` of the dataset's protocol."""
    if spec.dataset in ("eth_ucy", "world", "world_targets"):
        return spec.world.get("obs_len", 8), spec.world.get("pred_len", 12)
    if spec.dataset == "nuscenes":
        return 5, 12
    if spec.rate_hz == 2:
        return 5, 6
    return 20, 30


# ---------------------------------------------------------------------------- scene data (pedestrians)
def _scene_windows(spec: DataSpec, split: str, progress: bool):
    if spec.dataset == "eth_ucy":
        from .data.eth_ucy import load_eth_ucy

        return load_eth_ucy(spec.subset, split, spec.protocol, spec.data_root, min_agents=spec.min_agents,
                            progress=progress)
    return world_split(spec, split)


def world_split(spec: DataSpec, split: str):
    """The generated world's split (``world`` and ``world_targets``)."""
    from .data.world import WorldConfig, make_world_splits

    try:
        cfg = WorldConfig(**{"seed": spec.seed, **spec.world})
    except (TypeError, ValueError) as exc:
        from .data.errors import DataError

        raise DataError(f"generated world: {exc}") from exc
    if split not in ("train", "val", "test"):
        from .data.errors import InvalidChoiceError

        raise InvalidChoiceError("split", split, ("train", "val", "test"), "the generated world")
    size = cfg.num_scenes if split == "train" else int(spec.eval_scenes or max(1, cfg.num_scenes // 5))
    return make_world_splits(cfg, sizes={split: size})[split]


def _vehicle_samples(spec: DataSpec, split: str, progress: bool) -> list:
    """The split's samples; skipped inputs are announced with their counts (a warning), and a split
    left with no sample at all is an :class:`~pns_plugin.data.errors.EmptySplitError`."""
    import warnings

    from .data.errors import EmptySplitError

    report = None
    if spec.dataset == "world_targets":
        from .data.world_targets import world_target_samples

        return world_target_samples(world_split(spec, split))
    if spec.dataset == "argoverse1":
        from .data.argoverse1 import load_argoverse1

        samples, report = load_argoverse1(split, spec.data_root, rate_hz=spec.rate_hz, progress=progress,
                                          limit=spec.limit)
    elif spec.dataset == "argoverse2":
        from .data.argoverse2 import load_argoverse2

        samples = load_argoverse2(spec.data_root)
    else:
        from .data.nuscenes import load_nuscenes
        from .data.roots import resolve_data_root

        samples, report = load_nuscenes(split, resolve_data_root(spec.data_root), version=spec.nuscenes_version,
                                        limit=spec.limit, progress=progress)
    if report is not None and report.num_skipped:
        first = next(iter(report.examples.values()), [""])[0]
        warnings.warn(f"{report.summary()}; first: {first}", stacklevel=3)
    if not samples:
        detail = f"no usable sample ({report.summary()})" if report is not None else "no usable sample"
        raise EmptySplitError(detail, split=split)
    return samples


def build_loader(
    spec: DataSpec,
    split: str,
    train: bool = False,
    rank: int = 0,
    world_size: int = 1,
    progress: bool = True,
) -> DataLoader:
    """A DataLoader over one split; training loaders reshuffle per epoch (``set_epoch``) and shard
    across ``world_size`` ranks; evaluation loaders keep the order (and shard without padding)."""
    if spec.kind == "scene":
        from .data.eth_ucy import SceneBatchSampler, SceneDataset

        windows = _scene_windows(spec, split, progress)
        if spec.dataset == "world":
            from .data.world import WorldDataset

            dataset = WorldDataset(windows, name=f"world/{split}")
        else:
            dataset = SceneDataset(windows, name=f"{spec.dataset}/{spec.subset}/{split}")
        if train:
            sampler = SceneBatchSampler(dataset, spec.batch_size, shuffle=True, seed=spec.seed,
                                        num_replicas=world_size, rank=rank)
        else:
            sampler = _EvalShardSampler(len(dataset), spec.batch_size, rank, world_size)
        loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=dataset.collate_fn,
                            num_workers=spec.num_workers)
        loader.windows = windows  # type: ignore[attr-defined]
        return loader
    from .data.vehicle import VehicleDataset, collate_vehicle

    samples = _vehicle_samples(spec, split, progress)
    dataset = VehicleDataset(samples)
    if train:
        from .data.eth_ucy import SceneBatchSampler

        sampler = SceneBatchSampler(dataset, spec.batch_size, shuffle=True, seed=spec.seed,
                                    num_replicas=world_size, rank=rank)
    else:
        sampler = _EvalShardSampler(len(dataset), spec.batch_size, rank, world_size)
    return DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_vehicle, num_workers=spec.num_workers)


class _EvalShardSampler(torch.utils.data.Sampler):
    """In-order batches of this rank's share of the items; every item is seen exactly once overall."""

    def __init__(self, n: int, batch_size: int, rank: int = 0, world_size: int = 1) -> None:
        self.indices = list(range(rank, n, world_size))
        self.batch_size = batch_size

    def __iter__(self):
        for i in range(0, len(self.indices), self.batch_size):
            yield self.indices[i : i + self.batch_size]

    def __len__(self) -> int:
        return math.ceil(len(self.indices) / self.batch_size)


class StepRotation:
    """Random rotation of each scene, drawn from torch's global RNG (which the trainer re-seeds
    per step, so resumed runs draw the same angles)."""

    def __init__(self, max_angle: float = math.pi) -> None:
        self.max_angle = max_angle

    def __call__(self, batch):
        from .data.eth_ucy import rotate_scenes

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


def train_transform(spec: DataSpec):
    """The training augmentation of the dataset's protocol (GATraj rotation / LAformer flip)."""
    if spec.dataset == "eth_ucy":
        return StepRotation(math.pi)
    if spec.dataset in ("world", "world_targets"):
        return None  # the generated world has a frame; rotating it would only slow learning down
    return StepFlip()


def protocol_card(spec: DataSpec, loader: DataLoader, split: str, rule: str, ks) -> dict[str, Any]:
    """A JSON-ready protocol card for an evaluation (dataset, split, counts, best-of-K rule, K)."""
    from .metrics import BEST_OF_K_RULES

    card: dict[str, Any]
    windows = getattr(loader, "windows", None)
    if spec.dataset == "eth_ucy" and windows is not None:
        from .data.protocol import card_for

        card = card_for(windows, protocol=spec.protocol, subset=spec.subset, split=split,
                        best_of_k_rule=BEST_OF_K_RULES[rule], k=max(ks), data_root=spec.data_root).to_dict()
    else:
        n = len(loader.dataset)  # type: ignore[arg-type]
        card = {"dataset": spec.dataset, "split": split, "num_samples": n}
        if windows is not None:
            card.update(num_windows=windows.num_windows, num_agents=windows.num_agents,
                        generator=spec.world or "defaults", seed=spec.seed)
        card.update(best_of_k_rule=BEST_OF_K_RULES[rule])
        if spec.dataset == "argoverse1":
            card.update(rate_hz=spec.rate_hz, split_rule="sha256(file name) mod 10: 0-6 train, 7 val, 8-9 test")
    card["ks"] = list(ks)
    return card
