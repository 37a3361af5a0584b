"""Kill a `pns train` run with SIGKILL mid-epoch, resume it with `pns train --resume`, and get
bit-identical weights, optimizer state, logged losses and metrics to an uninterrupted run.

The uninterrupted run and the resumed half run in this process (one intra-op thread, as set by
conftest.py); the run that gets killed is a subprocess (`tests/launchers/pns_train.py`, the real
`pns` command line with a per-step sleep so that it can be killed mid-epoch), also on one thread.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pns_plugin.apps.cli import main
from pns_plugin.engine.checkpoint import CheckpointError, load_checkpoint_file

ROOT = Path(__file__).resolve().parents[1]
LAUNCHER = ROOT / "tests" / "launchers" / "pns_train.py"
STEPS_PER_EPOCH = 5  # 20 scenes / batch 4: the 2-step checkpoints fall mid-epoch from epoch 2 on
EPOCHS = 3
TIMING_KEYS = {"epoch_time_s", "data_time_s", "step_time_s", "samples_per_s"}


def train_args(out: Path, *extra: str) -> list[str]:
    return ["train", "--dataset", "world", "--world-scenes", "20", "--batch-size", "4", "--hidden-dim", "16",
            "--num-modes", "4", "--epochs", str(EPOCHS), "--checkpoint-every-steps", "2", "--seed", "3",
            "--device", "cpu", "--no-progress", "--out", str(out), *extra]


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PNS_TEST_THREADS=str(torch.get_num_threads()),
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]), **extra)
    return env


def _read(path: Path):
    try:
        return load_checkpoint_file(path)
    except (CheckpointError, OSError):
        return None


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("resume")
    full, killed = base / "full", base / "killed"

    # 1. the run that gets killed: SIGKILL as soon as a mid-epoch checkpoint of epoch 2 exists.
    proc = subprocess.Popen([sys.executable, str(LAUNCHER), *train_args(killed)], cwd=base,
                            env=_env(PNS_TEST_STEP_DELAY="0.4"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    seen = None
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            payload = _read(killed / "last.pt")
            if payload is not None and payload["epoch"] >= 1 and payload["step_in_epoch"] > 0:
                seen = (payload["epoch"], payload["step_in_epoch"], payload["step"])
                os.kill(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None and seen is None:
            proc.kill()
        output = proc.communicate(timeout=60)[0].decode(errors="replace")
    assert seen is not None, f"no mid-epoch checkpoint appeared before the run ended:\n{output[-3000:]}"
    assert proc.returncode == -signal.SIGKILL, output[-3000:]
    at_kill = load_checkpoint_file(killed / "last.pt")  # verified (sha256): never half-written
    assert 0 < at_kill["step_in_epoch"] < STEPS_PER_EPOCH and at_kill["epoch"] < EPOCHS

    # 2. resume it (`pns train --resume`), then 3. the uninterrupted run with the same seed.
    assert main(train_args(killed, "--resume")) == 0
    assert main(train_args(full)) == 0
    return {"full": load_checkpoint_file(full / "last.pt"), "resumed": load_checkpoint_file(killed / "last.pt"),
            "at_kill": at_kill, "seen": seen, "dirs": (full, killed)}


def test_killed_mid_epoch(runs):
    at_kill = runs["at_kill"]
    assert at_kill["world_size"] == 1
    assert len(at_kill["history"]) == at_kill["epoch"] >= 1  # finished epochs are logged, the rest is not
    assert at_kill["epoch_partial"]["steps"] == at_kill["step_in_epoch"]


def test_resumed_weights_equal_uninterrupted(runs):
    full, resumed = runs["full"], runs["resumed"]
    assert resumed["step"] == full["step"] == EPOCHS * STEPS_PER_EPOCH and resumed["epoch"] == EPOCHS
    assert full["model"].keys() == resumed["model"].keys()
    different = [k for k in full["model"] if not torch.equal(full["model"][k], resumed["model"][k])]
    assert not different, f"tensors differ after resume: {different}"
    assert any(k.startswith("pns.") for k in full["model"])  # the PnS parameters are part of it
    # Adam moments and step counts too, and the schedule.
    fo, ro = full["optimizer"]["state"], resumed["optimizer"]["state"]
    assert fo.keys() == ro.keys()
    for i in fo:
        for name, value in fo[i].items():
            assert torch.equal(value, ro[i][name]), (i, name)
    assert full["scheduler"] == resumed["scheduler"]


def test_resumed_logs_and_metrics_equal_uninterrupted(runs):
    full, resumed = runs["full"]["history"], runs["resumed"]["history"]
    assert len(full) == len(resumed) == EPOCHS

    def strip(row):
        return {k: v for k, v in row.items() if k not in TIMING_KEYS}

    # The interrupted epoch's logged loss covers the steps before the kill too (sums in the checkpoint).
    assert [strip(r) for r in full] == [strip(r) for r in resumed]
    # a 4-mode model reports K = 4 (not a minADE_20 that would be a best of 4)
    assert "eval_minADE_4" in full[-1] and full[-1]["eval_minADE_4"] == full[-1]["eval_minADE_4"]  # not NaN


def test_resume_from_another_configuration_is_a_clear_error(runs, capsys):
    _, killed = runs["dirs"]
    before = (killed / "last.pt").read_bytes()
    capsys.readouterr()
    assert main(train_args(killed, "--resume", "--no-pns")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pns: error: ") and "\n" not in err
    assert "last.pt" in err and "GATraj+PnS (checkpoint) vs GATraj (this run)" in err and "PnS on" in err
    assert main(train_args(killed, "--resume", "--hidden-dim", "24")) == 2
    err = capsys.readouterr().err
    assert "kwargs.hidden_dim: 16 (checkpoint) vs 24 (this run)" in err
    assert (killed / "last.pt").read_bytes() == before  # nothing was overwritten
