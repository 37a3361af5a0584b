"""Shared machinery of the reproduction scripts: flags, budgets, cached runs, mean ± std, Markdown/JSON reports.

A script builds :class:`Row` objects (one per row of the paper's table), each with the paper's cells
(from :mod:`pns_reproductions.paper_numbers`), a :class:`Measurement` (or a status saying why it was not
run, or that it is quoted from the literature), and hands them to :class:`Report`, which writes
``table<N>.md`` and ``table<N>.json``.

Training + evaluation always go through :func:`pns_plugin.engine.run.run_training`. Identical configurations
(same data, model, optimisation settings, seed, K values and rule) are trained once: their results are
kept in ``<work-dir>/<label>-<hash>/reproduction.json`` and reused by every table that needs them (e.g.
the default LAformer+PnS run is the "PT on" row of Table 5, the k = 2 row of Table 6, the L2 row of
Table 7 ...). ``--no-reuse`` retrains.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pns_reproductions.paper_numbers import PAPER_INCONSISTENCIES, PaperNumber, paper, table

__all__ = [
    "REPO_ROOT", "DEFAULT_RESULTS", "DEFAULT_WORK", "VEHICLE_KS", "Budget", "Measurement", "Row", "Effect",
    "Report", "git_commit", "make_parser", "parse_args", "resolve_budget", "train_config", "run_once", "measure",
    "data_root_or_none", "vehicle_data", "laformer_spec", "measure_laformer", "eth_ucy_available",
    "VEHICLE_PROTOCOL_AV1", "NOT_RUN_NO_NUSCENES", "fmt", "relative_change",
]

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_WORK = REPO_ROOT / "runs" / "reproductions"
#: K values every vehicle run is evaluated at (so one run serves every vehicle table).
VEHICLE_KS = (10, 5, 1)

VEHICLE_PROTOCOL_AV1 = (
    "Argoverse 1 forecasting subset (2,000 real sequences, hash split 1,382 train / 411 test) resampled to "
    "2 Hz: 5 observed + 6 predicted points (2 s + 3 s). The paper's nuScenes protocol is 5 + 12 points at 2 Hz "
    "(2 s + 6 s), so absolute errors are NOT comparable (different data, half the horizon): compare the "
    "relative effects (the 'effects' table)."
)
NOT_RUN_NO_NUSCENES = "not run: nuScenes not available under the data root"


# ------------------------------------------------------------------------------------------- provenance
def git_commit() -> str:
    """``git rev-parse HEAD`` of the repository (``"unknown"`` when git or the repository is unavailable);
    ``"+dirty"`` is appended when the working tree has uncommitted changes."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True,
                              timeout=10)
        if head.returncode != 0 or not head.stdout.strip():
            return "unknown"
        commit = head.stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, timeout=10)
        return commit + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def data_root_or_none(data_root: str | None) -> Path | None:
    """The data root (``--data-root``, else ``$PNS_DATA_ROOT``) when it is an existing folder, else ``None``."""
    value = data_root or os.environ.get("PNS_DATA_ROOT") or ""
    if not value:
        return None
    path = Path(value).expanduser()
    return path if path.is_dir() else None


# ------------------------------------------------------------------------------------------- flags
@dataclass
class Budget:
    """How long each configuration trains (and on how much data)."""

    name: str  # "smoke", "default", "paper" (then "+overrides" when flags changed it)
    epochs: int
    max_steps_per_epoch: int | None
    batch_size: int
    limit: int | None = None  # vehicle sequences per split (None = all)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        steps = f", at most {self.max_steps_per_epoch} steps/epoch" if self.max_steps_per_epoch else ""
        limit = f", first {self.limit} sequences per split" if self.limit else ""
        return f"{self.name}: {self.epochs} epoch(s){steps}, batch {self.batch_size}{limit}"


