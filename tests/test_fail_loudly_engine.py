"""Issue 35, engine and CLI: no silent wrong number, one-line errors for bad values, specs checked before
anything is built, one run per folder, ``pns eval`` never replaces a training's card, strict resume.

Every case runs the way a careless user would (the CLI in-process through ``pns_plugin.apps.cli.main``, or
the Python API) and checks the outcome against a hand-worked or brute-force answer.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from pns_plugin.apps.cli import main
from pns_plugin.core.errors import ConfigError, InputError, NumericalError
from pns_plugin.data.types import SceneBatch
from pns_plugin.engine.checkpoint import CheckpointError, load_checkpoint_file, save_checkpoint
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.evaluation import check_ks, default_ks, evaluate
from pns_plugin.engine.metrics import displacement_errors
from pns_plugin.engine.models import ModelSpec, build_model
from pns_plugin.engine.spec_checks import (
    PARAMETER_CEILING,
    checked_checkpoint_specs,
    estimate_parameters,
    estimate_world_bytes,
)
from pns_plugin.engine.trainer import Trainer
from pns_plugin.utils.run_lock import LOCK_NAME, RunLockedError, acquire_run_lock, run_lock

ROOT = Path(__file__).resolve().parents[1]
TINY_WORLD = {"dataset": "world", "subset": None, "batch_size": 4, "world": {"num_scenes": 6}, "eval_scenes": 4}
TINY_GATRAJ = {"backbone": "gatraj", "kwargs": {"hidden_dim": 16, "num_modes": 4}, "pns": None}


def one_error_line(capsys) -> str:
    """The single stderr line of a failed command (no traceback, nothing else)."""
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pns: error: "), err
    return lines[0]


def tiny_checkpoint(path: Path, model_spec=None, data_spec=None, nan: bool = False, **extra) -> Path:
    """A ``pns train``-shaped checkpoint of a real (untrained) model; ``nan``: every float weight NaN."""
    model_spec = TINY_GATRAJ if model_spec is None else model_spec
    torch.manual_seed(0)
    state = build_model(ModelSpec.from_dict(model_spec)).state_dict()
    if nan:
        state = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in state.items()}
    payload = {"model": state, "model_spec": model_spec, "data_spec": data_spec or TINY_WORLD, "epoch": 1, **extra}
    return save_checkpoint(path, payload)


TRAIN = ["train", "--dataset", "world", "--world-scenes", "6", "--batch-size", "4", "--hidden-dim", "16",
         "--num-modes", "4", "--epochs", "1", "--max-steps-per-epoch", "1", "--device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One finished 1-epoch run (`pns train`), its folder and its training card's bytes."""
    out = tmp_path_factory.mktemp("run") / "run"
    assert main([*TRAIN, "--out", str(out)]) == 0
    return out


# ============================================================================ 1. no silent wrong number
def test_a_nan_is_never_a_hit():
    target = torch.zeros(2, 3, 2)
    modes = torch.zeros(2, 1, 3, 2)
    modes[0, 0, 1] = float("nan")  # agent 0: a NaN at one step; agent 1: exact (error 0)
    err = displacement_errors(modes, target, miss_threshold=2.0)
    assert err["miss_fde"].tolist() == [0.0, 0.0]  # agent 0's final step is finite: FDE 0, a hit
    modes[0, 0, 2] = float("nan")  # now its final step too
    err = displacement_errors(modes, target, miss_threshold=2.0)
    assert err["miss_fde"].tolist() == [1.0, 0.0] and err["miss_max"].tolist() == [1.0, 0.0]
    far = torch.full((1, 1, 3, 2), 3.0)  # finite: ~(x <= t) is x > t (|(3, 3)| = 4.24 > 2)
    assert displacement_errors(far, torch.zeros(1, 3, 2))["miss_fde"].tolist() == [1.0]


class FixedModes(nn.Module):
    """A scene model with fixed predictions: every agent predicts ``loc`` (``[N, M, T, 2]``), targets ``target``."""

    def __init__(self, loc: torch.Tensor, target: torch.Tensor) -> None:
        super().__init__()
        self.loc, self.target = loc, target

    def forward(self, batch):
        n, m = self.loc.shape[:2]
        return {"loc": self.loc, "pi": torch.zeros(n, m), "target": self.target, "target_mask": None,
                "scene": batch.batch}


