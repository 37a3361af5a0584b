"""The data of the reproductions: which ``DataSpec`` each table trains on, or why it cannot run here.

Every ``DataSpec`` is built by ``pns train``'s own argument parser (:mod:`pns_reproductions.commands`),
so a reproduction row trains on exactly the data ``pns train`` would.

**Table 2's datasets** (:data:`MAP_DATASETS`, one :class:`MapData` each): the paper's nuScenes
v1.0-trainval (only where the devkit tables are under the data root), and the small real sets with a
map that this repository ships: ``av2_sensor`` (HD lanes), ``nuscenes_scenarionet`` (nuScenes
v1.0-mini, HD lane chunks), ``argoverse2`` with ``targets="all"`` (HD lanes) and ``argoverse1``
(no HD map: its "+map" rows use ``map="osm_navmap"``, OpenStreetMap road centre lines, labelled
"road map", never "HD"). Within one dataset the map-free and the map rows train and evaluate on the
same samples in the same order: the map-free model has no lane module and never reads the lanes
(on Argoverse 1 the map-free rows use the map-free data, the runs Tables 5-8 share).

**Budgets** (:func:`dataset_budget`): ``--smoke`` runs one dataset's six rows in seconds (one epoch of
two batches of 8, on the first log / scene / scenario / 40 files of each split); the default budget
of each dataset is sized for this 2-core CPU from a timed one-epoch run (batch 16, 1 thread, the
machine shared with other jobs; :data:`EPOCH_SECONDS`). ``--paper-budget`` is the paper's 50 epochs,
batch 32. Estimated wall time of one run = epochs x epoch seconds (+ loading and evaluation, seconds);
of one dataset's whole plan, 3 seeds x (LAformer, +PnS paper / extended, +map, +map+PnS paper / extended),
one process at 1 thread:

============================  =========  ==============================  ==================  ==========
dataset                       epochs     steps per epoch (batch 16)      one run: free / map  whole plan
============================  =========  ==============================  ==================  ==========
av2_sensor                    10         84 (1,339 targets)              1 min / 23 min      ~3.6 h
nuscenes_scenarionet          4          135 (2,147 targets)             1 min / 30 min      ~4.7 h
argoverse2 (targets=all)      50         7 (107 targets)                 20 s / 3.5 min      ~40 min
argoverse1 (focal)            25         87 (1,382 AGENT tracks)         2 min / 13 min      ~2.1 h
argoverse1 (targets=all)      25         776 (12,414 targets)            16 min / 1.9 h      ~19 h
============================  =========  ==============================  ==================  ==========

The map rows cost 20-40x the map-free ones (lane encoder and lane-aware module over ~60-200 lane chunks
per sample); two datasets can run side by side on the two cores (separate processes, one ``--work-dir``).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from pns_reproductions.budgets import BUDGETS, Budget, resolve_budget
from pns_reproductions.commands import build_specs
from pns_reproductions.flags import data_root_or_none

__all__ = ["VEHICLE_PROTOCOL_AV1", "NOT_RUN_NO_NUSCENES", "NO_HD_MAP_AV1", "eth_ucy_available", "eth_data",
           "vehicle_data", "MapData", "MAP_DATASETS", "TABLE2_DATASETS", "EPOCH_SECONDS", "dataset_budget",
           "map_dataset_specs", "MINI_LABEL", "SMALL_DATA_WARNING", "estimated_run_seconds", "target_rule_parts"]

VEHICLE_PROTOCOL_AV1 = (
    "Argoverse 1 forecasting subset (2,000 real sequences, hash split 1,382 train / 411 test) resampled to "
    "2 Hz: 5 observed + 6 predicted points (2 s + 3 s). The paper's nuScenes protocol is 5 + 12 points at 2 Hz "
    "(2 s + 6 s), so absolute errors are NOT comparable (different data, half the horizon): compare the "
    "relative effects (the 'effects' table)."
)
NOT_RUN_NO_NUSCENES = "not run: nuScenes not available under the data root"
NO_HD_MAP_AV1 = ("not run: no HD map in this dataset (the Argoverse 1 forecasting subset ships without its maps; "
                 "its road-level OpenStreetMap graph is map='osm_navmap', road centre lines, not lanes)")
#: How nuScenes-mini rows are labelled everywhere (never as the paper's trainval numbers).
MINI_LABEL = "nuScenes v1.0-mini, 10 scenes"
SMALL_DATA_WARNING = ("a SMALL set: differences between rows are within the noise of a few seeds and these numbers "
                      "are NOT comparable with the paper's (full nuScenes); read the effects' CIs, not single values")

#: Seconds per training epoch (batch 16, 1 thread, LAformer with 10 modes, the full train split), measured on this
#: machine (2 cores shared with other jobs, load 2.5-4) with ``pns train ... --epochs 1`` at commit 6663ead; the
#: larger of the timed rows of each kind: map-free (LAformer, +PnS) and map rows (+HD / +road map, with or
#: without PnS: the lane encoder and the lane-aware module over ~60-200 lane chunks per sample dominate, e.g.
#: av2_sensor 131 / 135 s vs 5.1 / 6.0 s map-free; nuscenes_scenarionet 455 / 366 s vs 6.0 / 8.0 / 11.7 s;
#: argoverse2 4.1 / 4.0 s vs 0.3 / 0.4 s; argoverse1 30.2 / 23.4 s vs 3.2 / 4.2 s). Each run adds its data loading
#: and evaluation (5-60 s). ``None``: not timed here.
EPOCH_SECONDS: dict[str, dict[str, float | None]] = {
    "av2_sensor": {"map-free": 6.0, "map": 135.0},
    "nuscenes_scenarionet": {"map-free": 12.0, "map": 455.0},
    "argoverse2": {"map-free": 0.4, "map": 4.1},
    "argoverse1": {"map-free": 4.2, "map": 30.2},
    "nuscenes": {"map-free": None, "map": None},
}


# ------------------------------------------------------------------------------------------- pedestrians
def eth_ucy_available(root: Path | None, protocol: str) -> str | None:
    """``None`` when the ETH/UCY files of ``protocol`` exist under ``root``, else the "not run" reason."""
    folder = "eth_ucy_srlstm" if protocol == "gatraj" else "eth_ucy_sgan"
    if root is None:
        return "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    if not (root / folder).is_dir():
        return f"not run: ETH/UCY ({folder}/) not available under the data root {root}"
    return None


def eth_data(root: Path | None, subset: str, protocol: str, batch_size: int, val_fraction: float | None = None):
    """The ETH/UCY ``DataSpec`` of ``pns train --dataset eth_ucy --subset S --protocol P`` (sgan: ≥ 2 agents;
    ``val_fraction``: ``--val-fraction``, a validation split carved from the GATraj protocol's training files)."""
    argv = ["--backbone", "gatraj", "--dataset", "eth_ucy", "--subset", subset, "--protocol", protocol,
            "--batch-size", str(batch_size), "--min-agents", "2" if protocol == "sgan" else "1"]
    if val_fraction is not None and protocol == "gatraj":
        argv += ["--val-fraction", str(val_fraction)]
    if root is not None:
        argv += ["--data-root", str(root)]
    return build_specs(argv)[0]


# ------------------------------------------------------------------------------------------- vehicles
def _size(module: str, name: str, fallback):
    """A split-size constant of a data module (the loaders' tests check them), else ``fallback``."""
    try:
        import importlib

        return getattr(importlib.import_module(module), name)
    except Exception:  # noqa: BLE001 - a moved constant only changes the card's text
        return fallback


def _av2_sensor_size() -> str:
    sizes = _size("pns_plugin.data.vehicle.av2_sensor", "SPLIT_SIZES",
                  {"train": (1339, 498), "val": (326, 101), "test": (480, 216)})
    return (f"4 real Argoverse 2 sensor logs of about 15.5 s (3 Pittsburgh, 1 Miami), split by log (the test log "
            f"is never seen in training): train {sizes['train'][0]:,} / val {sizes['val'][0]:,} / test "
            f"{sizes['test'][0]:,} targets (every vehicle's 2 s + 3 s window at a 1 s stride; of them "
            f"{sizes['train'][1]} / {sizes['val'][1]} / {sizes['test'][1]} move more than 2 m)")


def _mini_size() -> str:
    counts = _size("pns_plugin.data.vehicle.nuscenes_scenarionet", "MINI_SAMPLE_COUNTS",
                   {"train": 2147, "val": 1113, "test": 1113})
    return (f"{MINI_LABEL}: official mini_train (8 scenes) -> train {counts['train']:,} targets, mini_val (2 "
            f"scenes; mini has no test scenes, so test = mini_val) -> {counts['test']:,} targets (every vehicle at "
            "every keyframe with a complete 2 s + 6 s window, parked cars included: most mini_val targets do not "
            "move, so the errors are far below any benchmark's)")


def _av2_size() -> str:
    sizes = _size("pns_plugin.data.vehicle.argoverse2", "BUNDLED_SPLIT_SIZES",
                  {"all": {"train": 107, "test": 92}})["all"]
    return (f"4 Argoverse 2 motion-forecasting scenarios of 11 s (both AV2 folders), targets=all: every vehicle's "
            f"2 s + 3 s windows, train {sizes['train']:,} / test {sizes['test']:,} targets (scenario-level split)")


def _av1_size(targets: str) -> str:
    focal = _size("pns_plugin.data.vehicle.argoverse1", "SUBSET_SPLIT_SIZES", {"train": 1382, "test": 411})
    if targets == "all":
        every = _size("pns_plugin.data.vehicle.argoverse1", "SUBSET_ALL_TARGET_COUNTS", {"train": 12414})
        return (f"Argoverse 1 forecasting subset, 2,000 sequences (hash split), targets=all: train "
                f"{every['train']:,} targets (every vehicle observed at all 50 steps, each in its own frame), "
                f"test {focal['test']:,} AGENT tracks (the official evaluation target)")
    return (f"Argoverse 1 forecasting subset, 2,000 sequences (hash split): train {focal['train']:,} / test "
            f"{focal['test']:,} AGENT tracks")


@dataclass(frozen=True)
class MapData:
    """One dataset of Table 2's question (how much of a map's gain does map-free PnS recover?).

    Attributes:
        key: the ``--dataset`` value of the reproduction (``nuscenes`` is the devkit's trainval).
        title: the dataset as named in the report.
        flags: ``pns train`` data flags of every row (the map rows add ``map_flags``).
        map_flags: extra ``pns train`` data flags of the map rows (``()``: the same data as the map-free rows).
        map_label: ``"HD"`` (the data's own lanes) or ``"road map"`` (OSM road centre lines, Argoverse 1).
        folders: folders under the data root that must exist (any one of them).
        map_folders: folders the map rows need as well.
        eval_split: the split every row is evaluated on.
        paper_data: the paper's own dataset (rows keep the paper's labels and its Δ column).
        protocol: the window / rate / split rule, one line.
    """

    key: str
    title: str
    flags: tuple[str, ...]
    map_flags: tuple[str, ...] = ()
    map_label: str = "HD"
    folders: tuple[str, ...] = ()
    map_folders: tuple[str, ...] = ()
    eval_split: str = "test"
    paper_data: bool = False
    protocol: str = ""
    smoke_limit: int = 1
    default: Budget = field(default_factory=lambda: Budget("default", 25, None, 16))

    @property
    def prefix(self) -> str:
        """Row-label prefix: ``""`` for the paper's data, else ``"<key>: "``."""
        return "" if self.paper_data else f"{self.key}: "

    def size(self, targets: str = "focal", min_displacement: float | None = None) -> str:
        moving = ("" if min_displacement is None else
                  f"; training keeps only targets that move >= {min_displacement:g} m over the future "
                  f"(--min-target-displacement; val/test keep every target)")
        return self._size(targets) + moving

    def _size(self, targets: str) -> str:
        return {"av2_sensor": _av2_sensor_size, "nuscenes_scenarionet": _mini_size, "argoverse2": _av2_size}.get(
            self.key, lambda: _av1_size(targets) if self.key == "argoverse1" else
            "nuScenes v1.0-trainval (the paper's data): the prediction challenge's train / val splits")()

    def missing(self, root: Path | None, maps: bool = False) -> str | None:
        """``None`` when the data (and with ``maps`` the map) is under ``root``, else the "not run" reason."""
        if root is None:
            return "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
        if self.folders and not any((root / f).is_dir() for f in self.folders):
            if self.key == "nuscenes":
                return NOT_RUN_NO_NUSCENES + f" ({root / self.folders[0]} missing)"
            return f"not run: {self.title} ({' or '.join(self.folders)}) not under the data root {root}"
        if maps and self.map_folders and not any((root / f).is_dir() for f in self.map_folders):
            return (f"not run: the {self.map_label} of {self.key} ({' or '.join(self.map_folders)}) is not under the "
                    f"data root {root}")
        return None


#: Every dataset Table 2 can run on, in the report's order (the paper's data first).
MAP_DATASETS: dict[str, MapData] = {
    "nuscenes": MapData(
        "nuscenes", "nuScenes v1.0-trainval (the paper's data)", ("--dataset", "nuscenes"), folders=("v1.0-trainval",),
        eval_split="val", paper_data=True, smoke_limit=40,
        protocol="nuScenes prediction challenge: train split -> val split (the test split has no public ground "
                 "truth), 5 + 12 points at 2 Hz (2 s + 6 s)"),
    "av2_sensor": MapData(
        "av2_sensor", "Argoverse 2 sensor logs with HD maps", ("--dataset", "av2_sensor", "--rate-hz", "2"),
        folders=("av2_sensor_tracks_with_maps",),
        protocol="2 Hz (every 5th 10 Hz sweep aligned on 'now'): 5 observed + 6 predicted points (2 s + 3 s); "
                 "lanes = the log map's lane segments (centre line = midpoint of the boundaries), LAformer's chunks; "
                 "train on the two train logs, evaluate on the test log",
        default=Budget("default", 10, None, 16)),
    "nuscenes_scenarionet": MapData(
        "nuscenes_scenarionet", MINI_LABEL, ("--dataset", "nuscenes_scenarionet"),
        folders=("nuscenes_mini_scenarionet",),
        protocol="nuScenes prediction protocol at the 2 Hz keyframes: 4 past + current (2 s) observed, 12 future "
                 "keyframes (6 s); lanes = the map expansion's lane centre lines near the target, 5-point chunks; "
                 "official mini_train -> mini_val",
        default=Budget("default", 4, None, 16)),
    "argoverse2": MapData(
        "argoverse2", "Argoverse 2 motion-forecasting scenarios (targets=all)",
        ("--dataset", "argoverse2", "--targets", "all", "--rate-hz", "2"),
        folders=("av2_motion_forecasting_sample", "av2_motion_forecasting_more"),
        protocol="2 s + 3 s windows over every vehicle at 2 Hz (5 + 6 points; not the official 5 s + 6 s focal "
                 "protocol, which leaves 2 training samples here); lanes = the scenario maps' lane centre lines",
        default=Budget("default", 50, None, 16)),
    "argoverse1": MapData(
        "argoverse1", "Argoverse 1 forecasting subset", ("--dataset", "argoverse1", "--rate-hz", "2"),
        map_flags=("--map", "osm_navmap"), map_label="road map",
        folders=("argoverse1_forecasting_subset/data",), map_folders=("argoverse1_navmap_osm",), smoke_limit=40,
        protocol=VEHICLE_PROTOCOL_AV1 + " The '+road map' rows add the OpenStreetMap road graph of Miami / "
                 "Pittsburgh (map='osm_navmap'): road CENTRE LINES cut into LAformer's lane chunks, NOT lanes and "
                 "NOT an HD map"),
}
#: ``--dataset`` choices of Table 2 (``all``: every one of :data:`MAP_DATASETS`).
TABLE2_DATASETS = ("all", *MAP_DATASETS)


def estimated_run_seconds(key: str, budget: Budget, uses_map: bool, targets: str = "focal") -> float | None:
    """``epochs x`` :data:`EPOCH_SECONDS` (``None`` where not timed, or with a step or sample limit); Argoverse 1
    with ``targets="all"`` scales by its training samples (12,414 instead of 1,382)."""
    per = EPOCH_SECONDS.get(key, {}).get("map" if uses_map else "map-free")
    if per is None or budget.max_steps_per_epoch or budget.limit or budget.batch_size != 16:
        return None
    if key == "argoverse1" and targets == "all":
        focal = _size("pns_plugin.data.vehicle.argoverse1", "SUBSET_SPLIT_SIZES", {"train": 1382})["train"]
        every = _size("pns_plugin.data.vehicle.argoverse1", "SUBSET_ALL_TARGET_COUNTS", {"train": 12414})["train"]
        per *= every / focal
    return budget.epochs * per


def dataset_budget(args: argparse.Namespace, key: str) -> Budget:
    """The budget of ``key``: its smoke budget with ``--smoke``, the paper's with ``--paper-budget``, else its
    default (:data:`MAP_DATASETS`), then ``--epochs`` / ``--max-steps-per-epoch`` / ``--batch-size`` / ``--limit``."""
    plan = MAP_DATASETS[key]
    if not getattr(args, "smoke", False):  # paper / recipe / this dataset's default, then the overrides
        return resolve_budget(args, "laformer", plan.default)
    smoke = BUDGETS[("laformer", "smoke")]
    base = Budget(smoke.name, smoke.epochs, smoke.max_steps_per_epoch, smoke.batch_size, limit=plan.smoke_limit)
    plain = argparse.Namespace(**{**vars(args), "smoke": False, "paper_budget": False, "recipe": False})
    return resolve_budget(plain, "laformer", base)


def target_rule_parts(targets: str = "focal", min_displacement: float | None = None) -> list[str]:
    """The training-target rule in words, one part per option off its default (focal targets, no displacement
    filter): the dataset-label text of every table trained on other targets (``[]`` for the defaults)."""
    parts = []
    if targets == "all":
        parts.append("every fully observed vehicle a training target")
    if min_displacement is not None:
        parts.append(f"training targets moving >= {min_displacement:g} m over the future")
    return parts


def moving_flags(min_displacement: float | None) -> list[str]:
    """``pns train``'s flag for ``--min-target-displacement`` (metres; ``[]`` for ``None``: every target)."""
    return [] if min_displacement is None else ["--min-target-displacement", repr(float(min_displacement))]


def map_dataset_specs(plan: MapData, root: Path, budget: Budget, targets: str = "focal",
                      min_displacement: float | None = None):
    """``(map-free DataSpec, map DataSpec)`` of ``plan``: ``pns train`` data flags + the budget's batch and limit;
    ``min_displacement`` (metres, ``--min-target-displacement``) keeps only moving training targets."""
    argv = ["--backbone", "laformer", "--data-root", str(root), "--batch-size", str(budget.batch_size), *plan.flags]
    if plan.key == "argoverse1":
        argv += ["--targets", targets]
    argv += moving_flags(min_displacement)
    if budget.limit is not None:
        argv += ["--limit", str(budget.limit)]
    free = build_specs(argv)[0]
    mapped = build_specs(argv + list(plan.map_flags))[0] if plan.map_flags else free
    return free, mapped


def vehicle_data(args: argparse.Namespace, budget: Budget, rate_hz: int = 2):
    """``(DataSpec | None, description, not-run reason | None)`` for ``--dataset`` (argoverse1 / nuscenes /
    nuscenes_scenarionet / av2_sensor / argoverse2; ``--targets`` for Argoverse 1)."""
    root = data_root_or_none(args.data_root)
    dataset = getattr(args, "dataset", "argoverse1")
    if root is None:
        return None, dataset, "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    argv = ["--backbone", "laformer", "--data-root", str(root), "--batch-size", str(budget.batch_size)]
    if budget.limit is not None:
        argv += ["--limit", str(budget.limit)]
    argv += moving_flags(getattr(args, "min_target_displacement", None))
    if dataset == "nuscenes":
        version = getattr(args, "nuscenes_version", "v1.0-trainval")
        if not (root / version).is_dir():
            return None, "nuScenes", NOT_RUN_NO_NUSCENES + f" ({root / version} missing)"
        fields = {"nuscenes_version": version} if version != "v1.0-trainval" else None
        spec = build_specs(argv + ["--dataset", "nuscenes"], data_fields=fields)[0]
        return spec, f"nuScenes {version} (train -> val), 5 + 12 points at 2 Hz", None
    if dataset in ("nuscenes_scenarionet", "av2_sensor", "argoverse2"):
        plan = MAP_DATASETS[dataset]
        reason = plan.missing(root)
        if reason:
            return None, plan.title, reason
        spec = build_specs(argv + list(plan.flags))[0]
        return spec, f"{plan.title} ({SMALL_DATA_WARNING.split(':')[0]})", None
    if not (root / "argoverse1_forecasting_subset" / "data").is_dir():
        return None, "Argoverse 1", f"not run: Argoverse 1 (argoverse1_forecasting_subset/data) not under {root}"
    targets = getattr(args, "targets", None) or "focal"
    spec = build_specs(argv + ["--dataset", "argoverse1", "--rate-hz", str(rate_hz), "--targets", targets])[0]
    desc = f"Argoverse 1 at {rate_hz} Hz ({'5 + 6' if rate_hz == 2 else '20 + 30'} points)"
    parts = target_rule_parts(targets, spec.min_target_displacement)
    if targets == "all":
        parts[0] += " (evaluation on the AGENT)"
    return spec, desc + "".join(", " + part for part in parts), None
