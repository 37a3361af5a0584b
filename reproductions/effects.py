"""Effects with confidence intervals and verdicts, ``effects.json``, and the README snippet made from it.

An *effect* compares a treatment with its baseline (e.g. LAformer+PnS vs LAformer) on one metric,
seed by seed. The statistics, and where each is used:

- per configuration: mean ± sample standard deviation over the seeds;
- per seed: the relative change ``100 · (treatment − baseline) / baseline`` (percent; the two runs of a
  seed share data order, initialisation seed and, on the world, the world itself: they are *paired*);
- **the 95 % CI used for every verdict here**: a paired Student-t interval over the seeds,
  ``mean ± t_{0.975, n−1} · sd / √n`` of the per-seed relative changes (:func:`paired_t_ci`); it needs
  ``n ≥ 3`` seeds (fewer is refused: no CI, no verdict, the effect stays out of ``effects.json``);
- :func:`paired_bootstrap_ci` (resampling seeds and, within them, test samples, both paired) is
  implemented and tested for evaluations that export per-sample errors; ``pns eval`` reports only
  aggregates today, so no effect in ``effects.json`` uses it (each entry's CI is the t interval).

Verdicts v2 (:func:`verdict`, then :func:`judge`; the same text is the ``rules`` block of ``effects.json``,
:data:`RULES`):

- when the paper reports a change, ``confirmed`` if the CI lies on the paper's side of 0, ``contradicted``
  if it lies on the other side, ``inconclusive`` if it contains 0 (touching counts);
- when the paper reports no change (|paper change| < :data:`NO_CHANGE_PERCENT`): ``confirmed`` only if the
  whole CI lies within ``±m`` of 0, ``m`` the declared equivalence margin (:data:`EQUIVALENCE_MARGIN` = 3 %,
  stored per effect as ``equivalence_margin``); ``contradicted`` if the CI excludes 0; otherwise
  ``inconclusive`` (a CI containing 0 but wider than the margin is absence of evidence, not evidence);
- effects without a paper number (the demo, the road-map rows) state the expected direction (``expected``);
  a stated ``"no change"`` is judged, and its margin and ``seeds_needed`` recorded, as the paper's no-change rows;
- **competence gate**: an effect counts only if its baseline arm (the model without the change) is
  competent on the effect's metric: the mean of its per-seed values is at most :data:`COMPETENCE_FACTOR`
  (0.9) × the best trivial baseline (``pns reproduce baselines``: stationary, constant velocity,
  multi-modal CV fitted on train) at the same K on the same evaluated targets (the mean over the seeds'
  worlds for the generated world). Otherwise the verdict is ``not competent`` (the CI's own verdict stays
  in ``ci_verdict``). Each effect records ``competent_baseline`` ``{name, value}`` and ``competence_ratio``
  (baseline-arm mean / that value); without a baselines file the gate is not applied (``None``);
- ``seeds_needed`` (:func:`seeds_needed`): the paired seeds that detect the paper's change at the measured
  seed spread with 80 % power (two-sided α = 0.05), by the t-based iteration: the smallest ``n ≥ 3`` with
  ``n ≥ ((t_{1−α/2, n−1} + t_{power, n−1}) · sd / |δ|)²``, ``sd`` the sample standard deviation of the
  per-seed relative changes and ``δ`` the paper's change (percent). For the paper's "no change" rows, the
  seeds for the 95 % CI to fall within ``±m`` with 80 % power when the true change is 0 (two one-sided
  tests): ``n ≥ ((t_{1−α/2, n−1} + t_{1−(1−power)/2, n−1}) · sd / m)²``. ``None`` without a paper number;
  ``ci_seeds`` is the number of seeds the CI rests on.
"""

from __future__ import annotations

import json
import math
import re
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "NO_CHANGE_PERCENT", "InsufficientSeeds", "t_quantile", "relative_changes", "paired_t_ci", "paired_bootstrap_ci",
    "verdict", "effect_entry", "EQUIVALENCE_MARGIN", "COMPETENCE_FACTOR", "RULES", "seeds_needed", "competence",
    "judge", "Effect", "collect_effects", "write_effects", "render_readme_snippet",
    "README_BEGIN", "README_END", "EFFECTS_DOC", "readme_block", "update_readme", "EFFECT_KEYS",
]

