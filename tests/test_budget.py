"""``pns reproduce budget``: the learning-curve projection (hand-worked), the plan (Table 1's own jobs, scaled
schedules) and the command end to end on the tiny world stand-ins."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pns_reproductions import tables

from pns_plugin.core.errors import ConfigError
from pns_plugin.experiments import budget
from pns_plugin.experiments.store import auto_workers

REPO = Path(__file__).resolve().parents[1]


def test_projection_hand_worked():
    """Ratios 1.2, 1.1, 1.0 at 100, 200, 400 steps fall 0.1 a doubling, so 0.9 is reached at 800 steps."""
    p = budget.projection([100, 200, 400], [1.2, 1.1, 1.0])
    assert p["slope_per_doubling"] == pytest.approx(-0.1)
    assert p["projected_steps"] == pytest.approx(800.0)
    assert p["r"] == pytest.approx(-1.0)


def test_projection_refuses_a_rising_or_short_curve():
    assert budget.projection([100, 200, 400], [1.0, 1.0, 1.1])["projected_steps"] is None
    assert "at least 3" in budget.projection([100, 200], [1.2, 1.1])["reason"]


def test_curve_gate_and_cpu_hours():
    """The first budget whose seed mean passes is named; the projection's CPU hours use seconds per step."""
    base = {"best": {"minADE_20": {"name": "cv", "value": 1.0}, "minFDE_20": {"name": "cv", "value": 2.0}}}

    def point(m, steps, ade, fde, seed=0):
        return {"multiplier": m, "steps": steps, "seed": seed, "wall_s": steps * 0.5,
                "val": {"minADE_20": ade, "minFDE_20": fde}, "test": {"minADE_20": ade, "minFDE_20": fde}}

    pts = [point(1, 100, 1.2, 2.4), point(2, 200, 1.1, 2.2), point(4, 400, 0.9, 2.0), point(4, 400, 0.8, 2.0, 1)]
    c = budget.curve(pts, base, recipe_steps=100)
    assert c["budgets"][2]["minADE_20"]["ratio"] == pytest.approx(0.85)
    assert c["gate"]["minADE_20"]["passed_at_steps"] == 400
    fde = c["gate"]["minFDE_20"]
    assert fde["passed_at_steps"] is None
    proj = fde["projection"]  # ratios 1.2, 1.1, 1.0: 800 steps = 8 recipes, 400 s at 0.5 s a step
    assert proj["projected_steps"] == pytest.approx(800.0)
    assert proj["multiplier"] == pytest.approx(8.0) and proj["cpu_hours_one_thread"] == pytest.approx(400 / 3600)


def test_plan_scales_the_schedule_and_reuses_table1_jobs():
    """Every budget is its own run (epochs = multiplier × 20, cosine over the run); the 1 × job is Table 1's
    --recipe --baseline-only job, so its committed record is reused."""
    items = budget.plan(["hotel"], [0.5, 1.0, 2.0], [0, 1], tables=tables)
    assert [(i["multiplier"], i["seed"], i["job"].cfg.epochs) for i in items] == \
        [(0.5, 0, 10), (0.5, 1, 10), (1.0, 0, 20), (1.0, 1, 20), (2.0, 0, 40), (2.0, 1, 40)]
    assert {(i["job"].cfg.max_steps_per_epoch, i["job"].cfg.val_every, i["job"].cfg.scheduler) for i in items} == \
        {(150, 1, "cosine")}
    assert {i["job"].data.val_fraction for i in items} == {0.1}
    from test_recipes import _reproduction_jobs

    table1 = _reproduction_jobs(1, ["--recipe", "--baseline-only", "--subsets", "hotel", "--seeds", "0"])
    assert table1 == [items[2]["job"]]
    with pytest.raises(ConfigError, match="multiple of 1/20"):
        budget.plan(["hotel"], [0.33], [0], tables=tables)


def test_auto_workers():
    """One one-thread process per core on a CPU; in this process with one core, for smoke runs and on a GPU."""
    assert auto_workers("cpu", cores=2) == 2 and auto_workers("cpu", cores=1) == 0
    assert auto_workers("cpu", smoke=True, cores=2) == 0 and auto_workers("cuda", cores=16) == 0


