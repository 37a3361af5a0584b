"""The one report writer: a results file's rows and cards, effects.json from a results folder (one commit, stale,
excluded, the competence gate), the README block, the trivial-baseline block, the effects figure and the curves."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from pns_plugin.experiments.report import (
    BASELINES_BEGIN,
    EffectsConfig,
    Report,
    baseline_block,
    canonical_data,
    collect_effects,
    evaluation_id,
    insert_baseline_block,
    lookup,
    readme_block,
    render_readme_snippet,
    render_results,
    update_readme,
)
from pns_plugin.experiments.runner import EffectValue, Measurement, PaperTable, Row, Status, improvement_row
from pns_plugin.experiments.stats import STALE_WHY, effect_entry, rules

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "reproductions" / "results"
PAPER5 = PaperTable(5, "Ablation study on PnS (PT = predecessor tracing).", "nuScenes", "p",
                    {"minADE_5": "mADE_5", "minFDE_5": "mFDE_5", "minADE_10": "mADE_10", "minFDE_10": "mFDE_10"},
                    {"PT on": {"minADE_5": 1.49, "minFDE_5": 3.10, "minADE_10": 1.19, "minFDE_10": 2.24},
                     "PT off": {"minADE_5": 1.57, "minFDE_5": 3.28, "minADE_10": 1.32, "minFDE_10": 2.63}})


def _effects() -> dict:
    return json.loads((RESULTS / "effects.json").read_text())


def _measurement(values, seeds=(0,)):
    per_seed = {k: list(v) for k, v in values.items()}
    mean = {k: sum(v) / len(v) for k, v in per_seed.items()}
    std = {k: (None if len(v) == 1 else 0.1) for k, v in per_seed.items()}
    card = {"dataset": "argoverse1", "split": "test", "num_samples": 3, "ks": [10, 5, 1]}
    return Measurement(mean, std, per_seed, list(seeds), [card] * len(seeds), 1.0, [False] * len(seeds), "argoverse1")


# ------------------------------------------------------------------------------------------- report format
def test_report_marks_not_run_and_differences(tmp_path):
    rows = [Row("PT on", PAPER5, "PT on", Status.MEASURED,
                _measurement({"minADE_5": [1.0, 1.2], "minFDE_5": [2.0, 2.0], "minADE_10": [1.1, 1.1],
                              "minFDE_10": [2.0, 2.2]}, seeds=(0, 1))),
            Row.not_run("PT off", PAPER5, "PT off", "not run: nuScenes not available under the data root")]
    report = Report(5, "test", ["minADE_5", "minFDE_5", "minADE_10", "minFDE_10"], rows,
                    {"card": {"git_commit": "abc", "seeds": [0, 1]}, "budget": "tiny"}, PAPER5,
                    effects=[EffectValue("PT off vs PT on", "minADE_5", "PT on", "PT off")])
    md, js = report.write(tmp_path)
    data = json.loads(js.read_text())
    on, off = data["rows"]
    cell = on["metrics"]["minADE_5"]
    assert cell["paper"] == 1.49 and cell["paper_source"] == "Table 5, row PT on, column mADE_5"
    assert cell["measured"] == pytest.approx(1.1) and cell["diff"] == pytest.approx(1.1 - 1.49)
    assert cell["per_seed"] == [1.0, 1.2]
    assert on["protocol_card"]["git_commit"] == "abc" and on["protocol_card"]["seeds"] == [0, 1]
    # a row that was not run never carries a measured value (in particular not the paper's)
    assert off["status"] == "not run: nuScenes not available under the data root"
    assert Status.parse(off["status"]) is Status.NOT_RUN and Status.parse(on["status"]) is Status.MEASURED
    assert all(c["measured"] is None and c["diff"] is None for c in off["metrics"].values())
    text = md.read_text()
    assert "1.100 ± 0.100 (n=2)" in text
    assert "not run: nuScenes not available under the data root" in text
    assert data["effects"][0]["ours_percent"] is None  # the other row was not run
    assert data["effects"][0]["verdict"] == "not run: needs both rows measured"


def test_improvement_rows_are_percentages_of_the_two_rows():
    base = Row("a", None, None, Status.MEASURED, _measurement({"m": [2.0]}))
    other = Row("b", None, None, Status.MEASURED, _measurement({"m": [1.5]}), pns_form="paper")
    row = improvement_row("Improvement", None, None, base, other, ["m"])
    assert row.measured and row.measurement.mean["m"] == pytest.approx(25.0) and row.pns_form == "paper"
    missing = improvement_row("Improvement", None, None, base, Row.not_run("b", None, None, "not run: x"), ["m"])
    assert missing.status is Status.NOT_RUN and missing.status_text == "not run: needs both rows"


def test_statuses_are_an_enum_read_back_from_their_text():
    assert [Status.parse(t) for t in ("measured", "quoted", "not run: no data", "params measured; time not run")] \
        == [Status.MEASURED, Status.QUOTED, Status.NOT_RUN, Status.PARTIAL]
    assert Row("x", None, None, Status.PARTIAL, reason="params measured; time not run: y").status_text == \
        "params measured; time not run: y"


def test_effects_pair_the_seeds_two_rows_share():
    def row(label, values, seeds):
        m = Measurement({"m": sum(values) / len(values)}, {"m": None}, {"m": list(values)}, list(seeds), [], 0.0,
                        [], "d")
        return Row(label, None, None, Status.MEASURED, m)

    rows = {"a": row("a", [2.0, 2.1, 1.9, 5.0, 6.0], (0, 1, 2, 3, 4)), "b": row("b", [1.8, 2.1, 1.8], (0, 1, 2))}
    e = EffectValue("b vs a", "m", "a", "b", expected="decrease").values(rows, 2)
    assert e["n"] == 3 and e["paired_on_seeds"] == [0, 1, 2] and e["entry"]["seeds"] == [0, 1, 2]
    assert e["per_seed_percent"] == pytest.approx([-10.0, 0.0, -100 * 0.1 / 1.9])
    rows["b"] = row("b", [1.8, 1.8, 2.1], (0, 2, 1))  # reordered: paired by seed, not position
    assert EffectValue("b vs a", "m", "a", "b", expected="decrease").values(rows, 2)["per_seed_percent"] == \
        pytest.approx([-10.0, 0.0, -100 * 0.1 / 1.9])
    rows["b"] = row("b", [1.8, 1.8, 2.1], (7, 8, 9))
    none = EffectValue("b vs a", "m", "a", "b").values(rows, 2)
    assert none["entry"] is None and none["verdict"].startswith("not comparable: the rows share no seed")
    two = {"a": row("a", [2.0, 2.1], (0, 1)), "b": row("b", [1.9, 2.0], (0, 1))}
    assert EffectValue("b vs a", "m", "a", "b", paper=-5.0).values(two, 2)["verdict"].startswith("no CI: n = 2")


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
    assert got.pop("rules") == rules()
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
    check = collect_effects(tmp_path, head="a" * 40, config=EffectsConfig(check_only={"av1": "tiny"}))
    assert {e["verdict"] for e in check["effects"]} == {"check only"} and "check_only" in check["rules"]


def test_collect_effects_reads_the_learning_curves_or_names_a_broken_file(tmp_path):
    """Beside ``budget/budget.json`` effects.json gains ``competence_budget`` (rendered in the effects block); a
    curves file that is not JSON is a one-line error naming the file and line, never silently left out."""
    from test_budget import _curves

    from pns_plugin.core.errors import ConfigError

    _results_file(tmp_path / "table5.json", "a" * 40, True, [])
    assert "competence_budget" not in collect_effects(tmp_path, head="a" * 40)
    (tmp_path / "budget").mkdir()
    (tmp_path / "budget" / "budget.json").write_text(json.dumps(_curves({"hotel": (0.95, 0.85)})))
    got = collect_effects(tmp_path, head="a" * 40)
    assert [(e["subset"], e["status"]) for e in got["competence_budget"]["entries"]] == [("hotel", "not run")]
    assert "| hotel | met | 6,000 | 0.85 / 0.85 | - | - | not run: paper: not run; extended: not run |" in \
        render_readme_snippet(got)
    (tmp_path / "budget" / "budget.json").write_text('{"subsets":\n  {')
    with pytest.raises(ConfigError, match=r"budget\.json: line 2: not JSON"):
        collect_effects(tmp_path, head="a" * 40)


def test_readme_snippet_round_trip(tmp_path):
    entry = effect_entry("demo", "GATraj+PnS vs GATraj", "world/test", "minFDE_20", "extended", [0, 1, 2],
                         [0.53, 0.55, 0.52], [0.34, 0.36, 0.33], None, expected="decrease")
    payload = {"commit": "c" * 40, "effects": [entry]}
    text = render_readme_snippet(payload, "x/effects.json")
    assert "1 confirmed, 0 contradicted, 0 inconclusive" in text and "| demo | GATraj+PnS vs GATraj |" in text
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- effects:begin (generated from x/effects.json; do not edit) -->\nold\n"
                      "<!-- effects:end -->\n\nrest\n")
    assert update_readme(readme, payload, "x/effects.json")
    assert readme_block(readme.read_text(), "x/effects.json") == text and readme.read_text().endswith("\n\nrest\n")
    assert "No effect has been measured" in render_readme_snippet({"commit": "d" * 40, "effects": []})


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



# -------------------------------------------------------------------------------- trivial baselines in tables
def test_report_writes_the_baseline_row_beside_its_rows(tmp_path):
    from pns_plugin.apps.train_flags import FLAGS

    command = "pns train --backbone gatraj --dataset eth_ucy --subset hotel --no-pns --epochs 1 --out runs/x"
    spec, _, _ = FLAGS.parse(shlex.split(command)[2:])
    key = evaluation_id(spec, "test", "per_agent")
    run = {"dataset": "eth_ucy", "split": "test", "ks": [20, 1], "pns_train_command": command,
           "best_of_k_rule": "per_agent"}
    m = Measurement({"hotel:minADE_20": 0.5}, {"hotel:minADE_20": None}, {"hotel:minADE_20": [0.5]}, [0], [run],
                    1.0, [False], "eth_ucy")
    paper = PaperTable(1, columns={"hotel:minADE_20": "Hotel mADE_20"}, rows={"GATraj": {"hotel:minADE_20": 0.1}})
    report = Report(1, "t", ["hotel:minADE_20"], [Row("GATraj [hotel]", paper, "GATraj", Status.MEASURED, m)],
                    {"card": {"git_commit": "abc", "seeds": [0]}}, paper)
    md, _ = report.write(tmp_path, EffectsConfig(store=str(tmp_path)))
    assert BASELINES_BEGIN in md.read_text() and "no `baselines.json` in this folder yet" in md.read_text()
    (tmp_path / "baselines.json").write_text(json.dumps({
        "provenance": {"commit": "b" * 40, "tree_clean": True},
        "evaluations": {key: {"best": {"minADE_20": {"name": "constant velocity", "value": 0.4321}},
                              "protocol_card": {"dataset": "eth_ucy", "split": "test", "num_agents": 7},
                              "data_spec": canonical_data(spec)}}}))
    columns = {1: paper.columns}
    assert render_results(tmp_path, columns.get) == [md]  # the render-from-json path, no training
    text = md.read_text()
    assert "| GATraj [hotel] | eth_ucy/hotel test (7 agents) | Hotel mADE_20 | constant velocity | 0.432 | 0.389 |" \
        in text
    assert text.index(BASELINES_BEGIN) < text.index("## Protocol cards") and text.count(BASELINES_BEGIN) == 1
    assert render_results(tmp_path, columns.get) == []  # idempotent


def test_committed_tables_show_the_best_trivial_baseline_from_baselines_json():
    """Each committed ``table*.md`` holds exactly the block its ``.json`` and ``baselines.json`` render to (no
    re-training: ``pns reproduce render``)."""
    from pns_reproductions.tables import paper

    baselines = json.loads((RESULTS / "baselines.json").read_text())
    for js in sorted(RESULTS.glob("table*.json")):
        if js.stem.endswith("_curves"):
            continue
        md = js.with_suffix(".md").read_text()
        assert BASELINES_BEGIN in md, js.name
        data = json.loads(js.read_text())
        block = baseline_block(data, baselines, paper(int(data["table"])).columns)
        assert insert_baseline_block(md, block) == md, f"{js.with_suffix('.md').name} is stale: pns reproduce render"


# ------------------------------------------------------------------------------------------------ the figure
def test_figure_command_draws_one_row_per_effect_of_effects_json(tmp_path):
    """``effects.png`` draws every current effect once; ``effects_stale.png`` every stale one once."""
    from pns_plugin.experiments.figure import effect_groups, row_label, split_groups, write_effects_figure

    payload = _effects()
    split = [f"{title} | {row_label(e)}" for title, group in split_groups(payload) for e in group]
    assert len(split) == 2 * len((payload.get("strata") or {}).get("entries", [])) + len(
        (payload.get("xk_share") or {}).get("entries", []))  # two strata a split effect, one row a share
    for stale, effects in ((False, payload["effects"]),
                           (True, [e for group in payload.get("stale", []) for e in group["effects"]])):
        png = tmp_path / f"effects_{stale}.png"
        rows = write_effects_figure(RESULTS / "effects.json", png, stale=stale)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        expected = [f"{title} | {row_label(e)}" for title, group in effect_groups(payload, stale=stale) for e in group]
        assert len(expected) == len(effects) == len(set(expected))  # every effect once, none twice
        assert rows == expected + ([] if stale else split)
        assert all(r.startswith("STALE (") for r in rows) == stale or not rows
        for e in effects:  # each effect's table, comparison, metric and form are readable in its row
            panel = "Demo" if e["table"] == "demo" else f"Table {e['table']} "
            hits = [r for r in rows if re.sub(r"^STALE \([^)]*\) · ", "", r).startswith(panel) and e["split"] in r
                    and e["metric"].split(":")[-1] in r
                    and (e["pns_form"] or "no PnS form") in r and e["comparison"].split(": ")[-1] in r]
            assert hits, e
    assert (RESULTS / "effects.png").is_file()
    assert (RESULTS / "effects_stale.png").is_file() or not payload.get("stale")


def test_figure_groups_stand_in_table_order_and_in_first_appearance_within_a_table():
    """A subset that comes from a later results file (zara1 in ``table1_extended.json``) stands with its table's
    other panels, not after every other table; within one table the first-appearance order is kept."""
    from pns_plugin.experiments.figure import effect_groups

    def effect(table, split):
        return {"table": table, "split": split, "comparison": "B vs A", "metric": "minADE", "pns_form": "paper"}

    payload = {"effects": [effect(1, "hotel"), effect(2, "focal"), effect(5, "t5"), effect(2, "moving"),
                           effect(1, "zara1"), effect("demo", "world"), effect(1, "hotel")]}
    groups = effect_groups(payload)
    assert [(g[0]["table"], g[0]["split"]) for _, g in groups] == [
        (1, "hotel"), (1, "zara1"), (2, "focal"), (2, "moving"), (5, "t5"), ("demo", "world")]
    assert len(groups[0][1]) == 2  # both hotel effects in one panel


# ------------------------------------------------------------------------------------------- training curves
def _fake_results(tmp_path, histories):
    """A ``table<N>.json`` with one measured row per key of ``histories`` and its runs' reproduction.json."""
    rows = []
    for r, (label, seeds) in enumerate(histories.items()):
        runs = []
        for seed, hist in seeds.items():
            run_id = f"run-{r}-{seed}"
            (tmp_path / "work" / "runs" / run_id).mkdir(parents=True)
            (tmp_path / "work" / "runs" / run_id / "reproduction.json").write_text(json.dumps({"history": hist}))
            runs.append({"run_id": run_id, "seed": seed})
        rows.append({"row": label, "status": "measured", "protocol_card": {"runs": runs}})
    rows.append({"row": "skipped", "status": "not run: no data"})
    rows.append({"row": "Improvement", "status": "measured", "protocol_card": None})  # derived from the others
    path = tmp_path / "table5.json"
    path.write_text(json.dumps({"rows": rows, "provenance": {"commit": "a" * 40}}))
    return path


