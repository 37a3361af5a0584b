"""The reports of the reproduction scripts: ``table<N>.md`` / ``table<N>.json``, their cards and setup block.

A script builds :class:`~pns_reproductions.measurements.Row` objects and hands them to :class:`Report`,
which writes the Markdown and JSON files (with the provenance stamp: commit, clean tree or
``--allow-dirty``), each effect's CI and verdict (:mod:`pns_reproductions.effects`), and then rebuilds
``effects.json`` in the same folder.

Every ``table<N>.md`` also carries, right under its main table, the best trivial baseline of each split its rows
are evaluated on (:func:`baseline_block`, read from ``baselines.json`` in the same folder). That block is made
from the ``.json`` alone, so ``pns reproduce render`` (:func:`render_results`) refreshes it in the committed
Markdown files without training anything; ``pns reproduce baselines`` calls it after writing ``baselines.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pns_reproductions.budgets import Budget
from pns_reproductions.effects import Effect, write_effects
from pns_reproductions.flags import provenance_stamp
from pns_reproductions.forms import form_note
from pns_reproductions.measurements import Measurement, Row, fmt
from pns_reproductions.paper_numbers import PAPER_INCONSISTENCIES, table

__all__ = ["Report", "base_setup", "finish", "percent_improvement_row", "card_line", "command_line",
           "baseline_block", "baseline_rows", "insert_baseline_block", "render_results", "render_main",
           "BASELINES_BEGIN", "BASELINES_END"]

BASELINES_BEGIN = ("<!-- trivial-baselines:begin (generated from this table's .json and baselines.json by "
                   "`pns reproduce render`; do not edit) -->")
BASELINES_END = "<!-- trivial-baselines:end -->"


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
        form = {"pns_form": row.pns_form, "pns": form_note(row.pns_form)}
        if row.measurement is not None and (row.measurement.cards or row.extra_card):
            card = {**self.setup.get("card", {}), "seeds": row.measurement.seeds, **form,
                    "runs": row.measurement.cards, "wall_s": round(row.measurement.wall_s, 2),
                    "reused_runs": row.measurement.reused, "measured_dataset": row.measurement.dataset,
                    **({"seeds_not_run": row.measurement.seeds_not_run} if row.measurement.seeds_not_run else {}),
                    **row.extra_card}
        elif row.extra_card:
            card = {**form, **row.extra_card}
        return {"row": row.label, "paper_row": row.paper_row, "status": row.status, "standin": row.standin,
                "source": f"Table {row.table}, row {row.paper_row}" if row.table and row.paper_row else None,
                "note": row.note, "pns_form": row.pns_form, "metrics": cells, "protocol_card": card}

    def to_json(self) -> dict[str, Any]:
        info = table(self.number)
        by_label = {r.label: r for r in self.rows}
        effects = [e.values(by_label, self.number) for e in self.effects]
        return {
            "table": self.number, "title": self.title, "paper_caption": info.caption,
            "paper_dataset": info.dataset, "paper_protocol": info.protocol,
            "provenance": self.setup.get("provenance", {}), "setup": self.setup,
            "metrics": self.metrics, "rows": [self.row_dict(r) for r in self.rows],
            "effects": [{k: v for k, v in e.items() if k != "entry"} for e in effects],
            "effect_entries": [e["entry"] for e in effects if e["entry"] is not None],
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
        for key in ("ours", "dataset", "protocol", "budget", "seeds", "device", "git_commit", "tree", "command"):
            if key in setup:
                value = setup[key]
                if key == "command":
                    value = f"`{value}`"
                lines.append(f"- **{key.replace('_', ' ')}**: {value}")
        lines.append("")
        stand = self.standin_label
        head = ["row", "PnS form", "metric", "paper", "measured", "Δ (measured − paper)"]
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
                cells = [row.label, row.pns_form or "-", cols, vals,
                         "not run" if row.status != "quoted" else "— (quoted)", "-"]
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
                cells = [row.label, row.pns_form or "-", col, fmt(cell["paper"], 2 if metric != "params" else 0),
                         m_txt if not row.standin else ("—" if stand else s_txt),
                         (fmt(diff, 3) if not row.standin else "—")]
                if stand:
                    cells += [s_txt if row.standin else "—", fmt(diff, 3) if row.standin else "—"]
                elif row.standin:  # no separate column: the different dataset is flagged in the status
                    cells[4], cells[5] = s_txt, fmt(diff, 3) + " †"
                cells.append(row.status if row.status != "measured" else
                             ("measured" + (" (other dataset)" if row.standin else "")))
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if any(r.standin for r in self.rows) and not stand:
            lines += ["† measured on a different dataset/horizon than the paper: the difference is not a "
                      "reproduction error.", ""]
        if data["effects"]:
            lines += ["## Effects (relative change of the treatment vs its baseline; negative = lower error)", "",
                      "95 % CI: paired t interval over the seeds of the per-seed relative changes (n ≥ 3); the "
                      "verdict is read from the CI (see `pns_reproductions.effects`).", "",
                      "| comparison | PnS form | metric | paper | ours (mean) | per seed | 95 % CI | verdict |",
                      "|---|---|---|---|---|---|---|---|"]
            for e in data["effects"]:
                p = "-" if e["paper_percent"] is None else f"{e['paper_percent']:+.1f} %"
                o = "-" if e["ours_percent"] is None else f"{e['ours_percent']:+.1f} %"
                seeds = ", ".join(f"{v:+.1f}" for v in e["per_seed_percent"]) if e["per_seed_percent"] else "-"
                ci = "-" if e["ci95"] is None else f"[{e['ci95'][0]:+.1f}, {e['ci95'][1]:+.1f}] %"
                lines.append(f"| {e['label']} | {e['pns_form'] or '-'} | {info.columns.get(e['metric'], e['metric'])} "
                             f"| {p} | {o} | {seeds} | {ci} | {e['verdict']} |")
            lines.append("")
        for title, body in self.extra_sections:
            lines += [f"## {title}", "", body, ""]
        cards = [(r, j) for r, j in zip(self.rows, data["rows"]) if j["protocol_card"]]
        if cards:
            lines += ["## Protocol cards", ""]
            for row, j in cards:
                lines.append(f"- **{row.label}**: " + card_line(j["protocol_card"]))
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

    def write(self, out: str | Path, run_store: str | Path | None = None) -> tuple[Path, Path]:
        """``table<N>.md`` / ``.json`` in ``out``, then ``effects.json`` (its evidence files' runs checked against
        their records in ``run_store``, default ``<out>/runs``)."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        md, js = out / f"table{self.number}.md", out / f"table{self.number}.json"
        from pns_plugin.utils.atomic import atomic_write_text

        data = self.to_json()
        text = insert_baseline_block(self.to_markdown(), baseline_block(data, _load_baselines(out)))
        atomic_write_text(md, text)
        atomic_write_text(js, json.dumps(data, indent=2, default=str) + "\n")
        write_effects(out, run_store=run_store)
        return md, js


