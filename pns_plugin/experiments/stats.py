"""Paired-seed statistics of an effect: relative changes, the t interval (scipy.stats), verdicts, power, competence.

An *effect* compares a treatment arm with its baseline arm (e.g. LAformer+PnS vs LAformer) on one metric, seed by
seed: the two runs of a seed share data order, initialisation seed and, on the generated world, the world itself,
so they are *paired*.

- per seed: the relative change ``100 · (treatment − baseline) / baseline`` (percent);
- **the 95 % CI of every verdict**: the paired Student-t interval of the per-seed changes,
  ``mean ± t_{0.975, n−1} · sd / √n`` (:func:`paired_t_ci`, quantiles from ``scipy.stats.t``); ``n ≥ 3`` seeds
  (fewer is :class:`InsufficientSeeds`: no CI, no verdict);
- :func:`paired_bootstrap_ci` (seeds and, within them, test samples resampled, both paired) for evaluations that
  export per-sample errors (``pns eval --per-target``); no effect in ``effects.json`` uses it yet.

Verdicts (:func:`verdict`, then :func:`judge`; the same text is the ``rules`` block of ``effects.json``,
:func:`rules`):

- a stated change (the paper's, or the expected direction): ``confirmed`` if the CI lies on its side of 0,
  ``contradicted`` if on the other side, ``inconclusive`` if it contains 0 (touching counts);
- no change (|change| < :data:`NO_CHANGE_PERCENT`, or ``expected = "no change"``): ``confirmed`` only if the whole
  CI lies within ± the equivalence margin ``m`` (:data:`EQUIVALENCE_MARGIN` unless declared), ``contradicted`` if
  the CI excludes 0, otherwise ``inconclusive`` (absence of evidence is not evidence);
- **competence gate**: an effect counts only if its baseline arm's mean is at most :data:`COMPETENCE_FACTOR` ×
  the best trivial baseline on the same targets at the same K; otherwise ``not competent`` (``ci_verdict`` keeps
  the CI's verdict); a split too small to train on reads ``check only``;
- ``seeds_needed`` (:func:`seeds_needed`): the paired seeds that detect the stated change at the measured spread
  with 80 % power (two-sided α = 0.05) by the t-based iteration; for a no-change row, the seeds for the CI to fall
  within ±m with that power at a true change of 0.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import Any

from pns_plugin.core.errors import InputError

__all__ = ["NO_CHANGE_PERCENT", "MIN_SEEDS", "EQUIVALENCE_MARGIN", "COMPETENCE_FACTOR", "POWER", "ALPHA",
           "EFFECT_KEYS", "STALE_WHY", "InsufficientSeeds", "t_quantile", "relative_change", "relative_changes",
           "paired_t_ci", "paired_bootstrap_ci", "verdict", "seeds_needed", "competence", "effect_entry", "judge",
           "rules"]

#: A change smaller than this (percent) is "no change".
NO_CHANGE_PERCENT = 0.5
MIN_SEEDS = 3
#: Percent: a "no change" row is confirmed only when the whole 95 % CI lies within ± this of 0.
EQUIVALENCE_MARGIN = 3.0
#: The baseline arm is competent when its mean is at most this × the best trivial baseline.
COMPETENCE_FACTOR = 0.9
POWER = 0.8
ALPHA = 0.05
#: The keys of an effect entry, in order.
EFFECT_KEYS = ("table", "comparison", "split", "metric", "pns_form", "seeds", "baseline", "treatment",
               "relative_change_mean", "ci95", "paper_relative_change", "verdict", "ci_verdict", "expected",
               "equivalence_margin", "ci_seeds", "seeds_needed", "baseline_mean", "competent_baseline",
               "competence_ratio")
#: Why a clean results file of another commit is ``stale``: kept, judged, and never read as evidence for this code.
STALE_WHY = ("made by the code of an earlier commit: its runs are not reused and no conclusion about the current "
             "code is drawn from them (issue 23 reruns them)")


class InsufficientSeeds(InputError):
    """Fewer than three paired seeds: no confidence interval is computed."""


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom (``scipy.stats.t.ppf``)."""
    from scipy.stats import t

    if not 0.0 < p < 1.0:
        raise InputError(f"p must be in (0, 1), got {p}")
    if df <= 0:
        raise InputError(f"degrees of freedom must be > 0, got {df}")
    return float(t.ppf(p, df))


def relative_change(base: float | None, other: float | None) -> float | None:
    """``100 · (other − base) / base`` (percent), ``None`` when undefined."""
    if base is None or other is None or base == 0:
        return None
    return 100.0 * (other - base) / base