def scene_batch(n: int, t: int = 3) -> SceneBatch:
    return SceneBatch(positions=torch.zeros(n, 2 + t, 2), batch=torch.zeros(n, dtype=torch.long), num_scenes=1,
                      obs_len=2, scene_ids=["scene-A"])


def test_evaluate_refuses_nonfinite_predictions_naming_count_and_first_sample():
    loc = torch.zeros(3, 2, 3, 2)
    loc[1, 0, 0] = float("nan")
    loc[2, 1, 2, 1] = float("inf")
    model = FixedModes(loc, torch.zeros(3, 3, 2))
    with pytest.raises(NumericalError, match=r"2 of 3 targets have non-finite predictions \(3 NaN/inf values in "
                                             r"loc/pi; first: scene 'scene-A' agent 1\)"):
        evaluate(model, [scene_batch(3)], ks=(2, 1))


def test_nonfinite_as_miss_counts_them_as_misses_and_leaves_them_out_of_the_means():
    # agents 0, 1 finite with final errors 1 and 3 (one mode); agent 2 NaN
    loc = torch.zeros(3, 1, 3, 2)
    loc[0, 0, :, 0] = 1.0
    loc[1, 0, :, 0] = 3.0
    loc[2] = float("nan")
    m = evaluate(FixedModes(loc, torch.zeros(3, 3, 2)), [scene_batch(3)], ks=(1,), nonfinite_as_miss=True)
    assert m["num_nonfinite"] == 1 and m["num_agents"] == 3
    assert m["minFDE_1"] == pytest.approx((1.0 + 3.0) / 2)  # the finite targets only
    assert m["MR_1"] == pytest.approx(2 / 3)  # agent 1 (3 m > 2 m) and the NaN one, of 3
    assert m["MRmax_1"] == pytest.approx(2 / 3)


def test_pns_eval_of_a_nan_checkpoint_is_an_error(tmp_path, capsys):
    ckpt = tiny_checkpoint(tmp_path / "nan.pt", nan=True)
    assert main(["eval", str(ckpt), "--device", "cpu"]) == 2
    line = one_error_line(capsys)
    assert re.search(r"(\d+) of \1 targets have non-finite predictions \(\d+ NaN/inf values in loc/pi; first: "
                     r"scene '.+' agent 0\)", line), line
    assert "--nonfinite-as-miss" in line
    assert not list(tmp_path.glob("eval_*.json"))  # nothing written


def test_pns_eval_nonfinite_as_miss_says_so_in_output_and_card(tmp_path, capsys):
    ckpt = tiny_checkpoint(tmp_path / "nan.pt", nan=True)
    assert main(["eval", str(ckpt), "--device", "cpu", "--nonfinite-as-miss", "--out", str(tmp_path / "e.json")]) == 0
    printed = capsys.readouterr().out
    saved = json.loads((tmp_path / "e.json").read_text())
    n = saved["metrics"]["num_agents"]
    assert f"non-finite predictions: {int(n)} of {int(n)} targets, counted as misses" in printed
    assert saved["metrics"]["num_nonfinite"] == n and saved["metrics"]["MR_4"] == 1.0
    assert saved["protocol_card"]["nonfinite_predictions"]["targets"] == n


class NaNLossModel(nn.Module):
    """Loss ``w²`` at every step but the second, NaN there."""

    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.ones(()))
        self.calls = 0

    def forward(self, batch):
        self.calls += 1
        loss = self.w ** 2 if self.calls != 2 else self.w * float("nan")
        return {"loss": loss, "target": torch.zeros(1, 1, 2)}


class IdBatch:
    def __init__(self, name: str) -> None:
        self.sample_ids = [name, name + "-b"]

    def to(self, device):
        return self


def test_a_nonfinite_training_loss_names_epoch_batch_step_and_first_sample():
    cfg = TrainConfig(epochs=2, lr=1e-3, device="cpu", progress=False)
    trainer = Trainer(NaNLossModel(), cfg)
    with pytest.raises(NumericalError, match=r"non-finite training loss nan in epoch 1 of 2, batch 2 of the epoch "
                                             r"\(global step 2\), first sample 's1'"):
        trainer.fit([IdBatch("s0"), IdBatch("s1"), IdBatch("s2")])


