"""What a reader sees: the effects figure, the trivial-baseline rows of every results table, the README's first
screen and the docs pages its long sections moved to (issue 23, "What a reader sees"; issue 22 item 1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "reproductions" / "results"


def _effects() -> dict:
    return json.loads((RESULTS / "effects.json").read_text())


# ------------------------------------------------------------------------------------------------ the figure
def test_figure_command_draws_one_row_per_effect_of_effects_json(tmp_path):
    from pns_reproductions.figure import effect_groups, row_label, write_effects_figure
    from pns_reproductions.runner import main

    png = tmp_path / "effects.png"
    assert main(["figure", "--effects", str(RESULTS / "effects.json"), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = write_effects_figure(RESULTS / "effects.json", png)
    effects = _effects()["effects"]
    assert len(rows) == len(effects) == len(set(rows))  # every effect once, none twice
    expected = [f"{title} | {row_label(e)}" for title, group in effect_groups(_effects()) for e in group]
    assert rows == expected
    for e in effects:  # each effect's table, comparison, metric and form are readable in its row
        panel = "Demo" if e["table"] == "demo" else f"Table {e['table']} "
        hits = [r for r in rows if r.startswith(panel) and e["split"] in r and e["metric"].split(":")[-1] in r
                and (e["pns_form"] or "no PnS form") in r and e["comparison"].split(": ")[-1] in r]
        assert hits, e


def test_figure_is_deterministic_and_names_a_missing_file(tmp_path):
    from pns_reproductions.figure import write_effects_figure

    from pns_plugin.core.errors import InputError, PnSError

    effect = {"table": 1, "comparison": "A vs B", "split": "eth_ucy/hotel", "metric": "hotel:minADE_20",
              "pns_form": "paper", "relative_change_mean": -2.0, "ci95": [-4.0, 0.5], "paper_relative_change": 0.0,
              "verdict": "not competent", "ci_verdict": "inconclusive", "equivalence_margin": 3.0, "ci_seeds": 3,
              "seeds_needed": 7, "seeds": [0, 1, 2]}
    src = tmp_path / "effects.json"
    src.write_text(json.dumps({"commit": "a" * 40, "effects": [effect, {**effect, "metric": "hotel:minFDE_20",
                                                                        "verdict": "confirmed"}]}))
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert write_effects_figure(src, a) == write_effects_figure(src, b)
    assert a.read_bytes() == b.read_bytes()
    with pytest.raises(InputError, match="no such effects file") as err:
        write_effects_figure(tmp_path / "nope.json")
    assert isinstance(err.value, PnSError)
    src.write_text(json.dumps({"effects": [{"table": 1}]}))
    with pytest.raises(InputError, match="lacks"):
        write_effects_figure(src, a)
