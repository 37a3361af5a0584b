"""Paired-seed statistics, worked by hand: t quantiles (scipy.stats), the paired t interval, verdicts, the bootstrap,
seeds needed, the competence gate."""

from __future__ import annotations

import json
import math

import pytest

from pns_plugin.experiments.stats import (
    EFFECT_KEYS,
    EQUIVALENCE_MARGIN,
    InsufficientSeeds,
    competence,
    effect_entry,
    judge,
    paired_bootstrap_ci,
    paired_t_ci,
    relative_changes,
    rules,
    seeds_needed,
    t_quantile,
    verdict,
)

CHECK_ONLY = {"argoverse2:": "107 training windows from 20 tracks, and 87 of the 92 test windows from one scenario"}


# ------------------------------------------------------------------------------------------- t quantiles
@pytest.mark.parametrize("df, expected", [(1, 12.706204736), (2, 4.302652730), (4, 2.776445105), (9, 2.262157163),
                                          (30, 2.042272456), (1000, 1.962339081)])
def test_t_quantile_matches_the_tables(df, expected):
    assert t_quantile(0.975, df) == pytest.approx(expected, abs=1e-8)
    assert t_quantile(0.025, df) == pytest.approx(-expected, abs=1e-8)


def test_t_quantile_median_and_one_df_closed_form():
    assert t_quantile(0.5, 3) == pytest.approx(0.0, abs=1e-10)
    # df = 1 is the Cauchy distribution: F^-1(p) = tan(pi (p - 1/2))
    for p in (0.6, 0.9, 0.99):
        assert t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-8)
    with pytest.raises(ValueError):
        t_quantile(1.0, 3)