def test_k_is_checked_against_the_model_modes():
    assert check_ks((4, 1), 4) == (4, 1)
    for bad, message in (((5, 1), "K = 5 is more than the model's 4 modes"), ((0,), "integer >= 1"),
                         ((), "at least one K"), ((1.5,), "integer >= 1")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            check_ks(bad, 4)
    model = FixedModes(torch.zeros(2, 4, 3, 2), torch.zeros(2, 3, 2))
    with pytest.raises(InputError, match="K = 20 is more than the model's 4 modes"):
        evaluate(model, [scene_batch(2)], ks=(20, 1))
    assert "minADE_20" in evaluate(model, [scene_batch(2)], ks=(20,), allow_fewer_modes=True)  # the baselines
    # a 4-mode GATraj reports K = 4 and 1 by default, not a minADE_20 that is a best of 4
    assert default_ks(ModelSpec("gatraj", {"num_modes": 4})) == (4, 1)
    assert default_ks(ModelSpec("gatraj", {})) == (20, 1)


@pytest.mark.parametrize("k", ["500", "0"])
def test_pns_eval_bad_k_is_one_line(tmp_path, capsys, k):
    ckpt = tiny_checkpoint(tmp_path / "m.pt")
    assert main(["eval", str(ckpt), "--k", k, "1", "--device", "cpu"]) == 2
    line = one_error_line(capsys)
    assert "--k:" in line and ("more than the model's 4 modes" if k == "500" else "integer >= 1") in line


def test_run_training_checks_ks_before_training(tmp_path):
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.run import run_training

    data = DataSpec.from_dict(TINY_WORLD)
    cfg = TrainConfig(epochs=1, device="cpu", progress=False)
    with pytest.raises(ConfigError, match=r"ks: K = 20 is more than the model's 4 modes"):
        run_training(data, ModelSpec.from_dict(TINY_GATRAJ), cfg, tmp_path / "run", ks=(20, 1))
    assert not (tmp_path / "run").exists()  # nothing trained, nothing written


# ============================================================================ 2. bad CLI values
TRAIN_CASES = [
    (["--num-modes", "0"], "num_modes must be an integer in [1, 10000], got 0"),
    (["--hidden-dim", "0"], "hidden_dim must be an integer in [1, 65536], got 0"),
    (["--epochs", "-1"], "TrainConfig.epochs"),
    (["--batch-size", "0"], "batch size must be >= 1"),
    (["--lr", "nan"], "TrainConfig.lr must be a finite number > 0, got nan"),
    (["--lr", "0"], "TrainConfig.lr"),
    (["--lr", "inf"], "TrainConfig.lr"),
    (["--eta-min", "nan"], "TrainConfig.eta_min"),
    (["--weight-decay", "nan"], "TrainConfig.weight_decay"),
    (["--clip", "inf"], "TrainConfig.clip"),
    (["--threads", "0"], "TrainConfig.threads"),
    (["--max-steps-per-epoch", "0"], "TrainConfig.max_steps_per_epoch"),
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--top-k", "0"], "PnSConfig.top_k"),
    (["--lam", "nan"], "PnSConfig.loss_weight"),
    (["--max-distance", "nan"], "PnSConfig.max_distance"),
    (["--fov-deg", "0"], "PnSConfig.field_of_view"),
    (["--num-workers", "-1"], "--num-workers must be >= 0"),
    (["--min-agents", "0"], "--min-agents must be >= 1"),
    (["--world-scenes", "1000000000"], "data_spec.world.num_scenes = 1000000000"),
    (["--resume", "--resume-if-present"], "not both"),
]


@pytest.mark.parametrize("argv, field", TRAIN_CASES, ids=[" ".join(a) for a, _ in TRAIN_CASES])
def test_pns_train_bad_values_are_one_line_errors(argv, field, tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*TRAIN, *argv, "--out", str(out)]) == 2  # argparse: the later value of a flag wins
    assert field in one_error_line(capsys)
    assert not out.exists()  # refused before anything was written


DEMO_CASES = [(["--hidden-dim", "0"], "DemoConfig.hidden_dim"), (["--epochs", "0"], "DemoConfig.epochs"),
              (["--scenes", "0"], "DemoConfig.scenes"), (["--loss-weight", "nan"], "DemoConfig.loss_weight"),
              (["--seed", "-1"], "DemoConfig.seed"), (["--threads", "0"], "DemoConfig.threads")]