def make_parser(number: int, description: str, datasets: tuple[str, ...] = (), default_dataset: str | None = None,
                trains: bool = True) -> argparse.ArgumentParser:
    """The flags every script shares (plus ``--dataset`` when the table can run on several datasets)."""
    p = argparse.ArgumentParser(prog=f"python -m pns_reproductions.table{number}", description=description)
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    if datasets:
        p.add_argument("--dataset", default=default_dataset or datasets[0], choices=list(datasets))
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds; mean ± std over them when > 1")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:1 ...")
    p.add_argument("--out", default=None,
                   help=f"results folder (default: {DEFAULT_RESULTS}, or {DEFAULT_WORK / 'smoke'} with --smoke)")
    p.add_argument("--smoke", action="store_true", help="every code path in seconds on tiny data (CI)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a shared 2-core machine more threads oversubscribe the "
                        "cores and run many times slower; 0 leaves torch's default)")
    if trains:
        p.add_argument("--paper-budget", action="store_true",
                       help="the paper's full settings (GATraj 1000 epochs / LAformer 50 epochs, whole splits)")
        p.add_argument("--epochs", type=int, default=None, help="override the budget's epochs")
        p.add_argument("--max-steps-per-epoch", type=int, default=None, help="override: batches per epoch (0 = all)")
        p.add_argument("--batch-size", type=int, default=None, help="override: scenes / samples per batch")
        p.add_argument("--limit", type=int, default=None, help="override: vehicle sequences per split (0 = all)")
        p.add_argument("--work-dir", default=None, help=f"cached runs (default: {DEFAULT_WORK})")
        p.add_argument("--no-reuse", dest="reuse", action="store_false",
                       help="retrain even when an identical configuration was already trained")
        p.add_argument("--progress", action="store_true", help="tqdm progress bars")
    return p


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None, allow_unknown: bool = False):
    if allow_unknown:
        args, unknown = parser.parse_known_args(argv)
        args.ignored_args = unknown
    else:
        args = parser.parse_args(argv)
        args.ignored_args = []
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.out is None:
        args.out = str(DEFAULT_WORK / "smoke" if args.smoke else DEFAULT_RESULTS)
    if getattr(args, "work_dir", None) is None and hasattr(args, "reuse"):
        args.work_dir = str(DEFAULT_WORK / ("smoke-runs" if args.smoke else "runs"))
    return args


#: Default (CPU-friendly) and paper budgets per backbone.
BUDGETS = {
    ("gatraj", "smoke"): Budget("smoke", 1, 2, 4),
    ("laformer", "smoke"): Budget("smoke", 1, 2, 8, limit=40),
    ("gatraj", "paper"): Budget("paper", 1000, None, 32),
    ("laformer", "paper"): Budget("paper", 50, None, 32),
}


def resolve_budget(args: argparse.Namespace, backbone: str, default: Budget) -> Budget:
    """``--smoke`` / ``--paper-budget`` / the table's default, then the explicit overrides."""
    if getattr(args, "smoke", False):
        budget = BUDGETS[(backbone, "smoke")]
    elif getattr(args, "paper_budget", False):
        budget = BUDGETS[(backbone, "paper")]
    else:
        budget = default
    budget = Budget(**budget.to_dict())
    changed = False
    if getattr(args, "epochs", None) is not None:
        budget.epochs, changed = args.epochs, True
    if getattr(args, "max_steps_per_epoch", None) is not None:
        budget.max_steps_per_epoch, changed = (args.max_steps_per_epoch or None), True
    if getattr(args, "batch_size", None) is not None:
        budget.batch_size, changed = args.batch_size, True
    if getattr(args, "limit", None) is not None and backbone == "laformer":
        budget.limit, changed = (args.limit or None), True
    if changed:
        budget.name += "+overrides"
    return budget


def train_config(backbone: str, budget: Budget, seed: int, device: str, progress: bool = False):
    """The backbone's published optimiser preset (``TrainConfig.preset``), fitted to ``budget``.

    LAformer's multistep milestones (16, 32, 48 of 50 epochs) are scaled to the budget's epochs.
    """
    from pns_plugin.engine.config import TrainConfig

    preset = TrainConfig.preset(backbone)
    milestones = preset.milestones
    if milestones and budget.epochs != preset.epochs:
        scaled = {max(1, round(m * budget.epochs / preset.epochs)) for m in milestones}
        milestones = tuple(sorted(m for m in scaled if m < budget.epochs))
    return TrainConfig.preset(backbone, epochs=budget.epochs, milestones=milestones, seed=seed, device=device,
                              max_steps_per_epoch=budget.max_steps_per_epoch, progress=progress)


# ------------------------------------------------------------------------------------------- runs
def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-").lower()


