"""The one report writer: a results file's ``.md`` / ``.json``, the trivial-baseline block, ``effects.json`` and the
README block made from it.

:class:`Report` renders the rows of a :class:`~pns_plugin.experiments.runner.Runner` (one table, or one table per
data group), their cards, the effects with their CIs and verdicts (:mod:`pns_plugin.experiments.stats`), the notes
and any hook sections; :meth:`Report.write` also puts the best trivial baseline of each evaluated split under the
main table (:func:`baseline_block`, from ``baselines.json`` in the same folder) and rebuilds ``effects.json``
(:func:`write_effects`) from every results file there.
"""

from __future__ import annotations

import json
import shlex
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError
from pns_plugin.experiments import stats
from pns_plugin.experiments.evaluation_ids import canonical_data, evaluation_id, rule_name
from pns_plugin.experiments.provenance import newest_commit, results_stamp, tree_state
from pns_plugin.experiments.runner import EffectValue, PaperTable, Row, Status, fmt

__all__ = ["Report", "Group", "card_line", "baseline_block", "baseline_rows", "baseline_arms", "insert_baseline_block",
           "render_results", "EffectsConfig", "collect_effects", "write_effects", "render_readme_snippet",
           "readme_block", "update_readme", "carry_build_stamps", "effect_key", "lookup", "evaluation_id",
           "canonical_data", "BASELINES_BEGIN", "BASELINES_END", "BASELINES_FILE"]

BASELINES_FILE = "baselines.json"
#: Where a results folder keeps the PnS arms' ``pns interventions`` files, ``<run id>.json``.
XK_FOLDER = "interventions/headline"
BASELINES_BEGIN = ("<!-- trivial-baselines:begin (generated from this table's .json and baselines.json by "
                   "`pns reproduce render`; do not edit) -->")
BASELINES_END = "<!-- trivial-baselines:end -->"
#: Form -> how a card names it.
_FORM_NOTES = {None: "no PnS", "paper": "paper form: PnSConfig.paper(), the paper's Eq. 1-6 as written"}
_FORM_CARDS = {"paper": "paper form (PnSConfig.paper())", "extended": "extended form (PnSConfig() defaults)",
               None: "no PnS"}


def form_note(form: str | None, extensions: tuple[str, ...] = ()) -> str:
    """One line for a card: which PnS a row ran (``extensions``: how the extended form's are described; default
    their names)."""
    if form in _FORM_NOTES:
        return _FORM_NOTES[form]
    if not extensions:
        from pns_plugin.core.config import PnSConfig

        extensions = tuple(PnSConfig().extensions())
    return "extended form: PnSConfig() defaults; extensions: " + "; ".join(extensions)