# ------------------------------------------------------------------------------------------- intervals
def test_relative_changes_per_seed():
    assert relative_changes([2.0, 4.0, 5.0], [1.5, 4.0, 6.0]) == pytest.approx([-25.0, 0.0, 20.0])
    with pytest.raises(ValueError):
        relative_changes([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        relative_changes([0.0, 1.0, 1.0], [1.0, 1.0, 1.0])


def test_paired_t_ci_by_hand():
    # mean -8, sd 2, se 2 / sqrt(3); half width t(0.975, 2) * se = 4.302653 * 1.154701 = 4.968275
    mean, lo, hi = paired_t_ci([-10.0, -8.0, -6.0])
    assert mean == pytest.approx(-8.0)
    assert (lo, hi) == (pytest.approx(-12.968275, abs=1e-5), pytest.approx(-3.031725, abs=1e-5))


def test_zero_variance_gives_a_point_interval():
    assert paired_t_ci([-5.0, -5.0, -5.0]) == (pytest.approx(-5.0), pytest.approx(-5.0), pytest.approx(-5.0))
    assert paired_t_ci([0.0, 0.0, 0.0, 0.0])[1:] == (0.0, 0.0)


def test_fewer_than_three_seeds_is_refused():
    with pytest.raises(InsufficientSeeds):
        paired_t_ci([-1.0, -2.0])
    with pytest.raises(InsufficientSeeds):
        effect_entry(2, "x", "s", "minADE_10", "paper", [0, 1], [1.0, 1.0], [0.9, 0.9], -5.0)
    with pytest.raises(ValueError):
        paired_t_ci([1.0, float("nan"), 2.0])


# ------------------------------------------------------------------------------------------- verdicts
@pytest.mark.parametrize("ci, paper, expected", [
    ((-12.97, -3.03), -5.0, "confirmed"),      # CI on the paper's side (a decrease)
    ((-12.97, -3.03), +5.0, "contradicted"),   # the paper saw an increase
    ((1.0, 4.0), +5.0, "confirmed"),
    ((-4.97, 4.97), -5.0, "inconclusive"),     # contains 0
    ((0.0, 3.0), -5.0, "inconclusive"),        # touching 0 counts as containing it
    ((-2.9, 2.5), 0.3, "confirmed"),           # the paper's "no change" (|change| < 0.5 %): CI within ±3 %
    ((-4.97, 4.97), 0.3, "inconclusive"),      # contains 0 but wider than the margin: absence of evidence
    ((0.5, 2.0), 0.0, "confirmed"),            # excludes 0 yet within the margin: equivalent
    ((-3.0, 3.0), 0.0, "confirmed"),           # touching the margin counts as within
    ((-3.5, 1.0), 0.0, "inconclusive"),        # straddles the margin
    ((-5.0, -5.0), 0.0, "contradicted"),       # zero variance away from 0
    ((0.0, 0.0), 0.0, "confirmed"),
    ((0.0, 0.0), -3.0, "inconclusive"),
])
def test_verdict_from_the_ci(ci, paper, expected):
    assert verdict(ci, paper) == expected


def test_verdict_without_a_paper_number_needs_a_hypothesis():
    assert verdict((-9.0, -2.0), None, "decrease") == "confirmed"
    assert verdict((2.0, 9.0), None, "decrease") == "contradicted"
    assert verdict((-9.0, 2.0), None, "decrease") == "inconclusive"
    with pytest.raises(ValueError):
        verdict((-1.0, 1.0), None)
    with pytest.raises(ValueError):
        verdict((1.0, -1.0), -3.0)


def test_effect_entry_has_exactly_the_schema():
    entry = effect_entry(2, "LAformer+PnS vs LAformer", "argoverse1/test", "minADE_10", "paper", [0, 1, 2],
                         [2.0, 2.0, 2.0], [1.8, 1.84, 1.76], -5.1)
    assert tuple(entry) == EFFECT_KEYS
    assert entry["relative_change_mean"] == pytest.approx(-10.0)
    lo, hi = entry["ci95"]
    assert lo < -10.0 < hi < 0 and entry["verdict"] == "confirmed"
    json.dumps(entry)  # JSON-ready


# ------------------------------------------------------------------------------------------- bootstrap
def test_paired_bootstrap_ci():
    base = [[1.0, 2.0, 3.0, 4.0]] * 3
    same = paired_bootstrap_ci(base, base, resamples=200)
    assert same == (0.0, 0.0, 0.0)  # identical errors: every resample has change 0
    lower = [[0.9 * v for v in row] for row in base]
    est, lo, hi = paired_bootstrap_ci(base, lower, resamples=200)
    assert est == pytest.approx(-10.0) and lo == pytest.approx(-10.0) and hi == pytest.approx(-10.0)
    noisy = [[1.0, 2.0, 3.0, 4.0], [1.2, 1.8, 3.3, 4.1], [0.8, 2.2, 2.9, 3.7]]
    treat = [[v * f for v in row] for row, f in zip(noisy, (0.8, 1.1, 0.95))]
    est, lo, hi = paired_bootstrap_ci(noisy, treat, resamples=500, seed=1)
    assert lo <= est <= hi and lo < 0 < hi
    assert paired_bootstrap_ci(noisy, treat, resamples=500, seed=1) == (est, lo, hi)  # seeded
    with pytest.raises(InsufficientSeeds):
        paired_bootstrap_ci(base[:2], base[:2])


# ------------------------------------------------------------------------------------------- verdicts v2
def test_no_change_rows_declare_their_margin_and_contradict_only_when_the_ci_excludes_zero():
    assert EQUIVALENCE_MARGIN == 3.0
    assert verdict((-9.0, -4.0), 0.0) == "contradicted" and verdict((4.0, 9.0), 0.2) == "contradicted"
    assert verdict((-4.0, 4.0), 0.0, margin=5.0) == "confirmed"  # a margin argued for one effect
    e = effect_entry(6, "k=1 vs k=2", "av1", "minADE_10", "paper", [0, 1, 2], [2.0, 2.0, 2.0],
                     [2.0, 2.02, 1.98], 0.0)
    assert e["equivalence_margin"] == 3.0 and e["ci_seeds"] == 3
    assert effect_entry(6, "x", "av1", "minADE_10", "paper", [0, 1, 2], [2.0, 2.0, 2.0], [1.8, 1.84, 1.76],
                        -5.0)["equivalence_margin"] is None  # not a no-change row


def test_the_competence_gate():
    assert competence(0.9, 1.0) and not competence(0.95, 1.0)
    e = effect_entry(2, "LAformer+PnS vs LAformer", "av1", "minADE_10", "paper", [0, 1, 2], [0.95, 0.95, 0.95],
                     [0.8, 0.82, 0.78], -5.0)
    assert e["verdict"] == "confirmed" and e["competent_baseline"] is None
    gated = judge(e, {"name": "multi-modal CV (fitted on train)", "value": 1.0})  # arm at 0.95 x trivial
    assert gated["verdict"] == "not competent" and gated["ci_verdict"] == "confirmed"
    assert gated["competence_ratio"] == pytest.approx(0.95)
    assert gated["competent_baseline"] == {"name": "multi-modal CV (fitted on train)", "value": 1.0}
    ok = judge(e, {"name": "constant velocity", "value": 1.2})  # 0.95 / 1.2 = 0.79 <= 0.9
    assert ok["verdict"] == "confirmed" and tuple(ok) == EFFECT_KEYS
    assert judge(e) == e  # no baselines: no gate, v2 entries are a fixed point


def test_a_dataset_too_small_to_train_on_is_a_check_only():
    e = effect_entry(2, "LAformer+HD vs LAformer", "argoverse2: Argoverse 2 motion-forecasting scenarios (targets=all)",
                     "minADE_10", None, [0, 1, 2], [0.5, 0.5, 0.5], [0.4, 0.41, 0.39], -5.0)
    out = judge(e, {"name": "constant velocity", "value": 1.0}, CHECK_ONLY)  # competent, and still only a check
    assert out["verdict"] == "check only" and out["ci_verdict"] == "confirmed" and "107 training windows" in \
        out["check_only"]
    assert "check only" in rules(CHECK_ONLY)["check_only"] and "check_only" not in rules()
    other = judge({**e, "split": "av2_sensor: Argoverse 2 sensor logs with HD maps"}, {"name": "cv", "value": 1.0},
                  CHECK_ONLY)
    assert other["verdict"] == "confirmed"


def test_judge_upgrades_a_v1_entry():
    v1 = {"table": 6, "comparison": "k=1 vs k=2", "split": "av1", "metric": "minFDE_10", "pns_form": "paper",
          "seeds": [0, 1, 2], "baseline": [2.0, 2.0, 2.0], "treatment": [1.6, 2.4, 2.0], "relative_change_mean": 0.0,
          "ci95": [-49.7, 49.7], "paper_relative_change": 0.0, "verdict": "confirmed"}
    v2 = judge(v1)
    assert v2["verdict"] == "inconclusive" and v2["equivalence_margin"] == 3.0 and tuple(v2) == EFFECT_KEYS


def _normal_quantile(p):
    lo, hi = -10.0, 10.0
    for _ in range(200):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def test_seeds_needed_against_brute_force_and_the_normal_formula():
    # brute force of the stated rule
    for sd, delta in ((10.0, 5.0), (3.0, 6.0), (20.0, 2.0)):
        n = seeds_needed(sd, delta)
        assert n >= 3
        assert n >= ((t_quantile(0.975, n - 1) + t_quantile(0.8, n - 1)) * sd / delta) ** 2
        if n > 3:
            m = n - 1
            assert m < ((t_quantile(0.975, m - 1) + t_quantile(0.8, m - 1)) * sd / delta) ** 2
        # the t iteration needs a little more than the normal approximation ((1.96 + 0.84) sd / delta)^2
        normal = ((_normal_quantile(0.975) + _normal_quantile(0.8)) * sd / delta) ** 2
        assert normal <= n <= 1.1 * normal + 4
    assert seeds_needed(10.0, 5.0) == 34  # (2.80 x 2)^2 = 31.4 by the normal formula; t: 34
    assert seeds_needed(0.0, 5.0) == 3 and seeds_needed(1.0, None) is None
    assert seeds_needed(10.0, -5.0) == seeds_needed(10.0, 5.0)  # the sign does not matter
    # a no-change row: the CI within ±3 % with 80 % power at a true change of 0
    n = seeds_needed(3.0, 0.0)
    assert n >= ((t_quantile(0.975, n - 1) + t_quantile(0.9, n - 1)) * 3.0 / 3.0) ** 2


def test_a_stated_no_change_hypothesis_declares_its_margin_and_its_power():
    """Without a paper number, ``expected="no change"`` (the road map + PnS rows) is a no-change row like the
    paper's: its verdict uses the margin, and the entry records that margin and the seeds the margin needs (the
    same numbers as a paper change of 0 gives); a stated direction stays without a margin."""
    base, treat = [2.0, 2.0, 2.0, 2.0], [2.0, 2.04, 1.98, 2.01]
    stated = effect_entry(2, "map+PnS vs map", "av1", "minADE_10", "paper", [0, 1, 2, 3], base, treat, None,
                          expected="no change")
    paper = effect_entry(2, "map+PnS vs map", "av1", "minADE_10", "paper", [0, 1, 2, 3], base, treat, 0.0)
    assert stated["equivalence_margin"] == paper["equivalence_margin"] == 3.0
    assert stated["seeds_needed"] == paper["seeds_needed"] is not None
    assert stated["verdict"] == paper["verdict"]
    direction = effect_entry(2, "map vs none", "av1", "minADE_10", None, [0, 1, 2, 3], base, treat, None,
                             expected="decrease")
    assert direction["equivalence_margin"] is None and direction["seeds_needed"] is None


def test_bad_input_errors_are_pns_errors_the_cli_prints_in_one_line(tmp_path):
    """The library's errors on bad input derive from PnSError (one ``pns: error:`` line from the CLI) and still from
    the built-in class callers catch (ValueError, KeyError)."""
    from pns_plugin.core.errors import PnSError
    from pns_plugin.experiments.curves import collect_curves
    from pns_plugin.experiments.runner import PaperTable

    for call in (lambda: relative_changes([1.0], [1.0, 2.0]), lambda: paired_t_ci([1.0, 2.0]),
                 lambda: verdict((1.0, 0.0), -5.0), lambda: t_quantile(0.0, 3)):
        with pytest.raises(PnSError) as info:
            call()
        assert isinstance(info.value, ValueError)
    paper = PaperTable(1, columns={"m": "M"}, rows={"GATraj": {"m": 0.1}})
    with pytest.raises(PnSError, match=r"Table 1 has rows \['GATraj'\], not 'LAformer'") as info:
        paper.cell("LAformer", "m")
    assert isinstance(info.value, KeyError) and not str(info.value).startswith("'")
    with pytest.raises(PnSError, match="not a readable results file"):
        collect_curves(tmp_path / "missing.json", tmp_path)