def run_once(data, spec, cfg, ks: tuple[int, ...], work_dir: str | Path, reuse: bool = True,
             rule: str = "per_agent", eval_split: str = "test") -> dict[str, Any]:
    """Train + evaluate one configuration through ``run_training`` (or reuse an identical earlier run).

    Returns ``{"eval", "card", "wall_s", "reused", "run_dir", "last_epoch", "git_commit"}``. The cache key is
    the configuration, not the code: pass ``reuse=False`` (``--no-reuse``) after changing a backbone.
    """
    from pns_plugin.engine.run import run_training

    cfg_key = {k: v for k, v in cfg.to_dict().items() if k != "progress"}
    data_key = {k: v for k, v in data.to_dict().items() if k not in ("num_workers",)}
    key_src = json.dumps({"data": data_key, "model": spec.to_dict(), "train": cfg_key, "ks": list(ks),
                          "rule": rule, "split": eval_split}, sort_keys=True, default=str)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    run_dir = Path(work_dir) / f"{_slug(spec.label)}-{key}"
    summary = run_dir / "reproduction.json"
    if reuse and summary.is_file():
        try:
            stored = json.loads(summary.read_text())
            if stored.get("key_src") == key_src:
                stored["reused"] = True
                return stored
        except (OSError, ValueError):
            pass
    t0 = time.perf_counter()
    result = run_training(data, spec, cfg, run_dir, resume=False, eval_split=eval_split, rule=rule, ks=ks)
    wall = time.perf_counter() - t0
    history = result["history"]
    stored = {
        "eval": result["eval"], "card": result["card"], "wall_s": round(wall, 2), "reused": False,
        "run_dir": str(run_dir), "last_epoch": history[-1] if history else None, "key_src": key_src,
        "git_commit": git_commit(),
        "model_spec": spec.to_dict(), "train_config": cfg.to_dict(),
    }
    run_dir.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(stored, indent=2, default=str))
    return stored


@dataclass
class Measurement:
    """Metrics of one configuration over one or more seeds (mean, sample std, per-seed values)."""

    mean: dict[str, float]
    std: dict[str, float | None]
    per_seed: dict[str, list[float]]
    seeds: list[int]
    cards: list[dict[str, Any]]
    wall_s: float
    reused: list[bool]
    dataset: str = ""

    @classmethod
    def from_runs(cls, runs: list[dict[str, Any]], seeds: list[int], dataset: str = "") -> Measurement:
        keys = sorted(set.intersection(*(set(r["eval"]) for r in runs))) if runs else []
        per_seed = {k: [float(r["eval"][k]) for r in runs] for k in keys}
        mean = {k: statistics.fmean(v) for k, v in per_seed.items()}
        std = {k: (statistics.stdev(v) if len(v) > 1 else None) for k, v in per_seed.items()}
        cards = [{**r["card"], "trained_at_commit": r.get("git_commit", "unknown"),
                  "run_id": Path(r.get("run_dir", "")).name, "run_wall_s": r.get("wall_s")} for r in runs]
        return cls(mean, std, per_seed, list(seeds), cards, sum(r["wall_s"] for r in runs),
                   [bool(r.get("reused")) for r in runs], dataset)

    def merged(self, other: Measurement, keys: list[str]) -> Measurement:
        """This measurement with ``keys`` taken from ``other`` (separately trained 5- and 10-mode models)."""
        mean, std, per_seed = dict(self.mean), dict(self.std), dict(self.per_seed)
        for k in keys:
            if k in other.mean:
                mean[k], std[k], per_seed[k] = other.mean[k], other.std[k], other.per_seed[k]
        return Measurement(mean, std, per_seed, self.seeds, self.cards + other.cards, self.wall_s + other.wall_s,
                           self.reused + other.reused, self.dataset)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def prefixed(self, prefix: str) -> Measurement:
        """The same numbers with every metric key renamed ``prefix + key`` (``"zara2:" + "minADE_20"``)."""
        return Measurement({prefix + k: v for k, v in self.mean.items()},
                           {prefix + k: v for k, v in self.std.items()},
                           {prefix + k: v for k, v in self.per_seed.items()},
                           self.seeds, self.cards, self.wall_s, self.reused, self.dataset)

    @classmethod
    def from_row_json(cls, row: dict[str, Any]) -> Measurement | None:
        """Rebuild a measurement from a row of a results JSON written by :class:`Report` (``None``: none)."""
        card = row.get("protocol_card") or {}
        if row.get("status") != "measured" or "runs" not in card:
            return None
        key = "standin" if row.get("standin") else "measured"
        mean, std, per_seed = {}, {}, {}
        for metric, cell in row["metrics"].items():
            if cell.get(key) is not None:
                mean[metric], std[metric] = cell[key], cell.get(key + "_std")
                per_seed[metric] = cell.get("per_seed") or [cell[key]]
        return cls(mean, std, per_seed, list(card.get("seeds", [])), card["runs"], card.get("wall_s", 0.0),
                   [True] * len(card["runs"]), card.get("measured_dataset", ""))


def measure(data, spec, budget: Budget, args: argparse.Namespace, ks: tuple[int, ...], backbone: str,
            rule: str = "per_agent", eval_split: str = "test", dataset_label: str = "") -> Measurement:
    """Train/evaluate ``spec`` on ``data`` once per seed of ``--seeds``; a :class:`Measurement`."""
    from dataclasses import replace

    runs = []
    for seed in args.seeds:
        cfg = train_config(backbone, budget, seed, args.device, getattr(args, "progress", False))
        run = run_once(replace(data, seed=seed), spec, cfg, ks, args.work_dir, args.reuse, rule, eval_split)
        runs.append(run)
        status = "reused" if run.get("reused") else f"{run['wall_s']:.0f} s"
        print(f"  {spec.label:<22} seed {seed}: " + "  ".join(
            f"{k}={run['eval'][k]:.3f}" for k in sorted(run["eval"]) if k.startswith("min")) + f"  ({status})",
            flush=True)
    return Measurement.from_runs(runs, list(args.seeds), dataset_label or data.dataset)


