"""A checkpoint is data, not code: every entry point that opens one refuses a payload that would run code.

The attack is the one a stranger's file carries: a valid ``PNSCKPT1`` header, a matching sha256, and a
payload whose ``__reduce__`` calls ``os.system("touch MARKER")``. The checksum passes; the safe loader must
refuse before anything runs, whichever entry point opened the file (``pns eval``, ``pns plot-sample
--checkpoint``, ``pns train --resume``). A control shows the payload is live (loading it with ``trust=True``
creates the marker), so the refusals are not vacuous.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import zipfile
from pathlib import Path

import pytest
import torch

from pns_plugin.apps.cli import main
from pns_plugin.engine.checkpoint import (
    CheckpointError,
    check_plain_payload,
    convert_checkpoint,
    load_checkpoint_file,
    save_checkpoint,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "reproductions" / "checkpoints"


class _Touch:
    """Pickles to ``os.system("touch <marker>")``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _wrap(body: bytes) -> bytes:
    """A valid header (magic, length, sha256) around ``body``."""
    return b"PNSCKPT1" + len(body).to_bytes(8, "little") + hashlib.sha256(body).digest() + body


def _world_specs() -> dict:
    from pns_plugin.core.config import PnSConfig
    from pns_plugin.data.registry import backbone_horizon
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.models import ModelSpec

    data = DataSpec("world", world={"num_scenes": 8})
    obs_len, pred_len = backbone_horizon(data)
    spec = ModelSpec("gatraj", {"hidden_dim": 16, "num_modes": 6, "obs_len": obs_len, "pred_len": pred_len},
                     PnSConfig().to_dict())
    return {"model_spec": spec.to_dict(), "data_spec": data.to_dict()}


def _malicious(path: Path, marker: Path, form: str) -> Path:
    """A checkpoint with a live ``__reduce__`` payload, in one of three containers."""
    payload = {**_world_specs(), "model": {}, "epoch": 1, "format_version": 1, "evil": _Touch(marker)}
    buffer = io.BytesIO()
    if form == "zip":  # torch's default archive, the object inside data.pkl
        torch.save(payload, buffer)
    elif form == "legacy":  # torch's pre-1.6 pickle-protocol format
        torch.save(payload, buffer, _use_new_zipfile_serialization=False)
    elif form == "hidden":  # an otherwise valid tensor archive whose data.pkl was swapped for a raw pickle
        torch.save({**_world_specs(), "model": {"w": torch.ones(3)}, "format_version": 1}, buffer)
        src, out = zipfile.ZipFile(io.BytesIO(buffer.getvalue())), io.BytesIO()
        with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as dst:
            for info in src.infolist():
                data = src.read(info.filename)
                if info.filename.endswith("/data.pkl"):
                    data = pickle.dumps(payload, protocol=2)
                dst.writestr(info, data)
        buffer = out
    else:
        raise AssertionError(form)
    path.write_bytes(_wrap(buffer.getvalue()))
    return path


FORMS = ["zip", "legacy", "hidden"]


@pytest.mark.parametrize("form", FORMS)
def test_control_the_payload_is_live(tmp_path, form):
    """Without the safe loader the file runs its command: the refusals below are real."""
    marker = tmp_path / "ran"
    evil = _malicious(tmp_path / "evil.pt", marker, form)
    try:
        load_checkpoint_file(evil, trust=True)
    except CheckpointError:
        pass  # the hidden form's stripped archive may not rebuild afterwards; the command ran already
    assert marker.exists()


@pytest.mark.parametrize("form", FORMS)
def test_loader_refuses_and_names_file_and_global(tmp_path, form):
    marker = tmp_path / "ran"
    evil = _malicious(tmp_path / "evil.pt", marker, form)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint_file(evil)
    message = str(info.value)
    assert str(evil) in message and "posix.system" in message and "nothing of it was run" in message
    assert not marker.exists()


