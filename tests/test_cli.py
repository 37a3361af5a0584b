"""``pns train`` / ``pns eval`` round trip, with ``--data-root`` overriding the checkpoint's (frozen) DataSpec."""

from __future__ import annotations

import json

from pns_plugin.apps.cli import main


def test_eval_with_data_root_override(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--dataset", "world", "--world-scenes", "8", "--epochs", "1", "--max-steps-per-epoch", "1",
                 "--hidden-dim", "16", "--batch-size", "4", "--no-pns", "--out", str(out), "--no-progress",
                 "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "GATraj on world:" in printed and "zara2" not in printed
    assert main(["eval", str(out / "last.pt"), "--data-root", str(tmp_path), "--device", "cpu",
                 "--out", str(tmp_path / "eval.json")]) == 0
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["protocol_card"]["dataset"] == "world" and "minFDE_20" in saved["metrics"]


def test_use_map_without_a_map_is_one_line(capsys, monkeypatch, tmp_path, dataset_dir):
    """``--use-map`` on data without a map is a one-line error that points at the road map for Argoverse 1."""
    dataset_dir("argoverse1_forecasting_subset")
    assert main(["train", "--backbone", "laformer", "--dataset", "argoverse1", "--use-map", "--hidden-dim", "32",
                 "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--use-map needs a map" in err[0] and "--map osm_navmap" in err[0]


def test_road_map_runs_are_not_labelled_hd():
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.models import ModelSpec, run_label

    spec = ModelSpec("laformer", {"use_map": True}, {})
    assert run_label(spec, DataSpec("argoverse1", None, map="osm_navmap")) == "LAformer+road map+PnS"
    assert run_label(spec, DataSpec("world_targets", None)) == "LAformer+HD+PnS"
