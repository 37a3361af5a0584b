"""The one runner: an experiment's blocks x arms x PnS forms x seeds as ``pns train`` runs over a run store.

:class:`Runner` expands a spec (:class:`~pns_plugin.experiments.spec.Experiment`) under run-time
:class:`Params` (seeds, recipe, budget overrides, selections) into rows: every trained row is one
:class:`Measurement` (one configuration over its seeds, each seed one :class:`~pns_plugin.experiments.store.Job`
in the :class:`~pns_plugin.experiments.store.RunStore`), every other row says why it was not run
(:class:`Status`). The effects are paired over the seeds two rows share (:meth:`Runner.effect_values`).
Bespoke parts (how a block's data is described, what a card adds, extra rows) come from :class:`Hooks`.
"""

from __future__ import annotations

import argparse
import enum
import importlib
import math
import statistics
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError, InputError, PnSError
from pns_plugin.experiments import stats
from pns_plugin.experiments.spec import Arm, Block, Experiment, Recipe
from pns_plugin.experiments.store import Job, RunStore

__all__ = ["Status", "Budget", "Params", "Measurement", "Row", "Hooks", "Runner", "fmt", "EXTENDED_SUFFIX",
           "load_hooks", "PaperTable", "PaperCell", "UnknownPaperCell"]

#: Label suffix of a PnS arm's row in its second (and later) form: ``"LAformer+PnS [extended]"``.
EXTENDED_SUFFIX = " [{form}]"


def fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    return f"{value:.{digits}f}"


class Status(enum.Enum):
    """A row's status: ``MEASURED`` (numbers of its own runs), ``QUOTED`` (a literature row, nothing run),
    ``NOT_RUN`` (with the reason) or ``PARTIAL`` (some numbers measured, the rest not run: Table 9's parameter
    counts without timing). Results files write :attr:`text`; :meth:`parse` reads it back."""

    MEASURED = "measured"
    QUOTED = "quoted"
    NOT_RUN = "not run"
    PARTIAL = "partial"

    @staticmethod
    def parse(text: str) -> Status:
        if text == "measured":
            return Status.MEASURED
        if text == "quoted":
            return Status.QUOTED
        if text.startswith("not run"):
            return Status.NOT_RUN
        return Status.PARTIAL


@dataclass(frozen=True)
class PaperCell:
    """One cell of a published table."""

    table: int | str | None
    row: str
    metric: str
    value: float | None
    column: str = ""

    @property
    def source(self) -> str:
        """``"Table 2, row LAformer+PnS, column mADE_5"``."""
        return f"Table {self.table}, row {self.row}, column {self.column or self.metric}"


class UnknownPaperCell(PnSError, KeyError):
    """A row or column the paper's table does not have."""

    def __str__(self) -> str:  # KeyError's own str() quotes the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class PaperTable:
    """A published table the rows are compared with: caption, dataset and protocol it states, column headings,
    ``rows`` (row -> metric -> value, ``None`` where it prints "-"), notes on quoted rows, its inconsistencies."""

    number: int | str | None
    caption: str = ""
    dataset: str = ""
    protocol: str = ""
    columns: dict[str, str] = field(default_factory=dict)
    rows: dict[str, dict[str, float | None]] = field(default_factory=dict)
    row_notes: dict[str, str] = field(default_factory=dict)
    inconsistencies: list[str] = field(default_factory=list)

    def cell(self, row: str, metric: str) -> PaperCell:
        if row not in self.rows:
            raise UnknownPaperCell(f"Table {self.number} has rows {list(self.rows)}, not {row!r}")
        if metric not in self.rows[row]:
            raise UnknownPaperCell(f"Table {self.number}, row {row!r} has columns {list(self.rows[row])}, "
                                   f"not {metric!r}")
        return PaperCell(self.number, row, metric, self.rows[row][metric], self.columns.get(metric, metric))

    @classmethod
    def from_dict(cls, number, values: dict[str, Any]) -> PaperTable:
        return cls(number, values.get("caption", ""), values.get("dataset", ""), values.get("protocol", ""),
                   dict(values.get("columns", {})), {r: dict(c) for r, c in values.get("rows", {}).items()},
                   dict(values.get("row_notes", {})), list(values.get("inconsistencies", [])))


