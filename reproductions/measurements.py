"""Measured numbers: one configuration over its seeds (:class:`Measurement`) and one table row (:class:`Row`)."""

from __future__ import annotations

import argparse
import math
import statistics
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from pns_reproductions import run_cache
from pns_reproductions.budgets import Budget, schedule_of, train_config
from pns_reproductions.paper_numbers import PaperNumber, paper

__all__ = ["Measurement", "Row", "measure", "measure_specs", "fmt", "relative_change"]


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


#: Keys of a run record copied onto the row's per-run card.
_RUN_CARD_KEYS = ("code_version", "training_sources_clean", "pns_form", "pns_extensions", "resumed",
                  "pns_eval_command", "carried_over")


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
    #: seeds asked for that had no finished run (``--reuse-only``): the numbers rest on :attr:`seeds` only
    seeds_not_run: list[int] = field(default_factory=list)

    @classmethod
    def from_runs(cls, runs: list[dict[str, Any]], seeds: list[int], dataset: str = "") -> Measurement:
        keys = sorted(set.intersection(*(set(r["eval"]) for r in runs))) if runs else []
        per_seed = {k: [float(r["eval"][k]) for r in runs] for k in keys}
        mean = {k: statistics.fmean(v) for k, v in per_seed.items()}
        std = {k: (statistics.stdev(v) if len(v) > 1 else None) for k, v in per_seed.items()}
        cards = []
        for r in runs:
            card = {**r["card"], "trained_at_commit": r.get("git_commit", "unknown"),
                    "run_id": Path(r.get("run_dir", "")).name, "run_wall_s": r.get("wall_s")}
            card.update({k: r[k] for k in _RUN_CARD_KEYS if k in r})
            if "pns_train" in r:
                card["pns_train_command"] = r["pns_train"]["pns_train_command"]
                card["pns_train_equivalent"] = r["pns_train"]["pns_train_equivalent"]
                if r["pns_train"]["differences"]:
                    card["not_expressible_by_pns_train"] = r["pns_train"]["differences"]
            cards.append(card)
        return cls(mean, std, per_seed, list(seeds), cards, sum(r["wall_s"] for r in runs),
                   [bool(r.get("reused")) for r in runs], dataset)

    def merged(self, other: Measurement, keys: list[str]) -> Measurement:
        """This measurement with ``keys`` taken from ``other`` (separately trained 5- and 10-mode models)."""
        mean, std, per_seed = dict(self.mean), dict(self.std), dict(self.per_seed)
        for k in keys:
            if k in other.mean:
                mean[k], std[k], per_seed[k] = other.mean[k], other.std[k], other.per_seed[k]
        return Measurement(mean, std, per_seed, self.seeds, self.cards + other.cards, self.wall_s + other.wall_s,
                           self.reused + other.reused, self.dataset,
                           sorted(set(self.seeds_not_run) | set(other.seeds_not_run)))

    def on_seeds(self, seeds: list[int]) -> Measurement:
        """The same measurement restricted to ``seeds`` (each one of :attr:`seeds`), in that order: the per-seed
        values, their mean and std, and the cards of those runs (a 5- and 10-mode pair keeps both cards).

        Raises:
            ValueError: a seed of ``seeds`` that this measurement does not have.
        """
        missing = [s for s in seeds if s not in self.seeds]
        if missing:
            raise ValueError(f"seeds {missing} are not among this measurement's seeds {self.seeds}")
        index = [self.seeds.index(s) for s in seeds]
        per_seed = {k: [v[i] for i in index] for k, v in self.per_seed.items() if index}
        mean = {k: statistics.fmean(v) for k, v in per_seed.items()}
        std = {k: (statistics.stdev(v) if len(v) > 1 else None) for k, v in per_seed.items()}
        cards = [c for c in self.cards if c.get("seed") in seeds]
        reused = [self.reused[i] for i in index if i < len(self.reused)]  # a hand-built measurement may have none
        wall = sum(float(c.get("run_wall_s") or 0.0) for c in cards)
        return Measurement(mean, std, per_seed, list(seeds), cards, wall, reused, self.dataset,
                           list(self.seeds_not_run))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def prefixed(self, prefix: str) -> Measurement:
        """The same numbers with every metric key renamed ``prefix + key`` (``"zara2:" + "minADE_20"``)."""
        return Measurement({prefix + k: v for k, v in self.mean.items()},
                           {prefix + k: v for k, v in self.std.items()},
                           {prefix + k: v for k, v in self.per_seed.items()},
                           self.seeds, self.cards, self.wall_s, self.reused, self.dataset, list(self.seeds_not_run))

    @classmethod
    def from_row_json(cls, row: dict[str, Any]) -> Measurement | None:
        """Rebuild a measurement from a row of a results JSON written by ``Report`` (``None``: none)."""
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