@pytest.mark.parametrize("argv, field", DEMO_CASES, ids=[" ".join(a) for a, _ in DEMO_CASES])
def test_pns_demo_bad_values_are_one_line_errors(argv, field, tmp_path, capsys):
    assert main(["demo", "--quick", "--sequential", "--no-progress", "--out", str(tmp_path / "d"), *argv]) == 2
    assert field in one_error_line(capsys)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("argv, field", [(["--k", "0"], "--k"), (["--batch-size", "0"], "--batch-size"),
                                         (["--seed", "-1"], "--seed"), (["--num-workers", "-2"], "--num-workers")])
def test_pns_baselines_bad_values_are_one_line_errors(argv, field, capsys):
    assert main(["baselines", "--dataset", "world", "--no-progress", *argv]) == 2
    assert field in one_error_line(capsys)


def test_config_dataclasses_refuse_bad_values_from_the_python_api():
    from pns_plugin.core.config import PnSConfig

    for bad in ({"lr": float("nan")}, {"eta_min": float("inf")}, {"seed": -3}, {"clip": float("nan")},
                {"weight_decay": -1.0}):
        with pytest.raises(ConfigError, match=f"TrainConfig.{next(iter(bad))}"):
            TrainConfig(**bad)
    for bad in ({"loss_weight": float("nan")}, {"hidden_dim": 0}, {"label_max_distance": float("inf")},
                {"top_k": 10**9}, {"dropout": float("nan")}):
        with pytest.raises(ConfigError, match=f"PnSConfig.{next(iter(bad))}"):
            PnSConfig(**bad)
    with pytest.raises(ConfigError, match="gatraj argument neighbor_threshold must be a finite number"):
        build_model(ModelSpec("gatraj", {"neighbor_threshold": float("nan")}))
    with pytest.raises(ConfigError, match="laformer argument use_map must be true or false"):
        build_model(ModelSpec("laformer", {"use_map": "yes"}))


# ============================================================================ 3. checkpoint specs
def test_parameter_estimate_equals_the_built_model():
    from pns_plugin.core.config import PnSConfig

    for spec in (ModelSpec("gatraj", {"hidden_dim": 16, "num_modes": 3}, PnSConfig.paper(top_k=3).to_dict()),
                 ModelSpec("laformer", {"hidden_dim": 32, "num_modes": 2, "use_map": True, "lane_heads": 8}, None)):
        built = sum(p.numel() for p in build_model(spec).parameters())  # brute force: allocate and count
        assert estimate_parameters(spec) == built


def test_world_memory_estimate_bounds_the_generator():
    import tracemalloc

    from pns_plugin.data.spec import DataSpec
    from pns_plugin.data.world.entries import world_split

    data = DataSpec("world", None, world={"num_scenes": 30}, eval_scenes=6)
    tracemalloc.start()
    world_split(data, "train")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < estimate_world_bytes(data)


BAD_SPECS = [
    ("top_k", {**TINY_GATRAJ, "pns": {"top_k": 10**9}}, None, False, r"model_spec\.pns is invalid: PnSConfig\.top_k"),
    ("num_scenes", None, {**TINY_WORLD, "world": {"num_scenes": 10**9}}, False,
     r"data_spec\.world\.num_scenes = 1000000000 .*the generated world would need about"),
    ("no model key", None, None, True, r"model is missing: the checkpoint holds no weights"),
    ("model_spec list", [1, 2], None, False, r"model_spec must be a dict, got a list"),
    ("ceiling", {"backbone": "gatraj", "kwargs": {"hidden_dim": 256}, "pns": {"top_k": 1024, "aggregation": "concat",
     "fusion": "concat", "step_embedding": False}}, None, False,
     r"model GATraj\+PnS would have [\d,]+ parameters \(.*pns\.top_k = 1024\).*above the ceiling of "
     + f"{PARAMETER_CEILING:,}"),
    ("hidden_dim", {**TINY_GATRAJ, "kwargs": {"hidden_dim": 10**12}}, None, False, r"model_spec\.kwargs is invalid"),
    ("world field", None, {**TINY_WORLD, "world": {"num_scenes": "many"}}, False, r"data_spec\.world is invalid"),
]


def _bad_checkpoint(path: Path, model_spec, data_spec, drop_model: bool) -> Path:
    payload = {"model": {"w": torch.zeros(1)}, "model_spec": model_spec if model_spec is not None else TINY_GATRAJ,
               "data_spec": data_spec or TINY_WORLD, "epoch": 1}
    if drop_model:
        del payload["model"]
    return save_checkpoint(path, payload)