@dataclass
class Budget:
    """How long each configuration trains (and on how much data); ``changed``: what the overrides changed from
    the recipe (``("40 epochs",)``), named in the effects' comparisons."""

    name: str
    epochs: int
    max_steps_per_epoch: int | None
    batch_size: int
    limit: int | None = None
    changed: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "changed"}

    def describe(self) -> str:
        steps = f", at most {self.max_steps_per_epoch} steps/epoch" if self.max_steps_per_epoch else ""
        limit = f", first {self.limit} sequences per split" if self.limit else ""
        return f"{self.name}: {self.epochs} epoch(s){steps}, batch {self.batch_size}{limit}"


@dataclass
class Params:
    """What one run of an experiment asks for (the command line's choices).

    Attributes:
        seeds: the paired seeds; ``tag_seeds`` gives arms with a tag their own (``{"map": (0, 1, 2)}``).
        recipe: the budget's name in the spec's ``recipes``; ``overrides``: ``epochs``, ``max_steps_per_epoch``
            (0: all), ``batch_size``, ``limit`` (0: all) over it; ``block_epochs``: epochs per block.
        forms: the PnS forms to run (``None``: every arm's own); ``tag_forms``: per tag.
        blocks: the blocks to run (``None``: those marked default); ``options``: options of every run (below the
            block's and the arm's own).
        skip_tags: tag -> why its arms are not run; ``include``: optional arms to run; ``only``: run only these
            arms (``None``: all).
        modes: model-variant modes turned on (``"separate"``).
        reasons: not-run texts by kind (``form``, ``block``, ``only``, ``optional``, ``reuse_only``), formatted with
            ``{form}``, ``{flag}``, ``{chosen}``, ``{seeds}``, ``{blocks}``.
    """

    seeds: tuple[int, ...] = (0,)
    recipe: str = "default"
    overrides: dict[str, int | None] = field(default_factory=dict)
    block_epochs: dict[str, int] = field(default_factory=dict)
    block_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    forms: tuple[str, ...] | None = None
    tag_forms: dict[str, tuple[str, ...]] = field(default_factory=dict)
    form_flags: dict[str, str] = field(default_factory=lambda: {"": "--pns-forms"})
    blocks: tuple[str, ...] | None = None
    options: dict[str, Any] = field(default_factory=dict)
    tag_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    skip_tags: dict[str, str] = field(default_factory=dict)
    include: tuple[str, ...] = ()
    only: tuple[str, ...] | None = None
    modes: tuple[str, ...] = ()
    reuse_only: bool = False
    device: str = "auto"
    threads: int | None = 1
    progress: bool = False
    data_root: str | None = None
    jobs: int = 0
    reasons: dict[str, str] = field(default_factory=dict)


#: Budget fields an override can change, as a comparison names them ("40 epochs").
_OVERRIDE_UNITS = {"epochs": "epochs", "max_steps_per_epoch": "steps/epoch", "batch_size": "a batch",
                   "limit": "sequences per split"}

