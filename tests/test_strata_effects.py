"""Effects split by where predecessors exist (issue 39 item 5): the stratum rows and their difference, hand-worked
from per-target rows of sealed records, and what an effect without such rows gets."""

from __future__ import annotations

import pytest

from pns_plugin.engine.strata import compact_rows
from pns_plugin.experiments.records import write_record
from pns_plugin.experiments.strata_effects import arm_runs, strata_of, strata_section

SEEDS = [0, 1, 2]
# Per seed: the baseline has errors 1.0, 1.0 on the two targets with a predecessor and 2.0 on the one without.
TREATMENT_WITH = [0.9, 0.8, 0.85]  # -10, -20, -15 %: mean -15 %
TREATMENT_WITHOUT = [2.0, 2.2, 1.8]  # 0, +10, -10 %: mean 0 %


def _rows(with_error: float, without_error: float):
    return [{"sample_id": "a", "agent_id": 0, "has_predecessor": True, "minFDE_20": with_error},
            {"sample_id": "b", "agent_id": 1, "has_predecessor": True, "minFDE_20": with_error},
            {"sample_id": "c", "agent_id": 2, "has_predecessor": False, "minFDE_20": without_error}]


def _setup(tmp_path, per_target: bool = True):
    store = tmp_path / "runs"
    store.mkdir()
    rows, base_vals, treat_vals = [], [], []
    for arm, errors in (("base", [(1.0, 2.0)] * 3), ("pns", list(zip(TREATMENT_WITH, TREATMENT_WITHOUT)))):
        runs, vals = [], []
        for seed, (w, wo) in zip(SEEDS, errors):
            rid = f"{arm}-{seed}"
            record = {"eval": {"minFDE_20": (2 * w + wo) / 3}}
            if per_target:
                record["per_target"] = compact_rows(_rows(w, wo))
            write_record(store / f"{rid}.json", record)
            runs.append({"run_id": rid, "seed": seed})
            vals.append((2 * w + wo) / 3)
        rows.append({"row": arm, "metrics": {"zara2:minFDE_20": {"per_seed": vals}},
                     "protocol_card": {"seeds": SEEDS, "runs": runs}})
        (base_vals if arm == "base" else treat_vals).extend(vals)
    entry = {"table": 1, "comparison": "GATraj+PnS vs GATraj [zara2]", "split": "zara2", "metric": "minFDE_20",
             "pns_form": "paper", "seeds": SEEDS, "baseline": base_vals, "treatment": treat_vals,
             "paper_relative_change": -4.8, "verdict": "inconclusive"}
    return entry, {"rows": rows}, store


def test_arm_runs_finds_each_arm_by_its_numbers(tmp_path):
    entry, results, _ = _setup(tmp_path)
    assert arm_runs(results, "minFDE_20", SEEDS, entry["treatment"]) == {0: "pns-0", 1: "pns-1", 2: "pns-2"}
    assert arm_runs(results, "minFDE_20", SEEDS, [9.0, 9.0, 9.0]) is None


def test_strata_rows_and_difference_hand_worked(tmp_path):
    entry, results, store = _setup(tmp_path)
    got = strata_of(entry, results, store)
    with_, without = got["strata"]["with a predecessor"], got["strata"]["without a predecessor"]
    assert with_["relative_change_mean"] == pytest.approx(-15.0)
    assert without["relative_change_mean"] == pytest.approx(0.0, abs=1e-9)
    assert with_["num_targets"] == 2 and without["num_targets"] == 1
    assert with_["treatment"] == pytest.approx(TREATMENT_WITH) and with_["baseline"] == pytest.approx([1.0] * 3)
    assert got["difference"]["per_seed"] == pytest.approx([-10.0, -30.0, -5.0])
    assert got["difference"]["mean"] == pytest.approx(-15.0)
    lo, hi = got["difference"]["ci95"]  # t(0.975, 2) = 4.303, sd of (-10, -30, -5) = 13.229
    assert (lo, hi) == pytest.approx((-15 - 4.303 * 13.229 / 3 ** 0.5, -15 + 4.303 * 13.229 / 3 ** 0.5), abs=0.05)
    assert got["difference"]["verdict"] == "no difference shown"
    assert with_["expected"] == "decrease"  # the parent's paper value (-4.8 %) gives the direction


def test_effects_without_per_target_rows_are_counted_not_split(tmp_path):
    entry, results, store = _setup(tmp_path, per_target=False)
    assert strata_of(entry, results, store) is None
    section = strata_section([(entry, results), ({**entry, "pns_form": None}, results)], store)
    assert section["entries"] == [] and section["without_per_target"] == 1


def test_the_effects_block_shows_the_strata(tmp_path):
    from pns_plugin.experiments.report import render_readme_snippet

    entry, results, store = _setup(tmp_path)
    text = render_readme_snippet({"commit": "abc", "effects": [], "strata": strata_section([(entry, results)], store)})
    assert "1 PnS effect(s) split; 0 not split" in text
    assert "| 1 | GATraj+PnS vs GATraj [zara2] | minFDE_20 | paper | 3 | -15.0 % [" in text
    assert "-15.0 [" in text and "no difference shown |" in text


def test_table1_entries_name_their_metric_with_the_subset(tmp_path):
    # Table 1's effects say "zara2:minFDE_20"; its results rows too, and a run's per-target rows say "minFDE_20"
    entry, results, store = _setup(tmp_path)
    entry = {**entry, "metric": "zara2:minFDE_20"}
    assert arm_runs(results, "zara2:minFDE_20", SEEDS, entry["treatment"]) == {0: "pns-0", 1: "pns-1", 2: "pns-2"}
    assert arm_runs(results, "eth:minFDE_20", SEEDS, entry["treatment"]) is None
    got = strata_of(entry, results, store)
    assert got["strata"]["with a predecessor"]["relative_change_mean"] == pytest.approx(-15.0)
    assert got["metric"] == "zara2:minFDE_20"