# ------------------------------------------------------------------------------------------- datasets
def eth_ucy_available(root: Path | None, protocol: str) -> str | None:
    """``None`` when the ETH/UCY files of ``protocol`` exist under ``root``, else the "not run" reason."""
    folder = "eth_ucy_srlstm" if protocol == "gatraj" else "eth_ucy_sgan"
    if root is None:
        return "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    if not (root / folder).is_dir():
        return f"not run: ETH/UCY ({folder}/) not available under the data root {root}"
    return None


def vehicle_data(args: argparse.Namespace, budget: Budget, rate_hz: int = 2):
    """``(DataSpec | None, description, not-run reason | None)`` for ``--dataset`` (argoverse1 / nuscenes)."""
    from pns_plugin.data.spec import DataSpec

    root = data_root_or_none(args.data_root)
    dataset = getattr(args, "dataset", "argoverse1")
    if root is None:
        return None, dataset, "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    if dataset == "nuscenes":
        version = getattr(args, "nuscenes_version", "v1.0-trainval")
        if not (root / version).is_dir():
            return None, "nuScenes", NOT_RUN_NO_NUSCENES + f" ({root / version} missing)"
        spec = DataSpec("nuscenes", None, data_root=str(root), batch_size=budget.batch_size, limit=budget.limit,
                        nuscenes_version=version)
        return spec, f"nuScenes {version} (train -> val), 5 + 12 points at 2 Hz", None
    if not (root / "argoverse1_forecasting_subset" / "data").is_dir():
        return None, "Argoverse 1", f"not run: Argoverse 1 (argoverse1_forecasting_subset/data) not under {root}"
    spec = DataSpec("argoverse1", None, data_root=str(root), batch_size=budget.batch_size, rate_hz=rate_hz,
                    limit=budget.limit)
    return spec, f"Argoverse 1 at {rate_hz} Hz ({'5 + 6' if rate_hz == 2 else '20 + 30'} points)", None


def laformer_spec(data, num_modes: int, use_map: bool = False, pns=None, refinement: bool = False):
    """A LAformer ``ModelSpec`` for ``data``'s horizon (``pns``: a ``PnSConfig`` or ``None``)."""
    from pns_plugin.data.registry import backbone_horizon
    from pns_plugin.engine.models import ModelSpec

    obs_len, pred_len = backbone_horizon(data)
    kwargs: dict[str, Any] = dict(hidden_dim=64, num_modes=num_modes, obs_len=obs_len, pred_len=pred_len,
                                  use_map=use_map, refinement=refinement)
    if use_map:
        kwargs["lane_top_k"] = 2 if num_modes <= 5 else 4
    return ModelSpec("laformer", kwargs, None if pns is None else pns.to_dict())


def measure_laformer(data, budget: Budget, args: argparse.Namespace, pns=None, use_map: bool = False,
                     dataset_label: str = "") -> Measurement:
    """LAformer (± PnS, ± HD) evaluated at K = 10, 5, 1.

    ``--mode-models shared`` (default): one 10-mode model, K = 5 from its 5 most probable modes.
    ``--mode-models separate`` (default with ``--paper-budget``): a 5-mode model gives the K = 5 (and
    K = 1) numbers, a 10-mode model the K = 10 ones, as LAformer trains separate models on nuScenes.
    """
    # nuScenes' prediction-challenge splits are train / train_val / val (no public test ground truth)
    split = "val" if data.dataset == "nuscenes" else "test"
    ten = measure(data, laformer_spec(data, 10, use_map, pns), budget, args, VEHICLE_KS, "laformer",
                  eval_split=split, dataset_label=dataset_label)
    if mode_models(args) != "separate":
        return ten
    five = measure(data, laformer_spec(data, 5, use_map, pns), budget, args, (5, 1), "laformer",
                   eval_split=split, dataset_label=dataset_label)
    return ten.merged(five, [k for k in five.mean if k.endswith("_5") or k.endswith("_1")])


def mode_models(args: argparse.Namespace) -> str:
    choice = getattr(args, "mode_models", None)
    if choice:
        return choice
    return "separate" if getattr(args, "paper_budget", False) else "shared"