@pytest.mark.parametrize("name, model_spec, data_spec, drop_model, message", BAD_SPECS, ids=[c[0] for c in BAD_SPECS])
def test_bad_checkpoint_specs_are_refused_before_anything_is_built(name, model_spec, data_spec, drop_model, message,
                                                                  tmp_path, capsys, monkeypatch):
    import pns_plugin.engine.models as models

    ckpt = _bad_checkpoint(tmp_path / "bad.pt", model_spec, data_spec, drop_model)
    built, real = [], models.build_model

    def spy(spec):  # records every model built with real storage (the size estimate builds on "meta")
        model = real(spec)
        if any(p.device.type != "meta" for p in model.parameters()):
            built.append(spec)
        return model

    monkeypatch.setattr(models, "build_model", spy)
    import pns_plugin.data.registry as registry

    monkeypatch.setattr(registry, "build_loader", lambda *a, **k: built.append("a world or a dataset"))
    assert main(["eval", str(ckpt), "--device", "cpu"]) == 2
    line = one_error_line(capsys)
    assert str(ckpt) in line and re.search(message, line), line
    with pytest.raises(CheckpointError, match=message):
        checked_checkpoint_specs(ckpt, load_checkpoint_file(ckpt))
    assert not built


def test_the_python_loaders_and_interventions_check_specs(tmp_path, capsys):
    from pns_plugin.apps.plot_sample import load_model

    ckpt = _bad_checkpoint(tmp_path / "bad.pt", {**TINY_GATRAJ, "pns": {"top_k": 10**9}}, None, False)
    with pytest.raises(CheckpointError, match=r"bad\.pt: model_spec\.pns is invalid"):
        load_model(ckpt)
    assert main(["interventions", str(ckpt), "--device", "cpu"]) == 2
    assert "model_spec.pns is invalid" in one_error_line(capsys)
    assert main(["plot-sample", "--checkpoint", str(ckpt), "--out", str(tmp_path / "p.png")]) == 2
    assert "model_spec.pns is invalid" in one_error_line(capsys)


def test_resume_refuses_an_incomplete_training_state(tmp_path, capsys, trained):
    run = tmp_path / "run"
    run.mkdir()
    payload = load_checkpoint_file(trained / "last.pt")
    payload.pop("format_version")
    del payload["optimizer"]
    save_checkpoint(run / "last.pt", payload)
    assert main([*TRAIN, "--out", str(run), "--resume"]) == 2
    assert re.search(r"last\.pt: optimizer is missing", one_error_line(capsys))


# ============================================================================ 4. one run per folder
def _holder(folder: Path, seconds: float = 60.0) -> subprocess.Popen:
    """Another process holding ``folder``'s lock through :mod:`pns_plugin.utils.run_lock` (imported without
    the package's ``__init__``, which loads torch, so that it starts at once)."""
    code = ("import sys, time, types; pkg = types.ModuleType('pns_plugin'); pkg.__path__ = [sys.argv[2]]; "
            "sys.modules['pns_plugin'] = pkg; from pns_plugin.utils.run_lock import acquire_run_lock; "
            f"acquire_run_lock(sys.argv[1], command='holder'); print('locked', flush=True); time.sleep({seconds})")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder), str(ROOT / "pns_plugin")],
                            stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"locked"
    return proc


def test_a_second_process_is_refused_naming_the_holder(tmp_path, capsys):
    proc = _holder(tmp_path / "run")
    try:
        with pytest.raises(RunLockedError, match=f"in use by PID {proc.pid} on host .+ \\(since "):
            acquire_run_lock(tmp_path / "run")
        assert main([*TRAIN, "--out", str(tmp_path / "run")]) == 2
        line = one_error_line(capsys)
        assert f"run folder {tmp_path / 'run'} is in use by PID {proc.pid}" in line
        assert not (tmp_path / "run" / "last.pt").exists()
        assert main(["demo", "--quick", "--sequential", "--no-progress", "--out", str(tmp_path / "run")]) == 2
        assert f"in use by PID {proc.pid}" in one_error_line(capsys)
    finally:
        proc.kill()
        proc.wait()


