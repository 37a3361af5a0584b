"""Every benchmark runs end to end in smoke mode and writes its result files with the expected keys.

Timings are never asserted (they depend on the machine); only that the JSON/Markdown files exist and
carry the documented structure. The benchmarks read the real datasets from ``PNS_DATA_ROOT`` (those tests use the
``data_root`` fixture of tests/conftest.py: skipped only without a data root); the README tests need no data.
"""

import importlib
import json

import pytest

#: The benchmarks read ETH/UCY, Argoverse 1 and 2 from the data root: skip only without one (tests/conftest.py).
needs_data = pytest.mark.usefixtures("data_root")

COMMON_KEYS = {"benchmark", "environment", "config", "results", "targets", "wall_time_s"}
ENV_KEYS = {"torch", "torch_threads", "cpu_model", "git_commit", "device", "timestamp_utc"}
TARGET_KEYS = {"target", "threads", "threshold", "value", "met"}

CASES = {
    "latency": ([], {"parameters", "headline_threads"}),
    "scaling": (["--memory-limit-gb", "0"], {"headline_threads"}),
    "training_throughput": ([], {"headline_threads", "graph_breaks"}),
    "label_building": ([], {"headline_threads"}),
    "pipeline_timings": ([], {"headline_threads"}),
    "training_profile": ([], {"headline_threads", "reading"}),
    "training_steps": ([], {"headline_threads", "ratios", "flops", "matmul", "roofline", "compiled",
                            "runs_per_hour", "packed_numerics"}),
}


def _check(out, name, extra_keys):
    payload = json.loads((out / f"{name}.json").read_text())
    assert COMMON_KEYS | extra_keys <= set(payload), set(payload)
    assert payload["benchmark"] == name and payload["config"]["smoke"] is True
    assert payload["environment"] and ENV_KEYS <= set(payload["environment"][0])
    assert payload["results"] and set(payload["results"]) == {"threads=1"}
    for t in payload["targets"]:
        assert TARGET_KEYS <= set(t)
    md = (out / f"{name}.md").read_text()
    assert md.startswith("# ") and "| " in md
    return payload