def add_vehicle_args(p: argparse.ArgumentParser, nuscenes: bool = True) -> None:
    p.add_argument("--mode-models", choices=["shared", "separate"], default=None,
                   help="one 10-mode model for K=5 and K=10 (shared, default) or separate 5- and 10-mode models "
                        "(default with --paper-budget)")
    if nuscenes:
        p.add_argument("--nuscenes-version", default="v1.0-trainval")


# ------------------------------------------------------------------------------------------- rows & report
def fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    return f"{value:.{digits}f}"


def relative_change(base: float | None, other: float | None) -> float | None:
    """``100 · (other − base) / base`` (percent), ``None`` when undefined."""
    if base is None or other is None or base == 0:
        return None
    return 100.0 * (other - base) / base


@dataclass
class Row:
    """One row of a reproduced table.

    Attributes:
        label: the row as shown (usually the paper's row label).
        table: the paper table the ``paper_row`` cells come from (``None``: no paper row).
        paper_row: row label in :mod:`pns_reproductions.paper_numbers`.
        status: ``"measured"``, ``"quoted"`` (literature row, nothing run) or ``"not run: <reason>"``.
        measurement: our numbers (``None`` unless measured).
        standin: ``True`` when the measurement is on a different dataset than the paper's (it then goes to the
            separate stand-in column, see :attr:`Report.standin_label`).
        note: free text shown under the table.
    """

    label: str
    table: int | None
    paper_row: str | None
    status: str
    measurement: Measurement | None = None
    standin: bool = False
    note: str = ""
    extra_card: dict[str, Any] = field(default_factory=dict)
    metrics: list[str] | None = None  # the report's columns this row has (default: all)
    in_main_table: bool = True  # quoted literature rows may be shown in an extra section instead

    def paper_cell(self, metric: str) -> PaperNumber | None:
        if self.table is None or self.paper_row is None:
            return None
        try:
            return paper(self.table, self.paper_row, metric)
        except KeyError:
            return None


@dataclass
class Effect:
    """A relative comparison between two rows (e.g. PnS vs no PnS), paper vs ours."""

    label: str
    metric: str
    base: str  # row label (Report rows) of the reference
    other: str

    def values(self, rows: dict[str, Row]) -> dict[str, Any]:
        b, o = rows[self.base], rows[self.other]
        pb, po = b.paper_cell(self.metric), o.paper_cell(self.metric)
        paper_rel = relative_change(pb.value if pb else None, po.value if po else None)
        mb = b.measurement.mean.get(self.metric) if b.measurement else None
        mo = o.measurement.mean.get(self.metric) if o.measurement else None
        ours = relative_change(mb, mo)
        if paper_rel is None or ours is None:
            agrees = None
        elif abs(paper_rel) < 0.5:
            agrees = "paper: no change; ours " + ("within ±0.5 %" if abs(ours) < 0.5 else f"{ours:+.1f} %")
        elif abs(ours) < 0.5:
            agrees = "ours: no change (within ±0.5 %)"
        else:
            agrees = "yes" if (paper_rel > 0) == (ours > 0) else "no"
        return {"label": self.label, "metric": self.metric, "base": self.base, "other": self.other,
                "paper_percent": paper_rel, "ours_percent": ours, "same_direction": agrees,
                "ours_dataset": (o.measurement.dataset if o.measurement else None)}