#: A paper change smaller than this (percent) is the paper's "no change".
NO_CHANGE_PERCENT = 0.5
MIN_SEEDS = 3
#: Percent: a "no change" row is confirmed only when the whole 95 % CI lies within ± this of 0.
EQUIVALENCE_MARGIN = 3.0
#: The baseline arm is competent when its mean is at most this × the best trivial baseline.
COMPETENCE_FACTOR = 0.9
POWER = 0.8
ALPHA = 0.05
#: Datasets too small to train on: their rows are loader and evaluation checks, never results by themselves
#: (matched against the start of an effect's ``split``); verdict ``check only``.
TOO_SMALL_TO_TRAIN = {
    "argoverse2:": "107 training windows from 20 tracks, and 87 of the 92 test windows from one scenario",
}
EFFECT_KEYS = ("table", "comparison", "split", "metric", "pns_form", "seeds", "baseline", "treatment",
               "relative_change_mean", "ci95", "paper_relative_change", "verdict", "ci_verdict", "expected",
               "equivalence_margin", "ci_seeds", "seeds_needed", "baseline_mean", "competent_baseline",
               "competence_ratio")
#: Why a clean results file of another commit is ``stale``: kept, judged, and never read as evidence for this code.
STALE_WHY = ("made by the code of an earlier commit: its runs are not reused and no conclusion about the current "
             "code is drawn from them (issue 23 reruns them)")
#: The rules block of ``effects.json`` (the module docstring says the same).
RULES = {
    "ci": "paired Student-t 95 % interval of the per-seed relative changes 100 (treatment - baseline) / baseline; "
          "n >= 3 seeds",
    "verdict_change": "the paper reports a change: confirmed if the CI lies on the paper's side of 0, contradicted "
                      "if on the other side, inconclusive if it contains 0",
    "verdict_no_change": f"the paper reports no change (|change| < {NO_CHANGE_PERCENT} %): confirmed only if the "
                         "whole CI lies within +-equivalence_margin of 0 (declared per effect; "
                         f"{EQUIVALENCE_MARGIN:g} % unless argued), contradicted if the CI excludes 0, otherwise "
                         "inconclusive",
    "competence_gate": f"an effect counts only if its baseline arm's mean is <= {COMPETENCE_FACTOR} x the best "
                       "trivial baseline (stationary, constant velocity, multi-modal CV fitted on train; "
                       "baselines.json) at the same K on the same evaluated targets; otherwise the verdict is "
                       "'not competent' and ci_verdict keeps the CI's verdict",
    "stale": "results files written from a clean tree at another commit than 'commit' are listed under 'stale' "
             "with their commit, files and verdicts under these rules; " + STALE_WHY,
    "check_only": "a dataset too small to train on (" + "; ".join(f"{k.rstrip(':')}: {v}" for k, v in
                  TOO_SMALL_TO_TRAIN.items()) + ") gives loader and evaluation checks only: its effects read "
                  "'check only' and no conclusion is drawn from them",
    "seeds_needed": f"paired seeds to detect the paper's change delta at the measured per-seed sd with "
                    f"{POWER:.0%} power, two-sided alpha = {ALPHA}: smallest n >= 3 with n >= ((t_(1-alpha/2, n-1) "
                    "+ t_(power, n-1)) sd / |delta|)^2 (t-based iteration); no-change rows: the CI within "
                    "+-margin with that power at a true change of 0, n >= ((t_(1-alpha/2, n-1) + "
                    "t_(1-(1-power)/2, n-1)) sd / margin)^2, also for a stated no-change hypothesis without a paper "
                    "number (the road map + PnS rows); null for any other row without a paper number",
}
README_BEGIN = "<!-- effects:begin (generated from reproductions/results/effects.json; do not edit) -->"
README_END = "<!-- effects:end -->"
#: The Markdown page that holds the effects block (``pns reproduce effects --readme docs/reproducing.md``).
EFFECTS_DOC = "docs/reproducing.md"