@dataclass
class Row:
    """One row of a reproduced table.

    Attributes:
        label: the row as shown (usually the paper's row label; extended-form rows end in ``[extended]``).
        table: the paper table the ``paper_row`` cells come from (``None``: no paper row).
        paper_row: row label in :mod:`pns_reproductions.paper_numbers`.
        status: ``"measured"``, ``"quoted"`` (literature row, nothing run) or ``"not run: <reason>"``.
        measurement: our numbers (``None`` unless measured).
        standin: ``True`` when the measurement is on a different dataset than the paper's.
        note: free text shown under the table.
        pns_form: ``"paper"``, ``"extended"`` or ``None`` (no PnS in this row).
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
    pns_form: str | None = None

    def paper_cell(self, metric: str) -> PaperNumber | None:
        if self.table is None or self.paper_row is None:
            return None
        try:
            return paper(self.table, self.paper_row, metric)
        except KeyError:
            return None


def measure_specs(data, spec, cfg_for_seed, args: argparse.Namespace, ks: tuple[int, ...], rule: str = "per_agent",
                  eval_split: str = "test", dataset_label: str = "") -> Measurement:
    """Train/evaluate ``spec`` once per seed of ``--seeds`` (``cfg_for_seed(seed)`` gives the TrainConfig).

    With ``--reuse-only`` nothing trains: each seed's finished run is read from the work folder or the run
    store, a seed without one is left out (``seeds_not_run``), and :class:`NotRun` is raised when none has one.
    """
    runs, found, missing = [], [], []
    store = getattr(args, "run_store", None)
    for seed in args.seeds:
        if getattr(args, "reuse_only", False):
            run = run_cache.finished_run(replace(data, seed=seed), spec, cfg_for_seed(seed), ks, args.work_dir,
                                         rule, eval_split, store)
            if run is None:
                missing.append(seed)
                print(f"  {spec.label:<22} seed {seed}: no finished run in the work folder or the run store "
                      "(--reuse-only): left out", flush=True)
                continue
        else:
            run = run_cache.run_once(replace(data, seed=seed), spec, cfg_for_seed(seed), ks, args.work_dir,
                                     args.reuse, rule, eval_split, store=store)
        runs.append(run)
        found.append(seed)
        status = "reused" if run.get("reused") else f"{run['wall_s']:.0f} s"
        print(f"  {spec.label:<22} seed {seed}: " + "  ".join(
            f"{k}={run['eval'][k]:.3f}" for k in sorted(run["eval"]) if k.startswith("min")) + f"  ({status})",
            flush=True)
    if not runs:
        raise NotRun(f"not run: no seed of {list(args.seeds)} has a finished run in the work folder or the run "
                     "store (--reuse-only)")
    m = Measurement.from_runs(runs, found, dataset_label or data.dataset)
    m.seeds_not_run = missing
    return m


class NotRun(Exception):
    """``--reuse-only`` found no finished run of a row: the row reads ``not run`` (the message says why)."""


def measure(data, spec, budget: Budget, args: argparse.Namespace, ks: tuple[int, ...], backbone: str,
            rule: str = "per_agent", eval_split: str = "test", dataset_label: str = "") -> Measurement:
    """Train/evaluate ``spec`` on ``data`` once per seed of ``--seeds`` with the budget's ``TrainConfig``."""
    def cfg(seed: int):
        return train_config(backbone, budget, seed, args.device, getattr(args, "progress", False),
                            schedule=schedule_of(args))

    return measure_specs(data, spec, cfg, args, ks, rule, eval_split, dataset_label)
