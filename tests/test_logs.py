"""Readable logs: piped or redirected, training prints one line per epoch and draws no progress bar."""

from __future__ import annotations

from pns_plugin.apps.cli import main
from pns_plugin.engine.trainer import epoch_line


def test_epoch_line_by_hand():
    record = {"epoch": 3, "step": 225, "lr": 0.00284, "loss": 3.38141, "reg": 0.5522, "cls": 2.829,
              "epoch_time_s": 15.11, "val_minADE_20": 0.3, "val_minFDE_20": 0.61, "val_minADE_1": 0.9,
              "val_minFDE_1": 1.9, "val_selected": True}
    assert epoch_line(record, 20) == ("epoch 3/20  loss 3.381  reg 0.5522  cls 2.829  val_minADE_20 0.3000 "
                                      "val_minFDE_20 0.6100  lr 0.00284  15.1 s  (best so far)")


def test_a_redirected_run_logs_one_line_per_epoch_and_no_bar(tmp_path, capsys):
    assert main(["train", "--dataset", "world", "--world-scenes", "8", "--epochs", "2", "--max-steps-per-epoch", "2",
                 "--hidden-dim", "16", "--device", "cpu", "--threads", "1", "--out", str(tmp_path / "run")]) == 0
    out, err = capsys.readouterr()  # captured: not a terminal
    assert [line.split("  ")[0] for line in out.splitlines() if line.startswith("epoch ")] == ["epoch 1/2", "epoch 2/2"]
    assert "\r" not in err and "\r" not in out  # no bar redraws