def card_line(card: dict[str, Any]) -> str:
    """A protocol card as one line of the Markdown report."""
    runs = card.get("runs") or []
    first = runs[0] if runs else {}
    parts = []
    if "pns_form" in card:
        parts.append({"paper": "paper form (PnSConfig.paper())", "extended": "extended form (PnSConfig() defaults)",
                      None: "no PnS"}.get(card["pns_form"], str(card["pns_form"])))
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


def command_line(number: int | str | None, argv: list[str]) -> str:
    """The command that produced a results file."""
    tail = (" " + " ".join(argv)) if argv else ""
    if number is None:
        return "python -m reproductions" + tail
    if not isinstance(number, int):
        return f"pns reproduce {number}{tail}"
    return f"pns reproduce {number}{tail}  (= python -m pns_reproductions.table{number}{tail})"


def base_setup(args: argparse.Namespace, budget: Budget | None, **extra: Any) -> dict[str, Any]:
    """The setup block of a report (shown at the top of the Markdown and in every row's card)."""
    import torch

    from pns_plugin.engine.runtime import resolve_device

    device = str(resolve_device(args.device))
    stamp = provenance_stamp(args)
    commit = stamp["commit"] + ("" if stamp["tree_clean"] else "+dirty")
    from pns_plugin.engine.environment import run_environment

    env = run_environment(device)  # float rounding depends on the threads, the torch build and the CPU
    card: dict[str, Any] = {"device": device, "git_commit": commit, "seeds": list(args.seeds),
                            "torch_threads": torch.get_num_threads(), "torch_version": env["torch_version"],
                            "torch_build": env["torch_build"], "cpu": env["cpu"]}
    if budget is not None:
        card["budget"] = budget.describe()
    tree = "clean" if stamp["tree_clean"] else (
        "DIRTY (" + ("--allow-dirty" if stamp.get("allow_dirty") else "--smoke") + f"; {len(stamp['changed_files'])} "
        "changed file(s), listed in the JSON)")
    setup: dict[str, Any] = {"seeds": ", ".join(str(s) for s in args.seeds), "device": device,
                             "git_commit": commit, "tree": tree, "provenance": stamp, "card": card,
                             "smoke": bool(args.smoke), "command": command_line(extra.pop("number", None), args.argv),
                             "ignored_args": args.ignored_args}
    if budget is not None:
        setup["budget"] = budget.describe()
        setup["budget_fields"] = budget.to_dict()
    if getattr(args, "recipe", False):
        from pns_reproductions.budgets import RECIPE_DESCRIPTION

        setup["schedule"] = RECIPE_DESCRIPTION
        card["schedule"] = "recipe (validation-selected)"
    setup.update(extra)
    return setup


