"""Atomic, verified checkpoints: round trip, truncation and corruption detected, old file kept."""

import pytest
import torch

from pns_plugin.engine.checkpoint import CheckpointError, load_checkpoint_file, save_checkpoint


def test_round_trip_and_atomic_replace(tmp_path):
    path = tmp_path / "run" / "last.pt"
    save_checkpoint(path, {"w": torch.arange(3), "epoch": 1})
    save_checkpoint(path, {"w": torch.arange(4), "epoch": 2})
    payload = load_checkpoint_file(path)
    assert payload["epoch"] == 2 and torch.equal(payload["w"], torch.arange(4))
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.pt"]  # no temp files left


def test_truncated_and_corrupted_files_are_named(tmp_path):
    path = tmp_path / "last.pt"
    save_checkpoint(path, {"w": torch.randn(100)})
    raw = path.read_bytes()
    path.write_bytes(raw[:-10])
    with pytest.raises(CheckpointError, match=r"last\.pt is truncated"):
        load_checkpoint_file(path)
    flipped = bytearray(raw)
    flipped[-5] ^= 0xFF
    path.write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="corrupted"):
        load_checkpoint_file(path)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a pns_plugin checkpoint"):
        load_checkpoint_file(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint_file(tmp_path / "missing.pt")


def test_failed_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, {"epoch": 1})

    class Boom:
        def __reduce__(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        save_checkpoint(path, {"epoch": 2, "bad": Boom()})
    assert load_checkpoint_file(path)["epoch"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]
