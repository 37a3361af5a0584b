"""The PnS change per predecessor stratum: two ``pns eval --per-target`` files paired by target, with bootstrap CIs.

``python -m pns_plugin.apps.strata BASELINE.jsonl TREATMENT.jsonl [--metric minADE_10] [--out FILE.json]``
pairs the rows of two evaluations of the same split (a model without PnS and one with it: ``pns eval CKPT
--per-target FILE``) by ``(sample_id, agent_id)``, splits the targets by ``has_predecessor`` (d* ≤ the probe's
threshold for at least half the future, computed from the data alone, so both files must agree on it), and
reports, for all targets and for each stratum, the relative change of the mean error

    Δ = 100 · (mean(treatment) − mean(baseline)) / mean(baseline)

with a paired bootstrap 95 % CI (targets resampled with replacement, the same draw for both arms), and the
difference Δ(with) − Δ(without) with its CI from the same draws. One checkpoint per arm is one seed: the CI
covers the test targets, not training's seed spread, so the result is *indicative*.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from pns_plugin.core.errors import InputError

__all__ = ["read_rows", "paired_strata", "format_paired_strata", "main"]

STRATA = (("all targets", None), ("with a predecessor", True), ("without a predecessor", False))


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``--per-target`` file (``.jsonl`` or ``.csv``), errors naming the file and line."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such per-target file (write one with pns eval CKPT --per-target FILE)")
    rows: list[dict[str, Any]] = []
    if path.suffix == ".jsonl":
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except ValueError as exc:
                raise InputError(f"{path}, line {n}: not a JSON object ({exc})") from exc
    elif path.suffix == ".csv":
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                out: dict[str, Any] = dict(row)
                for k, v in row.items():
                    if k.startswith(("minADE_", "minFDE_", "MR_", "has_predecessor_fraction")):
                        out[k] = float(v) if v not in ("", None) else math.nan
                out["has_predecessor"] = {"True": True, "False": False}.get(row.get("has_predecessor", ""), None)
                rows.append(out)
    else:
        raise InputError(f"{path}: expected a .jsonl or .csv file written by pns eval --per-target")
    return rows


def _paired(baseline: list[dict[str, Any]], treatment: list[dict[str, Any]], metric: str,
            names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(baseline errors [N], treatment errors [N], has_predecessor [N] as 1 / 0 / -1 for unknown)``."""
    def index(rows, name):
        out = {}
        for i, row in enumerate(rows):
            if metric not in row:
                have = sorted(k for k in row if "_" in k)
                raise InputError(f"{name}, row {i + 1}: no {metric} (the file has {have})")
            key = (str(row.get("sample_id")), int(row.get("agent_id") or 0))
            if key in out:
                raise InputError(f"{name}: target {key} appears twice")
            out[key] = row
        return out

    a, b = index(baseline, names[0]), index(treatment, names[1])
    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))
        raise InputError(f"{names[0]} and {names[1]} hold different targets ({len(only)} in one only, e.g. "
                         f"{only[0]}): evaluate both on the same split and data")
    keys = sorted(a)
    flags = []
    for key in keys:
        fa, fb = a[key].get("has_predecessor"), b[key].get("has_predecessor")
        if fa != fb:
            raise InputError(f"target {key}: has_predecessor is {fa} in {names[0]} but {fb} in {names[1]}; the "
                             "stratum comes from the data, so both files must agree")
        flags.append(-1 if fa is None else int(bool(fa)))
    return (np.array([float(a[k][metric]) for k in keys]), np.array([float(b[k][metric]) for k in keys]),
            np.array(flags))


def _change(base: np.ndarray, treat: np.ndarray) -> float:
    return float(100.0 * (treat.mean() - base.mean()) / base.mean())