def test_a_dead_holders_lock_is_taken_over_with_a_notice(tmp_path, capsys):
    proc = _holder(tmp_path / "run")
    os.kill(proc.pid, signal.SIGKILL)  # the kernel drops its flock; its lock file stays behind
    proc.wait()
    assert json.loads((tmp_path / "run" / LOCK_NAME).read_text())["pid"] == proc.pid
    with run_lock(tmp_path / "run") as lock:
        assert lock.took_over["pid"] == proc.pid
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("pns: notice: taking over the lock") and str(proc.pid) in err[0]
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert list((tmp_path / "run").iterdir()) == []  # released: the lock file is gone


def test_the_lock_is_released_on_an_exception(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    with pytest.raises(ZeroDivisionError):
        with run_lock(tmp_path / "run"):
            assert (tmp_path / "run" / LOCK_NAME).is_file()
            1 / 0  # noqa: B018
    assert list((tmp_path / "run").iterdir()) == []  # the folder existed before: kept, empty
    with run_lock(tmp_path / "run") as lock:
        assert lock.took_over is None
    assert capsys.readouterr().err == ""


def test_an_in_process_holder_blocks_pns_train(tmp_path, capsys):
    with run_lock(tmp_path / "run"):
        assert main([*TRAIN, "--out", str(tmp_path / "run")]) == 2
        assert f"in use by PID {os.getpid()}" in one_error_line(capsys)


# ============================================================================ 5. pns eval never replaces a card
def test_pns_eval_writes_its_own_file_and_never_a_training_card(trained, capsys):
    card = (trained / "eval_test.json").read_bytes()
    assert main(["eval", str(trained / "last.pt"), "--device", "cpu"]) == 0
    assert f"saved: {trained / 'eval_test_last.json'}" in capsys.readouterr().out
    assert (trained / "eval_test.json").read_bytes() == card
    assert json.loads((trained / "eval_test_last.json").read_text())["protocol_card"]["checkpoint"]
    assert main(["eval", str(trained / "last.pt"), "--device", "cpu", "--out", str(trained / "eval_test.json")]) == 2
    assert "is the card of a training run" in one_error_line(capsys)
    assert main(["eval", str(trained / "last.pt"), "--device", "cpu", "--out", str(trained / "last.pt")]) == 2
    assert "is a checkpoint" in one_error_line(capsys)
    assert (trained / "eval_test.json").read_bytes() == card


# ============================================================================ 6. resume
def test_resume_without_a_checkpoint_is_an_error_and_resume_if_present_starts_fresh(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*TRAIN, "--out", str(out), "--resume"]) == 2
    line = one_error_line(capsys)
    assert f"nothing to resume: {out / 'last.pt'} does not exist" in line
    assert not out.exists()
    assert main([*TRAIN, "--out", str(out), "--resume-if-present"]) == 0
    assert load_checkpoint_file(out / "last.pt")["epoch"] == 1


def test_resume_with_other_optimisation_settings_is_refused_naming_them(trained, capsys):
    before = (trained / "last.pt").read_bytes()
    assert main([*TRAIN, "--epochs", "7", "--lr", "0.5", "--out", str(trained), "--resume"]) == 2
    line = one_error_line(capsys)
    assert "optimisation settings" in line
    assert "epochs: 1 (checkpoint) vs 7 (this run)" in line and "lr: 0.0005 (checkpoint) vs 0.5 (this run)" in line
    assert (trained / "last.pt").read_bytes() == before
    # what cannot change a number may differ: a finished run resumed with another checkpoint interval
    assert main([*TRAIN, "--checkpoint-every-steps", "5", "--out", str(trained), "--resume"]) == 0


def test_resume_differences_ignore_only_the_free_fields():
    from pns_plugin.engine.config import RESUME_FREE_FIELDS, resume_differences

    stored = TrainConfig(device="cpu").to_dict()
    assert resume_differences(stored, TrainConfig(device="cpu", progress=False, eval_every=3,
                                                  checkpoint_every_steps=9)) == []
    assert set(RESUME_FREE_FIELDS) == {"progress", "eval_every", "checkpoint_every_steps"}
    changed = resume_differences(stored, TrainConfig(device="cuda", threads=2, compile=True, clip=None))
    assert [d.split(":")[0] for d in changed] == ["device", "clip", "threads", "compile"]  # field order
    assert resume_differences({k: v for k, v in stored.items() if k != "gamma"}, TrainConfig(device="cpu")) == []

