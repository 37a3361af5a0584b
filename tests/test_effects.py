"""Effects statistics, worked by hand: t quantiles, the paired t interval, verdicts, the bootstrap, effects.json
and the README block generated from it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pns_reproductions.effects import (
    EFFECT_KEYS,
    README_BEGIN,
    README_END,
    RULES,
    STALE_WHY,
    Effect,
    InsufficientSeeds,
    collect_effects,
    effect_entry,
    lookup,
    paired_bootstrap_ci,
    paired_t_ci,
    readme_block,
    relative_changes,
    render_readme_snippet,
    t_quantile,
    update_readme,
    verdict,
)
from pns_reproductions.measurements import Measurement, Row

REPO = Path(__file__).resolve().parents[1]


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


# ------------------------------------------------------------------------------------------- table effects
def _row(label, values, seeds=(0, 1, 2), form=None):
    m = Measurement({"minADE_10": sum(values) / len(values)}, {"minADE_10": None}, {"minADE_10": list(values)},
                    list(seeds), [], 0.0, [], "argoverse1")
    return Row(label, 2, label.replace(" [extended]", ""), "measured", m, pns_form=form)


def test_table_effect_paired_by_seed():
    rows = {"LAformer": _row("LAformer", [2.0, 2.1, 1.9]),
            "LAformer+PnS": _row("LAformer+PnS", [1.9, 2.0, 1.8], form="paper")}
    e = Effect("LAformer+PnS vs LAformer", "minADE_10", "LAformer", "LAformer+PnS").values(rows, 2)
    assert e["n"] == 3 and e["pns_form"] == "paper" and e["entry"]["table"] == 2
    assert e["per_seed_percent"] == pytest.approx([-5.0, -100 * 0.1 / 2.1, -100 * 0.1 / 1.9])
    assert e["paper_percent"] is not None and e["verdict"] == e["entry"]["verdict"]
    two = {k: _row(k, v.measurement.per_seed["minADE_10"][:2], seeds=(0, 1), form=v.pns_form) for k, v in rows.items()}
    e2 = Effect("LAformer+PnS vs LAformer", "minADE_10", "LAformer", "LAformer+PnS").values(two, 2)
    assert e2["entry"] is None and e2["ci95"] is None and e2["verdict"].startswith("no CI: n = 2")


def test_table_effect_pairs_rows_of_different_seed_lists_on_their_shared_seeds():
    """Table 2's --map-seeds: a map row on seeds 0-2 against a map-free row on 0-4 pairs seed with seed over 0-2,
    and its relative change is the one of those seeds' means, not of the five-seed mean."""
    rows = {"LAformer": _row("LAformer", [2.0, 2.1, 1.9, 5.0, 6.0], seeds=(0, 1, 2, 3, 4)),
            "LAformer+map": _row("LAformer+map", [1.8, 2.1, 1.8], seeds=(0, 1, 2))}
    e = Effect("LAformer+map vs LAformer", "minADE_10", "LAformer", "LAformer+map", expected="decrease").values(rows, 2)
    assert e["n"] == 3 and e["paired_on_seeds"] == [0, 1, 2] and e["entry"]["seeds"] == [0, 1, 2]
    assert e["per_seed_percent"] == pytest.approx([-10.0, 0.0, -100 * 0.1 / 1.9])
    assert e["ours_percent"] == pytest.approx(100 * (5.7 / 3 - 6.0 / 3) / (6.0 / 3))
    # reordered seed lists pair by seed, not by position
    rows["LAformer+map"] = _row("LAformer+map", [1.8, 1.8, 2.1], seeds=(0, 2, 1))
    effect = Effect("LAformer+map vs LAformer", "minADE_10", "LAformer", "LAformer+map", expected="decrease")
    again = effect.values(rows)
    assert again["per_seed_percent"] == pytest.approx([-10.0, 0.0, -100 * 0.1 / 1.9])
    rows["LAformer+map"] = _row("LAformer+map", [1.8, 1.8, 2.1], seeds=(7, 8, 9))  # no shared seed
    none = Effect("LAformer+map vs LAformer", "minADE_10", "LAformer", "LAformer+map").values(rows)
    assert none["entry"] is None and none["verdict"].startswith("not comparable: the rows share no seed")