def test_budget_smoke_end_to_end(tmp_path, monkeypatch):
    """On the tiny world stand-ins: the results file, its Markdown and figure, every budget's point and ratio."""
    monkeypatch.chdir(tmp_path)
    assert budget.main(["--smoke", "--subsets", "hotel", "--multipliers", "1", "2", "3", "--out", "out",
                        "--work-dir", "runs"], tables) == 0
    payload = json.loads((tmp_path / "out" / "budget.json").read_text())
    c = payload["subsets"]["hotel"]
    assert [b["steps"] for b in c["budgets"]] == [2, 4, 6]
    for b in c["budgets"]:
        for metric in budget.METRICS:
            assert b[metric]["ratio"] == pytest.approx(b[metric]["val"] / c["baselines"][metric]["value"])
            assert math.isfinite(b[metric]["val"])
    assert payload["smoke"] is True and payload["missing_runs"] == []
    assert (tmp_path / "out" / "budget.png").stat().st_size > 0
    assert "## hotel" in (tmp_path / "out" / "budget.md").read_text()


def test_needed_reads_both_metrics_together():
    """A subset is competent at the budget where both metrics pass; else at the larger projection; a metric whose
    ratio stops falling leaves no projection."""
    base = {"best": {"minADE_20": {"name": "cv", "value": 1.0}, "minFDE_20": {"name": "cv", "value": 1.0}}}

    def point(m, steps, ade, fde):
        return {"multiplier": m, "steps": steps, "seed": 0, "wall_s": steps * 1.0,
                "val": {"minADE_20": ade, "minFDE_20": fde}, "test": {"minADE_20": ade, "minFDE_20": fde}}

    met = budget.curve([point(1, 100, 0.95, 1.0), point(2, 200, 0.85, 0.95), point(4, 400, 0.8, 0.88)], base, 100)
    assert budget.needed(met, 100) == {"status": "met", "steps": 400, "multiplier": 4.0}
    # minADE_20 passes at 2 x; minFDE_20 falls 0.05 a doubling from 1.0 at 400 steps: 0.9 at 1,600 steps
    proj = budget.curve([point(1, 100, 0.95, 1.1), point(2, 200, 0.85, 1.05), point(4, 400, 0.8, 1.0)], base, 100)
    n = budget.needed(proj, 100)
    assert n["status"] == "projected" and n["steps"] == pytest.approx(1600.0) and n["multiplier"] == pytest.approx(16)
    assert n["cpu_hours"] == pytest.approx(1600 / 3600)
    flat = budget.curve([point(1, 100, 0.95, 1.0), point(2, 200, 0.96, 1.0), point(4, 400, 0.97, 1.0)], base, 100)
    assert budget.needed(flat, 100)["status"] == "not projected"


def test_the_first_screen_quotes_budget_json():
    """The README's competence-budget bullet is exactly what :func:`budget.readme_line` makes of the committed
    ``budget.json`` (whitespace aside: the README wraps it)."""
    path = REPO / "reproductions" / "results" / "budget" / "budget.json"
    payload = json.loads(path.read_text())
    readme = " ".join((REPO / "README.md").read_text().split())
    assert " ".join(budget.readme_line(payload).split()) in readme
    assert payload["provenance"]["tree_clean"] and not payload["smoke"] and not payload["missing_runs"]


def _curves(gates: dict[str, tuple[float, float]]) -> dict:
    """A ``budget.json`` whose subsets have validation ratios ``(at 1 ×, at 2 ×)`` for both metrics (recipe 3,000
    steps); test ratios are the validation ones."""
    base = {"best": {m: {"name": "cv", "value": 1.0} for m in budget.METRICS}}
    subsets = {}
    for subset, (r1, r2) in gates.items():
        points = [{"multiplier": m, "steps": s, "seed": 0, "wall_s": 1.0, "val": {k: r for k in budget.METRICS},
                   "test": {k: r for k in budget.METRICS}} for m, s, r in ((0.5, 1500, r1 + 0.1), (1.0, 3000, r1),
                                                                           (2.0, 6000, r2))]
        subsets[subset] = budget.curve(points, base, 3000, base)
    return {"provenance": {"commit": "c" * 40}, "subsets": subsets}