_REASONS = {
    "form": "not run: the {form} form was not selected ({flag} {chosen})",
    "block": "not run: {block} not selected",
    "only": "not run: only {only} selected",
    "optional": "not run: an optional arm (not asked for)",
    "reuse_only": "not run: no seed of {seeds} has a finished run in the work folder or the run store (--reuse-only)",
    "needs_both": "not run: needs both rows",
}
#: The keys of a run record copied onto a row's per-run card.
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
    #: seeds asked for that had no finished run (reuse-only): the numbers rest on :attr:`seeds` only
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
        """The same measurement restricted to ``seeds`` (each one of :attr:`seeds`), in that order.

        Raises:
            ValueError: a seed of ``seeds`` that this measurement does not have.
        """
        missing = [s for s in seeds if s not in self.seeds]
        if missing:
            raise InputError(f"seeds {missing} are not among this measurement's seeds {self.seeds}")
        index = [self.seeds.index(s) for s in seeds]
        per_seed = {k: [v[i] for i in index] for k, v in self.per_seed.items() if index}
        mean = {k: statistics.fmean(v) for k, v in per_seed.items()}
        std = {k: (statistics.stdev(v) if len(v) > 1 else None) for k, v in per_seed.items()}
        cards = [c for c in self.cards if c.get("seed") in seeds]
        reused = [self.reused[i] for i in index if i < len(self.reused)]
        wall = sum(float(c.get("run_wall_s") or 0.0) for c in cards)
        return Measurement(mean, std, per_seed, list(seeds), cards, wall, reused, self.dataset,
                           list(self.seeds_not_run))

    def prefixed(self, prefix: str) -> Measurement:
        """The same numbers with every metric key renamed ``prefix + key`` (``"zara2:" + "minADE_20"``)."""
        if not prefix:
            return self
        return Measurement({prefix + k: v for k, v in self.mean.items()}, {prefix + k: v for k, v in self.std.items()},
                           {prefix + k: v for k, v in self.per_seed.items()}, self.seeds, self.cards, self.wall_s,
                           self.reused, self.dataset, list(self.seeds_not_run))

    @classmethod
    def from_row_json(cls, row: dict[str, Any]) -> Measurement | None:
        """A measurement from a row of a results JSON (``None``: the row has none)."""
        card = row.get("protocol_card") or {}
        if Status.parse(row.get("status", "")) is not Status.MEASURED or "runs" not in card:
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
    """One row of a report: its label, the paper row it stands for, its :class:`Status` (``reason``: why it was not
    run, or what a partial row lacks), its measurement, whether that is on another dataset than the paper's
    (``standin``), a note, extra card fields, the report columns it has (``None``: all), whether a quoted row sits
    in the main table, and its PnS form."""

    label: str
    paper: PaperTable | None
    paper_row: str | None
    status: Status
    measurement: Measurement | None = None
    standin: bool = False
    note: str = ""
    extra_card: dict[str, Any] = field(default_factory=dict)
    metrics: list[str] | None = None
    in_main_table: bool = True
    pns_form: str | None = None
    reason: str = ""
    block: str | None = None

    @classmethod
    def not_run(cls, label: str, paper, paper_row, reason: str, **kw) -> Row:
        return cls(label, paper, paper_row, Status.NOT_RUN, reason=reason, **kw)

    @property
    def status_text(self) -> str:
        """The status as results files write it (``"not run: <why>"`` for a row that was not run)."""
        if self.status in (Status.NOT_RUN, Status.PARTIAL):
            return self.reason
        return self.status.value

    @property
    def measured(self) -> bool:
        return self.status is Status.MEASURED

    def paper_cell(self, metric: str) -> PaperCell | None:
        if self.paper is None or self.paper_row is None:
            return None
        try:
            return self.paper.cell(self.paper_row, metric)
        except KeyError:
            return None


def common_seeds(*measurements: Measurement) -> list[Measurement]:
    """The measurements restricted to the seeds all of them have, in the first one's order (unchanged when their
    seed lists are equal): a paired comparison never mixes one row's seed with another's."""
    first = measurements[0]
    if all(m.seeds == first.seeds for m in measurements):
        return list(measurements)
    shared = [s for s in first.seeds if all(s in m.seeds for m in measurements)]
    return [m.on_seeds(shared) for m in measurements]


def improvement_row(label: str, paper: PaperTable | None, paper_row: str | None, base: Row, other: Row,
                    metrics: list[str], reason: str = _REASONS["needs_both"]) -> Row:
    """A row of ``100 · (base − other) / base`` per metric (positive = ``other`` better), as the paper prints."""
    if base.measurement is None or other.measurement is None:
        return Row.not_run(label, paper, paper_row, reason, metrics=metrics, pns_form=other.pns_form,
                           block=base.block)
    mean = {}
    for metric in metrics:
        b, o = base.measurement.mean.get(metric), other.measurement.mean.get(metric)
        if b:
            mean[metric] = 100.0 * (b - o) / b
    m = Measurement(mean, {k: None for k in mean}, {k: [v] for k, v in mean.items()}, base.measurement.seeds,
                    [], 0.0, [], base.measurement.dataset)
    return Row(label, paper, paper_row, Status.MEASURED, m, standin=base.standin, metrics=metrics,
               note="Improvement rows are percentages, 100 · (without − with) / without (positive = better).",
               pns_form=other.pns_form, block=base.block)


