"""What a reader sees: the effects figure, the trivial-baseline rows of every results table, the README's first
screen and the docs pages its long sections moved to (issue 23, "What a reader sees"; issue 22 item 1)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "reproductions" / "results"


def _effects() -> dict:
    return json.loads((RESULTS / "effects.json").read_text())


# ------------------------------------------------------------------------------------------------ the figure
def test_figure_command_draws_one_row_per_effect_of_effects_json(tmp_path):
    """``effects.png`` draws every current effect once; ``effects_stale.png`` every stale one once."""
    from pns_reproductions.figure import effect_groups, row_label, write_effects_figure

    payload = _effects()
    for stale, effects in ((False, payload["effects"]),
                           (True, [e for group in payload.get("stale", []) for e in group["effects"]])):
        png = tmp_path / f"effects_{stale}.png"
        rows = write_effects_figure(RESULTS / "effects.json", png, stale=stale)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(rows) == len(effects) == len(set(rows))  # every effect once, none twice
        expected = [f"{title} | {row_label(e)}" for title, group in effect_groups(payload, stale=stale) for e in group]
        assert rows == expected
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
    from pns_reproductions.figure import effect_groups

    def effect(table, split):
        return {"table": table, "split": split, "comparison": "B vs A", "metric": "minADE", "pns_form": "paper"}

    payload = {"effects": [effect(1, "hotel"), effect(2, "focal"), effect(5, "t5"), effect(2, "moving"),
                           effect(1, "zara1"), effect("demo", "world"), effect(1, "hotel")]}
    groups = effect_groups(payload)
    assert [(g[0]["table"], g[0]["split"]) for _, g in groups] == [
        (1, "hotel"), (1, "zara1"), (2, "focal"), (2, "moving"), (5, "t5"), ("demo", "world")]
    assert len(groups[0][1]) == 2  # both hotel effects in one panel


def test_figure_command_draws_the_current_or_the_stale_figure(tmp_path):
    """``pns reproduce figure`` draws the current effects; ``--stale`` the stale ones, to effects_stale.png."""
    from pns_reproductions.figure import STALE_PNG, write_effects_figure
    from pns_reproductions.runner import main

    effect = {"table": 1, "comparison": "A vs B", "split": "eth_ucy/zara2", "metric": "zara2:minADE_20",
              "pns_form": "paper", "relative_change_mean": -2.0, "ci95": [-4.0, 0.5], "verdict": "inconclusive",
              "ci_seeds": 3, "seeds": [0, 1, 2]}
    old = {**effect, "metric": "zara2:minFDE_20", "verdict": "not competent"}
    src = tmp_path / "effects.json"
    src.write_text(json.dumps({"commit": "a" * 40, "effects": [effect],
                               "stale": [{"commit": "b" * 40, "effects": [old, {**old, "pns_form": "extended"}]}]}))
    assert main(["figure", "--effects", str(src)]) == 0
    assert main(["figure", "--effects", str(src), "--stale"]) == 0
    assert (tmp_path / "effects.png").is_file() and (tmp_path / STALE_PNG).is_file()
    assert write_effects_figure(src, tmp_path / "x.png") == ["Table 1 · eth_ucy/zara2 | A vs B · minADE_20 · paper"]
    assert write_effects_figure(src, tmp_path / "y.png", stale=True) == [
        "STALE (earlier code, bbbbbbb) · Table 1 · eth_ucy/zara2 | A vs B · minFDE_20 · paper",
        "STALE (earlier code, bbbbbbb) · Table 1 · eth_ucy/zara2 | A vs B · minFDE_20 · extended"]


def test_figure_is_deterministic_and_names_a_missing_file(tmp_path):
    from pns_reproductions.figure import write_effects_figure
    from pns_reproductions.runner import main

    from pns_plugin.core.errors import InputError, PnSError

    effect = {"table": 1, "comparison": "A vs B", "split": "eth_ucy/hotel", "metric": "hotel:minADE_20",
              "pns_form": "paper", "relative_change_mean": -2.0, "ci95": [-4.0, 0.5], "paper_relative_change": 0.0,
              "verdict": "not competent", "ci_verdict": "inconclusive", "equivalence_margin": 3.0, "ci_seeds": 3,
              "seeds_needed": 7, "seeds": [0, 1, 2]}
    src = tmp_path / "effects.json"
    src.write_text(json.dumps({"commit": "a" * 40, "effects": [effect, {**effect, "metric": "hotel:minFDE_20",
                                                                        "verdict": "confirmed"}]}))
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["figure", "--effects", str(src), "--png", str(a)]) == 0  # pns reproduce figure
    assert len(write_effects_figure(src, b)) == 2
    assert a.read_bytes() == b.read_bytes()
    with pytest.raises(InputError, match="no such effects file") as err:
        write_effects_figure(tmp_path / "nope.json")
    assert isinstance(err.value, PnSError)
    src.write_text(json.dumps({"effects": [{"table": 1}]}))
    with pytest.raises(InputError, match="lacks"):
        write_effects_figure(src, a)


# -------------------------------------------------------------------------------- trivial baselines in tables
def test_committed_tables_show_the_best_trivial_baseline_from_baselines_json():
    """Each committed ``table*.md`` holds exactly the block its ``.json`` and ``baselines.json`` render to (no
    re-training: ``pns reproduce render``), and Table 1's zara2 row carries baselines.json's value."""
    from pns_reproductions.rendering import BASELINES_BEGIN, baseline_block, baseline_rows, insert_baseline_block

    baselines = json.loads((RESULTS / "baselines.json").read_text())
    for js in sorted(RESULTS.glob("table*.json")):
        if js.stem.endswith("_curves"):
            continue
        md = js.with_suffix(".md").read_text()
        assert BASELINES_BEGIN in md, js.name
        block = baseline_block(json.loads(js.read_text()), baselines)
        assert insert_baseline_block(md, block) == md, f"{js.with_suffix('.md').name} is stale: pns reproduce render"
    table1 = json.loads((RESULTS / "table1.json").read_text())
    rows, missing = baseline_rows(table1, baselines)
    assert not missing
    zara2 = [r for r in rows if r["metric"] == "zara2:minADE_20"]
    assert len(zara2) == 1
    best = next(ev["best"]["minADE_20"] for k, ev in baselines["evaluations"].items()
                if k.startswith("eth_ucy/zara2:test:") and ev["best"]["minADE_20"]["value"] == zara2[0]["value"])
    assert zara2[0]["name"] == best["name"]
    line = next(line for line in (RESULTS / "table1.md").read_text().splitlines() if "| Zara2 mADE_20 |" in line
                and "trivial" not in line and best["name"] in line)
    assert f"| {best['value']:.3f} | {0.9 * best['value']:.3f} |" in line


def test_report_writes_the_baseline_row_beside_its_rows(tmp_path):
    import shlex

    from pns_reproductions.baselines import _canonical, evaluation_id
    from pns_reproductions.commands import specs_from_command
    from pns_reproductions.measurements import Measurement, Row
    from pns_reproductions.rendering import BASELINES_BEGIN, Report, render_results

    command = "pns train --backbone gatraj --dataset eth_ucy --subset hotel --no-pns --epochs 1 --out runs/x"
    spec, _, _ = specs_from_command(shlex.split(command)[2:])
    key = evaluation_id(spec, "test", "per_agent")
    run = {"dataset": "eth_ucy", "split": "test", "ks": [20, 1], "pns_train_command": command,
           "best_of_k_rule": "per_agent"}
    m = Measurement({"hotel:minADE_20": 0.5}, {"hotel:minADE_20": None}, {"hotel:minADE_20": [0.5]}, [0], [run],
                    1.0, [False], "eth_ucy")
    report = Report(1, "t", ["hotel:minADE_20"], [Row("GATraj [hotel]", 1, "GATraj", "measured", m)],
                    {"card": {"git_commit": "abc", "seeds": [0]}})
    md, _ = report.write(tmp_path)
    assert BASELINES_BEGIN in md.read_text() and "no `baselines.json` in this folder yet" in md.read_text()
    (tmp_path / "baselines.json").write_text(json.dumps({
        "provenance": {"commit": "b" * 40, "tree_clean": True},
        "evaluations": {key: {"best": {"minADE_20": {"name": "constant velocity", "value": 0.4321}},
                              "protocol_card": {"dataset": "eth_ucy", "split": "test", "num_agents": 7},
                              "data_spec": _canonical(spec)}}}))
    assert render_results(tmp_path) == [md]  # the render-from-json path, no training
    text = md.read_text()
    assert "| GATraj [hotel] | eth_ucy/hotel test (7 agents) | Hotel mADE_20 | constant velocity | 0.432 | 0.389 |" \
        in text
    assert text.index(BASELINES_BEGIN) < text.index("## Protocol cards") and text.count(BASELINES_BEGIN) == 1
    assert render_results(tmp_path) == []  # idempotent
    report.write(tmp_path)  # a fresh report finds baselines.json itself
    assert md.read_text() == text


# ------------------------------------------------------------------------------------- the README first screen
def test_the_readme_is_a_short_first_screen_with_the_figure_and_links_that_resolve():
    import re

    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 85, "the README's first screen fits in about 80 lines; long sections go to docs/"
    assert "make demo" in text and "make test" in text
    assert "](reproductions/results/effects.png)" in text and (RESULTS / "effects.png").is_file()
    links = re.findall(r"\]\(([^)#]+)\)", text)
    for page in ("docs/reproducing.md", "docs/adapters.md", "docs/data.md", "docs/performance.md",
                 "docs/architecture.md", "docs/distributed.md", "docs/demo.md", "docs/training.md"):
        assert page in links, f"the first screen does not link {page}"
    for link in links:
        assert (REPO / link).exists(), f"README links {link}, which does not exist"
    for page in (REPO / "docs").glob("*.md"):
        for link in re.findall(r"\]\(([^)#:]+)\)", page.read_text()):
            assert (page.parent / link).exists(), f"{page.name} links {link}, which does not exist"


def test_the_quick_start_calls_what_the_package_has():
    """The first screen's attach example (not runnable: ``MyPredictor`` is the reader's) names only public
    functions of ``pns_plugin`` and ``PnSConfig`` fields."""
    import dataclasses
    import re

    import pns_plugin

    text = (REPO / "README.md").read_text()
    block = re.search(r"## Quick start.*?```python\n(.*?)```", text, re.S).group(1)
    for name in re.findall(r"pns_plugin\.(\w+)", block):
        assert name in pns_plugin.__all__ and callable(getattr(pns_plugin, name)), name
    fields = {f.name for f in dataclasses.fields(pns_plugin.PnSConfig)}
    for call in re.findall(r"attach\(model, (.*?)\)", block):
        for key in re.findall(r"(\w+)=", call):
            assert key in fields, key
