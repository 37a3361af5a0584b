"""How much of a PnS effect X^K carries: per-seed interventions against the baseline arm, with paired t CIs.

``python -m pns_plugin.apps.xk_share --baseline B0.json B1.json B2.json --interventions I0.json I1.json I2.json
[--metric minADE_10 minFDE_10] [--label TEXT] [--out FILE.json]``

pairs, seed by seed (by position), the baseline arm's test metrics (a run record, a ``pns eval`` file or any JSON
with the metrics under ``eval``, ``metrics`` or at the top) with the PnS arm's ``pns interventions`` file of the
same seed, whose ``as trained`` row is the PnS arm and whose ``X^K replaced by its batch mean`` row is the same
model with what reaches its decoder from the predecessors replaced by its mean. Per seed ``i`` and metric, with
``b`` the baseline, ``t`` the PnS arm as trained and ``m`` its mean row (all errors, lower is better):

    effect_i   = 100 · (t_i − b_i) / b_i      the PnS effect (negative: PnS lowers the error)
    x_i        = 100 · (m_i − t_i) / b_i      what replacing X^K by its mean costs, in % of the baseline
    residual_i = 100 · (m_i − b_i) / b_i      the effect left without X^K (effect_i + x_i)

each with a 95 % paired t interval over the seeds (:func:`pns_plugin.experiments.stats.paired_t_ci`, n ≥ 3), and

    share = −mean(x) / mean(effect)

the fraction of the effect that vanishes when X^K is replaced by its mean (1: all of it; 0: none; reported only
when the effect's CI excludes 0, else ``None`` with why). The shuffle row (X^K of another successor) is
reported the same way as ``x_shuffle``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import InputError
from pns_plugin.experiments.xk_effects import (
    MEAN,
    ROW_NAMES,
    SHUFFLE,
    TRAINED,
    error_value,
    load_object,
    read_interventions,
    share_metric,
)

__all__ = ["read_metrics", "read_interventions", "xk_share", "format_xk_share", "main"]



def read_metrics(path: str | Path) -> dict[str, float]:
    """The test metrics of a baseline arm's file: ``eval`` (a run record), ``metrics`` (``pns eval``) or the top."""
    data = load_object(path)
    metrics = data.get("eval", data.get("metrics", data))
    if not isinstance(metrics, dict):
        raise InputError(f"{path}: field 'eval' / 'metrics' must be an object of metrics")
    return metrics


def xk_share(baselines: list[str | Path], interventions: list[str | Path], metrics: list[str],
             label: str = "") -> dict[str, Any]:
    """The per-seed effects, X^K costs, residuals and shares (see the module docstring) for each metric.

    Args:
        baselines: ``[n]`` baseline-arm files, one per seed.
        interventions: ``[n]`` ``pns interventions`` files of the PnS arm, the same seeds in the same order.
        metrics: metric names present in both (``minADE_10``, ...).

    Raises:
        InputError: unequal counts, a missing row or metric, a non-positive or non-finite error.
        InsufficientSeeds: fewer than 3 seeds.
    """
    if len(baselines) != len(interventions):
        raise InputError(f"--baseline has {len(baselines)} files and --interventions {len(interventions)}: "
                         f"expected one of each per seed, in the same order")
    ivs = [read_interventions(p) for p in interventions]
    bases = [read_metrics(p) for p in baselines]
    out: dict[str, Any] = {"label": label, "seeds": len(baselines), "baselines": [str(p) for p in baselines],
                           "interventions": [str(p) for p in interventions], "metrics": {}}
    for metric in metrics:
        b = [error_value(base, metric, bp, "the baseline") for bp, base in zip(baselines, bases)]

        def rows(which, metric=metric):
            return [error_value(iv[which], metric, ip, ROW_NAMES[which]) for ip, iv in zip(interventions, ivs)]

        shuffle = rows(SHUFFLE) if all(SHUFFLE in iv for iv in ivs) else None
        out["metrics"][metric] = share_metric(b, rows(TRAINED), rows(MEAN), shuffle)
    return out


def _ci(d: dict[str, Any]) -> str:
    return f"{d['mean']:+.1f} % [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"


def format_xk_share(result: dict[str, Any]) -> str:
    """A Markdown table: one row per metric (effect, X^K mean cost, residual, share, shuffle cost)."""
    lines = [f"{result['label'] or 'PnS arm'} (n = {result['seeds']} seeds)", "",
             "| metric | PnS effect | X^K → mean costs | effect left without X^K | share carried by X^K | "
             "X^K shuffled costs |", "|---|---|---|---|---|---|"]
    for metric, e in result["metrics"].items():
        share = f"{e['share']:.2f}" if e["share"] is not None else "– (effect CI covers 0)"
        shuffle = _ci(e["x_shuffle"]) if "x_shuffle" in e else "–"
        lines.append(f"| {metric} | {_ci(e['effect'])} | {_ci(e['x'])} | {_ci(e['residual'])} | {share} | "
                     f"{shuffle} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pns_plugin.apps.xk_share", description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", nargs="+", required=True, help="the baseline arm's files, one per seed")
    parser.add_argument("--interventions", nargs="+", required=True,
                        help="the PnS arm's pns interventions files, the same seeds in the same order")
    parser.add_argument("--metric", nargs="+", default=["minADE_10", "minFDE_10"], help="metrics to report")
    parser.add_argument("--label", default="", help="what the arm is (printed above the table)")
    parser.add_argument("--out", help="write the result as JSON here")
    args = parser.parse_args(argv)
    try:
        result = xk_share(args.baseline, args.interventions, args.metric, args.label)
    except InputError as exc:
        print(f"xk_share: error: {exc}", file=sys.stderr)
        return 2
    print(format_xk_share(result))
    if args.out:
        from pns_plugin.utils.atomic import atomic_write_text

        atomic_write_text(Path(args.out), json.dumps(result, indent=2) + "\n")
        print(f"saved: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