def paired_strata(baseline: list[dict[str, Any]], treatment: list[dict[str, Any]], metric: str,
                  resamples: int = 2000, seed: int = 0, names: tuple[str, str] = ("baseline", "treatment"),
                  ) -> dict[str, Any]:
    """``{"metric", "strata": {name: {"n", "baseline", "treatment", "change", "ci95"}}, "difference": {...}}``
    (see the module; ``ci95`` is ``None`` for a stratum of fewer than 2 targets)."""
    if resamples < 100:
        raise InputError(f"resamples must be >= 100, got {resamples}")
    base, treat, flag = _paired(baseline, treatment, metric, names)
    if not np.isfinite(base).all() or not np.isfinite(treat).all():
        raise InputError(f"{metric}: a non-finite per-target error; a NaN is never scored")
    rng = np.random.default_rng(seed)
    draws = {}
    out: dict[str, Any] = {"metric": metric, "resamples": resamples, "seed": seed, "strata": {}}
    for name, want in STRATA:
        idx = np.arange(len(base)) if want is None else np.flatnonzero(flag == int(want))
        entry: dict[str, Any] = {"n": int(len(idx))}
        if len(idx):
            entry.update(baseline=float(base[idx].mean()), treatment=float(treat[idx].mean()),
                         change=_change(base[idx], treat[idx]), ci95=None)
        if len(idx) >= 2:
            picks = rng.integers(0, len(idx), size=(resamples, len(idx)))
            b, t = base[idx][picks].mean(1), treat[idx][picks].mean(1)
            draws[name] = 100.0 * (t - b) / b
            entry["ci95"] = [float(x) for x in np.percentile(draws[name], [2.5, 97.5])]
        out["strata"][name] = entry
    with_, without = "with a predecessor", "without a predecessor"
    if with_ in draws and without in draws:
        diff = draws[with_] - draws[without]
        out["difference"] = {"change": out["strata"][with_]["change"] - out["strata"][without]["change"],
                             "ci95": [float(x) for x in np.percentile(diff, [2.5, 97.5])],
                             "what": "Δ(with a predecessor) − Δ(without), percentage points"}
    out["unknown_stratum"] = int((flag == -1).sum())
    return out


def format_paired_strata(result: dict[str, Any]) -> str:
    """The result as a Markdown table."""
    lines = [f"| targets | n | baseline {result['metric']} | treatment | change | 95 % CI (paired bootstrap) |",
             "|---|---|---|---|---|---|"]
    for name, e in result["strata"].items():
        if not e["n"]:
            lines.append(f"| {name} | 0 | – | – | – | – |")
            continue
        ci = "–" if e["ci95"] is None else f"[{e['ci95'][0]:+.1f}, {e['ci95'][1]:+.1f}] %"
        lines.append(f"| {name} | {e['n']} | {e['baseline']:.4f} | {e['treatment']:.4f} | {e['change']:+.1f} % | "
                     f"{ci} |")
    if "difference" in result:
        d = result["difference"]
        lo, hi = d["ci95"]
        lines.append(f"| with − without | | | | {d['change']:+.1f} pp | [{lo:+.1f}, {hi:+.1f}] pp |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from pns_plugin.core.errors import PnSError

    p = argparse.ArgumentParser(prog="python -m pns_plugin.apps.strata", description=__doc__.splitlines()[0])
    p.add_argument("baseline", help="pns eval --per-target file of the model without PnS")
    p.add_argument("treatment", help="the same split's file of the model with PnS")
    p.add_argument("--metric", default=None, help="per-target column (default: minADE_<largest K> of the files)")
    p.add_argument("--resamples", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap draws")
    p.add_argument("--out", default=None, help="JSON file for the result")
    args = p.parse_args(argv)
    try:
        baseline, treatment = read_rows(args.baseline), read_rows(args.treatment)
        if not baseline:
            raise InputError(f"{args.baseline}: no rows")
        metric = args.metric or max((k for k in baseline[0] if k.startswith("minADE_")),
                                    key=lambda k: int(k.split("_")[1]), default=None)
        if metric is None:
            raise InputError(f"{args.baseline}: no minADE_<K> column")
        result = paired_strata(baseline, treatment, metric, args.resamples, args.seed,
                               (str(args.baseline), str(args.treatment)))
    except PnSError as exc:
        print(f"pns: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    result.update(baseline=str(args.baseline), treatment=str(args.treatment),
                  note="one checkpoint per arm (one seed): indicative; the CI covers the test targets only")
    print(format_paired_strata(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
