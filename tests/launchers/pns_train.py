"""Test launcher: runs the real ``pns`` command line (``pns_plugin.apps.cli.main``) with test-only probes.

Used by ``tests/test_distributed.py`` (under ``torch.distributed.run``) and ``tests/test_resume.py``
(a plain subprocess that the test kills). The probes are switched on by environment variables and
only wrap methods from the outside; the training code itself is not changed:

``PNS_TEST_PROBE_DIR``
    After ``Trainer.fit`` returns, every rank writes ``rank<r>.json`` there: the sha256 of its full
    ``state_dict`` and of its PnS entries only, its world size, global step and the training loss of
    each of its own steps.
``PNS_TEST_STEP_DELAY``
    Seconds to sleep after every training step (so that a test can SIGKILL the run mid-epoch). It
    only slows the run down; the numbers it computes are unchanged.
``PNS_TEST_DIST_CHECKS=1``
    Before training, initialise the process group and check that ``MetricAccumulator.all_reduce``
    works when one rank has no entries at all (an empty evaluation shard); the result goes to
    ``<probe dir>/reduce<r>.json``. The process group is then reused by ``pns train``.

Usage: ``python tests/launchers/pns_train.py train --dataset world ...`` (any ``pns`` arguments).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

import torch


def state_hash(state: dict) -> str:
    """sha256 over the sorted keys, dtypes, shapes and bytes of a state_dict."""
    h = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        h.update(key.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def _install_probes() -> None:
    from pns_plugin.engine.runtime import unwrap
    from pns_plugin.engine.trainer import Trainer

    probe_dir = os.environ.get("PNS_TEST_PROBE_DIR")
    delay = float(os.environ.get("PNS_TEST_STEP_DELAY", "0") or 0)

    if probe_dir:
        original_fit = Trainer.fit

        def fit(self, *args, **kwargs):
            history = original_fit(self, *args, **kwargs)
            state = unwrap(self.model).state_dict()
            pns = {k: v for k, v in state.items() if k.startswith("pns.")}
            record = {"rank": self.rank, "world_size": self.world_size, "step": self.step,
                      "state_sha256": state_hash(state), "pns_sha256": state_hash(pns), "num_pns_tensors": len(pns),
                      "step_losses": getattr(self, "_probe_losses", [])}
            Path(probe_dir).mkdir(parents=True, exist_ok=True)
            (Path(probe_dir) / f"rank{self.rank}.json").write_text(json.dumps(record))
            return history

        Trainer.fit = fit

    if probe_dir or delay > 0:
        original_step = Trainer.train_step

        def train_step(self, batch):
            row = original_step(self, batch)
            if not hasattr(self, "_probe_losses"):
                self._probe_losses = []
            self._probe_losses.append({"epoch": self.epoch, "step": self.step, "loss": row["loss"]})
            if delay > 0:
                time.sleep(delay)
            return row

        Trainer.train_step = train_step


def _distributed_checks() -> None:
    from pns_plugin.engine.distributed import init_distributed
    from pns_plugin.engine.metrics import MetricAccumulator

    rank, world = init_distributed(torch.device("cpu"))
    acc = MetricAccumulator()
    if rank == 0:  # every other rank holds nothing, like an empty evaluation shard
        acc.update("minADE_20", torch.tensor([1.0, 2.0, 3.0]))
        acc.add("pns_top1_acc", 2, 4)
    acc.all_reduce()
    result = {"rank": rank, "world_size": world, "sums": acc.sums, "counts": acc.counts}
    probe_dir = Path(os.environ["PNS_TEST_PROBE_DIR"])
    probe_dir.mkdir(parents=True, exist_ok=True)
    (probe_dir / f"reduce{rank}.json").write_text(json.dumps(result))


def main(argv: list[str]) -> int:
    torch.set_num_threads(int(os.environ.get("PNS_TEST_THREADS", "1")))
    _install_probes()
    own_group = os.environ.get("PNS_TEST_DIST_CHECKS") == "1" and int(os.environ.get("WORLD_SIZE", "1")) > 1
    if own_group:
        _distributed_checks()
    from pns_plugin.apps.cli import main as pns_main

    code = pns_main(argv)
    if own_group:
        from pns_plugin.engine.distributed import cleanup_distributed

        cleanup_distributed()
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