@dataclass
class Group:
    """The rows of one dataset in a grouped report (``paper_data``: the paper's own dataset, shown beside the
    paper's numbers; any other group never is)."""

    key: str
    title: str
    labels: list[str]
    paper_data: bool = False
    lines: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class Report:
    """Everything one results file holds (see the module docstring).

    ``groups`` (with ``paper_rows``: the paper's rows quoted above them) lays the main table out per dataset: rows
    of a group that is not the paper's data keep their ``paper_row`` (each effect still reads the paper's change)
    but carry no paper value and no difference."""

    number: int | str | None
    title: str
    metrics: list[str]
    rows: list[Row]
    setup: dict[str, Any]
    paper: PaperTable | None = None
    notes: list[str] = field(default_factory=list)
    effects: list[EffectValue] = field(default_factory=list)
    extra_sections: list[tuple[str, str]] = field(default_factory=list)
    wall_s: float = 0.0
    groups: list[Group] = field(default_factory=list)
    paper_rows: list[str] = field(default_factory=list)
    paper_title: str = ""
    extra_json: dict[str, Any] = field(default_factory=dict)
    extensions: tuple[str, ...] = ()
    name: str | None = None
    heading: str = "Table {number}: {title}"

    @property
    def columns(self) -> dict[str, str]:
        return dict(self.paper.columns) if self.paper else {}

    # ---------------------------------------------------------------------------------------------- JSON
    def _other_data(self) -> set[str]:
        return {label for g in self.groups if not g.paper_data for label in g.labels}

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
                "per_seed": m.per_seed.get(metric) if m else None, "diff": diff}
        card = None
        form = {"pns_form": row.pns_form, "pns": form_note(row.pns_form, self.extensions)}
        m = row.measurement
        if m is not None and (m.cards or row.extra_card):
            card = {**self.setup.get("card", {}), "seeds": m.seeds, **form, "runs": m.cards,
                    "wall_s": round(m.wall_s, 2), "reused_runs": m.reused, "measured_dataset": m.dataset,
                    **({"seeds_not_run": m.seeds_not_run} if m.seeds_not_run else {}), **row.extra_card}
        elif row.extra_card:
            card = {**form, **row.extra_card}
        table = self.number if row.paper_row else None
        out = {"row": row.label, "paper_row": row.paper_row, "status": row.status_text, "standin": row.standin,
               "source": f"Table {table}, row {row.paper_row}" if table and row.paper_row else None,
               "note": row.note, "pns_form": row.pns_form, "metrics": cells, "protocol_card": card}
        if self.groups:
            group = next((g for g in self.groups if row.label in g.labels), None)
            out["dataset"] = group.key if group else None
            if row.label in self._other_data():
                for cell in out["metrics"].values():
                    cell.update(paper=None, paper_source=None, diff=None)
                out["paper_comparable"] = False
                out["source"] = None
        return out

    def to_json(self) -> dict[str, Any]:
        by_label = {r.label: r for r in self.rows}
        effects = [e.values(by_label, self.number) for e in self.effects]
        p = self.paper or PaperTable(self.number)
        data = {
            "table": self.number, "title": self.title, "paper_caption": p.caption, "paper_dataset": p.dataset,
            "paper_protocol": p.protocol, "provenance": self.setup.get("provenance", {}), "setup": self.setup,
            "metrics": self.metrics, "rows": [self.row_dict(r) for r in self.rows],
            "effects": [{k: v for k, v in e.items() if k != "entry"} for e in effects],
            "effect_entries": [e["entry"] for e in effects if e["entry"] is not None],
            "notes": self.notes, "paper_inconsistencies": list(p.inconsistencies), "wall_s": round(self.wall_s, 2),
        }
        if self.groups:
            data["paper_numbers"] = {
                "note": f"the paper's numbers ({p.dataset}, its full data): shown as the paper's only, never as a "
                        "reference for rows measured on other data",
                "rows": {r: {m: p.rows[r].get(m) for m in self.metrics} for r in self.paper_rows if r in p.rows}}
            data["datasets"] = [{"key": g.key, "title": g.title, "paper_data": g.paper_data, "rows": g.labels,
                                 **g.info} for g in self.groups]
        data.update(self.extra_json)
        return data

    # ---------------------------------------------------------------------------------------------- Markdown
    @staticmethod
    def _value(value: float | None, std: float | None, row: Row, n: int) -> str:
        if row.status is Status.QUOTED:
            return "— (quoted)"
        if row.status is Status.NOT_RUN:
            return "not run"
        if value is None:
            return "-"
        if std is not None and n > 1:
            return f"{value:.3f} ± {std:.3f} (n={n})"
        return fmt(value, 3)

    def _rows_table(self, data: dict[str, Any]) -> list[str]:
        """The main table of an ungrouped report: one line per (row, metric)."""
        cols = self.columns
        head = ["row", "PnS form", "metric", "paper", "measured", "Δ (measured − paper)", "status"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row_json, row in zip(data["rows"], self.rows):
            if not row.in_main_table:
                continue
            if row.status in (Status.NOT_RUN, Status.QUOTED):
                metrics = list(row.metrics or self.metrics)
                vals = " / ".join(fmt(row_json["metrics"][m]["paper"], 2) for m in metrics)
                cells = [row.label, row.pns_form or "-", ", ".join(cols.get(m, m) for m in metrics), vals,
                         "not run" if row.status is not Status.QUOTED else "— (quoted)", "-"]
                lines.append("| " + " | ".join(cells + [row.status_text]) + " |")
                continue
            n = len(row.measurement.seeds) if row.measurement else 0
            for metric in row.metrics or self.metrics:
                cell = row_json["metrics"][metric]
                if cell["paper"] is None and row.measurement is None and row.measured:
                    continue
                value = cell.get("standin" if row.standin else "measured")
                std = cell.get("standin_std" if row.standin else "measured_std")
                cells = [row.label, row.pns_form or "-", cols.get(metric, metric),
                         fmt(cell["paper"], 2 if metric != "params" else 0), self._value(value, std, row, n),
                         fmt(cell["diff"], 3) + (" †" if row.standin else "")]
                status = row.status_text if not row.measured else "measured" + (" (other dataset)" if row.standin
                                                                               else "")
                lines.append("| " + " | ".join(cells + [status]) + " |")
        lines.append("")
        if any(r.standin for r in self.rows):
            lines += ["† measured on a different dataset/horizon than the paper: the difference is not a "
                      "reproduction error.", ""]
        return lines

    def _cell(self, row: Row, metric: str) -> str:
        m = row.measurement
        if row.status is Status.QUOTED:
            return "— (quoted)"
        if not row.measured or m is None or m.mean.get(metric) is None:
            return "not run" if row.status is Status.NOT_RUN else "-"
        if row.label.startswith("Improvement") or " Improvement" in row.label:
            return f"{m.mean[metric]:+.1f} %"
        return self._value(m.mean[metric], m.std.get(metric), row, len(m.seeds))

    def _group_tables(self) -> list[str]:
        """The main tables of a grouped report: the paper's numbers, one table per data group, quoted rows."""
        p = self.paper or PaperTable(self.number)
        by_label = {r.label: r for r in self.rows}
        cols = [p.columns.get(m, m) for m in self.metrics]
        lines: list[str] = []
        if self.paper_rows:
            lines += [f"**The paper's numbers** ({self.paper_title or p.dataset}; quoted, not measured here):", "",
                      "| paper row | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
            for name in self.paper_rows:
                lines.append(f"| {name} | " + " | ".join(fmt(p.rows.get(name, {}).get(m), 2) for m in self.metrics)
                             + " |")
            lines.append("")
        for g in self.groups:
            lines += [f"**{g.title}**" + ("" if g.paper_data else " — measured here; the paper's numbers do not "
                                                                   "apply to this data"), ""]
            lines += [f"- {text}" for text in g.lines] + ([""] if g.lines else [])
            head = ["row", "PnS form"] + ([f"{c} {w}" for c in cols for w in ("paper", "measured", "Δ")]
                                          if g.paper_data else cols)
            lines += ["| " + " | ".join(head + ["status"]) + " |", "|" + "---|" * (len(head) + 1)]
            for label in g.labels:
                row = by_label[label]
                cells = [row.label, row.pns_form or "-"]
                for metric in self.metrics:
                    if g.paper_data:
                        pc = row.paper_cell(metric)
                        value = row.measurement.mean.get(metric) if row.measurement else None
                        diff = (value - pc.value if value is not None and pc is not None and pc.value is not None
                                and row.measured else None)
                        cells += [fmt(pc.value if pc else None, 2), self._cell(row, metric), fmt(diff, 3)]
                    else:
                        cells.append(self._cell(row, metric))
                lines.append("| " + " | ".join(cells + [row.status_text]) + " |")
            lines.append("")
        quoted = [r for r in self.rows if r.status is Status.QUOTED and r.in_main_table and
                  r.label not in self.paper_rows and not any(r.label in g.labels for g in self.groups)]
        if quoted:
            lines += ["**Other methods** (the paper's numbers for them; nothing of theirs is run here):", "",
                      "| row | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
            for row in quoted:
                lines.append(f"| {row.label} | " + " | ".join(
                    fmt((row.paper_cell(m).value if row.paper_cell(m) else None), 2) for m in self.metrics) + " |")
            lines.append("")
        return lines

    def to_markdown(self) -> str:
        p = self.paper
        data = self.to_json()
        setup = self.setup
        lines = [f"# {self.heading.format(number=self.number, title=self.title)}", ""]
        if p is not None:
            lines += [f"Paper: *{p.caption}* ({p.dataset}; {p.protocol}).", ""]
        for key in ("ours", "dataset", "protocol", "budget", "seeds", "device", "git_commit", "tree", "command"):
            if key in setup:
                value = f"`{setup[key]}`" if key == "command" else setup[key]
                lines.append(f"- **{key.replace('_', ' ')}**: {value}")
        lines.append("")
        lines += self._group_tables() if self.groups else self._rows_table(data)
        if data["effects"]:
            lines += ["## Effects (relative change of the treatment vs its baseline; negative = lower error)", "",
                      "95 % CI: paired t interval over the seeds of the per-seed relative changes (n ≥ 3); the "
                      "verdict is read from the CI (see `pns_plugin.experiments.stats`).", "",
                      "| comparison | PnS form | metric | paper | ours (mean) | per seed | 95 % CI | verdict |",
                      "|---|---|---|---|---|---|---|---|"]
            for e in data["effects"]:
                pp = "-" if e["paper_percent"] is None else f"{e['paper_percent']:+.1f} %"
                o = "-" if e["ours_percent"] is None else f"{e['ours_percent']:+.1f} %"
                seeds = ", ".join(f"{v:+.1f}" for v in e["per_seed_percent"]) if e["per_seed_percent"] else "-"
                ci = "-" if e["ci95"] is None else f"[{e['ci95'][0]:+.1f}, {e['ci95'][1]:+.1f}] %"
                lines.append(f"| {e['label']} | {e['pns_form'] or '-'} | {self.columns.get(e['metric'], e['metric'])} "
                             f"| {pp} | {o} | {seeds} | {ci} | {e['verdict']} |")
            lines.append("")
        for title, body in self.extra_sections:
            lines += [f"## {title}", "", body, ""]
        cards = [(r, j) for r, j in zip(self.rows, data["rows"]) if j["protocol_card"]]
        if cards:
            lines += ["## Protocol cards", ""] + [f"- **{r.label}**: " + card_line(j["protocol_card"])
                                                  for r, j in cards] + [""]
        notes = list(self.notes) + [r.note for r in self.rows if r.note and r.status is Status.NOT_RUN]
        if notes:
            lines += ["## Notes", ""] + [f"- {n}" for n in dict.fromkeys(notes)] + [""]
        if data["paper_inconsistencies"]:
            lines += ["## The paper's own inconsistencies", ""] + [f"- {n}" for n in data["paper_inconsistencies"]]
            lines.append("")
        lines.append(f"Wall time of this script: {self.wall_s:.0f} s (cached runs reused: "
                     f"{sum(sum(r.measurement.reused) for r in self.rows if r.measurement)}).")
        return "\n".join(lines) + "\n"

    def write(self, out: str | Path, effects: EffectsConfig | None = None) -> tuple[Path, Path]:
        """Write ``<name>.md`` / ``<name>.json`` (default name ``table<number>``) and rebuild ``effects.json``."""
        from pns_plugin.utils.atomic import atomic_write_text

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        name = self.name or f"table{self.number}"
        md, js = out / f"{name}.md", out / f"{name}.json"
        data = self.to_json()
        text = insert_baseline_block(self.to_markdown(), baseline_block(data, _load(out / BASELINES_FILE),
                                                                         self.columns))
        atomic_write_text(md, text)
        atomic_write_text(js, json.dumps(data, indent=2, default=str) + "\n")
        write_effects(out, config=effects)
        return md, js


def card_line(card: dict[str, Any]) -> str:
    """A protocol card as one line of the Markdown report."""
    runs = card.get("runs") or []
    first = runs[0] if runs else {}
    parts = []
    if "pns_form" in card:
        parts.append(_FORM_CARDS.get(card["pns_form"], str(card["pns_form"])))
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
                       "measured_dataset", "pns", "pns_form", "provenance"):
            parts.append(f"{key.replace('_', ' ')} {value}")
    if "wall_s" in card:
        parts.append(f"train+eval {card['wall_s']:.0f} s")
    if first.get("pns_train_command"):
        same = "identical specs" if first.get("pns_train_equivalent") else "NOT identical: " + "; ".join(
            first.get("not_expressible_by_pns_train", []))
        parts.append(f"seed {card.get('seeds', ['?'])[0]} = `{first['pns_train_command']}` ({same})")
    return "; ".join(str(p) for p in parts)


# ------------------------------------------------------------------------------ trivial baselines beside the rows
def _load(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def _evaluation_of(run: dict[str, Any], baselines: dict[str, Any]) -> str | None:
    """The id of the ``baselines.json`` evaluation of one run's targets (its ``pns train`` command's DataSpec, split
    and best-of-K rule): an exact id first; else the evaluation whose recorded ``data_spec`` agrees with the run's on
    every field it records (a DataSpec field added later does not orphan it)."""
    from pns_plugin.apps.train_flags import FLAGS
    from pns_plugin.core.errors import PnSError

    command = run.get("pns_train_command")
    evaluations = baselines.get("evaluations") or {}
    if not command:
        return None
    try:
        spec = FLAGS.parse(shlex.split(command)[2:])[0]
    except (SystemExit, PnSError, ValueError):
        return None
    split, rule = run.get("split", "test"), rule_name(run.get("best_of_k_rule"))
    key = evaluation_id(spec, split, rule)
    if key in evaluations:
        return key
    canonical = canonical_data(spec)
    for other, ev in sorted(evaluations.items()):
        recorded = ev.get("data_spec") or {}
        if (recorded and other.split(":")[-2] == split and all(canonical.get(k) == v for k, v in recorded.items())
                and rule_name((ev.get("protocol_card") or {}).get("best_of_k_rule")) == rule):
            return other
    return None


def baseline_rows(data: dict[str, Any], baselines: dict[str, Any] | None,
                  columns: dict[str, str] | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """The best trivial baseline beside a results file's rows: ``(rows, rows without an evaluation)``; one output row
    per (evaluation, metric) that a measured row of ``data`` reports: ``{"evaluation", "split", "metric", "column",
    "name", "value", "rows"}`` (``value``: the lowest trivial baseline at that metric and K on the same targets)."""
    if not baselines:
        return [], []
    groups: dict[str, dict[str, Any]] = {}
    missing = []
    for row in data.get("rows", []):
        runs = (row.get("protocol_card") or {}).get("runs") or []
        if Status.parse(row.get("status", "")) is not Status.MEASURED or not runs:
            continue
        keys = [_evaluation_of(run, baselines) for run in runs if run.get("pns_train_command")]
        found = [k for k in keys if k]
        if not found:
            if keys:
                missing.append(row["row"])
            continue
        measured = [m for m, cell in (row.get("metrics") or {}).items()
                    if cell.get("measured") is not None or cell.get("standin") is not None]
        for key in dict.fromkeys(found):
            group = groups.setdefault(key, {"rows": [], "metrics": set()})
            group["rows"].append(row["row"])
            group["metrics"] |= set(measured)
    order = list(data.get("metrics") or [])
    out = []
    for key, group in groups.items():
        ev = baselines["evaluations"][key]
        card = ev.get("protocol_card") or {}
        size = next((f"{int(card[k]):,} {name}" for k, name in (("num_agents", "agents"), ("num_samples", "samples"),
                                                               ("num_windows", "windows")) if card.get(k)), None)
        dataset = card.get("dataset") or key.split(":")[0]
        subset = (ev.get("data_spec") or {}).get("subset") if dataset == "eth_ucy" else None
        split = f"{dataset}{'/' + subset if subset else ''} {card.get('split', key.split(':')[-2])}"
        if size:
            split += f" ({size})"
        for metric in [m for m in order if m in group["metrics"]] + sorted(group["metrics"] - set(order)):
            base = metric.split(":")[-1]
            best = (ev.get("best") or {}).get(base)
            if best is None:
                values = [(v[base], name) for name, v in (ev.get("metrics") or {}).items() if v.get(base) is not None]
                if not values:
                    continue
                value, name = min(values)
                best = {"name": name, "value": value}
            out.append({"evaluation": key, "split": split, "metric": metric,
                        "column": (columns or {}).get(metric, metric), "name": best["name"], "value": best["value"],
                        "rows": group["rows"]})
    return out, missing


def baseline_arms(data: dict[str, Any], baselines: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The baseline arm of every effect a results file declares, measured or not (a ``--baseline-only`` file runs
    no treatment), beside the best trivial baseline on its targets (:func:`baseline_rows`).

    Returns:
        ``[{"split", "metric", "row", "seeds", "mean", "trivial", "ratio"}]``, one per (split, metric, baseline
        row) whose row is measured and has a trivial baseline; ``ratio = mean / trivial`` (the competence gate's
        ratio, :func:`~pns_plugin.experiments.stats.competence`; ``seeds``: how many per-seed numbers the mean is of).
    """
    trivial = {(name, b["metric"]): b["value"] for b in baseline_rows(data, baselines)[0] for name in b["rows"]}
    rows = {r["row"]: r for r in data.get("rows", [])}
    out, seen = [], set()
    for e in data.get("effects") or []:
        row, key = rows.get(e.get("base")), (e.get("split"), e.get("metric"), e.get("base"))
        if key in seen or row is None or Status.parse(row.get("status", "")) is not Status.MEASURED:
            continue
        cell = (row.get("metrics") or {}).get(e["metric"]) or {}
        mean, value = cell.get("measured"), trivial.get((row["row"], e["metric"]))
        if mean is None or not value:
            continue
        seen.add(key)
        out.append({"split": e["split"], "metric": e["metric"], "row": row["row"],
                    "seeds": len(cell.get("per_seed") or [mean]), "mean": mean, "trivial": value,
                    "ratio": mean / value})
    return out


def baseline_block(data: dict[str, Any], baselines: dict[str, Any] | None,
                   columns: dict[str, str] | None = None) -> str:
    """The Markdown block (markers included) of the best trivial baseline beside ``data``'s rows."""
    lines = [BASELINES_BEGIN]
    if baselines is None:
        return "\n".join(lines + ["**Best trivial baseline**: no `baselines.json` in this folder yet (`pns reproduce "
                                  "baselines` writes it, then refreshes this block).", BASELINES_END]) + "\n"
    rows, missing = baseline_rows(data, baselines, columns)
    if not rows and not missing:
        return "\n".join(lines + ["**Best trivial baseline**: none applies; no row of this table is a trajectory "
                                  "evaluation with a recorded `pns train` run.", BASELINES_END]) + "\n"
    stamp = baselines.get("provenance") or {}
    commit = str(stamp.get("commit") or "unknown")[:12]
    lines += [f"**Best trivial baseline on the same evaluated targets** (`baselines.json`, commit `{commit}`"
              + ("" if stamp.get("tree_clean", True) else ", dirty tree") + "): per metric and K the lowest of "
              "stationary, constant velocity and multi-modal constant velocity fitted on the train split, evaluated "
              "by the models' own metrics and best-of-K rule. A model is competent on a metric only at ≤ 0.9 × this "
              "value (the competence gate of `effects.json`).", ""]
    if rows:
        lines += ["| rows | split (evaluated targets) | metric | best trivial baseline | value | 0.9 × value | "
                  "evaluation |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            labels = list(dict.fromkeys(r["rows"]))
            where = labels[0] if len(labels) == 1 else (f"{len(labels)} rows ({labels[0]}, …)" if len(labels) > 3
                                                        else ", ".join(labels))
            lines.append(f"| {where} | {r['split']} | {r['column']} | {r['name']} | {r['value']:.3f} | "
                         f"{0.9 * r['value']:.3f} | `{r['evaluation']}` |")
    if missing:
        lines += ["", "Not in `baselines.json` (run `pns reproduce baselines`): " + ", ".join(missing) + "."]
    return "\n".join(lines + [BASELINES_END]) + "\n"


def insert_baseline_block(markdown: str, block: str) -> str:
    """``markdown`` with its trivial-baseline block replaced by ``block``, or, the first time, ``block`` placed under
    the main table (before the first ``## `` section; at the end when there is none)."""
    if BASELINES_BEGIN in markdown and BASELINES_END in markdown:
        head, rest = markdown.split(BASELINES_BEGIN, 1)
        return head + block.rstrip("\n") + rest.split(BASELINES_END, 1)[1]
    at = markdown.find("\n## ")
    if at < 0:
        return markdown.rstrip("\n") + "\n\n" + block
    return markdown[:at + 1] + block + "\n" + markdown[at + 1:]


def render_results(folder: str | Path, columns_of: Callable[[Any], dict[str, str]] | None = None,
                   pattern: str = "*.json") -> list[Path]:
    """Refresh the trivial-baseline block of every results ``.md`` in ``folder`` from its ``.json`` and
    ``baselines.json`` (no training); returns the Markdown files that changed."""
    from pns_plugin.utils.atomic import atomic_write_text

    folder = Path(folder)
    baselines = _load(folder / BASELINES_FILE)
    changed = []
    for js in sorted(folder.glob(pattern)):
        md = js.with_suffix(".md")
        if js.stem.endswith("_curves") or not md.is_file():
            continue
        data = json.loads(js.read_text())
        if "rows" not in data:
            continue
        old = md.read_text()
        new = insert_baseline_block(old, baseline_block(data, baselines, (columns_of or (lambda n: {}))(
            data.get("table"))))
        if new != old:
            atomic_write_text(md, new)
            changed.append(md)
    return changed


# --------------------------------------------------------------------------------------------------- effects.json
def effect_key(entry: dict[str, Any]) -> list:
    """``[table, comparison, split, metric, pns_form]``: how ``baselines.json`` names an effect."""
    return [entry["table"], entry["comparison"], entry["split"], entry["metric"], entry.get("pns_form")]


def lookup(baselines: dict[str, Any], entry: dict[str, Any], file: str | None = None) -> list[dict[str, Any]]:
    """The evaluations of an effect entry in a ``baselines.json`` payload (``[]``: none); the item of the entry's
    own results ``file`` first (two files can hold an effect of the same key on different data)."""
    key = effect_key(entry)
    items = [item for item in baselines.get("effects", []) if item["effect"] == key]
    if file is not None:
        items = [i for i in items if i.get("file") == file] or items
    for item in items[:1]:
        return [baselines["evaluations"][i] for i in item["evaluations"] if i in baselines["evaluations"]]
    return []


def _best_trivial(baselines: dict[str, Any], entry: dict[str, Any], file: str | None = None) -> dict[str, Any] | None:
    metric = entry["metric"].rsplit(":", 1)[-1]  # Table 1 names its metrics "hotel:minADE_20"
    found = [ev["best"][metric] for ev in lookup(baselines, entry, file) if metric in ev.get("best", {})]
    if not found:
        return None
    names = sorted({f["name"] for f in found})
    return {"name": " / ".join(names), "value": statistics.fmean(float(f["value"]) for f in found)}


def _default_files(results: Path) -> list[Path]:
    skip = {"effects.json", BASELINES_FILE, "summary.json", "verify.json", "fingerprints.json"}
    return sorted((p for p in results.glob("*.json") if p.name not in skip and not p.name.endswith("_curves.json")),
                  key=lambda p: (len(p.name), p.name))


@dataclass
class EffectsConfig:
    """How a results folder's ``effects.json`` is made: which files are results (``files``), which splits read
    ``check only`` (split prefix -> why), the hypothesis of an entry written before entries stated it
    (``legacy_expected``), the record store that every cited run must be in (``store``; default
    ``<results>/runs``; ``work_dir``: the run folders, whose own records stand for dirty-tree runs), and the folder
    of the PnS arms' ``pns interventions`` files, one per run, ``<run id>.json`` (``interventions``; default
    ``<results>/interventions/headline``), and the learning curves that name each subset's competence budget
    (``budget``; default ``<results>/budget/budget.json`` where it exists)."""

    files: Callable[[Path], list[Path]] = _default_files
    check_only: dict[str, str] = field(default_factory=dict)
    legacy_expected: Callable[[dict[str, Any]], str | None] | None = None
    store: str | None = None
    work_dir: str | None = None
    interventions: str | None = None
    budget: str | None = None


def collect_effects(results: str | Path, head: str | None = None, config: EffectsConfig | None = None
                    ) -> dict[str, Any]:
    """``{"commit", "rules", "effects"[, "strata", "xk_share", "competence_budget", "stale", "baselines",
    "allow_dirty", "excluded"]}``
    from the ``effect_entries`` of every results file in ``results``; ``strata`` (once any effect can be split): each
    PnS effect whose cited records keep per-target errors split into targets with and without a predecessor
    (:func:`~pns_plugin.experiments.strata_effects.strata_section`); ``xk_share`` (once any PnS arm has them): the
    share of each PnS effect that vanishes when X^K is replaced by its mean, from the interventions file of every
    seed's PnS run (:func:`~pns_plugin.experiments.xk_effects.xk_section`); ``competence_budget`` (once learning
    curves exist): per subset, the budget where its baseline passes the validation gate and which Table 1 effects
    were measured there (:func:`~pns_plugin.experiments.budget.coverage`).

    Only files of one commit are its evidence: those stamped with ``head`` (default: the current HEAD) when any are,
    else those of the newest commit the files name. Clean files of other commits go under ``"stale"``; files of
    other commits written from a dirty tree, or without a stamp, under ``"excluded"``. Every stored run a current
    file cites must match its sealed record in the store, and every per-seed number must be its record's
    (:func:`~pns_plugin.experiments.records.check_cited_runs`); a clean file citing a run the store has no record
    of cannot be checked, so it is excluded (named, with why).
    """
    from pns_plugin.experiments.records import check_cited_runs

    config = config or EffectsConfig()
    results = Path(results)
    found, data_of = [], {}
    for path in config.files(results):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        data_of[path] = data
        found.append((path, results_stamp(data), data.get("effect_entries") or []))
    head = head or tree_state().commit
    commits = [s.get("commit") for _, s, _ in found if s.get("commit")]
    if head in commits:
        chosen = head
    elif commits:
        chosen = newest_commit(commits) or max(set(commits), key=commits.count)
    else:
        chosen = head
    effects, excluded, dirty, accepted = [], [], [], []
    stale: dict[str, dict[str, Any]] = {}
    for path, stamp, entries in found:
        if stamp.get("commit") != chosen:
            if stamp.get("commit") and stamp.get("tree_clean", False):
                group = stale.setdefault(stamp["commit"], {"commit": stamp["commit"], "files": [], "effects": []})
                group["files"].append(path.name)
                group["effects"] += [(e, path.name) for e in entries]
                continue
            why = ("another commit, written from a dirty tree" if stamp.get("commit") else
                   "no commit stamp (written before results files stated it)")
            excluded.append({"file": path.name, "commit": stamp.get("commit"), "why": why})
            continue
        if not stamp.get("tree_clean", False):
            dirty.append(path.name)
        if not (data_of[path].get("setup") or {}).get("smoke"):  # smoke output is never evidence and keeps no records
            missing = check_cited_runs(path, data_of[path], Path(config.store) if config.store else results / "runs",
                                       config.work_dir)
            if missing and stamp.get("tree_clean"):  # evidence that cannot be checked against its records is not
                excluded.append({"file": path.name, "commit": stamp.get("commit"),
                                 "why": f"cites {len(missing)} run(s) with no record in the run store (first: "
                                        f"{missing[0]}): its numbers cannot be checked against their records"})
                continue
        effects += [(e, path.name) for e in entries]
        accepted.append(path)
    baselines = _load(results / BASELINES_FILE) or {}

    def judged(e, file):
        legacy = None
        if config.legacy_expected and e.get("expected") is None and e.get("paper_relative_change") is None:
            legacy = config.legacy_expected(e)
        return stats.judge(e, _best_trivial(baselines, e, file), config.check_only, legacy)

    payload: dict[str, Any] = {"commit": chosen, "rules": stats.rules(config.check_only),
                               "effects": [judged(e, f) for e, f in effects]}
    from pns_plugin.experiments.strata_effects import strata_section

    by_name = {path.name: data for path, data in data_of.items()}
    judged_pairs = [(j, by_name[f]) for j, (_, f) in zip(payload["effects"], effects)]  # (entry, its file's data)
    strata = strata_section(judged_pairs, Path(config.store) if config.store else results / "runs")
    state = tree_state()  # the sections below read records and files as they are now, not at the results' commit
    built_at = {"commit": state.commit, "tree_clean": not state.dirty}
    if strata["entries"]:  # only once some effect's records keep per-target errors
        payload["strata"] = {**strata, "built_at": built_at}
    from pns_plugin.experiments.xk_effects import xk_section

    folder = Path(config.interventions) if config.interventions else results / XK_FOLDER
    xk = xk_section(judged_pairs, folder, XK_FOLDER if not config.interventions else None)
    if xk["entries"]:  # only once some effect's PnS runs have interventions files
        payload["xk_share"] = {**xk, "built_at": built_at}
    from pns_plugin.experiments import budget as budget_curves

    curves_path = Path(config.budget) if config.budget else results / budget_curves.OUT / "budget.json"
    curves = None
    if curves_path.is_file():
        try:
            curves = json.loads(curves_path.read_text())
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{curves_path}: line {exc.lineno}: not JSON ({exc.msg}); expected the learning "
                              "curves `pns reproduce budget` writes") from None
    if curves and curves.get("subsets"):  # once learning curves name a competence budget
        arms = [(a, data_of[p]) for p in accepted for a in baseline_arms(data_of[p], baselines)]
        payload["competence_budget"] = budget_curves.coverage(curves, judged_pairs, arms)
    if stale:
        payload["stale"] = [{**group, "why": stats.STALE_WHY, "effects": [judged(e, f) for e, f in group["effects"]]}
                            for _, group in sorted(stale.items())]
    if baselines:
        payload["baselines"] = {"file": BASELINES_FILE, "commit": results_stamp(baselines).get("commit"),
                                "tree_clean": results_stamp(baselines).get("tree_clean")}
    if dirty:
        payload["allow_dirty"] = {"files_written_from_a_dirty_tree": dirty}
    if excluded:
        payload["excluded"] = excluded
    return payload


def write_effects(results: str | Path, head: str | None = None, config: EffectsConfig | None = None) -> Path:
    """Rebuild ``<results>/effects.json`` (:func:`collect_effects`); returns its path."""
    from pns_plugin.utils.atomic import atomic_write_text

    path = Path(results) / "effects.json"
    atomic_write_text(path, json.dumps(collect_effects(results, head, config), indent=2) + "\n")
    return path


# --------------------------------------------------------------------------------------------------- README block
def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:+.1f} %"


_VERDICTS = ("confirmed", "contradicted", "inconclusive", "not competent", "check only")


def render_readme_snippet(effects: dict[str, Any], source: str = "effects.json") -> str:
    """The effects block of a README (Markdown), generated from an ``effects.json`` payload (``source``: its path as
    the block names it)."""
    entries = effects.get("effects", [])
    counts = {v: sum(e["verdict"] == v for e in entries) for v in _VERDICTS}
    commit = str(effects.get("commit", "unknown"))
    lines = [f"Effects measured at commit `{commit[:12]}` (`{source}`): "
             f"**{counts['confirmed']} confirmed, {counts['contradicted']} contradicted, "
             f"{counts['inconclusive']} inconclusive, {counts['not competent']} not competent, "
             f"{counts['check only']} check only** of {len(entries)}."]
    if effects.get("allow_dirty"):
        lines += ["", "**Written from a dirty tree** (`--allow-dirty`): "
                  + ", ".join(effects["allow_dirty"].get("files_written_from_a_dirty_tree", [])) + "."]
    lines += ["", "Relative change = 100 · (treatment − baseline) / baseline per seed (negative = lower error); "
              "95 % CI = paired t interval over the seeds; verdict from the CI (the paper's \"no change\" rows are "
              f"confirmed only when the whole CI lies within ± the equivalence margin, {stats.EQUIVALENCE_MARGIN:g} %)."
              f" **Competence gate**: an effect counts only when its baseline arm's mean is at most "
              f"{stats.COMPETENCE_FACTOR} × the best trivial baseline (stationary, constant velocity, multi-modal CV "
              "fitted on train; `baselines.json`) at the same K on the same targets; otherwise it reads *not "
              "competent* and no conclusion is drawn from it (the CI's own verdict is kept as `ci_verdict`). \"arm / "
              "trivial\" is that ratio; \"seeds needed\": paired seeds to detect the paper's change at the measured "
              "spread (80 % power, two-sided α = 0.05, t-based).", ""]
    lines += _effects_table(entries) if entries else ["No effect has been measured with ≥ 3 seeds at this commit yet."]
    lines += _strata_lines(effects.get("strata"))
    lines += _xk_lines(effects.get("xk_share"))
    lines += _coverage_lines(effects.get("competence_budget"))
    for group in effects.get("stale", []):
        stale = group["effects"]
        counts = {v: sum(e["verdict"] == v for e in stale) for v in _VERDICTS}
        lines += ["", f"**Stale** (commit `{group['commit'][:12]}`, {len(group['files'])} files: "
                  + ", ".join(f"`{f}`" for f in group["files"]) + f"): {group['why']}. Under the same rules: "
                  + ", ".join(f"{n} {v}" for v, n in counts.items()) + f" of {len(stale)}.", ""]
        lines += _effects_table(stale)
    return "\n".join(lines) + "\n"


def _strata_lines(strata: dict[str, Any] | None) -> list[str]:
    """The effects block's strata part: each split effect's two strata and their difference, or why there are none."""
    if not strata:
        return []
    lines = ["", f"**Where predecessors exist** ({strata['rule']}{_built(strata)}): {len(strata['entries'])} PnS "
             "effect(s) split; "
             f"{strata['without_per_target']} not split (their run records keep no per-target errors: made before "
             "records kept them)."]
    if strata["entries"]:
        lines += ["", "| table | comparison | metric | PnS form | seeds | with a predecessor (n) | without (n) | "
                  "with − without, 95 % CI |", "|---|---|---|---|---|---|---|---|"]
        for s in strata["entries"]:
            w, wo, d = s["strata"]["with a predecessor"], s["strata"]["without a predecessor"], s["difference"]
            lines.append(f"| {s['table']} | {s['comparison']} | {s['metric']} | {s['pns_form']} | {len(s['seeds'])} "
                         f"| {_pct(w['relative_change_mean'])} [{w['ci95'][0]:+.1f}, {w['ci95'][1]:+.1f}] "
                         f"({w['num_targets']}) | {_pct(wo['relative_change_mean'])} [{wo['ci95'][0]:+.1f}, "
                         f"{wo['ci95'][1]:+.1f}] ({wo['num_targets']}) | {d['mean']:+.1f} [{d['ci95'][0]:+.1f}, "
                         f"{d['ci95'][1]:+.1f}] pp: {d['verdict']} |")
    return lines


def carry_build_stamps(payload: dict[str, Any], committed: Path) -> dict[str, Any]:
    """``payload`` (a fresh :func:`collect_effects`) with the ``built_at`` stamps of the effects.json at
    ``committed`` on the sections both have: a section's stamp names the tree that built it, which every later commit
    moves though no number changed (``pns reproduce effects --check`` compares the rest)."""
    stamped = _load(committed) or {}
    for section in ("strata", "xk_share"):
        if payload.get(section) and "built_at" in (stamped.get(section) or {}):
            payload[section]["built_at"] = stamped[section]["built_at"]
    return payload


def _built(section: dict[str, Any]) -> str:
    """``"; built at clean `abc1234`"`` from a section's ``built_at`` (empty without one)."""
    b = section.get("built_at")
    return f"; built at {'clean' if b['tree_clean'] else 'DIRTY'} `{b['commit'][:7]}`" if b else ""


def _xk_lines(xk: dict[str, Any] | None) -> list[str]:
    """The effects block's X^K part: each PnS effect's mean-row cost, what is left without X^K and the share."""
    if not xk:
        return []

    def ci(d: dict[str, Any]) -> str:
        return f"{_pct(d['mean'])} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"

    lines = ["", f"**What X^K carries** ({xk['rule']}; files: `{xk['folder']}`{_built(xk)}): {len(xk['entries'])} PnS "
             "effect(s); "
             f"{xk['without_interventions']} without an interventions file for every seed.", "",
             "| table | comparison | metric | PnS form | seeds | PnS effect | X^K → mean costs | left without X^K | "
             "share |", "|---|---|---|---|---|---|---|---|---|"]
    for x in xk["entries"]:
        share = "-" if x["share"] is None else f"{x['share']:.2f}"
        lines.append(f"| {x['table']} | {x['comparison']} | {x['metric']} | {x['pns_form']} | {len(x['seeds'])} | "
                     f"{ci(x['effect'])} | {ci(x['x'])} | {ci(x['residual'])} | {share} |")
    return lines


def _coverage_lines(section: dict[str, Any] | None) -> list[str]:
    """The effects block's competence-budget part: per subset, the budget and what Table 1 has measured there."""
    if not section:
        return []
    lines = ["", f"**Table 1 at the competence budget** ({section['rule']}; curves at "
             f"`{section['curves_commit'][:7]}`):", "",
             "| subset | gate | budget (steps) | test ratio there (curve) | published GATraj there (seeds) | "
             "PnS forms measured (seeds) | status |",
             "|---|---|---|---|---|---|---|"]
    for e in section["entries"]:
        test, arm = e.get("test_ratio_at_budget"), e.get("baseline_arm") or {}
        forms = ", ".join(f"{k} ({v['seeds']})" for k, v in e.get("forms", {}).items()) or "-"
        steps = "-" if e["budget_steps"] is None else f"{e['budget_steps']:,.0f}"
        arm_cell = " / ".join(f"{a['ratio']:.2f} ({a['seeds']})" for a in arm.values()) or "-"
        lines.append(f"| {e['subset']} | {e['gate']} | {steps} | "
                     + (" / ".join(f"{t:.2f}" for t in test.values()) if test and None not in test.values() else "-")
                     + f" | {arm_cell} | {forms} | {e['status']}"
                     + (f": {'; '.join(e['missing'])}" if e["missing"] else "") + " |")
    return lines


def _effects_table(entries: list[dict[str, Any]]) -> list[str]:
    lines = ["| table | comparison | split | metric | PnS form | seeds | ours (mean) | 95 % CI | paper | "
             "arm / trivial | seeds needed | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        lo, hi = e["ci95"]
        ratio, needed = e.get("competence_ratio"), e.get("seeds_needed")
        verdict = e["verdict"] + (f" (CI: {e['ci_verdict']})" if e["verdict"] in ("not competent", "check only")
                                  else "")
        lines.append(f"| {e['table']} | {e['comparison']} | {e['split']} | {e['metric']} | {e['pns_form'] or '-'} | "
                     f"{len(e['seeds'])} | {_pct(e['relative_change_mean'])} | [{lo:+.1f}, {hi:+.1f}] % | "
                     f"{_pct(e['paper_relative_change'])} | {'-' if ratio is None else f'{ratio:.2f}'} | "
                     f"{'-' if needed is None else needed} | {verdict} |")
    return lines


def markers(source: str) -> tuple[str, str]:
    """The begin / end markers of a README's effects block generated from ``source``."""
    return f"<!-- effects:begin (generated from {source}; do not edit) -->", "<!-- effects:end -->"


def readme_block(text: str, source: str = "effects.json") -> str | None:
    """The text between the README's effects markers (``None`` when the markers are missing)."""
    begin, end = markers(source)
    if begin not in text or end not in text:
        return None
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n") + "\n"


def update_readme(readme: str | Path, effects: dict[str, Any], source: str = "effects.json") -> bool:
    """Replace the README's effects block by :func:`render_readme_snippet`; ``False`` without markers."""
    begin, end = markers(source)
    path = Path(readme)
    text = path.read_text()
    if readme_block(text, source) is None:
        return False
    head, rest = text.split(begin, 1)
    path.write_text(head + begin + "\n" + render_readme_snippet(effects, source) + end + rest.split(end, 1)[1])
    return True



def setup_block(seeds, device: str, state, command: str, *, allow_dirty: bool = False, smoke: bool = False,
                ignored_args: list[str] | None = None, budget=None, recipe=None,
                extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The setup block of a report (shown at the top of the Markdown and in every row's card): seeds, device,
    commit and tree state (``state``: a :class:`~pns_plugin.experiments.provenance.TreeState`), the machine, the
    command, the budget and the recipe's setup / card texts, then ``extra``."""
    import torch

    from pns_plugin.engine.environment import run_environment
    from pns_plugin.engine.runtime import resolve_device
    from pns_plugin.experiments.provenance import stamp as make_stamp

    device = str(resolve_device(device))
    stamp = make_stamp(state, allow_dirty, smoke)
    commit = stamp["commit"] + ("" if stamp["tree_clean"] else "+dirty")
    env = run_environment(device)  # float rounding depends on the threads, the torch build and the CPU
    card: dict[str, Any] = {"device": device, "git_commit": commit, "seeds": list(seeds),
                            "torch_threads": torch.get_num_threads(), "torch_version": env["torch_version"],
                            "torch_build": env["torch_build"], "cpu": env["cpu"]}
    if budget is not None:
        card["budget"] = budget.describe()
    how = "--allow-dirty" if stamp.get("allow_dirty") else "--smoke" if stamp.get("smoke") else "uncommitted"
    tree = "clean" if stamp["tree_clean"] else (
        f"DIRTY ({how}; {len(stamp['changed_files'])} changed file(s), listed in the JSON)")
    setup: dict[str, Any] = {"seeds": ", ".join(str(s) for s in seeds), "device": device, "git_commit": commit,
                             "tree": tree, "provenance": stamp, "card": card, "smoke": bool(smoke),
                             "command": command, "ignored_args": list(ignored_args or [])}
    if budget is not None:
        setup["budget"] = budget.describe()
        setup["budget_fields"] = budget.to_dict()
    if recipe is not None:
        setup.update(recipe.setup)
        card.update(recipe.card)
    setup.update(extra or {})
    return setup