@dataclass
class EffectValue:
    """One comparison between two rows of a report (``other`` = treatment vs ``base``), paper vs ours."""

    label: str
    metric: str
    base: str
    other: str
    split: str | None = None
    expected: str | None = None
    paper: float | None = None
    margin: float | None = None

    def values(self, rows: dict[str, Row], table: int | str | None) -> dict[str, Any]:
        b, o = rows[self.base], rows[self.other]
        pb, po = b.paper_cell(self.metric), o.paper_cell(self.metric)
        paper_rel = self.paper if self.paper is not None else stats.relative_change(
            pb.value if pb else None, po.value if po else None)
        mb = b.measurement.mean.get(self.metric) if b.measurement else None
        mo = o.measurement.mean.get(self.metric) if o.measurement else None
        form = o.pns_form or b.pns_form
        split = self.split or (o.measurement.dataset if o.measurement else None)
        out: dict[str, Any] = {"label": self.label, "metric": self.metric, "base": self.base, "other": self.other,
                               "pns_form": form, "split": split, "paper_percent": paper_rel,
                               "ours_percent": stats.relative_change(mb, mo),
                               "ours_dataset": (o.measurement.dataset if o.measurement else None),
                               "n": 0, "per_seed_percent": None, "ci95": None, "verdict": None, "entry": None}
        if b.measurement is None or o.measurement is None or not b.measured or not o.measured:
            out["verdict"] = "not run: needs both rows measured"
            return out
        paired_b, paired_o = common_seeds(b.measurement, o.measurement)
        base_vals, other_vals = paired_b.per_seed.get(self.metric), paired_o.per_seed.get(self.metric)
        if not base_vals or not other_vals:
            out["verdict"] = "not comparable: the rows share no seed or lack the metric"
            return out
        if paired_b is not b.measurement:  # the rows were run on different seed lists
            out["paired_on_seeds"] = list(paired_b.seeds)
            out["ours_percent"] = stats.relative_change(paired_b.mean.get(self.metric),
                                                        paired_o.mean.get(self.metric))
        out["n"] = len(base_vals)
        out["per_seed_percent"] = stats.relative_changes(base_vals, other_vals)
        try:
            entry = stats.effect_entry(table, self.label, split or "", self.metric, form, paired_b.seeds, base_vals,
                                       other_vals, paper_rel, self.expected, self.margin or stats.EQUIVALENCE_MARGIN)
        except stats.InsufficientSeeds:
            out["verdict"] = f"no CI: n = {len(base_vals)} < {stats.MIN_SEEDS} seeds"
            return out
        except ValueError as exc:  # no paper number and no stated hypothesis
            out["verdict"] = f"no verdict: {exc}"
            return out
        out["ci95"], out["verdict"], out["entry"] = entry["ci95"], entry["verdict"], entry
        return out


@dataclass
class BlockData:
    """What a block's data is for its rows: why it cannot run (``missing``), its description (the rows' dataset
    label and every effect's split), whether it is another dataset than the paper's (``standin``)."""

    missing: str | None = None
    description: str = ""
    standin: bool = False


