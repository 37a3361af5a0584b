"""The vehicle tables (2, 4-8, 10): LAformer variants in both PnS forms, measured at K = 10, 5 and 1."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field, replace
from typing import Any

from pns_reproductions.budgets import Budget, resolve_budget
from pns_reproductions.datasets import MAP_DATASETS, NO_HD_MAP_AV1, VEHICLE_PROTOCOL_AV1, vehicle_data
from pns_reproductions.effects import Effect
from pns_reproductions.flags import make_parser, parse_args
from pns_reproductions.forms import LAFORMER_DIFFERENCES, FormUnavailable, form_available, pns_config
from pns_reproductions.measurements import Measurement, NotRun, Row, fmt, measure
from pns_reproductions.paper_numbers import table
from pns_reproductions.rendering import Report, base_setup, finish

__all__ = ["VEHICLE_KS", "DEFAULT_VEHICLE_BUDGET", "Variant", "with_forms", "form_effects", "vehicle_parser",
           "add_vehicle_args", "laformer_spec", "measure_laformer", "mode_models", "run_vehicle_variants",
           "vehicle_setup", "simple_vehicle_table", "EXTENDED_SUFFIX", "VEHICLE_DATASETS", "SeparateDataReport",
           "DataGroup"]

#: K values every vehicle run is evaluated at (so one run serves every vehicle table).
VEHICLE_KS = (10, 5, 1)
#: Default LAformer budget on this CPU: the whole Argoverse 1 train split (1,382 sequences) per epoch.
DEFAULT_VEHICLE_BUDGET = Budget("default", epochs=25, max_steps_per_epoch=None, batch_size=16)
#: Label suffix of the extended-form twin of a paper row.
EXTENDED_SUFFIX = " [extended]"


@dataclass
class Variant:
    """One row of a vehicle table: a LAformer configuration.

    ``pns``: ``PnSConfig`` overrides of this row (``None``: no PnS; ``{}``: the form's defaults);
    ``form``: ``"paper"`` / ``"extended"`` once :func:`with_forms` has expanded the row."""

    label: str
    paper_row: str | None
    pns: dict[str, Any] | None = None
    use_map: bool = False
    note: str = ""
    form: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def config(self):
        return None if self.pns is None else pns_config(self.form or "extended", **self.pns)


def with_forms(variants: list[Variant]) -> list[Variant]:
    """Each PnS row as its paper-form row (the paper's label) followed by its extended twin (``[extended]``)."""
    out = []
    for v in variants:
        if v.pns is None:
            out.append(v)
            continue
        out.append(replace(v, form="paper"))
        out.append(replace(v, label=v.label + EXTENDED_SUFFIX, form="extended"))
    return out


def form_effects(effects: list[Effect], variants: list[Variant], forms=("paper", "extended")) -> list[Effect]:
    """Every effect once per form: the extended one compares the ``[extended]`` twins of the PnS rows."""
    has_pns = {v.label for v in variants if v.pns is not None}
    out = []
    for form in ("paper", "extended"):
        if form not in forms:
            continue
        for e in effects:
            if e.base not in has_pns and e.other not in has_pns:
                if form == "paper":
                    out.append(e)
                continue
            suffix = "" if form == "paper" else EXTENDED_SUFFIX
            base = e.base + (suffix if e.base in has_pns else "")
            other = e.other + (suffix if e.other in has_pns else "")
            out.append(replace(e, base=base, other=other))
    return out


def _metres(text: str) -> float:
    """``--min-target-displacement``'s value: a distance in metres, ``>= 0``."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a distance in metres >= 0, got {text!r}")
    return value


def add_vehicle_args(p: argparse.ArgumentParser, nuscenes: bool = True) -> None:
    p.add_argument("--mode-models", choices=["shared", "separate"], default=None,
                   help="one 10-mode model for K=5 and K=10 (shared, default) or separate 5- and 10-mode models "
                        "(default with --paper-budget)")
    p.add_argument("--targets", choices=["focal", "all"], default="focal",
                   help="Argoverse 1: focal (the AGENT, 1,382 training samples) or all (every vehicle observed at all "
                        "50 steps is a training target); evaluation stays on the AGENT")
    p.add_argument("--min-target-displacement", type=_metres, default=None, metavar="METRES",
                   help="train only on targets that move at least METRES over the future (with Argoverse 1 "
                        "--targets all: every moving, fully observed vehicle); val/test keep every target "
                        "(default: all targets)")
    if nuscenes:
        p.add_argument("--nuscenes-version", default="v1.0-trainval")


#: ``--dataset`` choices of the vehicle ablation tables (5-8, 10): the first is the default.
VEHICLE_DATASETS = ("argoverse1", "nuscenes", "nuscenes_scenarionet", "av2_sensor", "argoverse2")


def vehicle_parser(number: int, description: str, datasets=VEHICLE_DATASETS) -> argparse.ArgumentParser:
    p = make_parser(number, description, datasets=datasets, default_dataset=datasets[0])
    add_vehicle_args(p)
    return p


def mode_models(args: argparse.Namespace) -> str:
    choice = getattr(args, "mode_models", None)
    if choice:
        return choice
    return "separate" if getattr(args, "paper_budget", False) else "shared"


def laformer_spec(data, num_modes: int, use_map: bool = False, pns=None, refinement: bool = False):
    """A LAformer ``ModelSpec`` for ``data``'s horizon (``pns``: a ``PnSConfig`` or ``None``), as ``pns train``
    builds it; the map rows keep LAformer's top-k lane segments per mode (2 for K <= 5, else 4:
    ``pns train --lane-top-k``)."""
    from pns_plugin.data.registry import backbone_horizon
    from pns_plugin.engine.models import ModelSpec

    obs_len, pred_len = backbone_horizon(data)
    kwargs: dict[str, Any] = dict(hidden_dim=64, num_modes=num_modes, obs_len=obs_len, pred_len=pred_len,
                                  use_map=use_map, refinement=refinement)
    if use_map:
        kwargs["lane_top_k"] = 2 if num_modes <= 5 else 4
    return ModelSpec("laformer", kwargs, None if pns is None else pns.to_dict())


def measure_laformer(data, budget: Budget, args: argparse.Namespace, pns=None, use_map: bool = False,
                     dataset_label: str = "", eval_split: str | None = None) -> Measurement:
    """LAformer (± PnS, ± HD) evaluated at K = 10, 5, 1.

    ``--mode-models shared`` (default): one 10-mode model, K = 5 from its 5 most probable modes.
    ``--mode-models separate`` (default with ``--paper-budget``): a 5-mode model gives the K = 5 (and
    K = 1) numbers, a 10-mode model the K = 10 ones, as LAformer trains separate models on nuScenes.
    """
    # nuScenes' prediction-challenge splits are train / train_val / val (no public test ground truth)
    split = eval_split or ("val" if data.dataset == "nuscenes" else "test")
    ten = measure(data, laformer_spec(data, 10, use_map, pns), budget, args, VEHICLE_KS, "laformer",
                  eval_split=split, dataset_label=dataset_label)
    if mode_models(args) != "separate":
        return ten
    five = measure(data, laformer_spec(data, 5, use_map, pns), budget, args, (5, 1), "laformer",
                   eval_split=split, dataset_label=dataset_label)
    return ten.merged(five, [k for k in five.mean if k.endswith("_5") or k.endswith("_1")])


def run_vehicle_variants(args, number: int, variants: list[Variant], budget: Budget, data, data_desc: str,
                         missing: str | None, standin: bool, data_for=None, missing_for=None,
                         card_extra: dict[str, Any] | None = None, eval_split: str | None = None,
                         seeds_for=None, forms_for=None) -> list[Row]:
    """Measure every variant (or mark it not run) as :class:`Row` objects.

    ``data_for(variant)`` / ``missing_for(variant)``: the ``DataSpec`` / not-run reason of one variant (Table 2:
    the map rows of Argoverse 1 need the road map); default ``data`` / ``missing`` for every row.
    ``seeds_for(variant)`` / ``forms_for(variant)``: the seeds / PnS forms of one variant (Table 2's
    ``--map-seeds`` / ``--map-forms``); default ``args.seeds`` / ``--pns-forms``.
    ``card_extra``: fields added to every measured row's card (dataset size, the small-data warning, budget)."""
    rows = []
    forms = getattr(args, "pns_forms", None) or ("paper", "extended")
    for v in variants:
        def row(status, m=None, v=v, **kw):
            return Row(v.label, number, v.paper_row, status, m, standin=standin, note=v.note, pns_form=v.form, **kw)

        why = missing_for(v) if missing_for is not None else missing
        if why:
            rows.append(row(why))
            continue
        d = data_for(v) if data_for is not None else data
        chosen = tuple(forms_for(v)) if forms_for is not None else tuple(forms)
        if v.form is not None and v.form not in chosen:
            flag = "--pns-forms" if chosen == tuple(forms) else "--map-forms"
            rows.append(row(f"not run: the {v.form} form was not selected ({flag} {' '.join(chosen)})"))
            continue
        if v.form is not None and not form_available(v.form):
            rows.append(row("not run: PnSConfig.paper() is not available in this checkout"))
            continue
        if v.use_map and getattr(d, "map", None) is None:
            rows.append(row(NO_HD_MAP_AV1 if d.dataset == "argoverse1" else
                            f"not run: no map in this data ({d.dataset} with map=None)"))
            continue
        try:
            cfg = v.config()
        except FormUnavailable as exc:
            rows.append(row(f"not run: {exc}"))
            continue
        seeds = list(seeds_for(v)) if seeds_for is not None else list(args.seeds)
        run_args = args if seeds == list(args.seeds) else argparse.Namespace(**{**vars(args), "seeds": seeds})
        try:
            m = measure_laformer(d, budget, run_args, cfg, v.use_map, dataset_label=data_desc, eval_split=eval_split)
        except NotRun as exc:
            rows.append(row(str(exc)))
            continue
        rows.append(row("measured", m,
                        extra_card={**(card_extra or {}),
                                    "pns_config": cfg.to_dict() if cfg is not None else None,
                                    "mode_models": mode_models(args),
                                    "map": (f"{d.map} (use_map)" if v.use_map else
                                            "none (map-free model: no lane module; lanes in the batch are never "
                                            "read)"),
                                    "baseline": "LAformer defaults (already the official loss and optimiser); "
                                                "differences from the official code: " + "; ".join(
                                                    LAFORMER_DIFFERENCES)}))
    return rows


def vehicle_setup(args, number: int, budget: Budget, data, data_desc: str, ours: str, **extra) -> dict[str, Any]:
    info = table(number)
    if data is not None and data.dataset == "argoverse1":
        protocol = VEHICLE_PROTOCOL_AV1
    elif data is not None and data.dataset in MAP_DATASETS:
        protocol = MAP_DATASETS[data.dataset].protocol + "."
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


def simple_vehicle_table(number: int, title: str, variants: list[Variant], effects: list[Effect],
                         argv: list[str] | None, allow_unknown: bool, ours: str, notes: list[str] | None = None,
                         description: str = "") -> int:
    """The whole script of an ablation table (5-8, 10): parse flags, measure every variant in both PnS forms,
    write the report with each effect per form."""
    args = parse_args(vehicle_parser(number, description or title), argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "laformer", DEFAULT_VEHICLE_BUDGET)
    data, data_desc, missing = vehicle_data(args, budget)
    print(f"Table {number}: {title} on {data_desc}, {budget.describe()}", flush=True)
    standin = data is not None and data.dataset != "nuscenes"
    rows_in = with_forms(variants)
    rows = run_vehicle_variants(args, number, rows_in, budget, data, data_desc, missing, standin)
    info = table(number)
    setup = vehicle_setup(args, number, budget, data, data_desc, ours)
    all_notes = list(notes or []) + [
        "Rows named as in the paper use the paper's PnS form (PnSConfig.paper()); the rows marked [extended] "
        "are the same configuration with the extended form (PnSConfig() defaults).",
        "Each configuration is trained from scratch with the same seed(s) and data order; the paper's "
        "differences between ablation rows are 1-5 %, smaller than the seed-to-seed spread of a short CPU "
        "budget: a verdict needs >= 3 --seeds (the effects table gives each its 95 % CI).",
        "Runs that are identical across tables (e.g. the default LAformer+PnS) are trained once and reused.",
    ]
    report = Report(number, title, list(info.columns), rows, setup, all_notes, form_effects(effects, variants))
    return finish(report, args, t0)


# ------------------------------------------------------------------------------------------- reports by dataset
@dataclass
class DataGroup:
    """The rows of one dataset in a :class:`SeparateDataReport` (``paper_data``: the paper's own dataset)."""

    key: str
    title: str
    labels: list[str]
    paper_data: bool = False
    lines: list[str] = field(default_factory=list)  # shown under the group's heading (size, budget, warnings)
    info: dict[str, Any] = field(default_factory=dict)  # the group's entry in the JSON


@dataclass
class SeparateDataReport(Report):
    """A :class:`Report` whose rows are grouped by dataset, the paper's numbers beside the paper's data only.

    Rows of a group that is not the paper's data keep their ``paper_row`` (each effect still states the
    paper's relative change, the direction its verdict is read against) but carry no paper value and no
    "measured − paper" difference, in the JSON or the Markdown: the paper's numbers appear only beside
    rows measured on the paper's data, or in the paper's own rows (``paper_rows``)."""

    groups: list[DataGroup] = field(default_factory=list)
    paper_rows: list[str] = field(default_factory=list)  # the paper's row labels shown as the paper's numbers
    paper_title: str = ""
    extra_json: dict[str, Any] = field(default_factory=dict)

    def _other_data(self) -> set[str]:
        return {label for g in self.groups if not g.paper_data for label in g.labels}

    def row_dict(self, row: Row) -> dict[str, Any]:
        out = super().row_dict(row)
        group = next((g for g in self.groups if row.label in g.labels), None)
        out["dataset"] = group.key if group else None
        if row.label in self._other_data():
            for cell in out["metrics"].values():
                cell.update(paper=None, paper_source=None, diff=None)
            out["paper_comparable"] = False
            out["source"] = None
        return out

    def to_json(self) -> dict[str, Any]:
        data = super().to_json()
        info = table(self.number)
        data["paper_numbers"] = {
            "note": f"the paper's numbers ({info.dataset}, its full data): shown as the paper's only, never as a "
                    "reference for rows measured on other data",
            "rows": {r: {m: info.rows[r].get(m) for m in self.metrics} for r in self.paper_rows if r in info.rows}}
        data["datasets"] = [{"key": g.key, "title": g.title, "paper_data": g.paper_data, "rows": g.labels, **g.info}
                            for g in self.groups]
        data.update(self.extra_json)
        return data

    def _cell(self, row: Row, metric: str) -> str:
        m = row.measurement
        if row.status == "quoted":
            return "— (quoted)"
        if not row.status == "measured" or m is None or m.mean.get(metric) is None:
            return "not run" if row.status.startswith("not run") else "-"
        if row.label.startswith("Improvement") or " Improvement" in row.label:
            return f"{m.mean[metric]:+.1f} %"
        return self._value(m.mean[metric], m.std.get(metric), row, len(m.seeds))

    def _main_tables(self) -> list[str]:
        info = table(self.number)
        by_label = {r.label: r for r in self.rows}
        cols = [info.columns.get(m, m) for m in self.metrics]
        lines: list[str] = []
        if self.paper_rows:
            lines += [f"**The paper's numbers** ({self.paper_title or info.dataset}; quoted, not measured here):", "",
                      "| paper row | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
            for name in self.paper_rows:
                vals = [fmt(info.rows.get(name, {}).get(m), 2) for m in self.metrics]
                lines.append(f"| {name} | " + " | ".join(vals) + " |")
            lines.append("")
        for g in self.groups:
            lines += [f"**{g.title}**" + ("" if g.paper_data else " — measured here; the paper's numbers do not "
                                                                   "apply to this data"), ""]
            lines += [f"- {text}" for text in g.lines]
            if g.lines:
                lines.append("")
            if g.paper_data:
                head = ["row", "PnS form"] + [f"{c} {w}" for c in cols for w in ("paper", "measured", "Δ")]
            else:
                head = ["row", "PnS form"] + cols
            lines += ["| " + " | ".join(head + ["status"]) + " |", "|" + "---|" * (len(head) + 1)]
            for label in g.labels:
                row = by_label[label]
                cells = [row.label, row.pns_form or "-"]
                for metric in self.metrics:
                    if g.paper_data:
                        pc = row.paper_cell(metric)
                        value = row.measurement.mean.get(metric) if row.measurement else None
                        diff = (value - pc.value if value is not None and pc is not None and pc.value is not None
                                and row.status == "measured" else None)
                        cells += [fmt(pc.value if pc else None, 2), self._cell(row, metric), fmt(diff, 3)]
                    else:
                        cells.append(self._cell(row, metric))
                lines.append("| " + " | ".join(cells + [row.status]) + " |")
            lines.append("")
        quoted = [r for r in self.rows if r.status == "quoted" and r.in_main_table and r.label not in self.paper_rows
                  and not any(r.label in g.labels for g in self.groups)]
        if quoted:
            lines += ["**Other methods** (the paper's numbers for them; nothing of theirs is run here):", "",
                      "| row | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
            for row in quoted:
                lines.append(f"| {row.label} | " + " | ".join(
                    fmt((row.paper_cell(m).value if row.paper_cell(m) else None), 2) for m in self.metrics) + " |")
            lines.append("")
        return lines[:-1] if lines and lines[-1] == "" else lines

    def to_markdown(self) -> str:
        lines = super().to_markdown().split("\n")
        try:
            start = next(i for i, line in enumerate(lines) if line.startswith("| row | PnS form | metric |"))
        except StopIteration:
            return "\n".join(lines)
        end = next((i for i in range(start, len(lines)) if lines[i] == ""), len(lines))
        if end + 1 < len(lines) and lines[end + 1].startswith("† measured on a different dataset"):
            del lines[end + 1:end + 3]
        lines[start:end] = self._main_tables()
        return "\n".join(lines)