def test_measurement_on_seeds_keeps_the_runs_of_those_seeds():
    cards = [{"seed": s, "run_wall_s": 10.0 + s} for s in (0, 1, 2)]
    m = Measurement({"a": 2.0}, {"a": 1.0}, {"a": [1.0, 2.0, 3.0]}, [0, 1, 2], cards, 33.0, [True, False, True], "x")
    sub = m.on_seeds([2, 0])
    assert sub.seeds == [2, 0] and sub.per_seed["a"] == [3.0, 1.0] and sub.mean["a"] == pytest.approx(2.0)
    assert sub.std["a"] == pytest.approx(2 ** 0.5) and sub.reused == [True, True]
    assert [c["seed"] for c in sub.cards] == [0, 2] and sub.wall_s == pytest.approx(22.0)
    with pytest.raises(ValueError, match=r"seeds \[5\] are not among"):
        m.on_seeds([0, 5])


# ------------------------------------------------------------------------------------------- effects.json
def _results_file(path: Path, commit: str, clean: bool, entries: list[dict]) -> None:
    path.write_text(json.dumps({"provenance": {"commit": commit, "tree_clean": clean}, "effect_entries": entries}))


def test_collect_effects_takes_one_commit(tmp_path):
    entry = effect_entry(5, "PT off vs PT on", "av1", "minADE_5", "paper", [0, 1, 2], [1.0, 1.0, 1.0],
                         [1.1, 1.12, 1.08], 3.0)
    _results_file(tmp_path / "table5.json", "a" * 40, True, [entry])
    _results_file(tmp_path / "table6.json", "b" * 40, True, [entry])
    _results_file(tmp_path / "table7.json", "c" * 40, False, [entry])  # another commit and dirty: left out
    got = collect_effects(tmp_path, head="a" * 40)
    assert got.pop("rules") == RULES
    assert got == {"commit": "a" * 40, "effects": [entry],
                   "stale": [{"commit": "b" * 40, "files": ["table6.json"], "effects": [entry], "why": STALE_WHY}],
                   "excluded": [{"file": "table7.json", "commit": "c" * 40,
                                 "why": "another commit, written from a dirty tree"}]}
    assert "**Stale** (commit `bbbbbbbbbbbb`, 1 files: `table6.json`)" in render_readme_snippet(got)
    (tmp_path / "table7.json").unlink()
    _results_file(tmp_path / "table6.json", "a" * 40, False, [entry])
    (tmp_path / "table5_curves.json").write_text(json.dumps({"source": "table5.json", "rows": {}}))  # not results
    got = collect_effects(tmp_path, head="a" * 40)
    assert "excluded" not in got
    assert got["effects"] == [entry, entry] and got["allow_dirty"] == {"files_written_from_a_dirty_tree":
                                                                       ["table6.json"]}


def test_readme_snippet_round_trip(tmp_path):
    entry = effect_entry("demo", "GATraj+PnS vs GATraj", "world/test", "minFDE_20", "extended", [0, 1, 2],
                         [0.53, 0.55, 0.52], [0.34, 0.36, 0.33], None, expected="decrease")
    payload = {"commit": "c" * 40, "effects": [entry]}
    text = render_readme_snippet(payload)
    assert "1 confirmed, 0 contradicted, 0 inconclusive" in text and "| demo | GATraj+PnS vs GATraj |" in text
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{README_BEGIN}\nold\n{README_END}\n\nrest\n")
    assert update_readme(readme, payload)
    assert readme_block(readme.read_text()) == text and readme.read_text().endswith("\n\nrest\n")
    assert "No effect has been measured" in render_readme_snippet({"commit": "d" * 40, "effects": []})


def test_readme_block_equals_the_generated_text():
    """The effects block of ``docs/reproducing.md`` (linked from the README's first screen) is exactly what
    ``effects.json`` renders to (``pns reproduce effects --readme docs/reproducing.md``)."""
    from pns_reproductions.effects import EFFECTS_DOC

    block = readme_block((REPO / EFFECTS_DOC).read_text())
    assert block is not None, f"{EFFECTS_DOC} lacks the effects markers"
    effects = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    assert block == render_readme_snippet(effects), f"stale: run `pns reproduce effects --readme {EFFECTS_DOC}`"