class Hooks:
    """The bespoke parts of an experiment's report; the defaults serve any spec (a user's own comparison).

    A spec names a subclass with ``[experiment] hooks = "package.module:Class"``; it is built with the
    :class:`Runner` and may read ``self.runner`` (the experiment, the params, the budgets)."""

    def __init__(self, runner: Runner) -> None:
        self.runner = runner

    def block_data(self, block: Block) -> BlockData:
        """Whether ``block``'s data is here and how its rows name it (default: the block's title or the dataset)."""
        from pns_plugin.data.catalog import dataset_names

        options = self.runner.options_of(block)
        dataset = options.get("dataset", "eth_ucy")
        if dataset not in dataset_names():
            return BlockData(f"not run: dataset {dataset!r} is not registered", block.title or dataset)
        return BlockData(None, block.title or dataset)

    def card(self, block: Block, arm: Arm, form: str | None, job) -> dict[str, Any]:
        """Extra fields of a measured row's card (default: the arm's ``card`` texts)."""
        return {k: block.text(v) if isinstance(v, str) else v for k, v in arm.card.items()}

    def arm_missing(self, block: Block, arm: Arm) -> str | None:
        """Why one arm of a block whose data is here cannot run (e.g. its map is missing); ``None``: it can."""
        return None

    def measure(self) -> list[Row] | None:
        """Rows measured without training (a timing table); ``None``: the runner trains and evaluates the arms."""
        return None

    def effects(self) -> list[EffectValue] | None:
        """The effects, when they depend on what :meth:`measure` found; ``None``: the spec's."""
        return None

    def row_reason(self, block: Block, arm: Arm, form: str | None, error: PnSError) -> str:
        """A row whose specs cannot be built (``error``: e.g. a map option on data without a map)."""
        return f"not run: {error}"

    def finish_rows(self, rows: list[Row]) -> list[Row]:
        """The report's rows, in order (default: as the runner made them)."""
        return rows

    def setup(self) -> dict[str, Any]:
        """Fields of the report's setup block beyond the runner's (default: the spec's ``texts.setup``)."""
        return dict(self.runner.experiment.texts.get("setup", {}))

    def notes(self) -> list[str]:
        return list(self.runner.experiment.texts.get("notes", []))

    def sections(self, report) -> list[tuple[str, str]]:
        """Extra Markdown sections ``(title, body)`` after the effects."""
        return []

    def extra_json(self, report) -> dict[str, Any]:
        """Extra top-level keys of the results JSON."""
        return {}

    def one_budget(self) -> bool:
        """Whether the setup block states one budget (``False``: the hooks state one per block)."""
        return True

    def paper_title(self) -> str:
        """How a grouped report names the paper's numbers (default: the paper's dataset)."""
        return ""

    def groups(self, rows: list[Row]) -> list[dict[str, Any]]:
        """The report's data groups (``[]``: one table of rows); each ``{"key", "title", "labels", "paper_data",
        "lines", "info"}``."""
        return []


def load_hooks(target: str | None):
    """The :class:`Hooks` subclass ``"package.module:Class"`` (``None``: :class:`Hooks`)."""
    if not target:
        return Hooks
    module, _, name = target.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"hooks {target!r}: cannot import it ({exc})") from exc


def _matches(options: dict[str, Any], condition: dict[str, Any]) -> bool:
    return all(options.get(k) == v for k, v in condition.items())