def finish(report: Report, args, t0: float) -> int:
    """Write the report's files (and ``effects.json``), print the Markdown; exit status 0."""
    report.wall_s = time.perf_counter() - t0
    md, js = report.write(args.out, getattr(args, "run_store", None))
    print(md.read_text())
    print(f"saved: {md}  {js}  {Path(args.out) / 'effects.json'}", flush=True)
    return 0


def percent_improvement_row(label: str, number: int, paper_row: str, base: Row, other: Row,
                            metrics: list[str]) -> Row:
    """A row of ``100 · (base − other) / base`` per metric (positive = ``other`` better), like the paper's."""
    if base.measurement is None or other.measurement is None:
        return Row(label, number, paper_row, "not run: needs both rows", metrics=metrics, pns_form=other.pns_form)
    mean = {}
    for metric in metrics:
        b, o = base.measurement.mean.get(metric), other.measurement.mean.get(metric)
        if b:
            mean[metric] = 100.0 * (b - o) / b
    m = Measurement(mean, {k: None for k in mean}, {k: [v] for k, v in mean.items()}, base.measurement.seeds,
                    [], 0.0, [], base.measurement.dataset)
    return Row(label, number, paper_row, "measured", m, standin=base.standin, metrics=metrics,
               note="Improvement rows are percentages, 100 · (without − with) / without (positive = better).",
               pns_form=other.pns_form)


# ------------------------------------------------------------------------------ trivial baselines beside the rows
def _load_baselines(folder: str | Path) -> dict[str, Any] | None:
    from pns_reproductions.baseline_ids import BASELINES_FILE

    path = Path(folder) / BASELINES_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _evaluation_of(run: dict[str, Any], baselines: dict[str, Any]) -> str | None:
    """The id of the ``baselines.json`` evaluation of one run's targets (its ``pns train`` command's DataSpec,
    split and best-of-K rule), or ``None``. An exact id first; else the evaluation whose recorded ``data_spec``
    agrees with the run's on every field it records (so a DataSpec field added later does not orphan it)."""
    import shlex

    from pns_reproductions.baseline_ids import _canonical, _rule_name, evaluation_id

    from pns_plugin.core.errors import PnSError

    command = run.get("pns_train_command")
    evaluations = baselines.get("evaluations") or {}
    if not command:
        return None
    try:
        from pns_reproductions.commands import specs_from_command

        spec, _, _ = specs_from_command(shlex.split(command)[2:])
    except (SystemExit, PnSError, ValueError):  # a command this checkout's CLI no longer parses
        return None
    split, rule = run.get("split", "test"), _rule_name(run.get("best_of_k_rule"))
    key = evaluation_id(spec, split, rule)
    if key in evaluations:
        return key
    canonical = _canonical(spec)
    for other, ev in sorted(evaluations.items()):
        card = ev.get("protocol_card") or {}
        recorded = ev.get("data_spec") or {}
        if (recorded and other.split(":")[-2] == split and all(canonical.get(k) == v for k, v in recorded.items())
                and _rule_name(card.get("best_of_k_rule")) == rule):
            return other
    return None


def baseline_rows(data: dict[str, Any], baselines: dict[str, Any] | None) -> tuple[list[dict[str, Any]], list[str]]:
    """The best trivial baseline beside a results file's rows: ``(rows, rows without an evaluation)``.

    ``data`` is a ``table<N>.json`` payload, ``baselines`` a ``baselines.json`` payload. One output row per
    (evaluation, metric) that a measured row of ``data`` reports: ``{"evaluation", "split", "metric", "column",
    "name", "value", "rows"}``, where ``value`` is the lowest trivial baseline at that metric and K on the same
    evaluated targets (``baselines.json``'s ``best``; otherwise the minimum over its baselines) and ``rows`` the
    labels of the table's rows evaluated there. The second list names measured rows with runs whose targets
    ``baselines.json`` has not evaluated.
    """
    if not baselines:
        return [], []
    metrics_order = list(data.get("metrics") or [])
    groups: dict[str, dict[str, Any]] = {}
    missing = []
    for row in data.get("rows", []):
        runs = (row.get("protocol_card") or {}).get("runs") or []
        if row.get("status") != "measured" or not runs:
            continue
        keys = [k for k in (_evaluation_of(run, baselines) for run in runs if run.get("pns_train_command"))]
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
    info_columns = {}
    try:
        info_columns = table(int(data["table"])).columns
    except (KeyError, TypeError, ValueError):
        pass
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
        ordered = [m for m in metrics_order if m in group["metrics"]] + sorted(group["metrics"] - set(metrics_order))
        for metric in ordered:
            base = metric.split(":")[-1]
            best = (ev.get("best") or {}).get(base)
            if best is None:
                values = [(v[base], name) for name, v in (ev.get("metrics") or {}).items() if v.get(base) is not None]
                if not values:
                    continue
                value, name = min(values)
                best = {"name": name, "value": value}
            out.append({"evaluation": key, "split": split, "metric": metric,
                        "column": info_columns.get(metric, metric), "name": best["name"], "value": best["value"],
                        "rows": group["rows"]})
    return out, missing


