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
def test_figure_command_draws_the_current_or_the_stale_figure(tmp_path):
    """``pns reproduce figure`` draws the current effects; ``--stale`` the stale ones, to effects_stale.png."""
    from pns_reproductions.runner import main

    from pns_plugin.experiments.figure import STALE_PNG, write_effects_figure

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
    from pns_reproductions.runner import main

    from pns_plugin.core.errors import InputError, PnSError
    from pns_plugin.experiments.figure import write_effects_figure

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


# ------------------------------------------------------------------------------------- the README first screen
def test_the_readme_is_a_short_first_screen_with_the_figure_and_links_that_resolve():

    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 85, "the README's first screen fits in about 80 lines; long sections go to docs/"
    assert "make demo" in text and "make test" in text
    assert "](reproductions/results/effects.png)" in text and (RESULTS / "effects.png").is_file()
    links = re.findall(r"\]\(([^)#]+)\)", text)
    for page in ("docs/reproducing.md", "docs/adapters.md", "docs/data.md", "docs/performance.md",
                 "docs/architecture.md", "docs/distributed.md", "docs/demo.md", "docs/training.md",
                 "docs/experiments.md"):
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

    import pns_plugin

    text = (REPO / "README.md").read_text()
    block = re.search(r"## Quick start.*?```python\n(.*?)```", text, re.S).group(1)
    for name in re.findall(r"pns_plugin\.(\w+)", block):
        assert name in pns_plugin.__all__ and callable(getattr(pns_plugin, name)), name
    fields = {f.name for f in dataclasses.fields(pns_plugin.PnSConfig)}
    for call in re.findall(r"attach\(model, (.*?)\)", block):
        for key in re.findall(r"(\w+)=", call):
            assert key in fields, key