class Runner:
    """Runs one experiment under :class:`Params` over a :class:`RunStore` (see the module docstring)."""

    def __init__(self, experiment: Experiment, params: Params, store: RunStore, paper: PaperTable | None = None):
        self.experiment, self.params, self.store, self.paper = experiment, params, store, paper
        self.reasons = {**_REASONS, **experiment.texts.get("not_run", {}), **params.reasons}
        for module in experiment.code:  # a user's own model and data: registered when their package is imported
            importlib.import_module(module)
        self.hooks = load_hooks(experiment.hooks)(self)
        self.budgets: dict[str, Budget] = {}

    # ------------------------------------------------------------------------------------------------ selection
    def selected_blocks(self) -> list[Block]:
        chosen = self.params.blocks
        return [b for b in self.experiment.blocks if (b.default if chosen is None else b.name in chosen)]

    def recipe(self, block: Block) -> tuple[Recipe, Budget]:
        """The block's recipe (the spec's, with the block's overrides) and its budget after the overrides."""
        name = self.params.recipe
        if name not in self.experiment.recipes:
            raise ConfigError(f"{self.experiment.path}: no recipe {name!r} (recipes: "
                              f"{', '.join(self.experiment.recipes)})")
        recipe = self.experiment.recipes[name]
        over = block.recipes.get(name, {})
        recipe = replace(recipe, **{k: v for k, v in over.items() if k != "options"},
                         options={**recipe.options, **over.get("options", {})})
        budget = Budget(recipe.label, recipe.epochs, recipe.max_steps_per_epoch, recipe.batch_size, recipe.limit)
        changed = False
        overrides = dict(self.params.overrides)
        if block.name in self.params.block_epochs:
            overrides["epochs"] = self.params.block_epochs[block.name]
        for key in ("epochs", "max_steps_per_epoch", "batch_size", "limit"):
            if overrides.get(key) is not None:
                value = overrides[key]
                setattr(budget, key, (value or None) if key in ("max_steps_per_epoch", "limit") else value)
                changed = True
        if changed:
            budget.name += "+overrides"
            budget.changed = tuple(f"{getattr(budget, k) or 'all'} {unit}" for k, unit in _OVERRIDE_UNITS.items()
                                   if getattr(budget, k) != getattr(recipe, k))
        self.budgets[block.name] = budget
        return recipe, budget

    def options_of(self, block: Block, arm: Arm | None = None, variant=None, form: str | None = None,
                   seed: int | None = None) -> dict[str, Any]:
        """The ``pns train`` options of one run (see :class:`Params` for the order they apply in)."""
        recipe, budget = self.recipe(block)
        e = self.experiment
        options = {**e.options, **recipe.options, "epochs": budget.epochs,
                   "max_steps_per_epoch": budget.max_steps_per_epoch, "batch_size": budget.batch_size,
                   **({"limit": budget.limit} if budget.limit is not None else {}), **self.params.options,
                   **block.options, **self.params.block_options.get(block.name, {})}
        if arm is not None:
            options.update(arm.options)
            for tag in arm.tags:
                options.update(block.tag_options.get(tag, {}))
            if arm.pns is None:
                options["pns"] = False
            else:
                options.update(pns=True, pns_form=form or arm.forms[0],
                               **{k: v for k, v in arm.pns.items()})
        if variant is not None:
            options.update(variant.options)
        for condition, values in (*e.options_if, *recipe.options_if, *(variant.options_if if variant else ())):
            if _matches(options, condition):
                options.update(values)
        options.update(device=self.params.device, progress=self.params.progress,
                       threads=self.params.threads or None)
        if self.params.data_root is not None:
            options["data_root"] = self.params.data_root
        if seed is not None:
            options["seed"] = seed
        return options

    def specs(self, options: dict[str, Any]):
        """``(DataSpec, ModelSpec, TrainConfig)`` of run options, through ``pns train``'s reader."""
        from pns_plugin.apps.train_flags import FLAGS

        namespace = argparse.Namespace(**{**vars(self._defaults()), **options})
        return FLAGS.specs(namespace)

    _DEFAULTS: argparse.Namespace | None = None

    @classmethod
    def _defaults(cls) -> argparse.Namespace:
        if cls._DEFAULTS is None:
            from pns_plugin.apps.train_flags import FLAGS

            cls._DEFAULTS = FLAGS.parser().parse_args([])
        return cls._DEFAULTS

    def forms_of(self, arm: Arm) -> tuple[str | None, ...]:
        """The forms an arm's rows come in: its own (a PnS arm), its treatment's (an improvement row), else one."""
        if arm.improvement is not None:
            return self.forms_of(self.experiment.arm(arm.improvement[1]))
        return arm.forms if arm.pns is not None else (None,)

    def label(self, block: Block, arm: Arm, form: str | None) -> str:
        name = block.text(arm.name)
        first = self.forms_of(arm)[0]
        if form is not None and form != first:
            name += EXTENDED_SUFFIX.format(form=form)
        label = self.experiment.texts.get("row_label", block.label)
        return label.format(arm=name, block=block.name, **block.vars)

    def forms_for(self, arm: Arm) -> tuple[str, ...]:
        chosen = self.params.forms or tuple(dict.fromkeys(f for a in self.experiment.arms for f in a.forms))
        for tag in arm.tags:
            if tag in self.params.tag_forms:
                return tuple(f for f in self.params.tag_forms[tag] if f in chosen)
        return chosen

    def seeds_for(self, arm: Arm) -> tuple[int, ...]:
        for tag in arm.tags:
            if self.params.tag_seeds.get(tag):
                return tuple(self.params.tag_seeds[tag])
        return tuple(self.params.seeds)

    def metrics_of(self, block: Block) -> list[str]:
        prefix = block.text(block.metric_prefix) or ""
        return [prefix + m for m in self.experiment.metrics]

    # ------------------------------------------------------------------------------------------------ plan
    def _status(self, block: Block, arm: Arm, form: str | None, data: BlockData, selected: bool) -> str | None:
        """Why a row is not run (``None``: it runs)."""
        r, p = self.reasons, self.params
        if not selected:
            return r["block"].format(block=block.name, blocks=", ".join(b.name for b in self.selected_blocks()))
        if p.only is not None and arm.name not in p.only:
            return r["only"].format(only=", ".join(p.only))
        if arm.optional and arm.name not in p.include:
            return r["optional"].format(arm=arm.name)
        for tag in arm.tags:
            if tag in p.skip_tags:
                return p.skip_tags[tag]
        if data.missing:
            return data.missing
        missing = self.hooks.arm_missing(block, arm)
        if missing:
            return missing
        if arm.pns is not None:
            chosen = self.forms_for(arm)
            if form not in chosen:
                every = self.params.forms or chosen
                flag = next((p.form_flags[t] for t in arm.tags if t in p.tag_forms and tuple(chosen) != tuple(every)
                             and t in p.form_flags), p.form_flags.get("", "--pns-forms"))
                return r["form"].format(form=form, flag=flag, chosen=" ".join(chosen))
        return None

    def plan(self) -> list[dict[str, Any]]:
        """Every row of every block (selected or not, as the spec lists them): ``{"block", "arm", "form", "label",
        "reason", "jobs": [(seed, variant, Job)], "data"}``."""
        out = []
        selected = {b.name for b in self.selected_blocks()}
        report_all = self.experiment.texts.get("unselected_blocks", "omit") == "not run"
        for block in self.experiment.blocks:
            if block.name not in selected and not report_all:
                continue
            data = self.hooks.block_data(block)
            for arm in self.experiment.arms:
                if block.arms and arm.name not in block.arms:
                    continue
                for form in self.forms_of(arm):
                    item = {"block": block, "arm": arm, "form": form, "label": self.label(block, arm, form),
                            "data": data, "jobs": [], "reason": None}
                    out.append(item)
                    if arm.improvement is not None:
                        continue
                    item["reason"] = self._status(block, arm, form, data, block.name in selected)
                    if item["reason"] is None:
                        self._jobs(item)
        return out

    def _jobs(self, item: dict[str, Any]) -> None:
        block, arm, form = item["block"], item["arm"], item["form"]
        variants = [v for v in self.experiment.models if v.when is None or v.when in self.params.modes]
        for variant in variants:
            ks = tuple(variant.ks or self.experiment.ks)
            for seed in self.seeds_for(arm):
                try:
                    data, spec, cfg = self.specs(self.options_of(block, arm, variant, form, seed))
                except PnSError as exc:
                    item["reason"], item["jobs"] = self.hooks.row_reason(block, arm, form, exc), []
                    return
                split = block.split or self.experiment.split
                item["jobs"].append((seed, variant, Job(data, spec, cfg, ks, self.experiment.rule, split)))

    # ------------------------------------------------------------------------------------------------ run
    def run(self) -> list[Row]:
        """Make (or reuse) every run of the plan and return the report's rows."""
        measured = self.hooks.measure()
        if measured is not None:
            return measured
        plan = self.plan()
        jobs = [job for item in plan for _, _, job in item["jobs"]]
        records = self.store.run_all(jobs, self.params.jobs, self.params.threads or 1,
                                     reuse_only=self.params.reuse_only)
        by_job = dict(zip(map(id, jobs), records))
        rows: list[Row] = []
        made: dict[tuple[str, str | None, str], Row] = {}
        for item in plan:
            block, arm, form = item["block"], item["arm"], item["form"]
            if arm.improvement is not None:
                base, treatment = (made.get((block.name, None, a)) or made.get((block.name, form, a))
                                   for a in arm.improvement)
                paper_row = block.text(arm.paper_row)
                rows.append(improvement_row(item["label"], self.paper, paper_row, base, treatment,
                                            self.metrics_of(block)))
                continue
            row = self._row(item, by_job)
            made[(block.name, form, arm.name)] = row
            rows.append(row)
        return self.hooks.finish_rows(rows)

    def _row(self, item: dict[str, Any], by_job: dict[int, dict | None]) -> Row:
        block, arm, form, data = item["block"], item["arm"], item["form"], item["data"]
        metrics = self.metrics_of(block) if block.metric_prefix else None
        common = {"standin": data.standin, "note": arm.note, "pns_form": form, "metrics": metrics,
                  "block": block.name}
        paper_row = block.text(arm.paper_row)
        if item["reason"] is not None:
            return Row.not_run(item["label"], self.paper, paper_row, item["reason"], **common)
        measurement = None
        for variant in [v for v in self.experiment.models if v.when is None or v.when in self.params.modes]:
            runs = [(seed, by_job[id(job)]) for seed, v, job in item["jobs"] if v is variant]
            found = [(s, r) for s, r in runs if r is not None]
            for seed, record in runs:
                if record is None:
                    print(f"  {item['label']:<22} seed {seed}: no finished run in the work folder or the run store "
                          "(--reuse-only): left out", flush=True)
            if not found:
                seeds = list(self.seeds_for(arm))
                return Row.not_run(item["label"], self.paper, paper_row,
                                   self.reasons["reuse_only"].format(seeds=seeds), **common)
            m = Measurement.from_runs([r for _, r in found], [s for s, _ in found], data.description)
            m.seeds_not_run = [s for s, r in runs if r is None]
            for seed, record in found:
                state = "reused" if record.get("reused") else f"{record['wall_s']:.0f} s"
                print(f"  {item['label']:<22} seed {seed}: " + "  ".join(
                    f"{k}={record['eval'][k]:.3f}" for k in sorted(record["eval"]) if k.startswith("min"))
                    + f"  ({state})", flush=True)
            if measurement is None:
                measurement = m
            else:
                measurement = measurement.merged(m, [k for k in m.mean if any(k.endswith(s) for s in variant.keep)])
        measurement = measurement.prefixed(block.text(block.metric_prefix) or "")
        return Row(item["label"], self.paper, paper_row, Status.MEASURED, measurement,
                   extra_card=self.hooks.card(block, arm, form, item["jobs"][0][2]), **common)

    # ------------------------------------------------------------------------------------------------ effects
    def effects(self) -> list[EffectValue]:
        """Every effect of every block, per form of its arms (block, then form, then effect, then metric)."""
        own = self.hooks.effects()
        if own is not None:
            return own
        out = []
        selected = {b.name for b in self.selected_blocks()}
        report_all = self.experiment.texts.get("unselected_blocks", "omit") == "not run"
        forms = tuple(dict.fromkeys(f for a in self.experiment.arms if a.pns is not None for f in a.forms))
        for block in self.experiment.blocks:
            if block.name not in selected and not report_all:
                continue
            data = self.hooks.block_data(block)
            changed = self.recipe(block)[1].changed  # an effect off the recipe's budget says so
            for form in forms or (None,):
                for spec in self.experiment.effects:
                    base, treatment = self.experiment.arm(spec.baseline), self.experiment.arm(spec.treatment)
                    if block.arms and not {base.name, treatment.name} <= set(block.arms):
                        continue
                    has = [a for a in (base, treatment) if a.pns is not None]
                    if not has and form != (forms or (None,))[0]:
                        continue  # an effect between two rows without PnS, once
                    if has and not all(form in a.forms for a in has):
                        continue
                    expected = block.text(spec.expected) if spec.expected else None
                    split = block.text(spec.split, description=data.description) if spec.split else None
                    comparison = block.text(spec.comparison) + (f" ({', '.join(changed)})" if changed else "")
                    for metric in spec.metrics:
                        prefix = block.text(block.metric_prefix) or ""
                        out.append(EffectValue(comparison, prefix + metric,
                                               self.label(block, base, form if base.pns is not None else None),
                                               self.label(block, treatment, form if treatment.pns is not None
                                                          else None),
                                               split, expected, spec.paper, spec.margin))
        return out