class InsufficientSeeds(ValueError):
    """Fewer than three paired seeds: no confidence interval is computed."""


# --------------------------------------------------------------------------------------- Student t
def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def _t_cdf(t: float, df: float) -> float:
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom (bisection on the CDF, |error| < 1e-10)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while _t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------------------- intervals
def relative_changes(baseline: Sequence[float], treatment: Sequence[float]) -> list[float]:
    """Per-seed ``100 · (treatment − baseline) / baseline`` (paired by position)."""
    if len(baseline) != len(treatment):
        raise ValueError(f"paired values need the same number of seeds, got {len(baseline)} and {len(treatment)}")
    out = []
    for b, t in zip(baseline, treatment):
        if b == 0:
            raise ValueError("a baseline value of 0 has no relative change")
        out.append(100.0 * (t - b) / b)
    return out


def paired_t_ci(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the t interval of the mean of paired per-seed values (``n ≥ 3``).

    Zero variance gives the degenerate interval ``[mean, mean]``; fewer than 3 values raise
    :class:`InsufficientSeeds`."""
    n = len(values)
    if n < MIN_SEEDS:
        raise InsufficientSeeds(f"a confidence interval needs >= {MIN_SEEDS} paired seeds, got {n}")
    if any(not math.isfinite(v) for v in values):
        raise ValueError(f"non-finite per-seed value in {list(values)}")
    mean = statistics.fmean(values)
    sd = statistics.stdev(values)
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


def paired_bootstrap_ci(baseline: Sequence[Sequence[float]], treatment: Sequence[Sequence[float]],
                        confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(estimate, lo, hi)`` of the relative change of the mean error, by a paired two-level bootstrap.

    ``baseline[s][j]`` / ``treatment[s][j]``: the error of test sample ``j`` under seed ``s`` (the same
    samples in the same order for both). Each resample draws seeds with replacement and, within each drawn
    seed, test samples with replacement, the same indices for baseline and treatment; the statistic is
    ``100 · (mean treatment − mean baseline) / mean baseline``; the interval is its percentile interval.
    """
    import numpy as np

    base = [np.asarray(b, dtype=float) for b in baseline]
    treat = [np.asarray(t, dtype=float) for t in treatment]
    if len(base) != len(treat) or any(b.shape != t.shape for b, t in zip(base, treat)):
        raise ValueError("baseline and treatment must hold the same seeds and test samples")
    if len(base) < MIN_SEEDS:
        raise InsufficientSeeds(f"a confidence interval needs >= {MIN_SEEDS} paired seeds, got {len(base)}")

    def stat(b_sum: float, t_sum: float) -> float:
        return 100.0 * (t_sum - b_sum) / b_sum

    estimate = stat(sum(float(b.sum()) for b in base), sum(float(t.sum()) for t in treat))
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    n_seeds = len(base)
    for r in range(resamples):
        b_sum = t_sum = 0.0
        for s in rng.integers(0, n_seeds, n_seeds):
            idx = rng.integers(0, base[s].shape[0], base[s].shape[0])
            b_sum += float(base[s][idx].sum())
            t_sum += float(treat[s][idx].sum())
        stats[r] = stat(b_sum, t_sum)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return estimate, float(lo), float(hi)


def _direction(paper_change: float | None, expected: str | None) -> str:
    if paper_change is not None:
        return "no change" if abs(paper_change) < NO_CHANGE_PERCENT else (
            "decrease" if paper_change < 0 else "increase")
    if expected in ("decrease", "increase", "no change"):
        return expected
    raise ValueError("a verdict needs the paper's change or an expected direction")


def verdict(ci: tuple[float, float], paper_change: float | None, expected: str | None = None,
            margin: float = EQUIVALENCE_MARGIN) -> str:
    """``confirmed`` / ``contradicted`` / ``inconclusive`` from a CI of a relative change (see the module).

    Args:
        ci: ``(lo, hi)`` in percent.
        paper_change: the paper's relative change in percent (``None``: the paper has no such number).
        expected: without a paper number, the hypothesis: ``"decrease"`` or ``"increase"``
            (``"no change"`` for a null hypothesis).
        margin: the equivalence margin (percent) of a "no change" row.
    """
    lo, hi = ci
    if lo > hi:
        raise ValueError(f"a CI needs lo <= hi, got {ci}")
    direction = _direction(paper_change, expected)
    contains_zero = lo <= 0.0 <= hi
    if direction == "no change":
        if -margin <= lo and hi <= margin:
            return "confirmed"
        return "inconclusive" if contains_zero else "contradicted"
    if contains_zero:
        return "inconclusive"
    on_decrease_side = hi < 0.0
    return "confirmed" if on_decrease_side == (direction == "decrease") else "contradicted"


def seeds_needed(sd: float, paper_change: float | None, margin: float = EQUIVALENCE_MARGIN,
                 power: float = POWER, alpha: float = ALPHA, cap: int = 100_000) -> int | None:
    """Paired seeds for the paper's change at per-seed spread ``sd`` (percent), by the t-based iteration.

    A change ``δ`` (|δ| ≥ :data:`NO_CHANGE_PERCENT`): the smallest ``n ≥ 3`` with ``n ≥ ((t_{1−α/2, n−1} +
    t_{power, n−1}) · sd / |δ|)²``. A "no change" row: the smallest ``n ≥ 3`` with ``n ≥ ((t_{1−α/2, n−1} +
    t_{1−(1−power)/2, n−1}) · sd / margin)²`` (the 95 % CI within ``±margin`` with that power when the true
    change is 0). ``None`` without a paper number; ``cap`` when even that many are not enough."""
    if paper_change is None:
        return None
    if sd < 0 or not math.isfinite(sd):
        raise ValueError(f"sd must be finite and >= 0, got {sd}")
    no_change = abs(paper_change) < NO_CHANGE_PERCENT
    target = margin if no_change else abs(paper_change)
    beta_q = 1.0 - (1.0 - power) / 2.0 if no_change else power
    for n in range(MIN_SEEDS, cap + 1):
        need = ((t_quantile(1.0 - alpha / 2.0, n - 1) + t_quantile(beta_q, n - 1)) * sd / target) ** 2
        if n >= need:
            return n
    return cap


def competence(baseline_mean: float, trivial_value: float, factor: float = COMPETENCE_FACTOR) -> bool:
    """Whether a baseline arm with mean error ``baseline_mean`` is competent against the best trivial
    baseline's ``trivial_value`` (same metric, K and targets): ``baseline_mean <= factor · trivial_value``."""
    return baseline_mean <= factor * trivial_value


def effect_entry(table: int | str, comparison: str, split: str, metric: str, pns_form: str | None, seeds: Sequence[int],
                 baseline: Sequence[float], treatment: Sequence[float], paper_relative_change: float | None,
                 expected: str | None = None, margin: float = EQUIVALENCE_MARGIN) -> dict[str, Any]:
    """One ``effects.json`` entry (exactly :data:`EFFECT_KEYS`); :class:`InsufficientSeeds` below 3 seeds.

    The competence gate needs the trivial baselines: :func:`judge` applies it (``competent_baseline`` and
    ``competence_ratio`` are ``None`` here)."""
    changes = relative_changes(baseline, treatment)
    mean, lo, hi = paired_t_ci(changes)
    ci_verdict = verdict((lo, hi), paper_relative_change, expected, margin)
    # a "no change" row, the paper's or a stated hypothesis: its margin is declared and its power computed on it
    no_change = (abs(paper_relative_change) < NO_CHANGE_PERCENT if paper_relative_change is not None
                 else expected == "no change")
    delta = paper_relative_change if paper_relative_change is not None else (0.0 if no_change else None)
    values = [table, comparison, split, metric, pns_form, list(seeds), [float(b) for b in baseline],
              [float(t) for t in treatment], mean, [lo, hi], paper_relative_change, ci_verdict, ci_verdict,
              expected, margin if no_change else None, len(changes),
              seeds_needed(statistics.stdev(changes), delta, margin),
              statistics.fmean(float(b) for b in baseline), None, None]
    return dict(zip(EFFECT_KEYS, values))


def _expected_of(entry: dict[str, Any]) -> str | None:
    """The stated hypothesis of an entry without a paper number (entries written before v2 lack the key)."""
    if entry.get("expected") is not None or entry.get("paper_relative_change") is not None:
        return entry.get("expected")
    if entry.get("table") == "demo":  # demo_effects.COMPARISONS: λ = 0 should raise the error, every other row lower it
        return "increase" if "λ = 0" in entry["comparison"] else "decrease"
    return None


def judge(entry: dict[str, Any], trivial: dict[str, Any] | None = None) -> dict[str, Any]:
    """The v2 entry of any ``effects.json`` entry (v1 ones included), recomputed from its per-seed numbers, with
    the competence gate applied when ``trivial`` (``{"name", "value"}``: the best trivial baseline) is given."""
    margin = entry.get("equivalence_margin") or EQUIVALENCE_MARGIN
    new = effect_entry(entry["table"], entry["comparison"], entry["split"], entry["metric"], entry["pns_form"],
                       entry["seeds"], entry["baseline"], entry["treatment"], entry["paper_relative_change"],
                       _expected_of(entry), margin)
    if trivial is not None:
        new["competent_baseline"] = {"name": trivial["name"], "value": float(trivial["value"])}
        new["competence_ratio"] = new["baseline_mean"] / float(trivial["value"])
        if not competence(new["baseline_mean"], float(trivial["value"])):
            new["verdict"] = "not competent"
    for prefix, why in TOO_SMALL_TO_TRAIN.items():
        if str(new["split"]).startswith(prefix):
            new["verdict"], new["check_only"] = "check only", why
    return new


# --------------------------------------------------------------------------------------- table effects
def common_seeds(*measurements):
    """The measurements restricted to the seeds all of them have, in the first one's order (returned unchanged
    when their seed lists are equal): a paired comparison of rows run on different seed lists (Table 2's
    ``--map-seeds``) pairs seed with seed and never mixes a seed of one row with another of the other."""
    first = measurements[0]
    if all(m.seeds == first.seeds for m in measurements):
        return list(measurements)
    shared = [s for s in first.seeds if all(s in m.seeds for m in measurements)]
    return [m.on_seeds(shared) for m in measurements]


@dataclass
class Effect:
    """A comparison between two rows of a report (``other`` = treatment vs ``base``), paper vs ours.

    ``expected`` is the hypothesis where the paper has no number for this comparison
    (``"decrease"``: the treatment lowers the error)."""

    label: str
    metric: str
    base: str  # row label (Report rows) of the reference
    other: str
    split: str | None = None
    expected: str | None = None

    def values(self, rows: dict, table: int | str | None = None) -> dict[str, Any]:
        from pns_reproductions.measurements import relative_change

        b, o = rows[self.base], rows[self.other]
        pb, po = b.paper_cell(self.metric), o.paper_cell(self.metric)
        paper_rel = relative_change(pb.value if pb else None, po.value if po else None)
        mb = b.measurement.mean.get(self.metric) if b.measurement else None
        mo = o.measurement.mean.get(self.metric) if o.measurement else None
        form = o.pns_form or b.pns_form
        split = self.split or (o.measurement.dataset if o.measurement else None)
        out: dict[str, Any] = {"label": self.label, "metric": self.metric, "base": self.base, "other": self.other,
                               "pns_form": form, "split": split, "paper_percent": paper_rel,
                               "ours_percent": relative_change(mb, mo),
                               "ours_dataset": (o.measurement.dataset if o.measurement else None),
                               "n": 0, "per_seed_percent": None, "ci95": None, "verdict": None, "entry": None}
        if b.measurement is None or o.measurement is None or b.status != "measured" or o.status != "measured":
            out["verdict"] = "not run: needs both rows measured"
            return out
        paired_b, paired_o = common_seeds(b.measurement, o.measurement)
        base_vals, other_vals = paired_b.per_seed.get(self.metric), paired_o.per_seed.get(self.metric)
        if not base_vals or not other_vals:
            out["verdict"] = "not comparable: the rows share no seed or lack the metric"
            return out
        if paired_b is not b.measurement:  # the rows were run on different seed lists
            out["paired_on_seeds"] = list(paired_b.seeds)
            out["ours_percent"] = relative_change(paired_b.mean.get(self.metric), paired_o.mean.get(self.metric))
        out["n"] = len(base_vals)
        out["per_seed_percent"] = relative_changes(base_vals, other_vals)
        try:
            entry = effect_entry(table if table is not None else b.table, self.label, split or "", self.metric, form,
                                 paired_b.seeds, base_vals, other_vals, paper_rel, self.expected)
        except InsufficientSeeds:
            out["verdict"] = f"no CI: n = {len(base_vals)} < {MIN_SEEDS} seeds"
            return out
        except ValueError as exc:  # no paper number and no stated hypothesis
            out["verdict"] = f"no verdict: {exc}"
            return out
        out["ci95"], out["verdict"], out["entry"] = entry["ci95"], entry["verdict"], entry
        return out


# --------------------------------------------------------------------------------------- effects.json
def effect_key(entry: dict[str, Any]) -> list:
    """``[table, comparison, split, metric, pns_form]``: how ``baselines.json`` names an effect."""
    return [entry["table"], entry["comparison"], entry["split"], entry["metric"], entry.get("pns_form")]


def lookup(baselines: dict[str, Any], entry: dict[str, Any], file: str | None = None) -> list[dict[str, Any]]:
    """The evaluations (one per seed run, or one shared) of an effect entry in a ``baselines.json`` payload;
    ``[]`` when it has none. ``file``: the results file the entry comes from; two files can hold an effect of
    the same key on different data (a stale file trained on whole ETH/UCY files, the current one on a carved
    train split), so the item of that file is taken first and another file's only when that file has none."""
    key = effect_key(entry)
    items = [item for item in baselines.get("effects", []) if item["effect"] == key]
    if file is not None:
        items = [i for i in items if i.get("file") == file] or items
    for item in items[:1]:
        return [baselines["evaluations"][i] for i in item["evaluations"] if i in baselines["evaluations"]]
    return []


def _result_files(results: Path) -> list[Path]:
    files = sorted((p for p in results.glob("table*.json") if not p.name.endswith("_curves.json")),  # curves: data
                   key=lambda p: (len(p.name), p.name))
    demos = [p for p in (results / "demo.json",) if p.is_file()]
    # older demo results kept under their commit (demo_<commit>.json); demo_ablation.json is a raw run, not results
    demos += sorted(p for p in results.glob("demo_*.json") if re.fullmatch(r"demo_[0-9a-f]{7,40}\.json", p.name))
    return files + demos


def collect_effects(results: str | Path, head: str | None = None,
                    run_store: str | Path | None = None) -> dict[str, Any]:
    """``{"commit", "effects"}`` from the ``effect_entries`` of every results file in ``results``.

    Only files of one commit are its evidence: the files stamped with ``head`` (default: the current HEAD)
    when any are, else those of the newest commit the files name (the one every other is an ancestor of;
    the commit most files share when git cannot tell). Clean files of other commits go under ``"stale"``;
    files of other commits written from a dirty tree, or without a stamp, are listed under ``"excluded"``;
    when the chosen files were written from a dirty tree (with ``--allow-dirty`` or ``--smoke``) the file
    says so under ``"allow_dirty"``.

    Every run a clean evidence file cites (not a ``--smoke`` or ``--allow-dirty`` file: their runs are never
    stored) must have its sealed
    record in ``run_store`` (default ``<results>/runs``) holding the file's per-seed numbers
    (:func:`~pns_reproductions.records.check_cited_runs`): a tampered record raises
    :class:`~pns_reproductions.records.RecordError`.
    """
    from pns_reproductions.provenance import newest_commit, results_stamp, tree_state
    from pns_reproductions.records import STORE_DIR, check_cited_runs

    results = Path(results)
    found, data_of = [], {}
    for path in _result_files(results):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        data_of[path] = data
        stamp = results_stamp(data)
        found.append((path, stamp, data.get("effect_entries") or []))
    head = head or tree_state().commit
    commits = [s.get("commit") for _, s, _ in found if s.get("commit")]
    if head in commits:
        chosen = head
    elif commits:  # the newest commit the files name: results of older code become stale
        chosen = newest_commit(commits) or max(set(commits), key=commits.count)
    else:
        chosen = head
    effects, excluded, dirty = [], [], []
    stale: dict[str, dict[str, Any]] = {}
    for path, stamp, entries in found:
        if stamp.get("commit") != chosen:
            if stamp.get("commit") and stamp.get("tree_clean", False):  # clean, but made by earlier code
                group = stale.setdefault(stamp["commit"], {"commit": stamp["commit"], "files": [], "effects": []})
                group["files"].append(path.name)
                group["effects"] += [(e, path.name) for e in entries]
                continue
            why = ("another commit, written from a dirty tree" if stamp.get("commit") else
                   "no commit stamp (written before results files stated it)")
            excluded.append({"file": path.name, "commit": stamp.get("commit"), "why": why})
            continue
        if not stamp.get("tree_clean", False):
            dirty.append(path.name)
        if stamp.get("tree_clean") and not (data_of[path].get("setup") or {}).get("smoke"):
            missing = check_cited_runs(path, data_of[path], Path(run_store) if run_store else results / STORE_DIR)
            if missing:  # evidence that cannot be checked against its records is not evidence
                excluded.append({"file": path.name, "commit": stamp.get("commit"),
                                 "why": f"cites {len(missing)} run(s) with no record in the run store (first: "
                                        f"{missing[0]}): its numbers cannot be checked against their records"})
                continue
        effects += [(e, path.name) for e in entries]
    baselines = _load_baselines(results)
    judged = [judge(e, _best_trivial(baselines, e, file)) for e, file in effects]
    payload: dict[str, Any] = {"commit": chosen, "rules": RULES, "effects": judged}
    if stale:
        payload["stale"] = [{**group, "why": STALE_WHY, "effects": [judge(e, _best_trivial(baselines, e, file))
                                                                    for e, file in group["effects"]]}
                            for _, group in sorted(stale.items())]
    if baselines:
        payload["baselines"] = {"file": "baselines.json", "commit": results_stamp(baselines).get("commit"),
                                "tree_clean": results_stamp(baselines).get("tree_clean")}
    if dirty:
        payload["allow_dirty"] = {"files_written_from_a_dirty_tree": dirty}
    if excluded:
        payload["excluded"] = excluded
    return payload


def _load_baselines(results: Path) -> dict[str, Any]:
    path = Path(results) / "baselines.json"
    try:
        return json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        return {}


def _best_trivial(baselines: dict[str, Any], entry: dict[str, Any], file: str | None = None) -> dict[str, Any] | None:
    """``{"name", "value"}`` of the best trivial baseline of an entry's metric (mean over its seeds' evaluations
    where each seed has its own data, as the generated world), from the ``baselines.json`` item of ``file``
    (the entry's results file) first; ``None`` when ``baselines`` has none."""
    metric = entry["metric"].rsplit(":", 1)[-1]  # Table 1 names its metrics "hotel:minADE_20"
    found = [ev["best"][metric] for ev in lookup(baselines, entry, file) if metric in ev.get("best", {})]
    if not found:
        return None
    names = sorted({f["name"] for f in found})
    return {"name": " / ".join(names), "value": statistics.fmean(float(f["value"]) for f in found)}


def write_effects(results: str | Path, head: str | None = None, run_store: str | Path | None = None) -> Path:
    """Rebuild ``<results>/effects.json`` (see :func:`collect_effects`); returns its path."""
    from pns_plugin.utils.atomic import atomic_write_text

    path = Path(results) / "effects.json"
    atomic_write_text(path, json.dumps(collect_effects(results, head, run_store), indent=2) + "\n")
    return path


# --------------------------------------------------------------------------------------- README snippet
def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:+.1f} %"


