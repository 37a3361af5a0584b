"""The reproduction scripts: paper numbers as cited data, report format, and every script in ``--smoke`` mode."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pns_reproductions.tables import experiment, paper
from test_experiment_report import _fake_results  # the curve tests' fake results file

REPO = Path(__file__).resolve().parents[1]
DATA_ROOT = os.environ.get("PNS_DATA_ROOT", "")
needs_data = pytest.mark.usefixtures("data_root")  # skip only without a data root; see tests/conftest.py


# ------------------------------------------------------------------------------------------- paper numbers
def test_every_table_has_its_numbers():
    assert all(paper(n).rows for n in range(1, 11))
    assert paper(2).cell("LAformer+PnS", "minADE_5").value == 1.49
    assert paper(1).cell("GATraj+PnS", "zara2:minADE_20").value == 0.11
    assert paper(9).cell("LAformer+HD, batch 32", "time_ms").value == 215.0
    assert paper(10).cell("threshold", "minFDE_10").value == 2.34
    assert paper(4).cell("AgentFormer", "minFDE_1").value is None  # "-" in the paper
    cell = paper(5).cell("PT off", "minFDE_10")
    assert cell.value == 2.63 and cell.source == "Table 5, row PT off, column mFDE_10"
    assert paper(5).inconsistencies and paper(3).row_notes["LED"].startswith("quoted from")


def test_unknown_cells_raise():
    with pytest.raises(KeyError):
        paper(6).cell("k=4", "minADE_10")
    with pytest.raises(KeyError):
        paper(6).cell("k=1", "minADE_5")


def test_scripts_hold_no_paper_numbers():
    """The paper's distinctive values are in the specs' [paper] tables, never in a script's logic."""
    distinctive = ["1.57", "1.49", "1.19", "2.24", "2.63", "3.28", "2.36", "2.43", "2.45", "2.53", "2.34",
                   "0.93", "8.08", "377", "482", "215", "0.42", "0.38"]
    for path in sorted((REPO / "reproductions").glob("*.py")):
        text = path.read_text()
        for value in distinctive:
            assert value not in text, f"{path.name} contains the paper value {value}"


def test_every_table_is_a_spec_and_reproductions_stays_small():
    """Ten specs, one per table, on the library's runner; the reproductions package holds at most 2,500 lines of
    Python (the issue's bound)."""
    for n in range(1, 11):
        assert (REPO / "reproductions" / "specs" / f"table{n}.toml").is_file()
        assert experiment(n).table == n and experiment(n).arms
    lines = sum(len(p.read_text().splitlines()) for p in (REPO / "reproductions").rglob("*.py"))
    assert lines <= 2500, f"reproductions/ holds {lines} lines of Python"


def test_git_commit_is_this_checkout_s_head_and_unknown_only_outside_git(monkeypatch):
    """In a git checkout the stamp is ``git rev-parse HEAD`` (+ ``"+dirty"`` when ``git status`` lists anything);
    ``"unknown"`` only where git cannot answer (no checkout, no git)."""
    from pns_plugin.experiments import provenance
    from pns_plugin.experiments.provenance import git_commit

    if (REPO / ".git").exists():
        git = ["git", "-C", str(REPO)]
        head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        status = subprocess.run([*git, "status", "--porcelain", "--untracked-files=all"], capture_output=True,
                                text=True, check=True).stdout
        assert len(head) == 40 and all(c in "0123456789abcdef" for c in head)
        assert git_commit() == head + ("+dirty" if status.strip() else "")
    else:  # an unpacked archive: git has no answer, and the stamp says so
        assert git_commit() == "unknown"
    monkeypatch.setattr(provenance, "_git", lambda *args, **kwargs: None)  # git missing or failing
    assert git_commit() == "unknown"


