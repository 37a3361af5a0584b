"""effects.json's X^K share (issue 39 item 6): each PnS effect's mean-row cost and share, hand-worked from the
treatment runs' interventions files, found by run id; a file of another model is refused, a missing one counted."""

from __future__ import annotations

import json
import math

import pytest

from pns_plugin.core.errors import InputError
from pns_plugin.experiments.xk_effects import share_metric, xk_of, xk_section

SEEDS = [0, 1, 2]
BASE = [1.0, 1.0, 1.0]
TRAINED = [0.80, 0.90, 0.85]  # effects -20, -10, -15 %
MEAN_ROW = [0.90, 0.95, 0.95]  # X^K costs +10, +5, +10 % of the baseline


def _setup(tmp_path, metric="zara2:minFDE_20", trained=TRAINED, files=(0, 1, 2)):
    folder = tmp_path / "headline"
    folder.mkdir()
    bare = metric.rsplit(":", 1)[-1]
    rows = []
    for arm, vals in (("base", BASE), ("pns", list(trained))):
        runs = [{"run_id": f"{arm}-{s}", "seed": s} for s in SEEDS]
        rows.append({"row": arm, "metrics": {"zara2:minFDE_20": {"per_seed": vals}},
                     "protocol_card": {"seeds": SEEDS, "runs": runs}})
    for s in files:
        iv = [{"intervention": None, "metrics": {bare: TRAINED[s]}},
              {"intervention": "shuffle", "metrics": {bare: 1.0}},
              {"intervention": "mean", "metrics": {bare: MEAN_ROW[s]}}]
        (folder / f"pns-{s}.json").write_text(json.dumps({"rows": iv}))
    entry = {"table": 1, "comparison": "GATraj+PnS vs GATraj [zara2]", "split": "zara2", "metric": metric,
             "pns_form": "paper", "seeds": SEEDS, "baseline": BASE, "treatment": list(trained),
             "verdict": "confirmed"}
    return entry, {"rows": rows}, folder


def test_share_of_an_effect_hand_worked(tmp_path):
    # of the mean effect -15 %, replacing X^K by its mean gives back 25/3 %: a share of 5/9
    entry, results, folder = _setup(tmp_path)
    got = xk_of(entry, results, folder)
    assert got["runs"] == ["pns-0", "pns-1", "pns-2"]
    assert [round(s["effect"], 9) for s in got["per_seed"]] == [-20.0, -10.0, -15.0]
    assert [round(s["residual"], 9) for s in got["per_seed"]] == [-10.0, -5.0, -5.0]
    assert got["x"]["mean"] == pytest.approx(25.0 / 3.0)
    half = 4.302652729911275 * 5.0 / math.sqrt(3)  # t(0.975, 2) · sd(-20, -10, -15) / sqrt 3
    assert got["effect"]["ci95"] == pytest.approx([-15.0 - half, -15.0 + half])
    assert got["share"] == pytest.approx(5.0 / 9.0)
    assert [round(s["x_shuffle"], 9) for s in got["per_seed"]] == [20.0, 10.0, 15.0]


def test_bare_metric_entries_match_too(tmp_path):
    entry, results, folder = _setup(tmp_path, metric="minFDE_20")
    assert xk_of(entry, results, folder)["share"] == pytest.approx(5.0 / 9.0)


def test_a_file_of_another_model_is_refused(tmp_path):
    entry, results, folder = _setup(tmp_path, trained=[0.80, 0.90, 0.86])
    with pytest.raises(InputError, match=r"pns-2\.json: the 'as trained' row's minFDE_20 is 0\.85, but run pns-2"):
        xk_of(entry, results, folder)


def test_a_seed_without_a_file_is_counted_not_guessed(tmp_path):
    entry, results, folder = _setup(tmp_path, files=(0, 1))
    assert xk_of(entry, results, folder) is None
    section = xk_section([(entry, results), ({**entry, "pns_form": None}, results)], folder, "headline")
    assert section["entries"] == [] and section["without_interventions"] == 1 and section["folder"] == "headline"


def test_no_share_when_the_effect_covers_zero():
    got = share_metric([1.0] * 3, [0.9, 1.1, 1.0], [1.0] * 3)
    assert got["share"] is None and "covers 0" in got["share_why"] and "x_shuffle" not in got


def test_the_effects_block_shows_the_share(tmp_path):
    from pns_plugin.experiments.report import render_readme_snippet

    entry, results, folder = _setup(tmp_path)
    text = render_readme_snippet({"commit": "abc", "effects": [],
                                  "xk_share": xk_section([(entry, results)], folder, "headline")})
    assert "1 PnS effect(s); 0 without an interventions file for every seed" in text
    assert "| 1 | GATraj+PnS vs GATraj [zara2] | zara2:minFDE_20 | paper | 3 | -15.0 % [" in text
    assert "| +8.3 % [" in text and "| 0.56 |" in text


def test_the_figure_draws_the_strata_and_what_is_left_without_xk(tmp_path):
    from pns_plugin.experiments.figure import split_groups, write_effects_figure

    entry, results, folder = _setup(tmp_path)
    xk = xk_section([(entry, results)], folder, "headline")
    stratum = {**entry, "comparison": f"{entry['comparison']} [targets with a predecessor]",
               "relative_change_mean": -15.0, "ci95": [-30.0, 0.5], "verdict": "inconclusive", "ci_seeds": 3}
    strata = {"entries": [{**entry, "strata": {"with a predecessor": stratum, "without a predecessor": {
        **stratum, "comparison": f"{entry['comparison']} [targets without a predecessor]"}}}]}
    payload = {"commit": "a" * 40, "effects": [{**entry, "relative_change_mean": -15.0, "ci95": [-27.4, -2.6],
                                                "ci_seeds": 3}], "strata": strata, "xk_share": xk}
    src = tmp_path / "effects.json"
    src.write_text(json.dumps(payload))
    rows = write_effects_figure(src, tmp_path / "e.png")
    assert rows == [
        "Table 1 · zara2 | GATraj+PnS vs GATraj [zara2] · minFDE_20 · paper",
        "Where predecessors exist · Table 1 · zara2 | GATraj+PnS vs GATraj [zara2] [targets with a predecessor] · "
        "minFDE_20 · paper",
        "Where predecessors exist · Table 1 · zara2 | GATraj+PnS vs GATraj [zara2] [targets without a predecessor] · "
        "minFDE_20 · paper",
        "What X^K carries · Table 1 · zara2 | GATraj+PnS vs GATraj [zara2] [X^K replaced by its mean] · minFDE_20 · "
        "paper"]
    (_, [left]), = [g for g in split_groups(payload) if g[0].startswith("What")]
    assert left["relative_change_mean"] == pytest.approx(-20.0 / 3.0) and left["_share"] == pytest.approx(5 / 9)
    assert write_effects_figure(src, tmp_path / "s.png", stale=True) == []  # the stale figure has none