def test_every_committed_results_file_is_in_effects_json():
    """Every committed results file is in ``effects.json``, of its commit (current) or of an earlier one (stale,
    listed with its commit); none is left out and none was written from a dirty tree."""
    effects = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    assert len(effects["commit"]) == 40
    assert "excluded" not in effects and "allow_dirty" not in effects, effects.get("excluded")
    for group in effects.get("stale", []):
        assert len(group["commit"]) == 40 and group["commit"] != effects["commit"] and group["files"]


def _quoted_effects(section: str) -> list[tuple[tuple[float, float, float], str]]:
    """Every ``x % [lo, hi]`` in ``section`` with the text that follows it on the same sentence."""
    import re

    num = r"([+\-−]?\d+\.\d)"
    text = re.sub(r"\s+", " ", section)
    return [(tuple(float(x.replace("−", "-")) for x in m.groups()), text[m.end():m.end() + 40])
            for m in re.finditer(num + r" % \[" + num + r", " + num + r"\]", text)]


def _known_effects(stale: bool = False) -> dict[tuple[float, float, float], list[dict]]:
    """effects.json's effects (with ``stale``: the stale ones too) by ``(mean, lo, hi)`` to one decimal, also read
    with the sign turned ("lowers by 18.2 % [13.0, 23.3]" is the effect −18.2 % [−23.3, −13.0])."""
    payload = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    effects = list(payload["effects"])
    if stale:
        effects += [e for group in payload.get("stale", []) for e in group["effects"]]
    known: dict[tuple[float, float, float], list[dict]] = {}
    for e in effects:
        m, (lo, hi) = e["relative_change_mean"], e["ci95"]
        known.setdefault((round(m, 1), round(lo, 1), round(hi, 1)), []).append(e)
        known.setdefault((round(-m, 1), round(-hi, 1), round(-lo, 1)), []).append(e)
    return known


def test_the_first_screen_quotes_only_effects_json():
    """Every ``x % [lo, hi]`` the README's first screen ("What the evidence says so far") quotes is an effect
    of ``effects.json`` (mean and 95 % CI to one decimal), and beside each one stand the seeds its CI rests on
    and its ``seeds_needed`` as ``(n = N, needs M)`` (``–`` where effects.json has none)."""
    import re

    text = (REPO / "README.md").read_text()
    section = text.split("## What the evidence says so far", 1)[1].split("\n## ", 1)[0]
    quoted = _quoted_effects(section)
    assert len(quoted) >= 5, quoted
    known = _known_effects()
    for value, after in quoted:
        assert value in known, f"README quotes {value}, which no effect in effects.json has"
        power = re.match(r"\s*\(n = (\d+), needs (\d+|–)\)", after)
        assert power, f"README quotes {value} without (n = seeds, needs seeds_needed): {after!r}"
        n, needed = int(power.group(1)), power.group(2)
        assert any(e.get("ci_seeds", len(e["seeds"])) == n and str(e.get("seeds_needed") or "–") == needed
                   for e in known[value]), f"README's power for {value} is not effects.json's"