# ------------------------------------------------------------------------------------------- smoke runs
@needs_data
def test_every_script_runs_in_smoke_mode(tmp_path):
    """``pns reproduce all --smoke``: every table's code path on tiny data, results files + summary."""
    from pns_reproductions.runner import main

    out = tmp_path / "results"
    rc = main(["all", "--smoke", "--out", str(out), "--work-dir", str(tmp_path / "runs")])
    assert rc == 0
    for n in range(1, 11):
        data = json.loads((out / f"table{n}.json").read_text())
        assert data["table"] == n and data["rows"]
        assert (out / f"table{n}.md").read_text().startswith(f"# Table {n}:")
        for row in data["rows"]:
            status = row["status"]
            assert status in ("measured", "quoted") or status.startswith(("not run:", "params measured"))
            if status == "measured" and "Improvement" not in row["row"]:  # derived rows have no run
                card = row["protocol_card"]
                assert card["git_commit"] and card["seeds"] == [0] and card["device"]
            if status != "measured":  # never a silently copied paper number
                key = "standin" if row["standin"] else "measured"
                assert all(c.get(key) is None for m, c in row["metrics"].items() if m != "params")
    summary = json.loads((out / "summary.json").read_text())
    assert [t["table"] for t in summary["tables"]] == list(range(1, 11))
    assert all(t["rc"] == 0 for t in summary["tables"])
    assert (out / "summary.md").is_file()
    # measured rows exist where this repository's data allows them (Table 2 runs every dataset by default: the
    # paper's nuScenes trainval rows keep the paper's labels, the small real sets' rows are prefixed; the
    # Argoverse 1 map rows use the OSM road map and are never labelled HD)
    t2 = json.loads((out / "table2.json").read_text())
    status = {r["row"]: r["status"] for r in t2["rows"]}
    assert status["argoverse1: LAformer+PnS [extended]"] == "measured"
    assert status["LAformer+HD"].startswith("not run: nuScenes")
    assert status["argoverse1: LAformer+road map"] == "measured" and "argoverse1: LAformer+HD" not in status
    assert status["av2_sensor: LAformer+HD"] == "measured"
    assert status["argoverse1: LAformer+PnS"] == "measured"
    forms = {r["row"]: r["pns_form"] for r in t2["rows"]}
    assert forms["argoverse1: LAformer"] is None and forms["argoverse1: LAformer+PnS"] == "paper"
    assert forms["argoverse1: LAformer+PnS [extended]"] == "extended"
    t3 = json.loads((out / "table3.json").read_text())
    assert sum(r["status"] == "quoted" for r in t3["rows"]) == 11
    t4 = json.loads((out / "table4.json").read_text())
    stand = [r for r in t4["rows"] if r["standin"] and r["status"] == "measured"]
    assert stand and all("measured" not in c and c["standin"] is not None for c in stand[0]["metrics"].values())
    assert all(r["status"].startswith("not run: nuScenes") for r in t4["rows"] if r["row"].startswith("LAformer")
               and not r["standin"])
    # (its wall time: benchmarks/pipeline_timings, case reproduce_all_smoke)