def _effect(subset: str, form: str | None, seeds: int, epochs: int, metric: str = "minADE_20") -> tuple[dict, dict]:
    """A judged Table 1 effect of ``subset`` and its results file's data at ``epochs`` × 150 steps."""
    return ({"table": 1, "split": f"eth_ucy/{subset} (gatraj protocol)", "pns_form": form, "metric":
             f"{subset}:{metric}", "seeds": list(range(seeds)), "verdict": "inconclusive"},
            {"setup": {"budget_fields": {"epochs": epochs, "max_steps_per_epoch": 150, "batch_size": 16,
                                         "limit": None}}})


def test_coverage_says_which_subsets_table1_judged_at_their_competence_budget():
    """hotel passes the validation gate at 2 × (6,000 steps) and has both forms there at 5 seeds: judged; zara1 has
    the extended form at 3 of 5 seeds at 2 × and the paper form only at the recipe: partly judged; univ passes at
    1 × but only has effects at 2 × (and of another protocol at 1 ×): not run; eth's ratio never reaches 0.9: not
    reached, with the projection; zara2 has no curve and is read at the recipe."""
    curves = _curves({"hotel": (0.95, 0.85), "zara1": (0.95, 0.85), "univ": (0.88, 0.85), "eth": (1.2, 1.1)})
    pairs = [_effect("hotel", "paper", 5, 40), _effect("hotel", "extended", 5, 40),
             _effect("hotel", "extended", 5, 40, "minFDE_20"), _effect("zara1", "extended", 3, 40),
             _effect("zara1", "paper", 5, 20), _effect("univ", "paper", 3, 40), _effect("zara2", "paper", 5, 20),
             _effect("zara2", "extended", 2, 20), _effect("hotel", None, 5, 40),
             ({**_effect("univ", "paper", 5, 20)[0], "split": "eth_ucy/univ (sgan protocol)"},  # not the curves'
              _effect("univ", "paper", 5, 20)[1])]
    got = {e["subset"]: e for e in budget.coverage(curves, pairs)["entries"]}
    assert list(got) == ["hotel", "zara1", "univ", "eth", "zara2"]
    assert got["hotel"]["status"] == "judged" and got["hotel"]["budget_steps"] == 6000 and not got["hotel"]["missing"]
    assert got["hotel"]["forms"]["extended"]["verdicts"] == {"hotel:minADE_20": "inconclusive",
                                                             "hotel:minFDE_20": "inconclusive"}
    assert got["hotel"]["test_ratio_at_budget"] == {m: pytest.approx(0.85) for m in budget.METRICS}
    assert got["zara1"]["status"] == "partly judged"
    assert got["zara1"]["missing"] == ["paper: not run", "extended: 3 of 5 seeds"]
    assert got["univ"]["budget_steps"] == 3000 and got["univ"]["status"] == "not run"
    assert got["eth"]["status"] == "not reached" and got["eth"]["projection"]["steps"] > 6000
    assert got["eth"]["curve"]["minADE_20"][-1] == [6000, pytest.approx(1.1)]
    assert got["zara2"]["gate"] == "recipe" and got["zara2"]["missing"] == ["extended: 2 of 3 seeds"]
    line = budget.coverage_line(budget.coverage(curves, pairs))
    assert ("hotel (2 ×) judged (3 inconclusive); zara1 (2 ×) partly judged (1 inconclusive; paper: "
            "not run, extended: 3 of 5 seeds); univ (1 ×) not run; eth not reached (projected at 8.0 ×); zara2 (1 ×) "
            "partly judged (2 inconclusive; extended: 2 of 3 seeds).") in line


def _arm(subset: str, metric: str, ratio: float, seeds: int, epochs: int = 40) -> tuple[dict, dict]:
    """A Table 1 baseline arm (``report.baseline_arms``' shape) of ``subset`` and its file's data at ``epochs``."""
    return ({"split": f"eth_ucy/{subset} (gatraj protocol)", "metric": f"{subset}:{metric}", "row":
             f"GATraj [{subset}]", "seeds": seeds, "mean": ratio, "trivial": 1.0, "ratio": ratio},
            _effect(subset, None, seeds, epochs)[1])


