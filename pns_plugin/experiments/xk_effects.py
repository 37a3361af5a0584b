"""How much of each PnS effect X^K carries: the per-seed intervention rows of the treatment arm, for ``effects.json``.

A PnS arm's ``pns interventions`` file (one per seed; :mod:`pns_plugin.apps.interventions`) evaluates the trained
model again with what reaches its decoder changed. Per seed ``i`` of an effect, with ``b`` the baseline arm's test
error, ``t`` the PnS arm's as trained and ``m`` the same model with X^K replaced by its batch mean (lower is better):

    effect_i   = 100 · (t_i − b_i) / b_i      the PnS effect (negative: PnS lowers the error)
    x_i        = 100 · (m_i − t_i) / b_i      what replacing X^K by its mean costs, in % of the baseline
    residual_i = 100 · (m_i − b_i) / b_i      the effect left without X^K (effect_i + x_i)

each with a 95 % paired t interval over the seeds (:func:`~pns_plugin.experiments.stats.paired_t_ci`, n ≥ 3), and

    share = −mean(x) / mean(effect)

the fraction of the effect that vanishes when X^K is replaced by its mean (1: all of it; 0: none; above 1: with a
mean X^K the model is worse than without PnS), reported only when the effect's CI excludes 0. The shuffle row (each
successor gets another successor's X^K) gives ``x_shuffle`` the same way.

``effects.json``'s ``xk_share`` section (:func:`xk_section`) finds, for every PnS effect, the treatment arm's run of
each seed (:func:`~pns_plugin.experiments.strata_effects.arm_runs`) and its interventions file
``<folder>/<run id>.json``; the file's "as trained" row must be the run's own test number, exactly, or the section
refuses it (a file of another model). An effect whose seeds lack a file is counted, not guessed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import InputError
from pns_plugin.experiments import stats

__all__ = ["TRAINED", "MEAN", "SHUFFLE", "load_object", "read_interventions", "error_value", "share_metric", "xk_of",
           "xk_section"]

#: The ``intervention`` values of a ``pns interventions`` row: as trained, X^K by its batch mean, X^K shuffled.
TRAINED, MEAN, SHUFFLE = None, "mean", "shuffle"


def load_object(path: str | Path) -> dict[str, Any]:
    """The JSON object in ``path``; an :class:`InputError` naming the file when it cannot be read or holds no
    object."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except ValueError as exc:
        raise InputError(f"{path}: not a JSON file ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def read_interventions(path: str | Path) -> dict[str | None, dict[str, float]]:
    """``{intervention: metrics}`` of a ``pns interventions`` file (``None``: as trained); both the as-trained and
    the mean row must be there."""
    data = load_object(path)
    rows = data.get("rows")
    if not isinstance(rows, list) or not rows:
        raise InputError(f"{path}: field 'rows' must be the non-empty list a pns interventions file holds")
    out: dict[str | None, dict[str, float]] = {}
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or "intervention" not in row or not isinstance(row.get("metrics"), dict):
            raise InputError(f"{path}: rows[{i}] must hold 'intervention' and 'metrics'")
        out[row["intervention"]] = row["metrics"]
    for needed in (TRAINED, MEAN):
        if needed not in out:
            raise InputError(f"{path}: no row with intervention {needed!r} (expected the 'as trained' and "
                             f"'X^K replaced by its batch mean' rows of pns interventions)")
    return out


def share_metric(baseline: list[float], trained: list[float], mean_row: list[float],
                 shuffle: list[float] | None = None) -> dict[str, Any]:
    """The per-seed effects, X^K costs and residuals of one metric, their CIs and the share (module docstring).

    Args:
        baseline: ``[n]`` the baseline arm's error per seed.
        trained: ``[n]`` the PnS arm's error per seed, as trained.
        mean_row: ``[n]`` the same models' error with X^K replaced by its batch mean.
        shuffle: ``[n]`` with X^K shuffled across successors, or ``None``.

    Returns:
        ``{"per_seed": [{"baseline", "trained", "mean_row", "effect", "x", "residual"[, "x_shuffle"]}],
        "effect", "x", "residual"[, "x_shuffle"]: {"mean", "ci95"}, "share", "share_why"}``.

    Raises:
        InsufficientSeeds: fewer than 3 seeds (:func:`~pns_plugin.experiments.stats.paired_t_ci`).
    """
    per_seed = []
    for i, (b, t, m) in enumerate(zip(baseline, trained, mean_row)):
        seed = {"baseline": b, "trained": t, "mean_row": m, "effect": 100.0 * (t - b) / b,
                "x": 100.0 * (m - t) / b, "residual": 100.0 * (m - b) / b}
        if shuffle is not None:
            seed["x_shuffle"] = 100.0 * (shuffle[i] - t) / b
        per_seed.append(seed)
    entry: dict[str, Any] = {"per_seed": per_seed}
    for key in ("effect", "x", "residual", "x_shuffle"):
        values = [s[key] for s in per_seed if key in s]
        if values and len(values) == len(per_seed):
            mean, lo, hi = stats.paired_t_ci(values)
            entry[key] = {"mean": mean, "ci95": [lo, hi]}
    lo, hi = entry["effect"]["ci95"]
    if lo <= 0.0 <= hi:
        entry["share"], entry["share_why"] = None, "the effect's CI covers 0: there is no effect to share"
    else:
        entry["share"], entry["share_why"] = -entry["x"]["mean"] / entry["effect"]["mean"], None
    return entry


def error_value(metrics: dict[str, float], metric: str, path: str | Path, row: str) -> float:
    """``metrics[metric]`` as a finite error > 0, else an :class:`InputError` naming ``path``, the ``row`` and
    the metric."""
    if metric not in metrics:
        raise InputError(f"{path}: {row} has no metric {metric!r} (has {sorted(metrics)})")
    value = float(metrics[metric])
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"{path}: {row} {metric} = {value} (expected a finite error > 0)")
    return value


