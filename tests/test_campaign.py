"""``pns reproduce campaign``: the whole Table 1 plan as concurrent processes, in seconds with ``--smoke``."""

from __future__ import annotations

import json

from pns_reproductions import campaign, run_cache
from pns_reproductions.flags import parse_args
from pns_reproductions.forms import form_available
from pns_reproductions.paper_numbers import ETH_UCY_SUBSETS

CONFIGS = 3 if form_available("paper") else 2  # published GATraj, + PnS paper form, + PnS extended form


def test_campaign_smoke_runs_the_whole_plan_and_writes_the_results(tmp_path):
    out, work = tmp_path / "results", tmp_path / "runs"
    run_cache.clear_session()
    rc = campaign.main(["--smoke", "--jobs", "2", "--out", str(out), "--work-dir", str(work)])
    assert rc == 0
    runs = [p for p in work.iterdir() if (p / "reproduction.json").is_file()]
    assert len(runs) == len(ETH_UCY_SUBSETS) * CONFIGS * 3
    t1 = json.loads((out / "table1.json").read_text())
    assert t1["setup"]["smoke"] and t1["provenance"]["commit"]
    measured = [r for r in t1["rows"] if r["status"] == "measured" and not r["row"].startswith("Improvement")]
    assert len(measured) == len(ETH_UCY_SUBSETS) * CONFIGS
    for row in measured:
        card = row["protocol_card"]
        assert card["seeds"] == [0, 1, 2] and card["pns_form"] == row["pns_form"]
        assert all(run["pns_train_command"].startswith("pns train --backbone gatraj") for run in card["runs"])
    # every effect has its three seeds, a t interval and a verdict; effects.json holds them all
    entries = t1["effect_entries"]
    assert len(entries) == len(ETH_UCY_SUBSETS) * 2 * (CONFIGS - 1)
    assert all(len(e["seeds"]) == 3 and e["verdict"] in ("confirmed", "contradicted", "inconclusive")
               for e in entries)
    effects = json.loads((out / "effects.json").read_text())
    assert effects["effects"] == entries and effects["commit"] == t1["provenance"]["commit"]
    assert (out / "table3.json").is_file()
    # (its wall time: benchmarks/pipeline_timings, case campaign_smoke)
    # run again: nothing trains (every run is known to this process), the same numbers come back
    assert campaign.main(["--smoke", "--jobs", "0", "--out", str(out), "--work-dir", str(work)]) == 0
    again = json.loads((out / "table1.json").read_text())
    assert again["effect_entries"] == entries
    assert all(all(again_row["protocol_card"]["reused_runs"]) for again_row in again["rows"]
               if again_row["status"] == "measured" and not again_row["row"].startswith("Improvement"))
    run_cache.clear_session()


def test_campaign_plan_defaults_to_the_published_schedule(tmp_path, dataset_dir):
    dataset_dir("eth_ucy_srlstm")  # skip only without a data root; a missing ETH/UCY folder fails (conftest)
    args = parse_args(campaign.build_parser(), campaign._argv(["--out", str(tmp_path), "--allow-dirty"]))
    jobs = campaign.plan_jobs(args)
    assert len(jobs) == len(ETH_UCY_SUBSETS) * CONFIGS * 3 and args.seeds == [0, 1, 2]
    data, spec, cfg = jobs[0]["run"][:3]
    assert jobs[0]["subset"] == "univ" and jobs[-1]["subset"] == "hotel"  # the longest first
    assert (cfg.epochs, cfg.batch_size, cfg.max_steps_per_epoch, cfg.scheduler) == (1000, 32, None, "cosine")
    assert data.dataset == "eth_ucy" and spec.kwargs["published_attention"] is True
    args = parse_args(campaign.build_parser(), campaign._argv(["--epochs", "20", "--subsets", "hotel", "zara2",
                                                               "--jobs", "4", "--out", str(tmp_path),
                                                               "--allow-dirty"]))
    jobs = campaign.plan_jobs(args)
    assert {j["run"][2].epochs for j in jobs} == {20} and {j["subset"] for j in jobs} == {"hotel", "zara2"}


def test_table1_baseline_only_trains_the_published_gatraj_alone(tmp_path):
    """``--baseline-only``: the competence check before the PnS runs; the PnS rows read why they did not run."""
    from pns_reproductions import table1

    run_cache.clear_session()
    out = tmp_path / "results"
    assert table1.main(["--smoke", "--world-standin", "--baseline-only", "--subsets", "hotel", "--out", str(out),
                        "--work-dir", str(tmp_path / "runs"), "--allow-dirty"]) == 0
    rows = {r["row"]: r for r in json.loads((out / "table1.json").read_text())["rows"]}
    assert rows["GATraj [hotel]"]["status"] == "measured"
    for label in ("GATraj+PnS [hotel]", "GATraj+PnS [extended] [hotel]"):
        assert rows[label]["status"] == "not run: --baseline-only (the published GATraj's competence check)"
    assert [p.name.split("-")[0] for p in (tmp_path / "runs").iterdir()] == ["gatraj"]
    run_cache.clear_session()