def render_readme_snippet(effects: dict[str, Any]) -> str:
    """The README's effects block (Markdown), generated from an ``effects.json`` payload."""
    entries = effects.get("effects", [])
    counts = {v: sum(e["verdict"] == v for e in entries)
              for v in ("confirmed", "contradicted", "inconclusive", "not competent", "check only")}
    commit = str(effects.get("commit", "unknown"))
    lines = [f"Effects measured at commit `{commit[:12]}` (`reproductions/results/effects.json`): "
             f"**{counts['confirmed']} confirmed, {counts['contradicted']} contradicted, "
             f"{counts['inconclusive']} inconclusive, {counts['not competent']} not competent, "
             f"{counts['check only']} check only** of {len(entries)}."]
    if effects.get("allow_dirty"):
        lines.append("")
        lines.append("**Written from a dirty tree** (`--allow-dirty`): "
                     + ", ".join(effects["allow_dirty"].get("files_written_from_a_dirty_tree", [])) + ".")
    lines += ["", "Relative change = 100 · (treatment − baseline) / baseline per seed (negative = lower error); "
              "95 % CI = paired t interval over the seeds; verdict from the CI (the paper's \"no change\" rows are "
              f"confirmed only when the whole CI lies within ± the equivalence margin, {EQUIVALENCE_MARGIN:g} %). "
              f"**Competence gate**: an effect counts only when its baseline arm's mean is at most "
              f"{COMPETENCE_FACTOR} × the best trivial baseline (stationary, constant velocity, multi-modal CV fitted "
              "on train; `baselines.json`) at the same K on the same targets; otherwise it reads *not competent* "
              "and no conclusion is drawn from it (the CI's own verdict is kept as `ci_verdict`). \"arm / trivial\" "
              "is that ratio; \"seeds needed\": paired seeds to detect the paper's change at the measured spread "
              "(80 % power, two-sided α = 0.05, t-based).", ""]
    if not entries:
        lines.append("No effect has been measured with ≥ 3 seeds at this commit yet.")
    else:
        lines += _effects_table(entries)
    for group in effects.get("stale", []):
        stale = group["effects"]
        counts = {v: sum(e["verdict"] == v for e in stale)
                  for v in ("confirmed", "contradicted", "inconclusive", "not competent", "check only")}
        lines += ["", f"**Stale** (commit `{group['commit'][:12]}`, {len(group['files'])} files: "
                  + ", ".join(f"`{f}`" for f in group["files"]) + f"): {group['why']}. Under the same rules: "
                  + ", ".join(f"{n} {v}" for v, n in counts.items()) + f" of {len(stale)}.", ""]
        lines += _effects_table(stale)
    return "\n".join(lines) + "\n"


