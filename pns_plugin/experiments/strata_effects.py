"""Each PnS effect split by where predecessors exist: two more rows per effect, paired over seeds, and their difference.

For an effect of ``effects.json`` (a baseline arm and a treatment arm, one run each per seed) whose cited run records
keep their per-target errors (:func:`pns_plugin.engine.strata.compact_rows`), every seed ``s`` gives, in each stratum
(targets *with* a predecessor, d* ≤ the probe's threshold at no fewer than half their future steps, and *without*:
:class:`~pns_plugin.engine.strata.PerTargetRecorder`, computed from the data alone, so both arms hold the same
targets)

    Δ_s(stratum) = 100 · (mean_treatment,s − mean_baseline,s) / mean_baseline,s

and the stratum rows are :func:`~pns_plugin.experiments.stats.effect_entry` over those per-seed means (the same
paired t CI and verdict as the parent effect), with

    D_s = Δ_s(with) − Δ_s(without)

summarised by its paired t CI over seeds: whether PnS does more where predecessors exist. An effect whose records
lack per-target rows (made before records kept them) gets none, and is counted as such.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pns_plugin.experiments import stats

__all__ = ["STRATA", "stratum_means", "arm_runs", "strata_of", "per_pns_effect", "strata_section"]

#: Stratum name → the per-target row's ``has_predecessor`` value.
STRATA = {"with a predecessor": True, "without a predecessor": False}


def stratum_means(record: dict[str, Any], metric: str, where: str = "record") -> dict[str, tuple[float, int]] | None:
    """``{stratum: (mean of metric, targets)}`` of a run record's per-target rows; ``None`` without rows."""
    from pns_plugin.engine.strata import expand_rows

    if not record.get("per_target"):
        return None
    rows = expand_rows(record["per_target"], where)
    out = {}
    for name, flag in STRATA.items():
        vals = [r[metric] for r in rows if r.get("has_predecessor") is flag and metric in r]
        out[name] = (statistics.fmean(vals) if vals else float("nan"), len(vals))
    return out


def arm_runs(results: dict[str, Any], metric: str, seeds: list[int], values: list[float]) -> dict[int, str] | None:
    """``{seed: run id}`` of the results file's row whose per-seed ``metric`` values are ``values`` on ``seeds``
    (an effect entry names its arms by their numbers); ``None`` when no row matches. ``metric`` is the entry's:
    bare (``minADE_10``) or, as Table 1 names them, with its subset (``zara2:minADE_20``)."""
    for row in results.get("rows") or []:
        card = row.get("protocol_card") or {}
        for name, cell in (row.get("metrics") or {}).items():
            if metric not in (name, name.rsplit(":", 1)[-1]) or not isinstance(cell, dict) or not cell.get("per_seed"):
                continue
            by_seed = dict(zip(card.get("seeds") or [], cell["per_seed"]))
            if all(s in by_seed and float(by_seed[s]) == float(v) for s, v in zip(seeds, values)):
                runs = {r.get("seed"): r.get("run_id") for r in card.get("runs") or [] if r.get("run_id")}
                if all(s in runs for s in seeds):
                    return {s: runs[s] for s in seeds}
    return None


