"""`pns train` under torchrun: 2 CPU processes with gloo, DistributedDataParallel, rank-0-only output.

One real 2-process run (`python -m torch.distributed.run --nproc_per_node 2 tests/launchers/pns_train.py
train ...`, i.e. the `pns` command line plus probes that dump each rank's weight hash) on the
generated world, whose test split (9 scenes, batch 4) gives the two ranks evaluation shards of
different sizes (2 batches and 1). Then: both ranks hold identical weights (PnS included), equal to
the checkpoint; the metrics of the 2-rank evaluation equal a single-process `pns eval` of that
checkpoint; the logged training loss is the mean over both ranks' steps. The remaining checks
(sharding, device and backend choice) run in this process.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pns_plugin.apps.cli import main
from pns_plugin.data.registry import build_loader
from pns_plugin.data.samplers import EvalShardSampler, SceneBatchSampler
from pns_plugin.data.spec import DataSpec
from pns_plugin.engine.checkpoint import load_checkpoint_file

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "launchers"))
from pns_train import state_hash  # noqa: E402

EPOCHS, STEPS = 2, 3
TRAIN_ARGS = ["train", "--dataset", "world", "--world-scenes", "45", "--batch-size", "4", "--hidden-dim", "16",
              "--num-modes", "4", "--epochs", str(EPOCHS), "--max-steps-per-epoch", str(STEPS), "--seed", "1",
              "--device", "cpu", "--no-progress"]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("ddp")
    out, probes = base / "run", base / "probes"
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", PNS_TEST_THREADS="1", PNS_TEST_PROBE_DIR=str(probes), PNS_TEST_DIST_CHECKS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", "2",
           "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
           str(ROOT / "tests" / "launchers" / "pns_train.py"), *TRAIN_ARGS, "--out", str(out)]
    proc = subprocess.run(cmd, cwd=base, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    ranks = [json.loads((probes / f"rank{r}.json").read_text()) for r in (0, 1)]
    reduces = [json.loads((probes / f"reduce{r}.json").read_text()) for r in (0, 1)]
    return {"out": out, "stdout": proc.stdout, "ranks": ranks, "reduces": reduces, "base": base}


def test_rank0_alone_writes_and_reports(ddp_run):
    out = ddp_run["out"]
    assert sorted(p.name for p in out.iterdir()) == ["eval_test.json", "last.pt", "metrics.csv", "metrics.json"]
    assert ddp_run["stdout"].count("GATraj+PnS on world") == 1  # one report, from rank 0
    payload = load_checkpoint_file(out / "last.pt")
    assert payload["world_size"] == 2 and payload["epoch"] == EPOCHS and payload["step"] == EPOCHS * STEPS
    card = json.loads((out / "eval_test.json").read_text())["protocol_card"]
    assert card["world_size"] == 2


def test_both_ranks_hold_identical_weights(ddp_run):
    r0, r1 = ddp_run["ranks"]
    assert (r0["rank"], r1["rank"]) == (0, 1) and r0["world_size"] == r1["world_size"] == 2
    assert r0["step"] == r1["step"] == EPOCHS * STEPS
    assert r0["state_sha256"] == r1["state_sha256"]
    assert r0["num_pns_tensors"] > 0 and r0["pns_sha256"] == r1["pns_sha256"]  # PnS synchronised too
    saved = load_checkpoint_file(ddp_run["out"] / "last.pt")["model"]
    assert state_hash(saved) == r0["state_sha256"]


def test_ranks_saw_different_data(ddp_run):
    r0, r1 = ddp_run["ranks"]
    losses0 = [s["loss"] for s in r0["step_losses"]]
    losses1 = [s["loss"] for s in r1["step_losses"]]
    assert len(losses0) == len(losses1) == EPOCHS * STEPS  # every rank took the same number of steps
    assert losses0 != losses1


def test_logged_training_loss_is_reduced_over_ranks(ddp_run):
    history = json.loads((ddp_run["out"] / "metrics.json").read_text())
    steps = ddp_run["ranks"][0]["step_losses"] + ddp_run["ranks"][1]["step_losses"]
    for epoch, row in enumerate(history):
        mine = [s["loss"] for s in steps if s["epoch"] == epoch]
        assert len(mine) == 2 * STEPS
        assert row["loss"] == pytest.approx(sum(mine) / len(mine), rel=1e-12)


def test_metrics_equal_single_process_eval(ddp_run, capsys):
    out = ddp_run["out"]
    ddp_metrics = json.loads((out / "eval_test.json").read_text())["metrics"]
    single_path = ddp_run["base"] / "single_eval.json"
    assert main(["eval", str(out / "last.pt"), "--device", "cpu", "--out", str(single_path)]) == 0
    single = json.loads(single_path.read_text())["metrics"]
    assert set(ddp_metrics) == set(single)
    assert ddp_metrics["num_agents"] == single["num_agents"] > 0
    for key, value in single.items():
        assert math.isfinite(value), key
        # The shards batch the scenes differently from a single process ([0, 2, 4, 6], [8] and [1, 3, 5, 7]
        # against [0-3], [4-7], [8]): float32 kernels over other row counts round differently, by about
        # 1e-7 of each agent's error (measured: at most a few 1e-9 relative on these means).
        assert ddp_metrics[key] == pytest.approx(value, rel=1e-5, abs=1e-9), key


def test_metrics_are_sums_over_the_shards_not_means_of_means(ddp_run):
    """One process over exactly the ranks' batches gives the 2-rank numbers up to float64 summation order."""
    import itertools

    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.evaluation import evaluate
    from pns_plugin.engine.models import ModelSpec, build_model

    payload = load_checkpoint_file(ddp_run["out"] / "last.pt")
    model = build_model(ModelSpec.from_dict(payload["model_spec"]))
    model.load_state_dict(payload["model"])
    spec = DataSpec.from_dict(payload["data_spec"])
    shards = [build_loader(spec, "test", train=False, rank=r, world_size=2, progress=False) for r in (0, 1)]
    together = evaluate(model, itertools.chain(*shards), (4, 1))  # the run's K: its 4 modes and 1
    ddp_metrics = json.loads((ddp_run["out"] / "eval_test.json").read_text())["metrics"]
    assert set(together) == set(ddp_metrics)
    for key, value in together.items():
        assert ddp_metrics[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    per_shard = [evaluate(model, loader, (4, 1)) for loader in shards]
    assert per_shard[0]["num_agents"] != per_shard[1]["num_agents"]
    mean_of_means = (per_shard[0]["minADE_4"] + per_shard[1]["minADE_4"]) / 2
    assert ddp_metrics["minADE_4"] != pytest.approx(mean_of_means, rel=1e-9)


def test_reduce_with_an_empty_rank(ddp_run):
    for r in ddp_run["reduces"]:
        assert r["sums"] == {"minADE_20": 6.0, "pns_top1_acc": 2.0}
        assert r["counts"] == {"minADE_20": 3, "pns_top1_acc": 4}


# ------------------------------------------------------------------ in-process checks of the pieces
@pytest.mark.parametrize("world", [1, 2, 3, 4])
def test_eval_shards_cover_every_item_once(world):
    for n in range(0, 23):
        seen = []
        for rank in range(world):
            batches = list(EvalShardSampler(n, 4, rank, world))
            assert len(batches) == len(EvalShardSampler(n, 4, rank, world))
            seen += [i for b in batches for i in b]
        assert sorted(seen) == list(range(n))


def test_train_sampler_agrees_on_batches_and_reshuffles():
    n, world = 45, 2
    orders = {}
    for epoch in (0, 1):
        per_rank = []
        for rank in range(world):
            sampler = SceneBatchSampler(n, 4, shuffle=True, seed=1, num_replicas=world, rank=rank)
            sampler.set_epoch(epoch)
            per_rank.append(list(sampler))
        assert len(per_rank[0]) == len(per_rank[1]) == math.ceil(math.ceil(n / world) / 4)
        flat = [i for batches in per_rank for b in batches for i in b]
        assert set(flat) == set(range(n))  # every scene, once (plus wrap-around padding)
        orders[epoch] = flat
    assert orders[0] != orders[1]  # per-epoch reshuffle


def test_build_loader_shards_by_rank():
    spec = DataSpec("world", None, batch_size=4, world={"num_scenes": 45}, seed=1)
    lengths = [len(build_loader(spec, "train", train=True, rank=r, world_size=2, progress=False)) for r in (0, 1)]
    assert lengths[0] == lengths[1] == 6
    evals = [build_loader(spec, "test", train=False, rank=r, world_size=2, progress=False) for r in (0, 1)]
    assert [len(e) for e in evals] == [2, 1]  # uneven shards: evaluation must not use DDP collectives
    assert sum(len(b.scene_ids) for e in evals for b in e) == len(evals[0].dataset) == 9


def test_device_and_backend_choice(monkeypatch):
    import torch.distributed as dist

    from pns_plugin.engine import distributed, runtime

    monkeypatch.setenv("LOCAL_RANK", "1")
    assert runtime.resolve_device("cuda") == torch.device("cuda", 1)  # each process its own GPU
    assert runtime.resolve_device("cuda:0") == torch.device("cuda", 0)
    assert runtime.resolve_device("cpu") == torch.device("cpu")
    calls = []
    monkeypatch.setattr(dist, "is_initialized", lambda: False)
    monkeypatch.setattr(dist, "init_process_group", lambda backend: calls.append(backend))
    monkeypatch.setattr(dist, "get_rank", lambda: 1)
    monkeypatch.setattr(dist, "get_world_size", lambda: 2)
    monkeypatch.setattr(torch.cuda, "set_device", lambda d: calls.append(str(d)))
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert distributed.init_distributed(torch.device("cuda", 1)) == (1, 2)
    assert calls == ["cuda:1", "nccl"]  # NCCL on CUDA, after selecting this process's GPU
    calls.clear()
    assert distributed.init_distributed(torch.device("cpu")) == (1, 2)
    assert calls == ["gloo"]
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert distributed.init_distributed(torch.device("cpu")) == (0, 1)
