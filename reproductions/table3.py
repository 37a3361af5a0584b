"""Table 3: GATraj+PnS against the literature on ETH/UCY (ADE_20 / FDE_20).

Only the GATraj+PnS rows are ours (the paper form on the published GATraj, and the extended form beside
it): they are read from Table 1's results file (``<out>/table1.json``) when that file was produced with
the same budget, seeds, protocol and subsets, and measured (through the shared run cache) otherwise.
Every other row is quoted from the paper and marked "quoted".
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from pns_reproductions.common import (
    Measurement,
    Report,
    Row,
    base_setup,
    finish,
    fmt,
    make_parser,
    parse_args,
    resolve_budget,
)
from pns_reproductions.paper_numbers import ETH_UCY_SUBSETS, table
from pns_reproductions.table1 import (
    DEFAULT_BUDGET,
    PNS_EXTENDED,
    PNS_PAPER,
    add_eth_args,
    measure_eth,
    not_run_reason,
    selected_subsets,
)

NUMBER = 3
OURS = "GATraj+PnS"
MODELS = (PNS_PAPER, PNS_EXTENDED)


def build_parser():
    p = make_parser(NUMBER, __doc__.splitlines()[0])
    add_eth_args(p)
    return p


def from_table1(args, budget, subsets, label: str = OURS) -> tuple[dict[str, Measurement], str | None]:
    """``label``'s measurements per subset from ``<out>/table1.json`` when its settings and commit match."""
    path = Path(args.out) / "table1.json"
    if not path.is_file():
        return {}, None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}, None
    setup = data.get("setup", {})
    if (setup.get("budget_fields") != budget.to_dict() or setup.get("card", {}).get("seeds") != list(args.seeds)
            or setup.get("dataset", "").find(f"{args.protocol} protocol") < 0
            or (data.get("provenance") or {}).get("commit") != args.tree.commit):
        return {}, None
    found = {}
    for row in data.get("rows", []):
        for subset in subsets:
            if row.get("row") == f"{label} [{subset}]":
                m = Measurement.from_row_json(row)
                if m is not None:
                    found[subset] = m
    return found, str(path)


def main(argv: list[str] | None = None, allow_unknown: bool = False) -> int:
    args = parse_args(build_parser(), argv, allow_unknown)
    t0 = time.perf_counter()
    budget = resolve_budget(args, "gatraj", DEFAULT_BUDGET)
    subsets = selected_subsets(args)
    print(f"Table 3: GATraj+PnS vs the literature on ETH/UCY {', '.join(subsets)}, {budget.describe()}", flush=True)
    info = table(NUMBER)
    rows: list[Row] = []
    for name, note in info.row_notes.items():
        rows.append(Row(name, NUMBER, name, "quoted", note=note, in_main_table=False))
    ours: dict[str, Measurement | str] = {}
    sources = []
    for model in MODELS:
        reused, source = from_table1(args, budget, subsets, model.label)
        sources.append(source)
        todo = [s for s in subsets if s not in reused]
        measured = measure_eth(args, budget, todo, models=(model,)) if todo and not not_run_reason(args, model) else {}
        for subset in ETH_UCY_SUBSETS:
            metrics = [f"{subset}:minADE_20", f"{subset}:minFDE_20"]
            label = f"{model.label} (ours) [{subset}]"
            if subset in reused:
                rows.append(Row(label, NUMBER, OURS, "measured", reused[subset], metrics=metrics,
                                extra_card={"reused_from": source}, pns_form=model.form))
                value: Measurement | str = reused[subset]
            elif subset in subsets:
                value = measured.get((model.label, subset)) or not_run_reason(args, model) or "not run"
                status = value if isinstance(value, str) else "measured"
                rows.append(Row(label, NUMBER, OURS, status, None if isinstance(value, str) else value,
                                metrics=metrics, pns_form=model.form))
            else:
                value = "not run: subset not selected (--subsets all or --paper-budget runs all five)"
                rows.append(Row(label, NUMBER, OURS, value, metrics=metrics, pns_form=model.form))
            if model is PNS_PAPER:
                ours[subset] = value
    source = next((s for s in sources if s), None)
    setup = base_setup(args, budget, number=NUMBER,
                       ours="GATraj+PnS on the published GATraj (paper form; the extended form as an extra row), "
                            "K = 2, λ = 0.5, L2: the same runs as Table 1",
                       dataset=f"ETH/UCY, {args.protocol} protocol, leave-one-out", subsets=list(subsets),
                       protocol=("ours: best-of-20 per agent (ADE and FDE minimised independently), "
                                 f"{args.protocol} protocol; the literature rows are quoted with the protocol the "
                                 "paper states (see the quoted-rows table)"),
                       table1_results=source or "not reused (measured here or absent)")
    report = Report(NUMBER, "GATraj+PnS vs the literature on ETH/UCY", list(info.columns), rows, setup,
                    ["Literature rows are quoted from the paper (nothing of theirs is run here); our row uses a "
                     "CPU budget far below the paper's 1000 epochs, so it cannot be expected to match."])
    report.extra_sections.append(("Paper-style comparison (quoted rows and ours)", _wide(info, ours)))
    return finish(report, args, t0)


def _wide(info, ours: dict[str, Measurement | str]) -> str:
    names = {"eth": "Eth", "hotel": "Hotel", "univ": "Uni", "zara1": "Zara1", "zara2": "Zara2"}
    lines = ["| model | " + " | ".join(names[s] for s in ETH_UCY_SUBSETS) + " | status / protocol |",
             "|---|" + "---|" * (len(ETH_UCY_SUBSETS) + 1)]
    for name, cells in info.rows.items():
        vals = [f"{fmt(cells[f'{s}:minADE_20'], 2)}/{fmt(cells[f'{s}:minFDE_20'], 2)}" for s in ETH_UCY_SUBSETS]
        status = info.row_notes[name] if name in info.row_notes else "the paper's own row (GATraj+PnS)"
        lines.append(f"| {name} | " + " | ".join(vals) + f" | {status} |")
    vals = []
    for s in ETH_UCY_SUBSETS:
        m = ours[s]
        if isinstance(m, Measurement):
            vals.append(f"{fmt(m.mean.get(f'{s}:minADE_20'), 2)}/{fmt(m.mean.get(f'{s}:minFDE_20'), 2)}")
        else:
            vals.append("not run")
    lines.append("| **GATraj+PnS (ours, measured)** | " + " | ".join(vals) + " | measured here (see cards) |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