@needs_data
@pytest.mark.parametrize("name", list(CASES))
def test_benchmark_smoke_writes_results(name, tmp_path):
    args, extra = CASES[name]
    module = importlib.import_module(f"benchmarks.{name}")
    module.main(["--smoke", "--out", str(tmp_path), *args])
    payload = _check(tmp_path, name, extra)
    res = payload["results"]["threads=1"]
    if name == "latency":
        assert {"gatraj", "laformer"} <= set(res)
        cell = res["laformer"]["B=12"]
        assert {"models", "cpu_time", "ratios", "cpu_time_ratios", "pns_module_ms", "batch"} <= set(cell)
        assert {"LAformer", "LAformer+PnS", "LAformer+HD", "LAformer+HD+PnS"} == set(cell["models"])
        assert {"median_ms", "min_ms", "q1_ms", "q3_ms", "n"} <= set(cell["models"]["LAformer"])
        assert "LAformer+HD / LAformer+PnS" in cell["ratios"]
    elif name == "scaling":
        assert [r["agents"] for r in res] == [10, 100]
        for r in res:
            assert {"pairs", "pns_module", "GATraj", "GATraj+PnS"} <= set(r)
            assert {"time", "peak_mb", "delta_mb"} <= set(r["pns_module"])
    elif name == "training_throughput":
        fams = res["families"]
        assert set(fams["GATraj"]["models"]) == {"GATraj", "GATraj+PnS", "GATraj+PnS before"}  # smoke: no compile
        assert set(fams["LAformer"]["models"]) == {"LAformer+PnS", "LAformer+PnS before"}
        pns = fams["GATraj"]["models"]["GATraj+PnS"]
        assert {"step", "data", "agents_per_s", "data_share", "epoch_time_s_extrapolated", "labels",
                "label_share_of_step"} <= set(pns)
        assert "GATraj+PnS before / GATraj+PnS (speed-up, eager)" in fams["GATraj"]["ratios"]
        assert res["profile"] and res["profile_before"]
        breaks = payload["graph_breaks"]
        assert {"graphs", "graph_breaks", "reasons"} <= set(breaks["GATraj+PnS"])
        names = {t["target"] for t in payload["targets"]}
        assert {"graph breaks of the attached model under torch.compile",
                "LAformer+PnS training step speed-up over 33b4850"} <= names
    elif name == "training_profile":
        assert [r["arm"] for r in res] == ["laformer_av1/paper", "laformer_av1/backbone"]
        for r in res:
            assert {"wall_ms_per_step", "aten_calls_per_step", "top_ops", "modules_forward", "backward_nodes",
                    "host_syncs_per_step"} <= set(r)
            assert r["top_ops"] and r["backward_nodes"]
        assert {m["module"] for m in res[0]["modules_forward"]} >= {"pns", "pns.encoder", "pns.encoder.gru",
                                                                    "pns.encoder.attend", "decoder"}
        assert payload["reading"] and payload["reading"][0].startswith("laformer_av1:")
    elif name == "training_steps":
        group = res["groups"]["laformer_av1+laformer_av1_roadmap"]
        arms = {f"{c}/{f}" for c in ("laformer_av1", "laformer_av1_roadmap") for f in ("backbone", "paper", "extended")}
        arms.add("laformer_av1/paper_packed")  # the opt-in form, where the paper form's overhead has a target
        assert set(group["models"]) == arms and set(group["per_round_s"]) == arms
        ratios = payload["ratios"]["threads=1"]
        assert {"laformer_av1/paper / laformer_av1/backbone", "laformer_av1/extended / laformer_av1/backbone",
                "laformer_av1_roadmap/backbone / laformer_av1/backbone"} <= set(ratios)
        assert set(payload["flops"]) == arms and all(f["flops"] > 0 for f in payload["flops"].values())
        assert payload["matmul"]["threads=1"]["peak_gflops"] > 0
        assert {r["arm"] for r in payload["roofline"]} == arms
        assert payload["compiled"] is None and payload["runs_per_hour"] is None  # smoke: neither
        packed = payload["packed_numerics"]["laformer_av1"]
        assert {"first_forward_max_abs_diff", "loss_max_abs_diff", "test_metrics", "test_metric_max_rel_diff"} <= set(
            packed)
        assert "laformer_av1/paper_packed / laformer_av1/paper" in ratios
        names = {t["target"] for t in payload["targets"]}
        assert {"laformer_av1: paper form / backbone training step",
                "laformer_av1_roadmap: lane module / map-free training step"} <= names
    elif name == "pipeline_timings":
        assert set(res) == {"eth_ucy_univ_test_windows", "laformer_pns_av1_3_samples", "world_2000_scenes"}
        assert all({"median_ms", "min_ms", "n", "seconds"} <= set(r) and r["n"] == 1 for r in res.values())
        assert payload["targets"] == []  # smoke sizes are not the measured cases: no target is judged on them
    else:
        assert res and all(r["same_labels"] for r in res.values())
        assert all({"vectorised", "python_loop", "speedup", "pairs", "exhaustive_vectorised", "speedup_vs_exhaustive"}
                   <= set(r) for r in res.values())


@needs_data
def test_run_all_summary_and_readme_snippet(tmp_path):
    from benchmarks import label_building, run_all

    label_building.main(["--smoke", "--out", str(tmp_path), "--no-torch-loop"])
    run_all.main(["--summary-only", "--out", str(tmp_path)])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {"runs", "targets", "environment"} <= set(summary)
    assert all(t["benchmark"] == "label_building" for t in summary["targets"])
    snippet = (tmp_path / "README_performance.md").read_text()
    assert snippet.startswith("## Performance") and "| label_building |" in snippet


def test_readme_performance_section_is_generated_from_the_committed_summary():
    """README.md's "## Performance" section is exactly what benchmarks/results/summary.json gives."""
    from benchmarks import readme

    summary = json.loads((readme.RESULTS_DIR / "summary.json").read_text())
    assert readme.current_section(readme.README.read_text()) == readme.performance_section(summary), (
        "README.md is out of date: run `python -m benchmarks.readme` (or benchmarks.run_all)")


def test_readme_section_replacement_keeps_the_rest():
    from benchmarks.readme import current_section, replace_section

    text = "# T\n\nintro\n\n## Performance\n\nold\nlines\n\n## Next\n\nkeep\n"
    new = replace_section(text, "## Performance\n\nnew\n")
    assert new == "# T\n\nintro\n\n## Performance\n\nnew\n\n## Next\n\nkeep\n"
    assert current_section(new) == "## Performance\n\nnew\n"
