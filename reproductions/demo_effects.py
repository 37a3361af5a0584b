"""``pns reproduce demo``: the demo's ablation (``pns_plugin.apps.demo.run_ablation``) as effects in ``effects.json``.

Rows (same world, budget and seeds): GATraj; the **fair control** (GATraj given the extended form's extra inputs,
the candidates' traces seen from the successor pooled over its neighbours and the same ``x_encoded`` path, without
tracing); GATraj+PnS **paper form** at the paper's λ = 0.5 and at the demo's λ; the earlier flat reading
(``paper_flat``); GATraj+PnS extended; the extended form with λ = 0. Each comparison below is an effect (paired over
seeds, 95 % t interval, a verdict against the stated hypothesis: the paper has no number for this world).
``--from ablation.json`` records an ablation that ``pns demo --ablation`` already ran.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pns_plugin.experiments import stats

__all__ = ["COMPARISONS", "METRICS", "demo_effects", "baseline_data", "main"]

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
    rows, seeds = ablation["rows"], [str(s) for s in ablation["seeds"]]
    split = f"world test ({ablation['world'].get('test_scenes') or 'a fifth of the training'} scenes per seed)"
    entries, notes = [], []
    for comparison, treatment, baseline, hypothesis in COMPARISONS:
        t, b = rows.get(treatment, {}), rows.get(baseline, {})
        if t.get("status") != "measured" or b.get("status") != "measured":
            notes.append(f"{comparison}: not run ({t.get('status') or b.get('status') or 'row missing'})")
            continue
        for metric in METRICS:
            try:
                entries.append(stats.effect_entry("demo", comparison, split, metric, _FORMS[treatment],
                                                  [int(s) for s in seeds], [b["per_seed"][s][metric] for s in seeds],
                                                  [t["per_seed"][s][metric] for s in seeds], None, expected=hypothesis))
            except stats.InsufficientSeeds as exc:
                notes.append(f"{comparison} {metric}: {exc}")
    return entries, notes


def baseline_data(data: dict[str, Any]):
    """The demo file's effects with the demo world of each seed (for ``baselines.json``); ``None`` for other files."""
    if data.get("table") != "demo":
        return None
    from pns_plugin.apps.demo import DEMO_WORLD
    from pns_plugin.data.spec import DataSpec

    world = (data.get("ablation") or {}).get("world") or {}
    budget = (data.get("ablation") or {}).get("budget") or {}
    return [(entry, [(DataSpec(world.get("dataset", "world"), None, batch_size=int(budget.get("batch_size", 16)),
                               world={**DEMO_WORLD, "num_scenes": int(world.get("train_scenes", 1200))},
                               eval_scenes=world.get("test_scenes"), seed=int(seed)), "test", "per_agent", (20, 1))
                      for seed in entry["seeds"]]) for entry in data.get("effect_entries") or []]


def main(argv: list[str] | None = None) -> int:
    from pns_reproductions.tables import DEFAULT_RESULTS, DEFAULT_WORK, check_tree, effects_config, portable_argv

    from pns_plugin.experiments.provenance import stamp
    from pns_plugin.experiments.report import write_effects
    from pns_plugin.utils.atomic import atomic_write_text

    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="pns reproduce demo", description=__doc__.splitlines()[0])
    p.add_argument("--from", dest="source", default=None, help="record this ablation.json instead of running one")
    p.add_argument("--demo-out", default=None, help="the ablation's run folder (default: <work>/demo_ablation)")
    p.add_argument("--workers", type=int, default=2, help="training processes (0: one after the other, here)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="results folder (default: reproductions/results)")
    p.add_argument("--smoke", action="store_true", help="every ablation row in seconds on a tiny world")
    p.add_argument("--allow-dirty", action="store_true")
    args = p.parse_args(argv)
    state = check_tree(args)
    if args.source:
        ablation = json.loads(Path(args.source).read_text())
    else:
        from dataclasses import replace

        from pns_plugin.apps.demo import ABLATION_SMOKE, DemoConfig, run_ablation

        out = args.demo_out or str(DEFAULT_WORK / ("demo_ablation_smoke" if args.smoke else "demo_ablation"))
        cfg = DemoConfig(out=out, device=args.device, progress=False, threads=max(args.threads, 1))
        ablation = run_ablation(replace(cfg, **ABLATION_SMOKE) if args.smoke else cfg, tuple(args.seeds),
                                args.workers)
    entries, notes = demo_effects(ablation)
    payload = {"table": "demo", "provenance": stamp(state, args.allow_dirty, args.smoke),
               "command": "pns reproduce demo " + " ".join(portable_argv(argv)), "ablation": ablation,
               "effect_entries": entries, "notes": notes}
    out = Path(args.out or (DEFAULT_WORK / "smoke" if args.smoke else DEFAULT_RESULTS))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "demo.json", json.dumps(payload, indent=2, default=str) + "\n")
    path = write_effects(out, config=effects_config())
    for e in entries:
        lo, hi = e["ci95"]
        print(f"  {e['comparison']:<42} {e['metric']:<10} {e['relative_change_mean']:+6.1f} % [{lo:+.1f}, {hi:+.1f}]"
              f"  {e['verdict']}")
    for n in notes:
        print("  " + n)
    print(f"saved: {out / 'demo.json'}  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