def baseline_block(data: dict[str, Any], baselines: dict[str, Any] | None) -> str:
    """The Markdown block (markers included) of the best trivial baseline beside ``data``'s rows."""
    lines = [BASELINES_BEGIN]
    if baselines is None:
        lines += ["**Best trivial baseline**: no `baselines.json` in this folder yet (`pns reproduce baselines` "
                  "writes it, then refreshes this block).", BASELINES_END]
        return "\n".join(lines) + "\n"
    rows, missing = baseline_rows(data, baselines)
    if not rows and not missing:
        lines += ["**Best trivial baseline**: none applies; no row of this table is a trajectory evaluation with a "
                  "recorded `pns train` run.", BASELINES_END]
        return "\n".join(lines) + "\n"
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
            where = _rows_text(r["rows"])
            lines.append(f"| {where} | {r['split']} | {r['column']} | {r['name']} | {r['value']:.3f} | "
                         f"{0.9 * r['value']:.3f} | `{r['evaluation']}` |")
    if missing:
        lines += ["", "Not in `baselines.json` (run `pns reproduce baselines`): " + ", ".join(missing) + "."]
    lines.append(BASELINES_END)
    return "\n".join(lines) + "\n"


def _rows_text(labels: list[str]) -> str:
    labels = list(dict.fromkeys(labels))
    return labels[0] if len(labels) == 1 else f"{len(labels)} rows ({labels[0]}, …)" if len(labels) > 3 else \
        ", ".join(labels)


def insert_baseline_block(markdown: str, block: str) -> str:
    """``markdown`` with its trivial-baseline block replaced by ``block``, or, the first time, ``block`` placed
    under the main table (before the first ``## `` section; at the end when there is none)."""
    if BASELINES_BEGIN in markdown and BASELINES_END in markdown:
        head, rest = markdown.split(BASELINES_BEGIN, 1)
        tail = rest.split(BASELINES_END, 1)[1]
        return head + block.rstrip("\n") + tail
    at = markdown.find("\n## ")
    if at < 0:
        return markdown.rstrip("\n") + "\n\n" + block
    return markdown[:at + 1] + block + "\n" + markdown[at + 1:]


def render_results(folder: str | Path) -> list[Path]:
    """Refresh the trivial-baseline block of every ``table*.md`` in ``folder`` from its ``table*.json`` and
    ``baselines.json`` (no training); returns the Markdown files that changed."""
    from pns_plugin.utils.atomic import atomic_write_text

    folder = Path(folder)
    baselines = _load_baselines(folder)
    changed = []
    for js in sorted(folder.glob("table*.json")):
        md = js.with_suffix(".md")
        if js.stem.endswith("_curves") or not md.is_file():
            continue
        data = json.loads(js.read_text())
        if "rows" not in data:
            continue
        old = md.read_text()
        new = insert_baseline_block(old, baseline_block(data, baselines))
        if new != old:
            atomic_write_text(md, new)
            changed.append(md)
    return changed


def render_main(argv: list[str] | None = None) -> int:
    """``pns reproduce render [--out DIR]``: refresh the trivial-baseline block of DIR's ``table*.md``."""
    from pns_reproductions.flags import DEFAULT_RESULTS

    p = argparse.ArgumentParser(prog="pns reproduce render",
                                description="re-render the trivial-baseline rows of every table*.md from its "
                                            "table*.json and baselines.json, without training")
    p.add_argument("--out", default=None, help="results folder (default: reproductions/results)")
    args = p.parse_args(argv)
    folder = Path(args.out) if args.out else DEFAULT_RESULTS
    changed = render_results(folder)
    print(f"rendered: {len(changed)} file(s) changed in {folder}" + "".join(f"\n  {c}" for c in changed))
    return 0