@needs_data
def test_table_module_runs_as_a_script(tmp_path):
    """``python -m pns_reproductions.table9 --smoke`` (the module entry point) writes its files."""
    env = {**os.environ, "PNS_PLUGIN_DISABLE_AUTOLOAD": os.environ.get("PNS_PLUGIN_DISABLE_AUTOLOAD", "")}
    proc = subprocess.run([sys.executable, "-m", "pns_reproductions.table9", "--smoke", "--out", str(tmp_path)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((tmp_path / "table9.json").read_text())
    assert {r["row"] for r in data["rows"]} >= {"LAformer+PnS, batch 12", "LAformer+HD, batch 12"}


def test_unknown_table_is_an_error(capsys):
    from pns_reproductions.runner import main

    assert main(["11"]) == 2
    assert "unknown table" in capsys.readouterr().err


def test_missing_data_root_marks_rows_not_run(tmp_path, monkeypatch):
    """Without any data, vehicle rows say why they were not run (and nothing is trained)."""
    from pns_reproductions import table5

    monkeypatch.delenv("PNS_DATA_ROOT", raising=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert table5.main(["--smoke", "--data-root", str(empty), "--out", str(tmp_path), "--work-dir",
                        str(tmp_path / "runs")]) == 0
    data = json.loads((tmp_path / "table5.json").read_text())
    assert all(r["status"].startswith("not run: Argoverse 1") for r in data["rows"])


def fake_runs(calls: list, tmp_path: Path, value=None):
    """A ``RunStore.run`` that records its job and returns metrics that depend on the row and the seed."""
    def run(self, job):
        use_map, pns = bool(job.spec.kwargs.get("use_map")), job.spec.pns is not None
        calls.append({"dataset": job.data.dataset, "version": job.data.nuscenes_version, "map": job.data.map,
                      "targets": job.data.targets, "use_map": use_map, "pns": pns, "seed": job.cfg.seed,
                      "split": job.split, "obs_pred": (job.spec.kwargs["obs_len"], job.spec.kwargs["pred_len"]),
                      "form": job.spec.pns and __import__("pns_plugin").PnSConfig.from_dict(job.spec.pns).form,
                      "moving": job.data.min_target_displacement})
        v = value(job) if value else 1.0 + 0.1 * use_map
        metrics = {f"{m}_{k}": v for m in ("minADE", "minFDE") for k in job.ks}
        record = {"eval": metrics, "card": {"dataset": job.data.dataset, "split": job.split, "seed": job.cfg.seed},
                  "wall_s": 0.0, "reused": False, "run_dir": f"runs/x-{len(calls)}", "git_commit": "abc"}
        if self.store is not None:  # a sealed record, as a real run leaves in the store
            from pns_plugin.experiments.records import write_record

            self.store.mkdir(parents=True, exist_ok=True)
            write_record(self.store / f"x-{len(calls)}.json", record)
        return record
    return run


def test_nuscenes_path_runs_every_row_on_the_val_split(tmp_path, monkeypatch):
    """With ``<root>/v1.0-trainval`` present, Table 2 trains all four rows (the +HD ones with lanes) on nuScenes'
    train split and evaluates on ``val`` (the runs are faked: no devkit data is needed)."""
    from pns_reproductions import table2

    from pns_plugin.experiments.store import RunStore

    calls: list = []
    monkeypatch.setattr(RunStore, "run", fake_runs(calls, tmp_path))
    (tmp_path / "v1.0-trainval").mkdir()
    assert table2.main(["--smoke", "--dataset", "nuscenes", "--data-root", str(tmp_path), "--out",
                        str(tmp_path / "out")]) == 0
    data = json.loads((tmp_path / "out" / "table2.json").read_text())
    status = {r["row"]: r for r in data["rows"]}
    for name in ("LAformer", "LAformer+PnS", "LAformer+PnS [extended]", "LAformer+HD", "LAformer+HD+PnS",
                 "LAformer+HD+PnS [extended]"):
        assert status[name]["status"] == "measured" and not status[name]["standin"]
    assert sorted((c["use_map"], c["pns"]) for c in calls) == sorted(
        [(False, False), (False, True), (False, True), (True, False), (True, True), (True, True)])
    assert all(c["dataset"] == "nuscenes" and c["version"] == "v1.0-trainval" and c["obs_pred"] == (5, 12)
               and c["split"] == "val" for c in calls)


# ------------------------------------------------------------------------------------------- demo ablation
def test_fair_control_trains_without_tracing():
    """The fair control: GATraj + the extended form's extra inputs, pooled, no tracing, no PnS loss."""
    import copy

    import torch

    from pns_plugin.apps.demo import FairControl, fair_control_gatraj
    from pns_plugin.attach import is_attached
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.spec import DataSpec

    torch.manual_seed(0)
    loader = build_loader(DataSpec("world", None, batch_size=4, world={"num_scenes": 8}), "train", train=True)
    batch = next(iter(loader))
    model = fair_control_gatraj(hidden_dim=8, num_modes=3)
    assert isinstance(model.fair_control, FairControl) and not is_attached(model)
    assert any(k.startswith("fair_control.trace_encoder") for k in model.state_dict())
    out = model(batch)
    assert "pns_loss" not in out and torch.isfinite(out["loss"])
    out["loss"].backward()
    assert model.fair_control.token[0].weight.grad.abs().sum() > 0  # the pooled context reaches the loss
    assert model.fair_control._batch is None and model.fair_control._edges is None  # nothing kept after a pass
    twin = copy.deepcopy(model)
    model.eval(), twin.eval()
    with torch.no_grad():
        assert torch.equal(model(batch)["loc"], twin(batch)["loc"])


def test_demo_ablation_smoke_records_its_effects(tmp_path):
    """``pns reproduce demo --smoke``: every ablation row on a tiny world, 3 seeds, effects with CIs."""
    from pns_reproductions.demo_effects import COMPARISONS, METRICS, main

    from pns_plugin.apps.demo import ABLATION_ROWS

    assert main(["--smoke", "--workers", "0", "--out", str(tmp_path / "results"),
                 "--demo-out", str(tmp_path / "runs")]) == 0
    demo = json.loads((tmp_path / "results" / "demo.json").read_text())
    rows = demo["ablation"]["rows"]
    assert list(rows) == [r for r in ABLATION_ROWS]
    assert rows["GATraj+PnS (paper form)"]["status"] == "measured"
    assert rows["GATraj + fair control"]["model_spec"]["backbone"] == "gatraj_fair_control"
    assert rows["GATraj+PnS (extended, λ = 0)"]["model_spec"]["pns"]["loss_weight"] == 0.0
    effects = json.loads((tmp_path / "results" / "effects.json").read_text())["effects"]
    assert len(effects) == len(COMPARISONS) * len(METRICS) and {e["table"] for e in effects} == {"demo"}
    assert all(e["seeds"] == [0, 1, 2] and e["paper_relative_change"] is None for e in effects)


# ------------------------------------------------------------------------------------------- shipped checkpoints
def test_portable_command_drops_the_machine():
    from pns_reproductions.checkpoints_index import portable_command

    assert portable_command("pns train --data-root /d --epochs 2 --out /tmp/r --seed 0", "x") == \
        "pns train --epochs 2 --out runs/x --seed 0"
    assert portable_command("pns train --data-root=/d --out=/r", "x") == "pns train --out runs/x"
    assert portable_command("pns train --epochs 2", "x") == "pns train --epochs 2"
    # a command without --threads gets the run's thread count (before --out); one with it keeps its own
    assert portable_command("pns train --epochs 2 --out /r", "x", threads=2) == \
        "pns train --epochs 2 --threads 2 --out runs/x"
    assert portable_command("pns train --threads 1 --epochs 2", "x", threads=2) == "pns train --threads 1 --epochs 2"


def test_index_commands_record_the_threads_a_run_trained_with():
    from pns_reproductions.checkpoints_index import run_threads

    assert run_threads({"train_config": {"threads": 3}, "environment": {"torch_threads": 1}}) == 3
    assert run_threads({"train_config": {"threads": None}, "environment": {"torch_threads": 1}}) == 1
    assert run_threads({"train_config": {}}, {"card": {"environment": {"torch_threads": 4}}}) == 4
    assert run_threads({"train_config": {}}, {"card": {"torch_threads": 2}}) == 2
    assert run_threads({"train_config": {}}) is None


def test_recipe_flags_round_trip_through_the_generated_command():
    from pns_plugin.apps.train_flags import FLAGS

    cases = [
        ["--backbone", "laformer", "--dataset", "argoverse1", "--rate-hz", "2", "--targets", "all",
         "--min-target-displacement", "2.0", "--target-displacement-span", "window", "--scheduler", "cosine",
         "--eta-min", "1e-05", "--weight-decay", "0.0001", "--schedule-unit", "step", "--warmup-frac", "0.05",
         "--val-every", "2", "--select-metric", "minFDE_10", "--patience", "4", "--min-delta", "0.01",
         "--threads", "1"],
        ["--backbone", "laformer", "--dataset", "argoverse1", "--milestones", "5", "9", "--gamma", "0.5"],
        ["--backbone", "gatraj", "--dataset", "eth_ucy", "--clip", "0", "--scheduler", "multistep",
         "--milestones-frac", "0.5", "0.75"],
        ["--backbone", "gatraj", "--dataset", "world", "--world-scenes", "12", "--eval-scenes", "4"],
    ]
    for argv in cases:
        data, spec, cfg = FLAGS.parse(argv)
        info = FLAGS.equivalence(data, spec, cfg, "runs/x")
        assert info["pns_train_equivalent"], (argv, info["differences"])
    assert FLAGS.parse(cases[2])[2].clip is None and "--clip 0" in FLAGS.command(*FLAGS.parse(cases[2]))


def test_a_difference_is_named():
    from pns_plugin.apps.train_flags import FLAGS

    data, spec, cfg = FLAGS.parse(["--dataset", "world"])
    spec.kwargs["neighbor_threshold"] = 7.0  # a backbone argument pns train has no flag for
    info = FLAGS.equivalence(data, spec, cfg)
    assert not info["pns_train_equivalent"]
    assert info["differences"] == ["ModelSpec.kwargs.neighbor_threshold: run 7.0, pns train gives None"]


@needs_data
def test_pns_eval_reproduces_the_index_of_a_shipped_checkpoint(tmp_path):
    """A tiny checkpoint made here, exported for shipping: no absolute path inside, and ``pns eval`` in a fresh
    process (data from ``$PNS_DATA_ROOT``) prints exactly the metrics INDEX.json records."""
    import torch
    from pns_reproductions.checkpoints_index import absolute_paths, export_checkpoint, index_entry, update_index

    from pns_plugin.apps.cli import main as pns
    from pns_plugin.engine.checkpoint import load_checkpoint_file

    run = tmp_path / "run"
    command = ["train", "--backbone", "gatraj", "--dataset", "eth_ucy", "--subset", "hotel", "--data-root", DATA_ROOT,
               "--hidden-dim", "8", "--num-modes", "3", "--epochs", "1", "--max-steps-per-epoch", "2",
               "--batch-size", "4", "--device", "cpu", "--no-progress", "--out", str(run)]
    assert pns(command) == 0
    shipped = tmp_path / "ship" / "hotel_tiny.pt"
    export_checkpoint(run / "last.pt", shipped)
    payload = load_checkpoint_file(shipped)
    assert payload["data_spec"]["data_root"] is None and "optimizer" not in payload
    assert absolute_paths({k: v for k, v in payload.items() if k != "model"}) == []
    raw = shipped.read_bytes()
    assert str(tmp_path).encode() not in raw and DATA_ROOT.encode() not in raw
    entry = index_entry("hotel_tiny", shipped, "pns " + " ".join(command), "test", DATA_ROOT)
    index = json.loads(update_index(entry, shipped.parent).read_text())
    assert [e["name"] for e in index] == ["hotel_tiny"] and set(index[0]) == {"name", "command", "commit", "dataset",
                                                                               "split", "metrics"}
    assert index[0]["dataset"] == "eth_ucy/hotel" and index[0]["metrics"]["minADE_3"] > 0  # K = its 3 modes
    assert DATA_ROOT not in index[0]["command"] and str(tmp_path) not in index[0]["command"]
    # the command had no --threads: the index adds the count the run trained with (conftest: one)
    assert index[0]["command"].endswith(f"--no-progress --threads {torch.get_num_threads()} --out runs/hotel_tiny")
    env = {**os.environ, "PNS_DATA_ROOT": DATA_ROOT}
    proc = subprocess.run([sys.executable, "-m", "pns_plugin", "eval", "hotel_tiny.pt", "--device", "cpu"],
                          cwd=shipped.parent, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from pns_reproductions.checkpoints_index import parse_metrics

    line = next(ln for ln in proc.stdout.splitlines() if "=" in ln and not ln.startswith("saved:"))
    assert parse_metrics(line) == index[0]["metrics"]


@needs_data
def test_the_shipped_checkpoints_reproduce_their_index():
    """Every ``reproductions/checkpoints/<name>.pt`` listed in INDEX.json: no absolute path inside, and
    ``pns eval`` (data from ``$PNS_DATA_ROOT``) prints the metrics INDEX.json records."""
    from pns_reproductions.checkpoints_index import CHECKPOINTS, absolute_paths, eval_as_printed

    from pns_plugin.engine.checkpoint import load_checkpoint_file

    index_path = CHECKPOINTS / "INDEX.json"
    assert index_path.is_file(), f"{index_path} is committed; its absence is a bug, not a reason to skip"
    entries = json.loads(index_path.read_text())
    assert entries and all(set(e) == {"name", "command", "commit", "dataset", "split", "metrics"} for e in entries)
    for e in entries:
        shipped = CHECKPOINTS / f"{e['name']}.pt"
        payload = load_checkpoint_file(shipped)
        assert absolute_paths({k: v for k, v in payload.items() if k != "model"}) == [], e["name"]
        assert len(e["commit"]) == 40 and e["command"].startswith("pns train ")
        assert "--data-root" not in e["command"] and not any(w.startswith("/") for w in e["command"].split()), e
        metrics, _ = eval_as_printed(shipped, e["split"], DATA_ROOT)
        assert metrics == e["metrics"], e["name"]




def test_index_check_says_whether_a_rerun_is_the_shipped_checkpoint_bit_for_bit(tmp_path, capsys):
    """``pns reproduce index --check NAME=RERUN``: bit-identical only with the same settings (the data root and
    the progress bar aside), every tensor equal, the same epoch and history; one ulp in one tensor, another
    setting or another selected epoch is named, the exit status 1, and the report states commit and machine."""
    import torch
    from pns_reproductions.checkpoints_index import main

    from pns_plugin.engine.checkpoint import save_checkpoint

    def ckpt(path, *, root="/a", w=1.0, lr=1e-3, epoch=3, loss=2.0):
        return save_checkpoint(path, {
            "model": {"enc.weight": torch.full((2, 2), w), "enc.bias": torch.zeros(2)},
            "model_spec": {"backbone": "gatraj", "kwargs": {"hidden_dim": 8}}, "epoch": epoch,
            "data_spec": {"dataset": "eth_ucy", "data_root": root},
            "train_config": {"lr": lr, "progress": root == "/a"},
            "history": [{"epoch": 1, "loss": loss, "epoch_time_s": 9.0 if root == "/a" else 1.0}]})

    ship = tmp_path / "ship"
    ckpt(ship / "m.pt", root=None)
    same = ckpt(tmp_path / "same.pt")
    ulp = ckpt(tmp_path / "ulp.pt", w=float(torch.nextafter(torch.tensor(1.0), torch.tensor(2.0))))
    other = ckpt(tmp_path / "other.pt", lr=2e-3, epoch=4, loss=2.5)
    report = tmp_path / "checks.json"
    assert main(["--check", f"m={same}", "--out", str(ship), "--report", str(report), "--allow-dirty"]) == 0
    got = json.loads(report.read_text())
    assert set(got) == {"commit", "tree_clean", "machine", "checks"} and got["checks"][0]["identical"]
    assert got["checks"][0]["tensors"] == 2 and got["checks"][0]["history"]["compared"] == 2
    assert main(["--check", f"m={ulp}", "--check", f"m={other}", "--out", str(ship), "--report", str(report),
                 "--allow-dirty"]) == 1
    a, b = json.loads(report.read_text())["checks"]
    assert not a["identical"] and a["tensors_differ"] == ["enc.weight"] and 0 < a["max_abs"] < 1e-6
    assert a["settings_differ"] == [] and a["epoch"] == {"shipped": 3, "rerun": 3}
    assert not b["identical"] and b["tensors_differ"] == [] and b["epoch"] == {"shipped": 3, "rerun": 4}
    assert b["settings_differ"] == ["train_config.lr: 0.001 vs 0.002"] and not b["history"]["identical"]
    assert "m: DIFFERS" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--out", str(ship), "--allow-dirty"])  # neither --checkpoint nor --check
    with pytest.raises(ValueError, match="expected NAME=PATH"):
        main(["--check", str(same), "--out", str(ship), "--report", str(report), "--allow-dirty"])


def test_the_committed_checkpoint_checks_are_of_shipped_files_and_the_docs_count_them():
    """``results/checkpoints.json`` (``pns reproduce index --check``) names only shipped checkpoints, was written
    from a clean tree on a stated machine class, and holds as many bit-identical reruns as the docs say."""
    import re

    from pns_reproductions.checkpoints_index import CHECKPOINTS

    report = json.loads((CHECKPOINTS.parent / "results" / "checkpoints.json").read_text())
    index = {e["name"] for e in json.loads((CHECKPOINTS / "INDEX.json").read_text())}
    assert report["tree_clean"] and len(report["commit"]) == 40 and "AVX" in report["machine"]
    names = [c["name"] for c in report["checks"]]
    assert set(names) <= index and len(names) == len(set(names)), names
    same = sum(c["identical"] for c in report["checks"])
    docs = (CHECKPOINTS.parents[1] / "docs" / "reproducing.md").read_text()
    claim = re.search(r"(\d+) of the (\d+) are the current code's", docs)
    assert claim and (int(claim.group(1)), int(claim.group(2))) == (same, len(index)), claim


def test_curves_read_run_records_from_the_run_store_the_table_was_made_with(tmp_path, capsys):
    """Runs trained with ``pns reproduce N --run-store DIR`` have their records in DIR, not beside the results."""
    from pns_reproductions.runner import curves_command as main

    hist = [{"epoch": 1, "loss": 2.0, "reg": 1.0}, {"epoch": 2, "loss": 1.0, "reg": 0.5}]
    path = _fake_results(tmp_path, {"PT on": {0: hist}})
    store = tmp_path / "store"
    store.mkdir()
    (store / "run-0-0.json").write_text(json.dumps({"history": hist}))
    shutil.rmtree(tmp_path / "work")  # the run folder is gone: only the stored record is left
    assert main([str(path), "--work-dir", str(tmp_path / "work")]) == 1  # not in <results folder>/runs
    assert str(tmp_path / "runs" / "run-0-0.json") in capsys.readouterr().err
    assert main([str(path), "--work-dir", str(tmp_path / "work"), "--run-store", str(store)]) == 0
    data = json.loads((tmp_path / "table5_curves.json").read_text())
    assert data["rows"]["PT on"]["0"]["loss"] == [[1, 2.0], [2, 1.0]]


def test_curves_name_the_missing_run(tmp_path, capsys):
    from pns_reproductions.runner import curves_command as main

    path = _fake_results(tmp_path, {"PT on": {0: [{"epoch": 1, "loss": 1.0, "reg": 0.5}]}})
    assert main([str(path), "--work-dir", str(tmp_path / "elsewhere")]) == 1
    err = capsys.readouterr().err
    assert "table5.json" in err and "run-0-0" in err and "--work-dir" in err
    assert not (tmp_path / "table5_curves.png").exists()