def test_the_first_screen_counts_ratios_and_commit_are_effects_json_s():
    """The other numbers of the README's evidence section: the commit, the effect counts, the competence
    ratios (the competent range, the not-competent arms, hotel's ratio) and the hotel budget probe's ratio are
    those of ``effects.json`` and ``results/probes``, to the digits quoted."""
    import re

    text = (REPO / "README.md").read_text()
    section = " ".join(text.split("## What the evidence says so far", 1)[1].split("\n## ", 1)[0].split())
    payload = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    effects = payload["effects"]
    assert re.search(r"one clean commit `([0-9a-f]{7})`", section).group(1) == payload["commit"][:7]
    counts = re.search(r"Of (\d+) effects, (\d+) have a competent baseline arm \(([\d.]+)–([\d.]+) ×", section)
    competent = [e for e in effects if e["verdict"] != "not competent"]
    assert int(counts.group(1)) == len(effects) and int(counts.group(2)) == len(competent)
    ratios = [round(e["competence_ratio"], 2) for e in competent]
    assert (float(counts.group(3)), float(counts.group(4))) == (min(ratios), max(ratios))
    muted = [e for e in effects if e["verdict"] == "not competent"]
    assert int(re.search(r"(\d+) read \*not competent\*", section).group(1)) == len(muted)
    hotel = [e for e in muted if "[hotel]" in e["comparison"]]
    # Table 1's muted effects are counted together, with their GATraj arm's ratios per subset ("9 of Table 1
    # (GATraj at 1.14–1.15 × on hotel, ...)"); every other muted effect is a minFDE effect of Tables 5-8 and 10
    table1 = [e for e in muted if e["table"] == 1]
    others = [e for e in muted if e["table"] != 1]
    assert f"{len(table1)} of Table 1 (GATraj at " in section
    for subset in dict.fromkeys(e["metric"].split(":", 1)[0] for e in table1):
        ratios = [round(e["competence_ratio"], 2) for e in table1 if e["metric"].startswith(f"{subset}:")]
        lo, hi = min(ratios), max(ratios)
        span = f"{lo:.2f} ×" if lo == hi else f"{lo:.2f}–{hi:.2f} ×"
        assert f"{span} on {subset}" in section, (subset, span)
    assert all("minFDE" in e["metric"] for e in others)
    assert f"{len(others)} minFDE effects of Tables 5–8 and 10" in section
    lo, hi = re.search(r"LAformer\+PnS, is at ([\d.]+)–([\d.]+) ×", section).groups()
    assert (float(lo), float(hi)) == (min(round(e["competence_ratio"], 2) for e in others),
                                      max(round(e["competence_ratio"], 2) for e in others))
    quoted = re.search(r"\*not competent\* \(([\d.]+) / ([\d.]+) × the best trivial baseline; at 3 × the epochs, "
                       r"one seed, still ([\d.]+) / ([\d.]+)\)", section).groups()
    ratio = {m: {round(e["competence_ratio"], 2) for e in hotel if e["metric"] == f"hotel:{m}"}
             for m in ("minADE_20", "minFDE_20")}
    assert ratio == {"minADE_20": {float(quoted[0])}, "minFDE_20": {float(quoted[1])}}
    probe = json.loads((REPO / "reproductions" / "results" / "probes" / "hotel_gatraj_60epochs_seed0.json").read_text())
    assert probe["epochs"] == 60 and not probe["competent"]
    assert (round(probe["ratio"]["minADE_20"], 2), round(probe["ratio"]["minFDE_20"], 2)) == \
        (float(quoted[2]), float(quoted[3]))


def test_the_docs_quote_only_effects_json():
    """The older reading of the evidence kept in ``docs/reproducing.md`` quotes effects of effects.json too (current
    or stale)."""
    text = (REPO / "docs" / "reproducing.md").read_text()
    section = text.split("## The evidence as read before the competence gate", 1)[1]
    quoted = _quoted_effects(section)
    assert len(quoted) >= 10, quoted
    known = _known_effects(stale=True)
    for value, _ in quoted:
        assert value in known, f"docs/reproducing.md quotes {value}, which no effect in effects.json has"


# ------------------------------------------------------------------------------------------- verdicts v2
def test_no_change_rows_declare_their_margin_and_contradict_only_when_the_ci_excludes_zero():
    from pns_reproductions.effects import EQUIVALENCE_MARGIN

    assert EQUIVALENCE_MARGIN == 3.0
    assert verdict((-9.0, -4.0), 0.0) == "contradicted" and verdict((4.0, 9.0), 0.2) == "contradicted"
    assert verdict((-4.0, 4.0), 0.0, margin=5.0) == "confirmed"  # a margin argued for one effect
    e = effect_entry(6, "k=1 vs k=2", "av1", "minADE_10", "paper", [0, 1, 2], [2.0, 2.0, 2.0],
                     [2.0, 2.02, 1.98], 0.0)
    assert e["equivalence_margin"] == 3.0 and e["ci_seeds"] == 3
    assert effect_entry(6, "x", "av1", "minADE_10", "paper", [0, 1, 2], [2.0, 2.0, 2.0], [1.8, 1.84, 1.76],
                        -5.0)["equivalence_margin"] is None  # not a no-change row