@dataclass
class Report:
    """Everything one script prints and saves."""

    number: int
    title: str
    metrics: list[str]
    rows: list[Row]
    setup: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    effects: list[Effect] = field(default_factory=list)
    standin_label: str | None = None
    extra_sections: list[tuple[str, str]] = field(default_factory=list)
    wall_s: float = 0.0

    # ---------------------------------------------------------------------------- JSON
    def row_dict(self, row: Row) -> dict[str, Any]:
        cells = {}
        for metric in row.metrics or self.metrics:
            pc = row.paper_cell(metric)
            m = row.measurement
            measured = m.mean.get(metric) if m else None
            std = m.std.get(metric) if m else None
            diff = None if measured is None or pc is None or pc.value is None else measured - pc.value
            cells[metric] = {
                "paper": pc.value if pc else None, "paper_source": pc.source if pc else None,
                ("standin" if row.standin else "measured"): measured,
                ("standin_std" if row.standin else "measured_std"): std,
                "per_seed": m.per_seed.get(metric) if m else None,
                "diff": diff,
            }
        card = None
        if row.measurement is not None and (row.measurement.cards or row.extra_card):
            card = {**self.setup.get("card", {}), "seeds": row.measurement.seeds,
                    "runs": row.measurement.cards, "wall_s": round(row.measurement.wall_s, 2),
                    "reused_runs": row.measurement.reused, "measured_dataset": row.measurement.dataset,
                    **row.extra_card}
        elif row.extra_card:
            card = dict(row.extra_card)
        return {"row": row.label, "paper_row": row.paper_row, "status": row.status, "standin": row.standin,
                "source": f"Table {row.table}, row {row.paper_row}" if row.table and row.paper_row else None,
                "note": row.note, "metrics": cells, "protocol_card": card}

    def to_json(self) -> dict[str, Any]:
        info = table(self.number)
        by_label = {r.label: r for r in self.rows}
        return {
            "table": self.number, "title": self.title, "paper_caption": info.caption,
            "paper_dataset": info.dataset, "paper_protocol": info.protocol, "setup": self.setup,
            "metrics": self.metrics, "rows": [self.row_dict(r) for r in self.rows],
            "effects": [e.values(by_label) for e in self.effects],
            "notes": self.notes, "paper_inconsistencies": PAPER_INCONSISTENCIES.get(self.number, []),
            "wall_s": round(self.wall_s, 2),
        }

    # ---------------------------------------------------------------------------- Markdown
    def to_markdown(self) -> str:
        info = table(self.number)
        data = self.to_json()
        setup = self.setup
        lines = [f"# Table {self.number}: {self.title}", "",
                 f"Paper: *{info.caption}* ({info.dataset}; {info.protocol}).", ""]
        for key in ("ours", "dataset", "protocol", "budget", "seeds", "device", "git_commit", "command"):
            if key in setup:
                value = setup[key]
                if key == "command":
                    value = f"`{value}`"
                lines.append(f"- **{key.replace('_', ' ')}**: {value}")
        lines.append("")
        stand = self.standin_label
        head = ["row", "metric", "paper", "measured", "Δ (measured − paper)"]
        if stand:
            head += [f"stand-in: {stand}", "Δ (stand-in − paper)"]
        head.append("status")
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row_json, row in zip(data["rows"], self.rows):
            if not row.in_main_table:
                continue
            if row.status.startswith("not run") or row.status == "quoted":
                metrics = [m for m in (row.metrics or self.metrics)]
                cols = ", ".join(info.columns.get(m, m) for m in metrics)
                vals = " / ".join(fmt(row_json["metrics"][m]["paper"], 2) for m in metrics)
                cells = [row.label, cols, vals, "not run" if row.status != "quoted" else "— (quoted)", "-"]
                if stand:
                    cells += ["-", "-"]
                lines.append("| " + " | ".join(cells + [row.status]) + " |")
                continue
            for metric in row.metrics or self.metrics:
                cell = row_json["metrics"][metric]
                if cell["paper"] is None and row.measurement is None and row.status == "measured":
                    continue
                col = info.columns.get(metric, metric)
                measured = cell.get("measured") if not row.standin else None
                standin = cell.get("standin") if row.standin else None
                mstd = cell.get("measured_std") if not row.standin else cell.get("standin_std")
                m_txt = self._value(measured, mstd, row, len(row.measurement.seeds) if row.measurement else 0)
                s_txt = self._value(standin, mstd, row, len(row.measurement.seeds) if row.measurement else 0)
                diff = cell["diff"]
                cells = [row.label, col, fmt(cell["paper"], 2 if metric != "params" else 0),
                         m_txt if not row.standin else ("—" if stand else s_txt),
                         (fmt(diff, 3) if not row.standin else "—")]
                if stand:
                    cells += [s_txt if row.standin else "—", fmt(diff, 3) if row.standin else "—"]
                elif row.standin:  # no separate column: the different dataset is flagged in the status
                    cells[3], cells[4] = s_txt, fmt(diff, 3) + " †"
                cells.append(row.status if row.status != "measured" else
                             ("measured" + (" (other dataset)" if row.standin else "")))
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if any(r.standin for r in self.rows) and not stand:
            lines += ["† measured on a different dataset/horizon than the paper: the difference is not a "
                      "reproduction error.", ""]
        if data["effects"]:
            lines += ["## Effects (relative change, paper vs ours)", "",
                      "| comparison | metric | paper | ours | same direction |", "|---|---|---|---|---|"]
            for e in data["effects"]:
                p = "-" if e["paper_percent"] is None else f"{e['paper_percent']:+.1f} %"
                o = "-" if e["ours_percent"] is None else f"{e['ours_percent']:+.1f} %"
                lines.append(f"| {e['label']} | {info.columns.get(e['metric'], e['metric'])} | {p} | {o} | "
                             f"{e['same_direction'] if e['same_direction'] is not None else 'n/a'} |")
            lines.append("")
        for title, body in self.extra_sections:
            lines += [f"## {title}", "", body, ""]
        cards = [(r, j) for r, j in zip(self.rows, data["rows"]) if j["protocol_card"]]
        if cards:
            lines += ["## Protocol cards", ""]
            for row, j in cards:
                lines.append(f"- **{row.label}**: " + _card_line(j["protocol_card"]))
            lines.append("")
        notes = list(self.notes) + [r.note for r in self.rows if r.note and r.status.startswith("not run")]
        if notes:
            lines += ["## Notes", ""] + [f"- {n}" for n in dict.fromkeys(notes)] + [""]
        if data["paper_inconsistencies"]:
            lines += ["## The paper's own inconsistencies", ""] + [f"- {n}" for n in data["paper_inconsistencies"]]
            lines.append("")
        lines.append(f"Wall time of this script: {self.wall_s:.0f} s (cached runs reused: "
                     f"{sum(sum(r.measurement.reused) for r in self.rows if r.measurement)}).")
        return "\n".join(lines) + "\n"

    @staticmethod
    def _value(value: float | None, std: float | None, row: Row, n: int) -> str:
        if row.status == "quoted":
            return "— (quoted)"
        if row.status.startswith("not run"):
            return "not run"
        if value is None:
            return "-"
        if std is not None and n > 1:
            return f"{value:.3f} ± {std:.3f} (n={n})"
        return fmt(value, 3)

    def write(self, out: str | Path) -> tuple[Path, Path]:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        md, js = out / f"table{self.number}.md", out / f"table{self.number}.json"
        md.write_text(self.to_markdown())
        js.write_text(json.dumps(self.to_json(), indent=2, default=str) + "\n")
        return md, js


