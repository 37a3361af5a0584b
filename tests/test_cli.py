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
