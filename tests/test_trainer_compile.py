"""``TrainConfig.compile`` (``pns train --compile``): the Trainer's training forward runs through ``torch.compile``.

Checked on a tiny GATraj+PnS (dropout off, so eager and compiled draw no random numbers that could
differ): the compiled steps give the same losses as eager steps over batches of different sizes (a
recompilation with dynamic shapes), the first step the same gradients after clipping (a compiled
backward can hand one tensor to two parameters: the Trainer unshares them before the in-place clip),
and checkpoints keep the eager module's keys.
Skipped where inductor has no C++ compiler to build its CPU kernels.
"""

from __future__ import annotations

import os
import shutil

import pytest
import torch
from pns_backbones.gatraj import GATraj

import pns_plugin
from pns_plugin.data.types import SceneBatch
from pns_plugin.engine.checkpoint import load_checkpoint_file
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.trainer import Trainer

_CXX = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")
pytestmark = pytest.mark.skipif(not (hasattr(torch, "compile") and _CXX),
                                reason="torch.compile's inductor backend needs a C++ compiler on the CPU (none found)")


def _batches():
    g = torch.Generator().manual_seed(0)
    out = []
    for counts in ((3, 2, 4), (5, 1, 2, 3), (2, 6)):
        n = sum(counts)
        start = torch.randn(n, 1, 2, generator=g) * 4
        pos = start + (torch.randn(n, 1, 2, generator=g) * 0.5 + torch.randn(n, 20, 2, generator=g) * 0.05).cumsum(1)
        out.append(SceneBatch(pos, torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(counts)),
                              len(counts), obs_len=8))
    return out


def _trainer(compile_: bool) -> Trainer:
    torch.manual_seed(0)
    model = GATraj(hidden_dim=16, num_heads=2, encoder_layers=1, num_modes=3, dropout=0.0)
    pns_plugin.attach(model)
    return Trainer(model, TrainConfig.gatraj(epochs=1, device="cpu", progress=False, compile=compile_))


def test_compiled_training_steps_equal_eager_steps(tmp_path):
    eager, compiled = _trainer(False), _trainer(True)
    assert compiled.step_net is not compiled.net and eager.step_net is eager.net
    for k, batch in enumerate(_batches()):
        a, b = eager.train_step(batch), compiled.train_step(batch)
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4, abs=1e-5)
        assert b["pns_loss"] == pytest.approx(a["pns_loss"], rel=1e-4, abs=1e-5)
        if k == 0:  # the first step's gradients (later parameters drift apart by Adam's sign-like
            # update of gradients that are zero up to rounding)
            grads = [(n, p.grad, q.grad) for (n, p), q in zip(eager.model.named_parameters(),
                                                               compiled.model.parameters())]
            scale = max(float(g.abs().max()) for _, g, _ in grads if g is not None)
            for name, g, h in grads:
                torch.testing.assert_close(h, g, rtol=1e-3, atol=1e-5 * scale, msg=name)
    compiled.out_path = tmp_path
    payload = load_checkpoint_file(compiled.save())
    assert set(payload["model"]) == set(eager.model.state_dict())  # no "_orig_mod." prefixes