#: How an error names each intervention row.
ROW_NAMES = {TRAINED: "the 'as trained' row", MEAN: "the mean row", SHUFFLE: "the shuffle row"}


def xk_of(entry: dict[str, Any], results: dict[str, Any], folder: str | Path) -> dict[str, Any] | None:
    """The X^K share of one PnS effect entry of ``effects.json`` from its treatment runs' interventions files in
    ``folder`` (``<run id>.json``), or ``None`` when its runs cannot be found or a seed has no file.

    Raises:
        InputError: a file whose "as trained" row is not its run's test number (the entry's per-seed value).
        InsufficientSeeds: fewer than 3 seeds, as the parent effect.
    """
    from pns_plugin.experiments.strata_effects import arm_runs

    seeds, metric = list(entry["seeds"]), entry["metric"]
    bare = metric.rsplit(":", 1)[-1]  # Table 1 names its metrics "zara2:minADE_20"; a run's metrics are bare
    treat = arm_runs(results, metric, seeds, entry["treatment"])
    if treat is None:
        return None
    paths = [Path(folder) / f"{treat[s]}.json" for s in seeds]
    if not all(p.is_file() for p in paths):
        return None
    files = [read_interventions(path) for path in paths]

    def values(which: str | None) -> list[float]:
        return [error_value(rows[which], bare, path, ROW_NAMES[which]) for path, rows in zip(paths, files)]

    trained = values(TRAINED)
    for path, t, recorded in zip(paths, trained, entry["treatment"]):
        if t != float(recorded):
            raise InputError(f"{path}: the 'as trained' row's {bare} is {t!r}, but run {path.stem}'s test {bare} is "
                             f"{float(recorded)!r}: the file is not of that run's model")
    got = share_metric([float(b) for b in entry["baseline"]], trained, values(MEAN),
                       values(SHUFFLE) if all(SHUFFLE in rows for rows in files) else None)
    return {"comparison": entry["comparison"], "table": entry["table"], "split": entry["split"], "metric": metric,
            "pns_form": entry["pns_form"], "seeds": seeds, "parent_verdict": entry.get("verdict"),
            "runs": [treat[s] for s in seeds], **got}


def xk_section(effects: list[tuple[dict[str, Any], dict[str, Any]]], folder: str | Path,
               label: str | None = None) -> dict[str, Any]:
    """``effects.json``'s ``xk_share``: ``{"rule", "folder", "entries", "without_interventions"}`` over ``(entry,
    its results file's payload)`` pairs of PnS effects (``pns_form`` set); ``label``: the folder as the section
    names it (default: ``folder``)."""
    from pns_plugin.experiments.strata_effects import per_pns_effect

    entries, lacking = per_pns_effect(effects, lambda entry, results: xk_of(entry, results, folder))
    return {"rule": ("per seed, the PnS arm's test error as trained and with X^K replaced by its batch mean (pns "
                     "interventions), against the baseline arm's: effect, mean-row cost and the effect left without "
                     "X^K in % of the baseline (95 % paired t CIs); share = -mean(cost) / mean(effect), only where "
                     "the effect's CI excludes 0"),
            "folder": label or Path(folder).as_posix(), "entries": entries, "without_interventions": lacking}