def _card_line(card: dict[str, Any]) -> str:
    runs = card.get("runs") or []
    first = runs[0] if runs else {}
    parts = []
    ds = first.get("dataset") or card.get("dataset")
    if ds:
        sub = first.get("subset")
        parts.append(f"dataset {ds}" + (f"/{sub}" if sub else "") + (f" ({first['protocol']} protocol)"
                                                                      if first.get("protocol") else ""))
    if first.get("split"):
        parts.append(f"split {first['split']}")
    for key, name in (("num_samples", "samples"), ("num_windows", "windows"), ("num_agents", "agents")):
        if key in first:
            parts.append(f"{first[key]} {name}")
    if "rate_hz" in first:
        parts.append(f"{first['rate_hz']} Hz")
    if first.get("ks"):
        parts.append("K " + "/".join(str(k) for k in first["ks"]))
    if first.get("best_of_k_rule"):
        parts.append(f"rule: {first['best_of_k_rule']}")
    for key in ("budget", "seeds", "device", "git_commit"):
        if key in card:
            parts.append(f"{key.replace('_', ' ')} {card[key]}")
    for key, value in card.items():
        if key not in ("runs", "budget", "seeds", "device", "git_commit", "dataset", "reused_runs", "wall_s",
                       "measured_dataset"):
            parts.append(f"{key.replace('_', ' ')} {value}")
    if "wall_s" in card:
        parts.append(f"train+eval {card['wall_s']:.0f} s")
    return "; ".join(str(p) for p in parts)


def _command(number: int | None, argv: list[str]) -> str:
    tail = (" " + " ".join(argv)) if argv else ""
    if number is None:
        return "python -m reproductions" + tail
    return f"pns reproduce {number}{tail}  (= python -m pns_reproductions.table{number}{tail})"


def base_setup(args: argparse.Namespace, budget: Budget | None, **extra: Any) -> dict[str, Any]:
    """The setup block of a report (shown at the top of the Markdown and in every row's card)."""
    from pns_plugin.engine.runtime import resolve_device

    device = str(resolve_device(args.device))
    commit = git_commit()
    import torch

    card: dict[str, Any] = {"device": device, "git_commit": commit, "seeds": list(args.seeds),
                            "torch_threads": torch.get_num_threads()}
    if budget is not None:
        card["budget"] = budget.describe()
    setup: dict[str, Any] = {"seeds": ", ".join(str(s) for s in args.seeds), "device": device,
                             "git_commit": commit, "card": card, "smoke": bool(args.smoke),
                             "command": _command(extra.pop("number", None), args.argv),
                             "ignored_args": args.ignored_args}
    if budget is not None:
        setup["budget"] = budget.describe()
        setup["budget_fields"] = budget.to_dict()
    setup.update(extra)
    return setup


# ------------------------------------------------------------------------------------------- vehicle tables
#: Default LAformer budget on this CPU: the whole Argoverse 1 train split (1,382 sequences) per epoch.
DEFAULT_VEHICLE_BUDGET = Budget("default", epochs=25, max_steps_per_epoch=None, batch_size=16)
NO_HD_MAP_AV1 = ("not run: no HD map in this dataset (the Argoverse 1 forecasting subset ships without its maps; "
                 "Argoverse 2 has a map here but only ONE scenario, 74 sliding windows of one 11 s log: not "
                 "trainable)")