def test_the_competence_gate():
    from pns_reproductions.effects import competence, judge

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
    from pns_reproductions.effects import RULES, judge

    e = effect_entry(2, "LAformer+HD vs LAformer", "argoverse2: Argoverse 2 motion-forecasting scenarios (targets=all)",
                     "minADE_10", None, [0, 1, 2], [0.5, 0.5, 0.5], [0.4, 0.41, 0.39], -5.0)
    out = judge(e, {"name": "constant velocity", "value": 1.0})  # competent, and still only a check
    assert out["verdict"] == "check only" and out["ci_verdict"] == "confirmed" and "107 training windows" in \
        out["check_only"]
    assert "check only" in RULES["check_only"]
    other = judge({**e, "split": "av2_sensor: Argoverse 2 sensor logs with HD maps"}, {"name": "cv", "value": 1.0})
    assert other["verdict"] == "confirmed"


def test_judge_upgrades_a_v1_entry():
    from pns_reproductions.effects import judge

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
    from pns_reproductions.effects import seeds_needed, t_quantile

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


def test_collect_effects_applies_the_gate_from_baselines_json(tmp_path):
    entry = effect_entry(5, "PT off vs PT on", "av1", "minADE_5", "paper", [0, 1, 2], [2.0, 2.0, 2.0],
                         [2.2, 2.24, 2.16], 3.0)
    _results_file(tmp_path / "table5.json", "a" * 40, True, [entry])
    baselines = {"provenance": {"commit": "c" * 40, "tree_clean": True},
                 "evaluations": {"av1:test:x": {"best": {"minADE_5": {"name": "multi-modal CV (fitted on train)",
                                                                      "value": 1.98}}}},
                 "effects": [{"file": "table5.json", "effect": [5, "PT off vs PT on", "av1", "minADE_5", "paper"],
                              "evaluations": ["av1:test:x"]}]}
    (tmp_path / "baselines.json").write_text(json.dumps(baselines))
    got = collect_effects(tmp_path, head="a" * 40)
    (e,) = got["effects"]
    assert e["verdict"] == "not competent" and e["ci_verdict"] == "confirmed"
    assert e["competent_baseline"] == {"name": "multi-modal CV (fitted on train)", "value": 1.98}
    assert got["baselines"] == {"file": "baselines.json", "commit": "c" * 40, "tree_clean": True}
    assert "not competent" in render_readme_snippet(got)


def test_collect_effects_reads_the_baseline_of_each_entrys_own_file(tmp_path):
    """Two files hold an effect of the same key on different data (a stale one on whole files, the current one
    on a carved train split): each entry is gated by its own file's trivial baseline, not the first match."""
    entry = effect_entry(1, "GATraj+PnS vs GATraj [zara2]", "zara2", "zara2:minADE_20", "extended", [0, 1, 2],
                         [0.14, 0.14, 0.14], [0.145, 0.144, 0.146], -8.3)
    _results_file(tmp_path / "table1_old.json", "b" * 40, True, [entry])
    _results_file(tmp_path / "table1_extended.json", "a" * 40, True, [entry])
    best = {"name": "multi-modal CV (fitted on train)"}
    key = [1, "GATraj+PnS vs GATraj [zara2]", "zara2", "zara2:minADE_20", "extended"]
    baselines = {"provenance": {"commit": "a" * 40, "tree_clean": True},
                 "evaluations": {"whole": {"best": {"minADE_20": {**best, "value": 0.169}}},
                                 "carved": {"best": {"minADE_20": {**best, "value": 0.166}}}},
                 "effects": [{"file": "table1_old.json", "effect": key, "evaluations": ["whole"]},
                             {"file": "table1_extended.json", "effect": key, "evaluations": ["carved"]}]}
    (tmp_path / "baselines.json").write_text(json.dumps(baselines))
    got = collect_effects(tmp_path, head="a" * 40)
    assert got["effects"][0]["competent_baseline"]["value"] == 0.166
    assert got["stale"][0]["effects"][0]["competent_baseline"]["value"] == 0.169
    # an entry whose file has no item still finds the key's item of another file
    assert lookup(baselines, entry, "table9.json") == [baselines["evaluations"]["whole"]]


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