def test_coverage_judges_competence_before_pns():
    """With no PnS form at the budget, a published GATraj above the gate on both metrics at the seeds needed reads
    'not competent' (its PnS rows are not needed); one metric at the gate, too few seeds, or an arm at another
    budget leaves it 'not run'; once a form has effects there the forms decide, whatever the arm says."""
    curves = _curves({s: (0.95, 0.85) for s in ("hotel", "zara1", "eth", "univ")})
    arms = [_arm("hotel", "minADE_20", 1.02, 5), _arm("hotel", "minFDE_20", 0.99, 5),  # fails both: not competent
            _arm("hotel", "minFDE_20", 0.80, 2),  # fewer seeds than the 5-seed arm: not the one read
            _arm("eth", "minADE_20", 1.08, 3), _arm("eth", "minFDE_20", 0.90, 3),  # 0.90 passes (<= gate)
            _arm("univ", "minADE_20", 1.2, 2), _arm("univ", "minFDE_20", 1.2, 2),  # 2 of 3 seeds
            _arm("zara1", "minADE_20", 1.2, 5, 20), _arm("zara1", "minFDE_20", 1.2, 5, 20)]  # at 1 x, not 2 x
    got = {e["subset"]: e for e in budget.coverage(curves, [], arms)["entries"]}
    assert got["hotel"]["status"] == "not competent"
    assert got["hotel"]["baseline_arm"] == {"minADE_20": {"ratio": 1.02, "seeds": 5, "row": "GATraj [hotel]"},
                                            "minFDE_20": {"ratio": 0.99, "seeds": 5, "row": "GATraj [hotel]"}}
    assert got["hotel"]["missing"] == ["paper: not run", "extended: not run"]
    assert got["eth"]["status"] == "not run" and got["univ"]["status"] == "not run"
    assert got["zara1"]["status"] == "not run" and "baseline_arm" not in got["zara1"]
    section = budget.coverage(curves, [_effect("hotel", "paper", 5, 40)], arms)
    assert section["entries"][0]["status"] == "partly judged"  # a form's effects there: their own gate decides
    line = budget.coverage_line(budget.coverage(curves, [], arms))
    assert ("hotel (2 ×) not competent (published GATraj 1.02 / 0.99 × the best trivial baseline on test, 5 seeds; "
            "PnS rows not run); zara1 (2 ×) not run;") in line
    assert "Competence is judged before PnS" in section["rule"]


def test_baseline_arms_agree_with_the_effects_competence_ratio():
    """``report.baseline_arms`` reads the baseline row of a results file and the trivial baseline of its targets
    by the runs' own ``pns train`` commands; on the committed 2 × univ file its ratio is the one ``effects.json``
    gates those effects on (found through ``baselines.json``'s effect items instead): two paths, one number."""
    from pns_plugin.experiments.report import baseline_arms

    results = REPO / "reproductions" / "results"
    data = json.loads((results / "table1_univ_2x.json").read_text())
    arms = {a["metric"]: a for a in baseline_arms(data, json.loads((results / "baselines.json").read_text()))}
    assert set(arms) == {"univ:minADE_20", "univ:minFDE_20"}  # the subsets not run have no arm
    effects = json.loads((results / "effects.json").read_text())["effects"]
    for metric, arm in arms.items():
        gated = [e["competence_ratio"] for e in effects
                 if e["split"] == "eth_ucy/univ (gatraj protocol)" and e["metric"] == metric
                 and e["comparison"].endswith("(40 epochs)")]
        assert gated == [pytest.approx(arm["ratio"], rel=1e-12)] * 2  # the paper and the extended form
        assert arm["seeds"] == 3 and arm["row"] == "GATraj [univ]"


def test_the_first_screen_quotes_where_table1_stands_at_the_competence_budget():
    """The README says of every subset what ``effects.json``'s ``competence_budget`` says, in
    :func:`budget.coverage_line`'s words (whitespace aside), and the section covers every curve of ``budget.json``."""
    results = REPO / "reproductions" / "results"
    section = json.loads((results / "effects.json").read_text())["competence_budget"]
    curves = json.loads((results / "budget" / "budget.json").read_text())
    assert [e["subset"] for e in section["entries"]][:len(curves["subsets"])] == list(curves["subsets"])
    readme = " ".join((REPO / "README.md").read_text().split())
    assert " ".join(budget.coverage_line(section).split()) in readme