@pytest.mark.parametrize("form", FORMS)
def test_pns_eval_refuses(tmp_path, capsys, form):
    marker = tmp_path / "ran"
    evil = _malicious(tmp_path / "evil.pt", marker, form)
    assert main(["eval", str(evil), "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pns: error: ") and "posix.system" in err and str(evil) in err
    assert not marker.exists()


def test_pns_plot_sample_refuses(tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = _malicious(tmp_path / "evil.pt", marker, "zip")
    assert main(["plot-sample", "--checkpoint", str(evil), "--out", str(tmp_path / "x.png")]) == 2
    assert "posix.system" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("form", ["zip", "hidden"])
def test_pns_train_resume_refuses(tmp_path, capsys, form):
    marker = tmp_path / "ran"
    out = tmp_path / "run"
    out.mkdir()
    _malicious(out / "last.pt", marker, form)
    code = main(["train", "--dataset", "world", "--world-scenes", "8", "--epochs", "1", "--max-steps-per-epoch", "1",
                 "--hidden-dim", "16", "--device", "cpu", "--threads", "1", "--no-progress", "--out", str(out),
                 "--resume"])
    assert code == 2
    assert "posix.system" in capsys.readouterr().err
    assert not marker.exists()


def test_writer_refuses_what_the_loader_would(tmp_path):
    import numpy as np

    path = tmp_path / "last.pt"
    with pytest.raises(CheckpointError, match=r"payload\['history'\]\[0\]\['loss'\] is a numpy.float64"):
        save_checkpoint(path, {"history": [{"loss": np.float64(1.0)}]})
    with pytest.raises(CheckpointError, match=r"payload\['evil'\] is a .*_Touch"):
        save_checkpoint(path, {"evil": _Touch(tmp_path / "never")})
    assert not path.exists()
    check_plain_payload({"a": [torch.ones(2), (1, 2.0, "x", None, True)], 3: torch.float32})  # all allowed


def test_every_scheduler_state_round_trips_through_the_safe_path(tmp_path):
    """MultiStepLR keeps its milestones in a collections.Counter, which torch's safe loader rebuilds."""
    model = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(model.parameters())
    for sched in (torch.optim.lr_scheduler.MultiStepLR(opt, [2, 4], 0.3),
                  torch.optim.lr_scheduler.CosineAnnealingLR(opt, 10, 1e-5),
                  torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)):
        save_checkpoint(tmp_path / "s.pt", {"optimizer": opt.state_dict(), "scheduler": sched.state_dict()})
        assert load_checkpoint_file(tmp_path / "s.pt")["scheduler"] == sched.state_dict()


def test_convert_checkpoint_keeps_tensors_bit_for_bit(tmp_path, capsys):
    src = tmp_path / "old.pt"
    state = {"w": torch.randn(4, 3), "b": torch.arange(5)}
    save_checkpoint(src, {"model": state, "epoch": 3})
    assert main(["convert-checkpoint", str(src), str(tmp_path / "new.pt")]) == 0
    new = load_checkpoint_file(tmp_path / "new.pt")
    assert new["epoch"] == 3 and all(torch.equal(new["model"][k], v) for k, v in state.items())
    marker = tmp_path / "ran"
    evil = _malicious(tmp_path / "evil.pt", marker, "zip")
    assert main(["convert-checkpoint", str(evil), str(tmp_path / "x.pt")]) == 2  # no --trust: refused
    assert not marker.exists() and not (tmp_path / "x.pt").exists()
    # an old file of one's own that stored an object: the trusted read works, the writer names the object
    from pns_plugin.core.config import PnSConfig

    buffer = io.BytesIO()
    torch.save({"model": state, "config": PnSConfig(), "format_version": 1}, buffer)
    old = tmp_path / "own_old.pt"
    old.write_bytes(_wrap(buffer.getvalue()))
    with pytest.raises(CheckpointError, match=r"was refused: its payload asks for the global pns_plugin.core.config"):
        load_checkpoint_file(old)
    with pytest.raises(CheckpointError, match=r"cannot be converted: payload\['config'\] is a .*PnSConfig"):
        convert_checkpoint(old, tmp_path / "x.pt", trust=True)
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize("path", sorted(SHIPPED.glob("*.pt")), ids=lambda p: p.stem)
def test_shipped_checkpoints_load_safely(path):
    payload = load_checkpoint_file(path)  # weights_only=True
    check_plain_payload(payload)
    assert {"model", "model_spec", "data_spec"} <= set(payload)
