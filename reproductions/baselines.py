"""``pns reproduce baselines``: ``baselines.json``, the trivial baselines of every split the results evaluate on.

For every effect of every results file (``table*.json``, ``demo.json``) the baseline arm's runs name their data:
each run's card holds its ``pns train`` command (rebuilt into a ``DataSpec`` by the CLI's own parser), its
evaluation split, K values and best-of-K rule; the demo's runs are the demo world per seed
(:data:`pns_plugin.apps.demo.DEMO_WORLD`). Each distinct ``(DataSpec, split, rule)`` is evaluated once by
:func:`pns_plugin.engine.baselines.evaluate_baselines` (multi-modal CV fitted on that spec's train split, so a
``--targets all`` run's baseline is fitted on the same training targets as the model) from the data at
``PNS_DATA_ROOT``; ``baselines.json`` lists the evaluations and, per effect, the evaluations of its seeds
(one for recorded data, one per seed for the generated world). Stamped with the commit like the other files.
After writing it, the trivial-baseline block of every ``table*.md`` in the folder is refreshed from it
(:func:`pns_reproductions.rendering.render_results`; ``pns reproduce render`` does only that).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from pns_reproductions.baseline_ids import BASELINES_FILE, _canonical, _rule_name, evaluation_id
from pns_reproductions.effects import _result_files, effect_key, lookup

__all__ = ["effect_data", "evaluation_id", "build_baselines", "main", "BASELINES_FILE", "lookup"]

def _table_effects(data: dict) -> list[tuple[dict, list[tuple[Any, str, str, tuple[int, ...]]]]]:
    from pns_reproductions.commands import specs_from_command

    rows = {r.get("row"): r for r in data.get("rows", [])}
    out = []
    for entry in data.get("effect_entries") or []:
        match = [e for e in data.get("effects", []) if e.get("metric") == entry["metric"]
                 and e.get("ci95") == entry["ci95"]]
        runs = ((rows.get(match[0]["base"]) or {}).get("protocol_card") or {}).get("runs") or [] if match else []
        found = []
        for run in runs:
            command = run.get("pns_train_command")
            if not command:
                continue
            spec, _, _ = specs_from_command(shlex.split(command)[2:])
            found.append((spec, run.get("split", "test"), _rule_name(run.get("best_of_k_rule")),
                          tuple(run.get("ks") or ())))
        out.append((entry, found))
    return out


def _demo_effects(data: dict) -> list[tuple[dict, list[tuple[Any, str, str, tuple[int, ...]]]]]:
    from pns_plugin.apps.demo import DEMO_WORLD
    from pns_plugin.data.spec import DataSpec

    world = (data.get("ablation") or {}).get("world") or {}
    budget = (data.get("ablation") or {}).get("budget") or {}
    out = []
    for entry in data.get("effect_entries") or []:
        specs = [(DataSpec(world.get("dataset", "world"), None, batch_size=int(budget.get("batch_size", 16)),
                           world={**DEMO_WORLD, "num_scenes": int(world.get("train_scenes", 1200))},
                           eval_scenes=world.get("test_scenes"), seed=int(seed)), "test", "per_agent", (20, 1))
                 for seed in entry["seeds"]]
        out.append((entry, specs))
    return out


def effect_data(results: str | Path) -> list[tuple[str, dict, list]]:
    """``(file name, effect entry, [(DataSpec, split, rule, ks) per seed run of its baseline arm])`` for every
    effect entry of the results files in ``results``."""

    found = []
    for path in _result_files(Path(results)):
        data = json.loads(path.read_text())
        pairs = _demo_effects(data) if data.get("table") == "demo" else _table_effects(data)
        found += [(path.name, entry, specs) for entry, specs in pairs]
    return found


def build_baselines(results: str | Path, progress: bool = True) -> dict[str, Any]:
    """The ``baselines.json`` payload for the results files in ``results`` (see the module docstring)."""
    from pns_reproductions.provenance import tree_state

    from pns_plugin.engine.baselines import evaluate_baselines

    state = tree_state()  # at the start: the code and results files the numbers come from
    wanted: dict[str, dict[str, Any]] = {}
    effects = []
    for name, entry, specs in effect_data(results):
        ids = []
        for spec, split, rule, ks in specs:
            key = evaluation_id(spec, split, rule)
            slot = wanted.setdefault(key, {"spec": spec, "split": split, "rule": rule, "ks": set()})
            slot["ks"] |= set(ks) | {1}
            ids.append(key)
        effects.append({"file": name, "effect": effect_key(entry), "evaluations": ids})
    evaluations = {}
    for key, slot in sorted(wanted.items()):
        ks = tuple(sorted(slot["ks"], reverse=True))
        t0 = time.perf_counter()
        if progress:
            print(f"{key}  K = {list(ks)} ...", flush=True)
        result = evaluate_baselines(slot["spec"], slot["split"], ks, slot["rule"], progress=progress)
        result["data_spec"] = _canonical(slot["spec"])
        result["wall_s"] = round(time.perf_counter() - t0, 1)
        evaluations[key] = result
    return {
        "provenance": {"commit": state.commit, "tree_clean": not state.dirty},
        "command": "pns reproduce baselines",
        "rules": {
            "baselines": "stationary; constant velocity (the last observed velocity); multi-modal CV: K (speed factor, "
                         "heading offset) pairs on the last observed velocity, chosen greedily on the train split to "
                         "minimise minADE_K + minFDE_K under the evaluation's best-of-K rule "
                         "(pns_plugin.engine.baselines)",
            "best": "per metric and K, the baseline with the lowest value on the evaluated targets",
            "data": "each effect's baseline-arm runs: their pns train command's DataSpec, evaluation split, K and rule",
        },
        "evaluations": evaluations,
        "effects": effects,
    }


def main(argv: list[str] | None = None) -> int:
    """``pns reproduce baselines [--out DIR] [--allow-dirty]``: write ``DIR/baselines.json`` (default: the
    committed results folder) from the data at ``PNS_DATA_ROOT``."""
    from pns_reproductions.flags import DEFAULT_RESULTS
    from pns_reproductions.provenance import tree_state

    from pns_plugin.utils.atomic import atomic_write_text

    p = argparse.ArgumentParser(prog="pns reproduce baselines", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="results folder to read and write (default: reproductions/results)")
    p.add_argument("--allow-dirty", action="store_true", help="write from a dirty tree (stamped in the file)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else DEFAULT_RESULTS
    if tree_state().dirty and not args.allow_dirty:
        print("pns reproduce baselines: the tree is dirty (commit first, or --allow-dirty)", file=sys.stderr)
        return 2
    payload = build_baselines(out, progress=args.progress)
    path = out / BASELINES_FILE
    atomic_write_text(path, json.dumps(payload, indent=2, default=str) + "\n")
    print(f"baselines: {path} ({len(payload['evaluations'])} evaluations, {len(payload['effects'])} effects)")
    from pns_reproductions.rendering import render_results

    for md in render_results(out):  # each table*.md shows the best trivial baseline beside its rows
        print(f"  trivial-baseline rows refreshed: {md}")
    return 0
