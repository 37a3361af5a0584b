"""``baselines.json``: the trivial baselines of every split a results folder's effects are evaluated on.

For every effect of every results file, the baseline arm's runs name their data: each run's card holds its
``pns train`` command (rebuilt into a ``DataSpec`` by ``pns train``'s own reader), its evaluation split, K values and
best-of-K rule. Each distinct ``(DataSpec, split, rule)`` is evaluated once by
:func:`pns_plugin.engine.baselines.evaluate_baselines` (multi-modal CV fitted on that spec's train split, so a
``--targets all`` run's baseline is fitted on the same training targets as the model) from the data at
``PNS_DATA_ROOT``; ``baselines.json`` lists the evaluations and, per effect, the evaluations of its seeds. The
competence gate of ``effects.json`` (:func:`pns_plugin.experiments.report.collect_effects`) reads it.
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pns_plugin.experiments.report import BASELINES_FILE, canonical_data, effect_key, evaluation_id, rule_name

__all__ = ["table_effect_data", "effect_data", "build_baselines", "write_baselines"]

#: A results file's effects with their baseline arm's evaluated data: ``[(entry, [(DataSpec, split, rule, ks)])]``.
EffectData = list[tuple[dict[str, Any], list[tuple[Any, str, str, tuple[int, ...]]]]]


def table_effect_data(data: dict[str, Any]) -> EffectData:
    """The effect entries of a results file written by :class:`~pns_plugin.experiments.report.Report`, each with the
    data its baseline arm's runs were evaluated on (from their ``pns train`` commands)."""
    from pns_plugin.apps.train_flags import FLAGS

    rows = {r.get("row"): r for r in data.get("rows", [])}
    out = []
    for entry in data.get("effect_entries") or []:
        match = [e for e in data.get("effects", []) if e.get("metric") == entry["metric"]
                 and e.get("ci95") == entry["ci95"]]
        runs = ((rows.get(match[0]["base"]) or {}).get("protocol_card") or {}).get("runs") or [] if match else []
        found = []
        for run in runs:
            command = run.get("pns_train_command")
            if command:
                spec = FLAGS.parse(shlex.split(command)[2:])[0]
                found.append((spec, run.get("split", "test"), rule_name(run.get("best_of_k_rule")),
                              tuple(run.get("ks") or ())))
        out.append((entry, found))
    return out


def effect_data(files: list[Path], other: Callable[[dict[str, Any]], EffectData | None] | None = None
                ) -> list[tuple[str, dict, list]]:
    """``(file name, effect entry, [(DataSpec, split, rule, ks) per seed run of its baseline arm])`` for every effect
    entry of ``files``; ``other(data)`` reads a file of another kind (``None``: a table file)."""
    found = []
    for path in files:
        data = json.loads(path.read_text())
        pairs = (other(data) if other else None) or table_effect_data(data)
        found += [(path.name, entry, specs) for entry, specs in pairs]
    return found


def build_baselines(files: list[Path], other=None, progress: bool = True, command: str = "pns reproduce baselines"
                    ) -> dict[str, Any]:
    """The ``baselines.json`` payload for the results ``files`` (see the module docstring)."""
    from pns_plugin.engine.baselines import evaluate_baselines
    from pns_plugin.experiments.provenance import tree_state

    state = tree_state()  # at the start: the code and results files the numbers come from
    wanted: dict[str, dict[str, Any]] = {}
    effects = []
    for name, entry, specs in effect_data(files, other):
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
        result["data_spec"] = canonical_data(slot["spec"])
        result["wall_s"] = round(time.perf_counter() - t0, 1)
        evaluations[key] = result
    return {
        "provenance": {"commit": state.commit, "tree_clean": not state.dirty},
        "command": command,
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


def write_baselines(folder: str | Path, files: list[Path], other=None, progress: bool = True,
                    command: str = "pns reproduce baselines") -> Path:
    """Write ``<folder>/baselines.json`` (:func:`build_baselines`); returns its path."""
    from pns_plugin.utils.atomic import atomic_write_text

    payload = build_baselines(files, other, progress, command)
    path = Path(folder) / BASELINES_FILE
    atomic_write_text(path, json.dumps(payload, indent=2, default=str) + "\n")
    return path