@dataclass
class Variant:
    """One row of a vehicle table: a LAformer configuration."""

    label: str
    paper_row: str | None
    pns: Any = None  # PnSConfig or None
    use_map: bool = False
    note: str = ""


def vehicle_parser(number: int, description: str, datasets=("argoverse1", "nuscenes")) -> argparse.ArgumentParser:
    p = make_parser(number, description, datasets=datasets, default_dataset=datasets[0])
    add_vehicle_args(p)
    return p


def run_vehicle_variants(args, number: int, variants: list[Variant], budget: Budget, data, data_desc: str,
                         missing: str | None, standin: bool) -> list[Row]:
    """Measure every variant (or mark it not run) as :class:`Row` objects."""
    rows = []
    for v in variants:
        if missing:
            rows.append(Row(v.label, number, v.paper_row, missing, note=v.note))
            continue
        if v.use_map and data.dataset != "nuscenes":
            rows.append(Row(v.label, number, v.paper_row, NO_HD_MAP_AV1, note=v.note))
            continue
        m = measure_laformer(data, budget, args, v.pns, v.use_map, dataset_label=data_desc)
        rows.append(Row(v.label, number, v.paper_row, "measured", m, standin=standin, note=v.note,
                        extra_card={"pns_config": v.pns.to_dict() if v.pns is not None else None,
                                    "mode_models": mode_models(args)}))
    return rows


def vehicle_setup(args, number: int, budget: Budget, data, data_desc: str, ours: str, **extra) -> dict[str, Any]:
    info = table(number)
    if data is not None and data.dataset == "argoverse1":
        protocol = VEHICLE_PROTOCOL_AV1
    elif data is not None:
        protocol = "nuScenes prediction challenge: train split -> val split (the test split has no public ground truth)"
    else:
        protocol = "-"
    k_rule = ("K = 10: all 10 modes; K = 5: the 5 most probable of the same 10-mode model; K = 1: the most "
              "probable mode" if mode_models(args) == "shared" else
              "K = 10 from a 10-mode model, K = 5 and K = 1 from a separately trained 5-mode model")
    return base_setup(args, budget, number=number, ours=ours, dataset=data_desc,
                      protocol=f"{protocol} Modes: {k_rule}; best-of-K per agent. Paper: {info.protocol}.",
                      **extra)


def percent_improvement_row(label: str, number: int, paper_row: str, base: Row, other: Row,
                            metrics: list[str]) -> Row:
    """A row of ``100 · (base − other) / base`` per metric (positive = ``other`` better), like the paper's."""
    if base.measurement is None or other.measurement is None:
        return Row(label, number, paper_row, "not run: needs both rows", metrics=metrics)
    mean = {}
    for metric in metrics:
        b, o = base.measurement.mean.get(metric), other.measurement.mean.get(metric)
        if b:
            mean[metric] = 100.0 * (b - o) / b
    m = Measurement(mean, {k: None for k in mean}, {k: [v] for k, v in mean.items()}, base.measurement.seeds,
                    [], 0.0, [], base.measurement.dataset)
    return Row(label, number, paper_row, "measured", m, standin=base.standin, metrics=metrics,
               note="Improvement rows are percentages, 100 · (without − with) / without (positive = better).")


def finish(report: Report, args, t0: float) -> int:
    report.wall_s = time.perf_counter() - t0
    md, js = report.write(args.out)
    print(report.to_markdown())
    print(f"saved: {md}  {js}", flush=True)
    return 0


def simple_vehicle_table(number: int, title: str, variants: list[Variant], effects: list[Effect],
                         argv: list[str] | None, allow_unknown: bool, ours: str, notes: list[str] | None = None,
                         description: str = "") -> int:
    """The whole script of an ablation table (5-8, 10): parse flags, measure every variant, write the report."""
    args = parse_args(vehicle_parser(number, description or title), argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "laformer", DEFAULT_VEHICLE_BUDGET)
    data, data_desc, missing = vehicle_data(args, budget)
    print(f"Table {number}: {title} on {data_desc}, {budget.describe()}", flush=True)
    standin = data is not None and data.dataset != "nuscenes"
    rows = run_vehicle_variants(args, number, variants, budget, data, data_desc, missing, standin)
    info = table(number)
    setup = vehicle_setup(args, number, budget, data, data_desc, ours)
    all_notes = list(notes or []) + [
        "Each configuration is trained from scratch with the same seed(s) and data order; the paper's "
        "differences between ablation rows are 1-5 %, smaller than the seed-to-seed spread of a short CPU "
        "budget: run several --seeds before reading a direction into them.",
        "Runs that are identical across tables (e.g. the default LAformer+PnS) are trained once and reused.",
    ]
    report = Report(number, title, list(info.columns), rows, setup, all_notes, effects)
    return finish(report, args, t0)