def test_curves_plot_every_seed_of_every_measured_row(tmp_path):
    from pns_plugin.experiments.curves import collect_curves, write_curves

    hist = lambda *v: [{"epoch": i + 1, "loss": x, "reg": x / 2} for i, x in enumerate(v)]  # noqa: E731
    path = _fake_results(tmp_path, {"PT on": {0: hist(4, 3, 2, 2.0), 1: hist(5, 4, 3, 2.5)},
                                    "PT off": {0: hist(6, 5, 4, 4.0)}})
    data = collect_curves(path, tmp_path / "work")
    assert data["commit"] == "a" * 40 and set(data["rows"]) == {"PT on", "PT off"}
    assert data["rows"]["PT on"]["1"]["loss"] == [[1, 5.0], [2, 4.0], [3, 3.0], [4, 2.5]]
    # tail change: mean over seeds of (v[-1] - v[-4]) / |v[-4]|: (2-4)/4 = -0.5 and (2.5-5)/5 = -0.5
    assert data["tail_change"]["PT on"]["loss"] == -0.5 and data["tail_change"]["PT off"]["reg"] == round(-1 / 3, 4)
    write_curves(path, tmp_path / "work")
    assert (tmp_path / "table5_curves.png").stat().st_size > 1000
    assert json.loads((tmp_path / "table5_curves.json").read_text()) == data


def test_curves_show_the_validation_curve_beside_the_training_curve(tmp_path):
    from pns_plugin.experiments.curves import collect_curves, write_curves

    def hist(*vals):
        return [{"epoch": i + 1, "loss": 3.0 - i, "reg": 1.0, **({} if v is None else
                 {"val_minADE_10": v, "val_minADE_5": v + 1, "val_minADE_1": v + 2})} for i, v in enumerate(vals)]

    path = _fake_results(tmp_path, {"val": {0: hist(None, 2.0, None, 1.5)}, "no val": {0: hist(None, None)}})
    data = collect_curves(path, tmp_path / "work")
    assert data["val_keys"] == ["val_minADE_10"]
    assert data["rows"]["val"]["0"]["val_minADE_10"] == [[2, 2.0], [4, 1.5]]
    assert "val_minADE_10" not in data["rows"]["no val"]["0"]
    png, _ = write_curves(path, tmp_path / "work")
    assert png.stat().st_size > 1000


