"""``DataSpec``: which data a run uses (frozen; stored in every checkpoint)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from pns_plugin.core.flags import flag

__all__ = ["DataSpec", "TARGETS", "MAPS", "DEFAULT_MAP", "VAL_SCENES", "OMITTED_AT_DEFAULT"]

#: ``DataSpec.targets``: ``"focal"`` (the dataset's own focal/AGENT track) or ``"all"`` (every fully
#: observed vehicle is a training target in its own frame).
TARGETS = ("focal", "all")
#: ``DataSpec.map``: ``"hd"`` (the data's own lanes), ``"osm_navmap"`` (road centre lines) or ``None``.
MAPS = ("hd", "osm_navmap", None)
#: ``DataSpec.map`` when none is named: replaced by the dataset's ``DatasetEntry.default_map``
#: (``"hd"`` where the data has lanes; ``None`` for Argoverse 1, which has no HD map here).
DEFAULT_MAP = "default"
#: ``DataSpec.val_scenes``: ``"official"`` (the dataset's own split) or ``"carved"`` (nuscenes_scenarionet: a
#: validation split of whole mini_train scenes, ``nuscenes_scenarionet.CARVED_VAL_SCENES``).
VAL_SCENES = ("official", "carved")
#: Fields that :meth:`DataSpec.to_dict` leaves out while they hold this default, so that a spec stored before the
#: field existed keeps the same dict and every run its key (:meth:`DataSpec.from_dict` restores the default).
OMITTED_AT_DEFAULT: dict[str, Any] = {"val_scenes": "official"}


@dataclass(frozen=True)
class DataSpec:
    """Which data a run uses; stored in checkpoints so ``pns eval`` rebuilds the same split.

    Frozen: derive a variant with ``dataclasses.replace(spec, batch_size=8)``.

    Args:
        dataset: a registered dataset name (:func:`pns_plugin.data.catalog.dataset_names`).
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
        targets: vehicle data: ``"focal"`` (the dataset's focal track, the official protocol) or
            ``"all"`` (every fully observed vehicle is a target; for training on little data).
            Loaders that have no such choice ignore it.
        map: vehicle data: ``"hd"`` (the data's own lanes), ``"osm_navmap"`` (Argoverse 1 with the
            OpenStreetMap road graph: road centre lines, not lanes) or ``None`` (no map). Left out
            (:data:`DEFAULT_MAP`), it is the dataset's default: ``"hd"`` where the data has lanes,
            ``None`` for Argoverse 1 (where ``"hd"`` is an error: there is no HD map).
        min_target_displacement: vehicle data: keep as *training* targets only those that reach
            this many metres from their current position over ``target_displacement_span``
            (:mod:`pns_plugin.data.vehicle.moving`; ``None`` = every target). Validation and test
            are never filtered.
        target_displacement_span: ``"future"`` (the label; the evaluation stratum's rule) or
            ``"window"`` (observed + future: keeps cars that stop, drops cars that never move).
        val_fraction: ETH/UCY, GATraj protocol: carve a validation split from the training files,
            the last ``val_fraction`` of each file's frames (train keeps the frames before; test is
            unchanged). ``None``: the published protocol, which has no validation split.
        num_workers: DataLoader workers.
        seed: shuffling seed.
        val_scenes: nuscenes_scenarionet: ``"official"`` (the published mini split: val = test =
            mini_val) or ``"carved"`` (a deviation: val = the whole mini_train scene(s)
            :data:`~pns_plugin.data.vehicle.nuscenes_scenarionet.CARVED_VAL_SCENES`, train = the other
            mini_train scenes, test = mini_val), so that a run can select on validation without its test
            split. Left out of :meth:`to_dict` while ``"official"`` (run keys stay as they were).
    """

    # No ``choices`` on --dataset: an unknown name is a one-line ``pns: error:`` (InvalidChoiceError from DataSpec).
    dataset: str = field(default="eth_ucy", metadata=flag(
        "--dataset", "eth_ucy, world, world_targets (the world as one sample per agent, for LAformer), argoverse1, "
        "argoverse2, av2_sensor or nuscenes", write="always"))
    subset: str | None = field(default="zara2", metadata=flag(
        "--subset", "ETH/UCY held-out scene: eth, hotel, zara1, zara2, univ", reads=("eth_ucy",)))
    protocol: str = field(default="gatraj", metadata=flag("--protocol", "ETH/UCY protocol", choices=("gatraj", "sgan"),
                                                          reads=("eth_ucy",)))
    data_root: str | None = field(default=None, metadata=flag("--data-root", "data folder (default: $PNS_DATA_ROOT)"))
    batch_size: int = field(default=32, metadata=flag(
        "--batch-size", "scenes/samples per batch (default: backbone preset)", write="always", preset=True))
    min_agents: int = field(default=1, metadata=flag("--min-agents", "ETH/UCY: 2 drops single-agent windows",
                                                     reads=("eth_ucy",), minimum=1))
    rate_hz: int = field(default=10, metadata=flag("--rate-hz", "Argoverse 1 sampling rate", choices=(2, 10),
                                                   reads=("vehicle",)))
    limit: int | None = field(default=None, metadata=flag(
        "--limit", "at most this many vehicle sequences per split", minimum=1))
    world: dict[str, Any] = field(default_factory=dict, metadata=flag(
        "--world-scenes", "generated world: scenes in the train split", key="num_scenes", dest="world_scenes"))
    eval_scenes: int | None = field(default=None, metadata=flag(
        "--eval-scenes", "generated world: scenes of the val and test splits (default: a fifth of the train scenes)",
        minimum=1))
    nuscenes_version: str = field(default="v1.0-trainval", metadata=flag(
        "--nuscenes-version", "nuScenes table version for --dataset nuscenes (v1.0-trainval or v1.0-mini)"))
    targets: Literal["focal", "all"] = field(default="focal", metadata=flag(
        "--targets", "vehicle data: focal (the focal/AGENT track, the official protocol) or all (every fully observed "
        "vehicle is a target; av2_sensor is always all)", choices=("focal", "all"), reads=("vehicle",)))
    map: Literal["hd", "osm_navmap", "default"] | None = field(default=DEFAULT_MAP, metadata=flag(
        "--map", "vehicle data: hd (the data's own lanes), osm_navmap (Argoverse 1 + OpenStreetMap road centre lines, "
        "not lanes) or none (default: the dataset's own, hd where the data has lanes)",
        choices=("hd", "osm_navmap", "none"), off="none", reads=("vehicle",)))
    min_target_displacement: float | None = field(default=None, metadata=flag(
        "--min-target-displacement", "vehicle data: train only on targets that reach this distance from their current "
        "position over --target-displacement-span (val/test keep every target; default: all targets)",
        metavar="METRES"))
    target_displacement_span: Literal["future", "window"] = field(default="future", metadata=flag(
        "--target-displacement-span", "future: over the future (the label; the rule of the 'moving' evaluation "
        "stratum); window: over observed + future (keeps cars that stop, drops cars that never move)",
        choices=("future", "window")))
    val_fraction: float | None = field(default=None, metadata=flag(
        "--val-fraction", "ETH/UCY, GATraj protocol: carve a validation split, the last F of every training file's "
        "frames (train keeps the frames before; test unchanged; default: none, as published)", metavar="F"))
    num_workers: int = field(default=0, metadata=flag("--num-workers", "DataLoader workers", minimum=0))
    seed: int = field(default=0, metadata=flag("--seed", "shuffling seed (pns train: the run's --seed)", shared=True,
                                               minimum=0))
    val_scenes: Literal["official", "carved"] = field(default="official", metadata=flag(
        "--val-scenes", "nuscenes_scenarionet: official (val = test = mini_val, the published mini split) or carved "
        "(ours: val = one whole mini_train scene held out, nuscenes_scenarionet.CARVED_VAL_SCENES; train = the other "
        "mini_train scenes; test = mini_val)", choices=VAL_SCENES))

    def __post_init__(self) -> None:
        from pns_plugin.data.catalog import dataset_names
        from pns_plugin.data.errors import DataError, InvalidChoiceError

        names = dataset_names()
        if self.dataset not in names:
            raise InvalidChoiceError("dataset", self.dataset, sorted(names))
        if int(self.batch_size) < 1:
            raise DataError(f"batch size must be >= 1, got {self.batch_size}")
        if self.eval_scenes is not None and int(self.eval_scenes) < 1:
            raise DataError(f"eval_scenes must be >= 1, got {self.eval_scenes}")
        if self.targets not in TARGETS:
            raise InvalidChoiceError("targets", self.targets, TARGETS)
        if self.map == DEFAULT_MAP:
            from pns_plugin.data.catalog import get_dataset

            object.__setattr__(self, "map", get_dataset(self.dataset).default_map)
        if self.min_target_displacement is not None and not float(self.min_target_displacement) >= 0:
            raise DataError(f"min_target_displacement must be >= 0 metres or None, got {self.min_target_displacement}")
        if self.val_fraction is not None:
            if self.dataset != "eth_ucy" or self.protocol != "gatraj":
                raise DataError(f"val_fraction carves a validation split for eth_ucy's GATraj protocol only; "
                                f"{self.dataset} (protocol {self.protocol!r}) has its own splits")
            if not 0.0 < float(self.val_fraction) < 1.0:
                raise DataError(f"val_fraction must lie in (0, 1), got {self.val_fraction}")
        if self.val_scenes not in VAL_SCENES:
            raise InvalidChoiceError("val_scenes", self.val_scenes, VAL_SCENES)
        if self.val_scenes != "official" and self.dataset != "nuscenes_scenarionet":
            raise DataError(f"val_scenes={self.val_scenes!r} carves a validation split from nuscenes_scenarionet's "
                            f"mini_train scenes only; {self.dataset} has its own splits")
        if self.target_displacement_span not in ("future", "window"):
            raise InvalidChoiceError("target_displacement_span", self.target_displacement_span, ("future", "window"))
        if self.map not in MAPS:
            raise InvalidChoiceError("map", self.map, [m for m in MAPS if m is not None] + ["None"])

    def to_dict(self) -> dict[str, Any]:
        """Every field, except those of :data:`OMITTED_AT_DEFAULT` while they hold their default."""
        values = asdict(self)
        for name, default in OMITTED_AT_DEFAULT.items():
            if values.get(name) == default:
                del values[name]
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> DataSpec:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            from pns_plugin.data.errors import DataError

            raise DataError(f"unknown DataSpec field(s) {unknown}; valid fields: {sorted(known)}")
        return cls(**values)

    @property
    def kind(self) -> str:
        """``"scene"`` (pedestrian scene batches) or ``"vehicle"`` (target-centric samples)."""
        from pns_plugin.data.catalog import get_dataset

        return get_dataset(self.dataset).kind