def strata_of(entry: dict[str, Any], results: dict[str, Any], store: str | Path) -> dict[str, Any] | None:
    """The two stratum rows and their difference for one effect entry, or ``None`` when its runs cannot be found
    or any of them keeps no per-target rows. Raises :class:`~pns_plugin.experiments.stats.InsufficientSeeds` below
    three seeds, as the parent does."""
    from pns_plugin.experiments.records import read_record

    seeds, metric = list(entry["seeds"]), entry["metric"]
    base = arm_runs(results, metric, seeds, entry["baseline"])
    treat = arm_runs(results, metric, seeds, entry["treatment"])
    if base is None or treat is None:
        return None
    means: dict[str, dict[str, list[float]]] = {name: {"baseline": [], "treatment": []} for name in STRATA}
    counts: dict[str, set[int]] = {name: set() for name in STRATA}
    for seed in seeds:
        for arm, runs in (("baseline", base), ("treatment", treat)):
            path = Path(store) / f"{runs[seed]}.json"
            if not path.is_file():
                return None
            got = stratum_means(read_record(path), metric.rsplit(":", 1)[-1], str(path))  # a run's are bare
            if got is None:
                return None
            for name, (mean, n) in got.items():
                means[name][arm].append(mean)
                counts[name].add(n)
    rows = {}
    for name in STRATA:
        if len(counts[name]) != 1 or next(iter(counts[name])) == 0:
            return None  # an empty stratum, or arms that disagree on the targets: nothing to pair
        e = stats.effect_entry(entry["table"], f"{entry['comparison']} [targets {name}]", entry["split"], metric,
                               entry["pns_form"], seeds, means[name]["baseline"], means[name]["treatment"],
                               None, _hypothesis(entry))
        e["num_targets"] = counts[name].pop()
        rows[name] = e
    with_, without = (stats.relative_changes(means[n]["baseline"], means[n]["treatment"]) for n in STRATA)
    diffs = [a - b for a, b in zip(with_, without)]
    mean, lo, hi = stats.paired_t_ci(diffs)
    return {"comparison": entry["comparison"], "table": entry["table"], "split": entry["split"], "metric": metric,
            "pns_form": entry["pns_form"], "seeds": seeds, "parent_verdict": entry.get("verdict"),
            "strata": rows, "difference": {"per_seed": diffs, "mean": mean, "ci95": [lo, hi],
                                           "verdict": "with > without" if lo > 0 else "with < without" if hi < 0
                                           else "no difference shown"}}


def _hypothesis(entry: dict[str, Any]) -> str:
    """The parent's hypothesis as a direction (a stratum has no paper value of its own)."""
    if entry.get("expected"):
        return entry["expected"]
    paper = entry.get("paper_relative_change")
    if paper is None or abs(paper) < stats.NO_CHANGE_PERCENT:
        return "no change"
    return "decrease" if paper < 0 else "increase"


def per_pns_effect(effects: list[tuple[dict[str, Any], dict[str, Any]]],
                   of: Callable[[dict[str, Any], dict[str, Any]], dict[str, Any] | None]
                   ) -> tuple[list[dict[str, Any]], int]:
    """``(entries, lacking)``: ``of(entry, results)`` of every PnS effect (``pns_form`` set) of ``(entry, its
    results file's payload)`` pairs; ``None`` or fewer than three seeds counts as lacking."""
    entries, lacking = [], 0
    for entry, results in effects:
        if not entry.get("pns_form"):
            continue
        try:
            got = of(entry, results)
        except stats.InsufficientSeeds:
            got = None
        if got is None:
            lacking += 1
        else:
            entries.append(got)
    return entries, lacking


def strata_section(effects: list[tuple[dict[str, Any], dict[str, Any]]], store: str | Path) -> dict[str, Any]:
    """``effects.json``'s ``strata``: ``{"rule", "entries", "without_per_target"}`` over ``(entry, its results
    file's payload)`` pairs of PnS effects (``pns_form`` set)."""
    from pns_plugin.engine.probe import PREDECESSOR_THRESHOLD

    entries, lacking = per_pns_effect(effects, lambda entry, results: strata_of(entry, results, store))
    return {"rule": (f"targets with a predecessor: d* <= {PREDECESSOR_THRESHOLD:g} m (nearest candidate trace, the "
                     "data's candidates) at no fewer than half the target's future steps; each stratum's change "
                     "paired over seeds (95 % t CI), and the difference with - without per seed (95 % t CI); the "
                     "verdict of a stratum is its CI's, the parent's competence gate is not re-applied"),
            "entries": entries, "without_per_target": lacking}
