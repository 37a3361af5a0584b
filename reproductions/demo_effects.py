"""``pns reproduce demo``: the demo's ablation (``pns_plugin.apps.demo.run_ablation``) as effects in ``effects.json``.

Rows (same world, budget and seeds): GATraj; the **fair control** (GATraj given the extended form's extra
inputs — the candidates' traces seen from the successor pooled over its neighbours, and the same
``x_encoded`` path — without tracing); GATraj+PnS **paper form** (its own encoder in the successor's frame,
``X^K_t`` into the decoder at step ``t``) at the paper's λ = 0.5 and at the demo's λ; the earlier flat
reading (``paper_flat``); GATraj+PnS extended; the extended form with λ = 0. Each comparison below is an
effect (paired over seeds, 95 % t interval, a verdict against the stated hypothesis: the paper has no
number for this world). ``--from ablation.json`` records an ablation that ``pns demo --ablation`` already ran.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pns_reproductions.effects import InsufficientSeeds, effect_entry, write_effects
from pns_reproductions.flags import DEFAULT_WORK, make_parser, parse_args, provenance_stamp

__all__ = ["COMPARISONS", "METRICS", "demo_effects", "main"]

_ROWS = ("GATraj", "GATraj + fair control", "GATraj+PnS (paper form)", "GATraj+PnS (paper form, demo λ)",
         "GATraj+PnS (paper_flat)", "GATraj+PnS (extended)", "GATraj+PnS (extended, λ = 0)")
#: ``(comparison, treatment row, baseline row, hypothesis)``.
COMPARISONS = (
    ("fair control vs GATraj", _ROWS[1], _ROWS[0], "decrease"),
    ("GATraj+PnS (paper form) vs GATraj", _ROWS[2], _ROWS[0], "decrease"),
    ("GATraj+PnS (paper form, demo λ) vs GATraj", _ROWS[3], _ROWS[0], "decrease"),
    ("GATraj+PnS (paper_flat) vs GATraj", _ROWS[4], _ROWS[0], "decrease"),
    ("GATraj+PnS (extended) vs GATraj", _ROWS[5], _ROWS[0], "decrease"),
    ("GATraj+PnS (paper form) vs fair control", _ROWS[2], _ROWS[1], "decrease"),
    ("GATraj+PnS (extended) vs fair control", _ROWS[5], _ROWS[1], "decrease"),
    ("GATraj+PnS (paper form) vs paper_flat", _ROWS[2], _ROWS[4], "decrease"),
    ("extended with λ = 0 vs extended", _ROWS[6], _ROWS[5], "increase"),
)
METRICS = ("minFDE_20", "minADE_20", "minFDE_1")
_FORMS = {_ROWS[0]: None, _ROWS[1]: None, _ROWS[2]: "paper", _ROWS[3]: "paper", _ROWS[4]: "paper_flat",
          _ROWS[5]: "extended", _ROWS[6]: "extended"}


def demo_effects(ablation: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """``(effects.json entries, notes on the comparisons left out)`` of an ``ablation.json`` payload."""
    rows = ablation["rows"]
    seeds = [str(s) for s in ablation["seeds"]]
    split = f"world test ({ablation['world'].get('test_scenes') or 'a fifth of the training'} scenes per seed)"
    entries, notes = [], []
    for comparison, treatment, baseline, hypothesis in COMPARISONS:
        t, b = rows.get(treatment, {}), rows.get(baseline, {})
        if t.get("status") != "measured" or b.get("status") != "measured":
            notes.append(f"{comparison}: not run ({t.get('status') or b.get('status') or 'row missing'})")
            continue
        for metric in METRICS:
            try:
                entries.append(effect_entry("demo", comparison, split, metric, _FORMS[treatment],
                                            [int(s) for s in seeds], [b["per_seed"][s][metric] for s in seeds],
                                            [t["per_seed"][s][metric] for s in seeds], None, expected=hypothesis))
            except InsufficientSeeds as exc:
                notes.append(f"{comparison} {metric}: {exc}")
    return entries, notes


def build_parser():
    p = make_parser("demo", __doc__.splitlines()[0], trains=False)
    p.add_argument("--from", dest="source", default=None, help="record this ablation.json instead of running one")
    p.add_argument("--demo-out", default=None, help="the ablation's run folder (default: <work>/demo_ablation)")
    p.add_argument("--workers", type=int, default=2, help="training processes (0: one after the other, here)")
    p.set_defaults(seeds=[0, 1, 2])
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(build_parser(), argv)
    if args.source:
        ablation = json.loads(Path(args.source).read_text())
    else:
        from dataclasses import replace

        from pns_plugin.apps.demo import ABLATION_SMOKE, DemoConfig, run_ablation

        out = args.demo_out or str(DEFAULT_WORK / ("demo_ablation_smoke" if args.smoke else "demo_ablation"))
        cfg = DemoConfig(out=out, device=args.device, progress=False, threads=max(args.threads, 1))
        if args.smoke:
            cfg = replace(cfg, **ABLATION_SMOKE)
        ablation = run_ablation(cfg, tuple(args.seeds), args.workers)
    entries, notes = demo_effects(ablation)
    payload = {"table": "demo", "provenance": provenance_stamp(args),
               "command": "pns reproduce demo " + " ".join(argv), "ablation": ablation, "effect_entries": entries,
               "notes": notes}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from pns_plugin.utils.atomic import atomic_write_text

    atomic_write_text(out / "demo.json", json.dumps(payload, indent=2, default=str) + "\n")
    path = write_effects(out)
    for e in entries:
        lo, hi = e["ci95"]
        print(f"  {e['comparison']:<42} {e['metric']:<10} {e['relative_change_mean']:+6.1f} % "
              f"[{lo:+.1f}, {hi:+.1f}]  {e['verdict']}")
    for n in notes:
        print("  " + n)
    print(f"saved: {out / 'demo.json'}  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