def relative_changes(baseline: Sequence[float], treatment: Sequence[float]) -> list[float]:
    """Per-seed ``100 · (treatment − baseline) / baseline`` (paired by position)."""
    if len(baseline) != len(treatment):
        raise InputError(f"paired values need the same number of seeds, got {len(baseline)} and {len(treatment)}")
    out = []
    for b, t in zip(baseline, treatment):
        if b == 0:
            raise InputError("a baseline value of 0 has no relative change")
        out.append(100.0 * (t - b) / b)
    return out


def paired_t_ci(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the t interval of the mean of paired per-seed values (``n ≥ 3``; zero variance gives
    ``[mean, mean]``).

    Raises:
        InsufficientSeeds: fewer than 3 values.
        ValueError: a non-finite value.
    """
    n = len(values)
    if n < MIN_SEEDS:
        raise InsufficientSeeds(f"a confidence interval needs >= {MIN_SEEDS} paired seeds, got {n}")
    if any(not math.isfinite(v) for v in values):
        raise InputError(f"non-finite per-seed value in {list(values)}")
    mean = statistics.fmean(values)
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * statistics.stdev(values) / math.sqrt(n)
    return mean, mean - half, mean + half


def paired_bootstrap_ci(baseline: Sequence[Sequence[float]], treatment: Sequence[Sequence[float]],
                        confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(estimate, lo, hi)`` of the relative change of the mean error, by a paired two-level bootstrap.

    ``baseline[s][j]`` / ``treatment[s][j]``: the error of test sample ``j`` under seed ``s`` (the same samples in
    the same order for both). Each resample draws seeds with replacement and, within each drawn seed, test samples
    with replacement, the same indices for both arms; the statistic is ``100 · (mean treatment − mean baseline) /
    mean baseline`` and the interval its percentile interval.
    """
    import numpy as np

    base = [np.asarray(b, dtype=float) for b in baseline]
    treat = [np.asarray(t, dtype=float) for t in treatment]
    if len(base) != len(treat) or any(b.shape != t.shape for b, t in zip(base, treat)):
        raise InputError("baseline and treatment must hold the same seeds and test samples")
    if len(base) < MIN_SEEDS:
        raise InsufficientSeeds(f"a confidence interval needs >= {MIN_SEEDS} paired seeds, got {len(base)}")

    def stat(b_sum: float, t_sum: float) -> float:
        return 100.0 * (t_sum - b_sum) / b_sum

    estimate = stat(sum(float(b.sum()) for b in base), sum(float(t.sum()) for t in treat))
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    for r in range(resamples):
        b_sum = t_sum = 0.0
        for s in rng.integers(0, len(base), len(base)):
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
    raise InputError("a verdict needs the paper's change or an expected direction")


def verdict(ci: tuple[float, float], paper_change: float | None, expected: str | None = None,
            margin: float = EQUIVALENCE_MARGIN) -> str:
    """``confirmed`` / ``contradicted`` / ``inconclusive`` from a CI ``(lo, hi)`` of a relative change (percent),
    read against ``paper_change`` (percent) or, without one, the ``expected`` direction (``"decrease"``,
    ``"increase"``, ``"no change"``); ``margin``: the equivalence margin of a no-change row."""
    lo, hi = ci
    if lo > hi:
        raise InputError(f"a CI needs lo <= hi, got {ci}")
    direction = _direction(paper_change, expected)
    contains_zero = lo <= 0.0 <= hi
    if direction == "no change":
        if -margin <= lo and hi <= margin:
            return "confirmed"
        return "inconclusive" if contains_zero else "contradicted"
    if contains_zero:
        return "inconclusive"
    return "confirmed" if (hi < 0.0) == (direction == "decrease") else "contradicted"


def seeds_needed(sd: float, paper_change: float | None, margin: float = EQUIVALENCE_MARGIN,
                 power: float = POWER, alpha: float = ALPHA, cap: int = 100_000) -> int | None:
    """Paired seeds for the stated change at per-seed spread ``sd`` (percent), by the t-based iteration.

    A change ``δ`` (|δ| ≥ :data:`NO_CHANGE_PERCENT`): the smallest ``n ≥ 3`` with ``n ≥ ((t_{1−α/2, n−1} +
    t_{power, n−1}) · sd / |δ|)²``. A "no change" row: the smallest ``n ≥ 3`` with ``n ≥ ((t_{1−α/2, n−1} +
    t_{1−(1−power)/2, n−1}) · sd / margin)²``. ``None`` without a change; ``cap`` when even that many are not
    enough."""
    if paper_change is None:
        return None
    if sd < 0 or not math.isfinite(sd):
        raise InputError(f"sd must be finite and >= 0, got {sd}")
    import numpy as np
    from scipy.stats import t

    no_change = abs(paper_change) < NO_CHANGE_PERCENT
    target = margin if no_change else abs(paper_change)
    beta_q = 1.0 - (1.0 - power) / 2.0 if no_change else power
    start = MIN_SEEDS
    while start <= cap:
        n = np.arange(start, min(cap, start * 4) + 1)
        need = ((t.ppf(1.0 - alpha / 2.0, n - 1) + t.ppf(beta_q, n - 1)) * sd / target) ** 2
        enough = np.nonzero(n >= need)[0]
        if enough.size:
            return int(n[enough[0]])
        start = int(n[-1]) + 1
    return cap


def competence(baseline_mean: float, trivial_value: float, factor: float = COMPETENCE_FACTOR) -> bool:
    """Whether a baseline arm with mean error ``baseline_mean`` is competent against the best trivial baseline's
    ``trivial_value`` (same metric, K and targets): ``baseline_mean <= factor · trivial_value``."""
    return baseline_mean <= factor * trivial_value


def effect_entry(table: int | str, comparison: str, split: str, metric: str, pns_form: str | None,
                 seeds: Sequence[int], baseline: Sequence[float], treatment: Sequence[float],
                 paper_relative_change: float | None, expected: str | None = None,
                 margin: float = EQUIVALENCE_MARGIN) -> dict[str, Any]:
    """One ``effects.json`` entry (exactly :data:`EFFECT_KEYS`); :class:`InsufficientSeeds` below 3 seeds. The
    competence gate needs the trivial baselines: :func:`judge` applies it."""
    changes = relative_changes(baseline, treatment)
    mean, lo, hi = paired_t_ci(changes)
    ci_verdict = verdict((lo, hi), paper_relative_change, expected, margin)
    no_change = (abs(paper_relative_change) < NO_CHANGE_PERCENT if paper_relative_change is not None
                 else expected == "no change")
    delta = paper_relative_change if paper_relative_change is not None else (0.0 if no_change else None)
    values = [table, comparison, split, metric, pns_form, list(seeds), [float(b) for b in baseline],
              [float(t) for t in treatment], mean, [lo, hi], paper_relative_change, ci_verdict, ci_verdict,
              expected, margin if no_change else None, len(changes),
              seeds_needed(statistics.stdev(changes), delta, margin),
              statistics.fmean(float(b) for b in baseline), None, None]
    return dict(zip(EFFECT_KEYS, values))


def judge(entry: dict[str, Any], trivial: dict[str, Any] | None = None, check_only: dict[str, str] | None = None,
          expected: str | None = None) -> dict[str, Any]:
    """The entry recomputed from its per-seed numbers (older entries included), the competence gate applied when
    ``trivial`` (``{"name", "value"}``: the best trivial baseline) is given, and ``check only`` when its split
    starts with a key of ``check_only`` (split prefix -> why). ``expected``: the hypothesis of an entry written
    before entries stated it."""
    margin = entry.get("equivalence_margin") or EQUIVALENCE_MARGIN
    new = effect_entry(entry["table"], entry["comparison"], entry["split"], entry["metric"], entry["pns_form"],
                       entry["seeds"], entry["baseline"], entry["treatment"], entry["paper_relative_change"],
                       entry.get("expected") if entry.get("expected") is not None else expected, margin)
    if trivial is not None:
        new["competent_baseline"] = {"name": trivial["name"], "value": float(trivial["value"])}
        new["competence_ratio"] = new["baseline_mean"] / float(trivial["value"])
        if not competence(new["baseline_mean"], float(trivial["value"])):
            new["verdict"] = "not competent"
    for prefix, why in (check_only or {}).items():
        if str(new["split"]).startswith(prefix):
            new["verdict"], new["check_only"] = "check only", why
    return new


def rules(check_only: dict[str, str] | None = None) -> dict[str, str]:
    """The ``rules`` block of ``effects.json`` (the module docstring says the same)."""
    out = {
        "ci": "paired Student-t 95 % interval of the per-seed relative changes 100 (treatment - baseline) / baseline; "
              "n >= 3 seeds",
        "verdict_change": "the paper reports a change: confirmed if the CI lies on the paper's side of 0, "
                          "contradicted if on the other side, inconclusive if it contains 0",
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
    }
    if check_only:
        out["check_only"] = ("a dataset too small to train on (" + "; ".join(
            f"{k.rstrip(':')}: {v}" for k, v in check_only.items()) + ") gives loader and evaluation checks only: its "
            "effects read 'check only' and no conclusion is drawn from them")
    out["seeds_needed"] = (
        f"paired seeds to detect the paper's change delta at the measured per-seed sd with {POWER:.0%} power, "
        f"two-sided alpha = {ALPHA}: smallest n >= 3 with n >= ((t_(1-alpha/2, n-1) + t_(power, n-1)) sd / "
        "|delta|)^2 (t-based iteration); no-change rows: the CI within +-margin with that power at a true change of "
        "0, n >= ((t_(1-alpha/2, n-1) + t_(1-(1-power)/2, n-1)) sd / margin)^2, also for a stated no-change "
        "hypothesis without a paper number (the road map + PnS rows); null for any other row without a paper number")
    return out
