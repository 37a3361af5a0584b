"""The committed evidence reads as effects.json says: the effects block of the docs, every results file in
effects.json, and every effect the README's first screen and the docs quote (the statistics themselves:
tests/test_experiment_stats.py)."""

from __future__ import annotations

import json
from pathlib import Path

from pns_plugin.experiments.report import readme_block, render_readme_snippet

REPO = Path(__file__).resolve().parents[1]


def test_readme_block_equals_the_generated_text():
    """The effects block of ``docs/reproducing.md`` (linked from the README's first screen) is exactly what
    ``effects.json`` renders to (``pns reproduce effects --readme docs/reproducing.md``)."""
    from pns_reproductions.runner import EFFECTS_DOC, EFFECTS_SOURCE

    block = readme_block((REPO / EFFECTS_DOC).read_text(), EFFECTS_SOURCE)
    assert block is not None, f"{EFFECTS_DOC} lacks the effects markers"
    effects = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    assert block == render_readme_snippet(effects, EFFECTS_SOURCE), \
        f"stale: run `pns reproduce effects --readme {EFFECTS_DOC}`"


def test_effects_check_passes_on_the_committed_evidence_and_fails_on_an_edited_block(tmp_path, capsys):
    """``pns reproduce effects --check`` recomputes effects.json from the results files: on the committed evidence it
    says "up to date" although the strata / X^K sections it rebuilds stamp this tree (a later commit than the one
    that built them), and an edited effect row reads STALE."""
    from pns_reproductions.runner import EFFECTS_DOC, effects_command

    doc = tmp_path / "reproducing.md"
    doc.write_text((REPO / EFFECTS_DOC).read_text())
    assert effects_command(["--check", "--readme", str(doc)]) == 0, capsys.readouterr().out
    edited = doc.read_text().replace("| contradicted |", "| confirmed |", 1)
    assert edited != doc.read_text()
    doc.write_text(edited)
    assert effects_command(["--check", "--readme", str(doc)]) == 1
    assert "STALE" in capsys.readouterr().out


def test_every_committed_results_file_is_in_effects_json():
    """Every committed results file is in ``effects.json``, of its commit (current) or of an earlier one (stale,
    listed with its commit); none is left out and none was written from a dirty tree."""
    effects = json.loads((REPO / "reproductions" / "results" / "effects.json").read_text())
    assert len(effects["commit"]) == 40
    assert "excluded" not in effects and "allow_dirty" not in effects, effects.get("excluded")
    for group in effects.get("stale", []):
        assert len(group["commit"]) == 40 and group["commit"] != effects["commit"] and group["files"]
    for section in ("strata", "xk_share"):  # read from records and files as they were at a clean commit
        if section in effects:
            assert effects[section]["built_at"]["tree_clean"] and len(effects[section]["built_at"]["commit"]) == 40


def _quoted_effects(section: str) -> list[tuple[tuple[float, float, float], str]]:
    """Every ``x % [lo, hi]`` in ``section`` with the text that follows it on the same sentence."""
    import re

    num = r"([+\-−]?\d+\.\d)"
    text = re.sub(r"\s+", " ", section)
    return [(tuple(float(x.replace("−", "-")) for x in m.groups()), text[m.end():m.end() + 40])
            for m in re.finditer(num + r" % \[" + num + r", " + num + r"\]", text)]


def _known_effects(stale: bool = False) -> dict[tuple[float, float, float], list[dict]]:
    """effects.json's effects, stratum rows and X^K rows (what replacing X^K by its mean or shuffling it costs, the
    effect left without it: ``xk_share``; with ``stale``: the stale effects too) and the dose-response's
    (``dose_response.json``, which the first screen's world row quotes) by ``(mean, lo, hi)`` to one decimal, also
    read with the sign turned ("lowers by 18.2 % [13.0, 23.3]" is the effect −18.2 % [−23.3, −13.0])."""
    results = REPO / "reproductions" / "results"
    payload = json.loads((results / "effects.json").read_text())
    effects = list(payload["effects"])
    effects += [row for s in (payload.get("strata") or {}).get("entries", []) for row in s["strata"].values()]
    effects += [{"relative_change_mean": x[row]["mean"], "ci95": x[row]["ci95"], "seeds": x["seeds"]}
                for x in (payload.get("xk_share") or {}).get("entries", []) for row in ("x", "residual", "x_shuffle")]
    effects += json.loads((results / "dose_response" / "dose_response.json").read_text())["effects"]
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
    of ``effects.json`` or, in the world row, of ``dose_response.json`` (mean and 95 % CI to one decimal), and
    beside each one stand the seeds its CI rests on and its ``seeds_needed`` as ``(n = N, needs M)`` (``–`` where
    the file has none)."""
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
    """The other numbers of the README's evidence section: the commit, the effect counts and the competence
    ratios (the competent range, the not-competent arms per subset) are those of ``effects.json``, to the digits
    quoted (the competence budget's sentences: ``tests/test_budget.py``)."""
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


def test_the_first_screen_shares_are_measured():
    """Every "share x" the README's first screen quotes is the X^K share of an effect in ``effects.json``'s
    ``xk_share`` or, in the world row, of a dose-response share file (``results/interventions/dose/share_*.json``),
    to the digits quoted."""
    import re

    text = (REPO / "README.md").read_text()
    section = " ".join(text.split("## What the evidence says so far", 1)[1].split("\n## ", 1)[0].split())
    quoted = re.findall(r"share ([−+-]?\d+\.\d\d)", section)
    assert quoted, "the first screen quotes no X^K share"
    results = REPO / "reproductions" / "results"
    payload = json.loads((results / "effects.json").read_text())
    shares = [x["share"] for x in (payload.get("xk_share") or {}).get("entries", [])]
    for path in (results / "interventions" / "dose").glob("share_*.json"):
        shares += [m["share"] for m in json.loads(path.read_text())["metrics"].values()]
    known = {f"{s:.2f}" for s in shares if s is not None}
    for value in quoted:
        assert value.replace("−", "-") in known, f"README quotes share {value}, which no measured share has"
