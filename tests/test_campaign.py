"""``pns reproduce campaign``: the whole Table 1 plan as concurrent processes, in seconds with ``--smoke``."""

from __future__ import annotations

import json

from pns_reproductions import campaign

SUBSETS = ("eth", "hotel", "univ", "zara1", "zara2")
CONFIGS = 3  # published GATraj, + PnS paper form, + PnS extended form


def test_campaign_smoke_runs_the_whole_plan_and_writes_the_results(tmp_path):
    out, work = tmp_path / "results", tmp_path / "runs"
    assert campaign.main(["--smoke", "--jobs", "2", "--out", str(out), "--work-dir", str(work)]) == 0
    runs = [p for p in work.iterdir() if (p / "reproduction.json").is_file()]
    assert len(runs) == len(SUBSETS) * CONFIGS * 3
    t1 = json.loads((out / "table1.json").read_text())
    assert t1["setup"]["smoke"] and t1["provenance"]["commit"]
    measured = [r for r in t1["rows"] if r["status"] == "measured" and not r["row"].startswith("Improvement")]
    assert len(measured) == len(SUBSETS) * CONFIGS
    for row in measured:
        card = row["protocol_card"]
        assert card["seeds"] == [0, 1, 2] and card["pns_form"] == row["pns_form"]
        assert all(run["pns_train_command"].startswith("pns train --backbone gatraj") for run in card["runs"])
    # every effect has its three seeds, a t interval and a verdict; effects.json holds them all
    entries = t1["effect_entries"]
    assert len(entries) == len(SUBSETS) * 2 * (CONFIGS - 1)
    assert all(len(e["seeds"]) == 3 and e["verdict"] in ("confirmed", "contradicted", "inconclusive")
               for e in entries)
    effects = json.loads((out / "effects.json").read_text())
    assert effects["effects"] == entries and effects["commit"] == t1["provenance"]["commit"]
    assert (out / "table3.json").is_file()
    # (its wall time: benchmarks/pipeline_timings, case campaign_smoke)
    # again, in this process: nothing trains (every run is in the work folder), the same numbers come back
    assert campaign.main(["--smoke", "--jobs", "0", "--out", str(out), "--work-dir", str(work)]) == 0
    again = json.loads((out / "table1.json").read_text())
    if t1["setup"]["provenance"]["tree_clean"]:  # runs of uncommitted code are never reused by another process
        assert again["effect_entries"] == entries
        assert all(all(r["protocol_card"]["reused_runs"]) for r in again["rows"]
                   if r["status"] == "measured" and not r["row"].startswith("Improvement"))


def test_campaign_plan_defaults_to_the_published_schedule(tmp_path, dataset_dir):
    from test_recipes import _reproduction_jobs

    dataset_dir("eth_ucy_srlstm")  # skip only without a data root; a missing ETH/UCY folder fails (conftest)
    argv = campaign.campaign_argv(["--out", str(tmp_path)])
    assert argv[argv.index("--seeds") + 1: argv.index("--seeds") + 4] == ["0", "1", "2"] and "--paper-budget" in argv
    jobs = _reproduction_jobs(1, argv)
    assert len(jobs) == len(SUBSETS) * CONFIGS * 3
    cfg = jobs[0].cfg
    assert (cfg.epochs, cfg.batch_size, cfg.max_steps_per_epoch, cfg.scheduler) == (1000, 32, None, "cosine")
    assert jobs[0].data.dataset == "eth_ucy" and jobs[0].spec.kwargs["published_attention"] is True
    jobs = _reproduction_jobs(1, campaign.campaign_argv(["--epochs", "20", "--subsets", "hotel", "zara2"]))
    assert {j.cfg.epochs for j in jobs} == {20} and {j.data.subset for j in jobs} == {"hotel", "zara2"}


def test_table1_baseline_only_trains_the_published_gatraj_alone(tmp_path):
    """``--baseline-only``: the competence check before the PnS runs; the PnS rows read why they did not run."""
    from pns_reproductions import table1

    out = tmp_path / "results"
    assert table1.main(["--smoke", "--world-standin", "--baseline-only", "--subsets", "hotel", "--out", str(out),
                        "--work-dir", str(tmp_path / "runs"), "--allow-dirty"]) == 0
    rows = {r["row"]: r for r in json.loads((out / "table1.json").read_text())["rows"]}
    assert rows["GATraj [hotel]"]["status"] == "measured"
    for label in ("GATraj+PnS [hotel]", "GATraj+PnS [extended] [hotel]"):
        assert rows[label]["status"] == "not run: --baseline-only (the published GATraj's competence check)"
    assert rows["GATraj (fixed attention, ours) [hotel]"]["status"] == "not run: pass --with-fixed"
    assert rows["GATraj [eth]"]["status"].startswith("not run: subset not selected (this budget runs hotel;")
    assert [p.name.split("-")[0] for p in (tmp_path / "runs").iterdir()] == ["gatraj"]