def _effects_table(entries: list[dict[str, Any]]) -> list[str]:
    lines = ["| table | comparison | split | metric | PnS form | seeds | ours (mean) | 95 % CI | paper | "
             "arm / trivial | seeds needed | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        lo, hi = e["ci95"]
        ratio = e.get("competence_ratio")
        needed = e.get("seeds_needed")
        verdict_text = e["verdict"] + (f" (CI: {e['ci_verdict']})" if e["verdict"] in ("not competent", "check only")
                                       else "")
        lines.append(f"| {e['table']} | {e['comparison']} | {e['split']} | {e['metric']} | {e['pns_form'] or '-'} | "
                     f"{len(e['seeds'])} | {_pct(e['relative_change_mean'])} | [{lo:+.1f}, {hi:+.1f}] % | "
                     f"{_pct(e['paper_relative_change'])} | {'-' if ratio is None else f'{ratio:.2f}'} | "
                     f"{'-' if needed is None else needed} | {verdict_text} |")
    return lines


def readme_block(text: str) -> str | None:
    """The text between the README's effects markers (``None`` when the markers are missing)."""
    if README_BEGIN not in text or README_END not in text:
        return None
    return text.split(README_BEGIN, 1)[1].split(README_END, 1)[0].strip("\n") + "\n"


def update_readme(readme: str | Path, effects: dict[str, Any]) -> bool:
    """Replace the README's effects block by :func:`render_readme_snippet`; ``False`` without markers."""
    path = Path(readme)
    text = path.read_text()
    if readme_block(text) is None:
        return False
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    path.write_text(head + README_BEGIN + "\n" + render_readme_snippet(effects) + README_END + tail)
    return True
