"""Training recipes: schedules as fractions of the run, validation-based selection and the plateau rule,
moving targets, and bit-identical reruns of one ``pns train`` command.

Everything here is small: a two-parameter fake model for the trainer mechanics, the generated world
for the end-to-end runs (no data root needed).
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import nn

from pns_plugin.apps.cli import main as pns
from pns_plugin.core.errors import ConfigError, PnSError
from pns_plugin.engine.checkpoint import load_checkpoint_file
from pns_plugin.engine.config import LAFORMER_MILESTONES_FRAC, TrainConfig
from pns_plugin.engine.schedules import learning_rate, milestone_positions
from pns_plugin.engine.selection import ValidationSelection, plateau_stop
from pns_plugin.engine.trainer import Trainer


# ------------------------------------------------------------------------------------------ a fake model
@dataclass
class FakeBatch:
    x: torch.Tensor

    def to(self, device):
        return FakeBatch(self.x.to(device))


class FakeModel(nn.Module):
    """``loss = mean((w·x − 1)²)``; records the learning rate each training step ran with."""

    def __init__(self):
        super().__init__()
        self.w = nn.Parameter(torch.tensor([0.5, -0.5]))
        self.trainer: Trainer | None = None
        self.lrs: list[float] = []

    def forward(self, batch):
        if self.training and self.trainer is not None:
            self.lrs.append(self.trainer.optimizer.param_groups[0]["lr"])
        loss = ((batch.x @ self.w - 1.0) ** 2).mean()
        return {"loss": loss, "target": torch.zeros(batch.x.shape[0], 1, 2)}


def fake_loader(steps: int = 5) -> list[FakeBatch]:
    g = torch.Generator().manual_seed(0)
    return [FakeBatch(torch.randn(4, 2, generator=g)) for _ in range(steps)]


class Killed(Exception):
    pass


class KilledLoader(list):
    """The batches of :func:`fake_loader`, raising :class:`Killed` when the global batch ``kill_at`` is reached."""

    def __init__(self, batches, kill_at):
        super().__init__(batches)
        self.kill_at, self.seen = kill_at, 0

    def __iter__(self):
        for batch in super().__iter__():
            if self.seen == self.kill_at:
                raise Killed
            self.seen += 1
            yield batch


def fake_trainer(cfg: TrainConfig, out=None, **kwargs) -> Trainer:
    model = FakeModel()
    trainer = Trainer(model, cfg, out, **kwargs)
    model.trainer = trainer
    return trainer


def cfg_of(**kw) -> TrainConfig:
    return TrainConfig(**{"device": "cpu", "progress": False, "lr": 1e-3, "eta_min": 0.0, **kw})


# ------------------------------------------------------------------------------------------ 1. schedules
def test_cosine_per_step_with_warmup_against_hand_worked_values():
    # 2 epochs x 5 steps = 10 steps; warm-up round(0.2 * 10) = 2 steps; cosine over the other 8.
    cfg = cfg_of(scheduler="cosine", schedule_unit="step", warmup_frac=0.2, epochs=2)
    expected = {0: 1e-3 * 1 / 2, 1: 1e-3, 2: 1e-3, 6: 0.5e-3, 10: 0.0}
    for p, lr in expected.items():
        assert learning_rate(cfg, p, 10) == pytest.approx(lr, rel=1e-12, abs=1e-18), p
    # 4 of 8 after the warm-up: (1 + cos(pi/2)) / 2 = 0.5; 7 of 8 (p = 9): (1 + cos(7pi/8)) / 2
    assert learning_rate(cfg, 9, 10) == pytest.approx(1e-3 * (1 + math.cos(7 * math.pi / 8)) / 2, rel=1e-12)
    # with eta_min the cosine spans [eta_min, lr]
    cfg2 = cfg_of(scheduler="cosine", schedule_unit="step", eta_min=1e-5, epochs=2)
    assert learning_rate(cfg2, 5, 10) == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.5, rel=1e-12)


def test_multistep_fractions_give_the_published_epochs_at_the_published_length():
    cfg = TrainConfig.laformer_scaled(device="cpu")
    assert cfg.milestones == () and cfg.milestones_frac == LAFORMER_MILESTONES_FRAC
    assert milestone_positions(cfg, 50) == (16, 32, 48)  # LAformer's 16/32/48 of 50 epochs
    published = TrainConfig.laformer(device="cpu")
    assert milestone_positions(published, 50) == tuple(published.milestones)
    hand = {0: 1e-3, 15: 1e-3, 16: 3e-4, 31: 3e-4, 32: 9e-5, 47: 9e-5, 48: 2.7e-5, 49: 2.7e-5}
    for p, lr in hand.items():
        assert learning_rate(cfg, p, 50) == pytest.approx(lr, rel=1e-12), p
    # The same rates as torch's MultiStepLR with the published epochs, at every epoch of 50.
    opt = torch.optim.SGD([nn.Parameter(torch.zeros(1))], lr=1e-3)
    torch_sched = torch.optim.lr_scheduler.MultiStepLR(opt, [16, 32, 48], 0.3)
    for epoch in range(50):
        assert learning_rate(cfg, epoch, 50) == pytest.approx(opt.param_groups[0]["lr"], rel=1e-12), epoch
        opt.step()
        torch_sched.step()


def test_multistep_fractions_scale_to_a_short_per_step_run():
    # 3 epochs x 10 steps = 30 steps: milestones round(9.6) = 10, round(19.2) = 19, round(28.8) = 29.
    cfg = TrainConfig.laformer_scaled(device="cpu", epochs=3, schedule_unit="step")
    assert milestone_positions(cfg, 30) == (10, 19, 29)
    for p, lr in {9: 1e-3, 10: 3e-4, 18: 3e-4, 19: 9e-5, 28: 9e-5, 29: 2.7e-5}.items():
        assert learning_rate(cfg, p, 30) == pytest.approx(lr, rel=1e-12), p
    # epoch milestones under a per-step schedule are epochs x steps per epoch
    epochs = cfg_of(scheduler="multistep", milestones=(1, 2), schedule_unit="step", epochs=3)
    assert milestone_positions(epochs, 30, steps_per_epoch=10) == (10, 20)


def test_the_trainer_steps_the_schedule_per_step_and_logs_it():
    cfg = cfg_of(scheduler="cosine", schedule_unit="step", warmup_frac=0.2, epochs=2)
    trainer = fake_trainer(cfg)
    history = trainer.fit(fake_loader(5))
    lrs = trainer.model.lrs
    assert len(lrs) == 10
    assert lrs == pytest.approx([learning_rate(cfg, p, 10) for p in range(10)], rel=1e-12)
    assert history[-1]["lr"] == pytest.approx(0.0, abs=1e-18)  # the rate after the run: eta_min
    # a published per-epoch schedule still uses torch's scheduler, unchanged
    legacy = fake_trainer(cfg_of(scheduler="multistep", milestones=(1,), epochs=2))
    assert isinstance(legacy.scheduler, torch.optim.lr_scheduler.MultiStepLR)


def test_a_per_step_schedule_resumes_bit_exactly_and_its_state_is_weights_only(tmp_path):
    cfg = cfg_of(scheduler="multistep", milestones_frac=(0.3, 0.7), schedule_unit="step", warmup_frac=0.1,
                 epochs=3, checkpoint_every_steps=2)
    full = fake_trainer(cfg, tmp_path / "full")
    full.fit(fake_loader(5))
    killed = fake_trainer(cfg, tmp_path / "half")
    with pytest.raises(Killed):  # killed at the 8th batch: the last checkpoint is step 6, mid-epoch 2
        killed.fit(KilledLoader(fake_loader(5), kill_at=7))
    at_kill = load_checkpoint_file(tmp_path / "half" / "last.pt")
    assert (at_kill["step"], at_kill["step_in_epoch"], at_kill["scheduler"]["position"]) == (6, 1, 6)
    resumed = fake_trainer(cfg, tmp_path / "half")
    resumed.fit(fake_loader(5), resume=True)
    assert torch.equal(full.model.w, resumed.model.w)
    assert resumed.model.lrs == full.model.lrs[6:]
    # the whole checkpoint payload loads with weights_only=True (no callables, no custom classes)
    buffer = io.BytesIO()
    torch.save(full.state(), buffer)
    buffer.seek(0)
    payload = torch.load(buffer, weights_only=True)
    assert payload["scheduler"]["position"] == 15 and payload["scheduler"]["total"] == 15


@pytest.mark.parametrize("fields, match", [
    ({"milestones_frac": (0.5, 1.2), "scheduler": "multistep"}, "milestones_frac"),
    ({"milestones_frac": (0.6, 0.3), "scheduler": "multistep"}, "milestones_frac"),
    ({"milestones_frac": (0.5,), "milestones": (3,), "scheduler": "multistep"}, "not both"),
    ({"milestones_frac": (0.5,), "scheduler": "cosine"}, "multistep"),
    ({"warmup_frac": 1.0}, "warmup_frac"),
    ({"schedule_unit": "batch"}, "schedule_unit"),
    ({"val_every": 1, "eval_every": 1}, "test split once"),
    ({"patience": 3}, "val_every"),
    ({"min_delta": -0.1, "val_every": 1}, "min_delta"),
])
def test_bad_recipe_settings_are_clear_errors(fields, match):
    with pytest.raises(ConfigError, match=match):
        TrainConfig(**fields)


def test_cli_flags_map_to_train_config_fields(capsys):
    from pns_plugin.apps.cli import build_parser, train_specs

    args = build_parser().parse_args(
        ["train", "--backbone", "laformer", "--dataset", "world_targets", "--milestones-frac", "0.32", "0.64", "0.96",
         "--warmup-frac", "0.05", "--schedule-unit", "step", "--gamma", "0.5", "--clip", "0", "--weight-decay",
         "1e-4", "--val-every", "2", "--select-metric", "minFDE_5", "--patience", "3", "--min-delta", "0.01",
         "--min-target-displacement", "2.0", "--target-displacement-span", "window"])
    data, _, cfg = train_specs(args)
    assert cfg.milestones == () and cfg.milestones_frac == LAFORMER_MILESTONES_FRAC and cfg.gamma == 0.5
    assert (cfg.warmup_frac, cfg.schedule_unit, cfg.clip, cfg.weight_decay) == (0.05, "step", None, 1e-4)
    assert (cfg.val_every, cfg.select_metric, cfg.patience, cfg.min_delta) == (2, "minFDE_5", 3, 0.01)
    assert (data.min_target_displacement, data.target_displacement_span) == (2.0, "window")
    assert pns(["train", "--dataset", "world", "--scheduler", "cosine", "--milestones-frac", "0.5"]) == 2
    assert "milestones_frac applies to scheduler='multistep'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ 2. selection
def test_plateau_rule_on_a_synthetic_curve():
    # relative min_delta 0.05: 10 -> 8 (-20 %, resets), 7.9 / 7.7 (< 5 % below 8), 7.5 (-6.25 %, resets),
    # 7.4, 7.3, 7.2 (each < 5 % below 7.5): the third stale validation (index 7) stops.
    curve = [10.0, 8.0, 7.9, 7.7, 7.5, 7.4, 7.3, 7.2, 1.0]
    assert plateau_stop(curve, patience=3, min_delta=0.05) == 7
    assert plateau_stop(curve, patience=4, min_delta=0.05) is None
    assert plateau_stop([3.0, 3.0, 3.0], patience=2) == 2  # no improvement at all
    assert plateau_stop([3.0, float("nan"), float("nan")], patience=2) == 2  # a NaN never improves
    sel = ValidationSelection("m", patience=0)
    for epoch, v in enumerate([5.0, 4.0, 4.5, 3.9, 4.1], start=1):
        sel.update(epoch, {"m": v})
    assert (sel.best, sel.best_epoch, sel.stopped) == (3.9, 4, False)


def test_selection_keeps_the_best_validation_epoch_and_stops_on_a_plateau(tmp_path):
    curve = iter([3.0, 1.5, 2.0, 1.6, 1.7, 1.8, 0.1])  # best at epoch 2; plateau after 3 stale ones

    def val_fn(_net):
        return {"minADE_10": next(curve), "minADE_5": 9.0, "num_agents": 4}

    cfg = cfg_of(scheduler="cosine", schedule_unit="step", epochs=7, val_every=1, patience=3)
    trainer = fake_trainer(cfg, tmp_path, val_fn=val_fn)
    history = trainer.fit(fake_loader(2))
    assert [h["epoch"] for h in history] == [1, 2, 3, 4, 5] and history[-1]["stopped_early"]
    assert [h["val_minADE_10"] for h in history] == [3.0, 1.5, 2.0, 1.6, 1.7]
    assert [h["val_selected"] for h in history] == [True, True, False, False, False]
    assert trainer.selection.metric == "minADE_10" and trainer.selection.best_epoch == 2
    best = load_checkpoint_file(tmp_path / "best.pt")
    assert best["epoch"] == 2 and best["selection"]["best_epoch"] == 2
    assert not any(k.startswith("eval_") for row in history for k in row)
    assert json.loads((tmp_path / "metrics.json").read_text())[1]["val_minADE_10"] == 1.5
    again = fake_trainer(cfg, tmp_path, val_fn=val_fn)  # resuming a stopped run trains no further
    assert len(again.fit(fake_loader(2), resume=True)) == 5 and again.model.lrs == []


def test_pns_train_selects_on_val_and_reads_test_once_with_the_selected_model(tmp_path, monkeypatch):
    import pns_plugin.engine.evaluation as evaluation

    real = evaluation.evaluate
    scripted = iter([5.0, 2.0, 4.0])  # validation minADE_20 of epochs 1..3: epoch 2 is the best
    calls = []

    def recording(model, loader, *args, **kwargs):
        calls.append(loader.split)
        metrics = real(model, loader, *args, **kwargs)
        if loader.split == "val":
            metrics["minADE_20"] = next(scripted)
        else:
            calls.append({k: v.clone() for k, v in model.state_dict().items()})
        return metrics

    monkeypatch.setattr(evaluation, "evaluate", recording)
    out = tmp_path / "run"
    assert pns(["train", "--dataset", "world", "--world-scenes", "8", "--batch-size", "4", "--hidden-dim", "8",
                "--num-modes", "3", "--epochs", "3", "--max-steps-per-epoch", "2", "--val-every", "1",
                "--device", "cpu", "--no-progress", "--threads", "1", "--out", str(out)]) == 0
    assert calls[:3] == ["val", "val", "val"] and calls[3] == "test" and len(calls) == 5
    best = load_checkpoint_file(out / "best.pt")
    assert best["epoch"] == 2
    assert all(torch.equal(calls[4][k], v) for k, v in best["model"].items())  # test saw best.pt's weights
    card = json.loads((out / "eval_test.json").read_text())["protocol_card"]
    assert card["selection"]["selected_epoch"] == 2 and card["selection"]["split"] == "val"
    assert [v for _, v in card["selection"]["val_curve"]] == [5.0, 2.0, 4.0]
    env = card["environment"]
    assert env["torch_threads"] == 1 and env["torch_version"] == torch.__version__ and env["cpu"]


def test_a_val_split_that_is_the_test_split_is_refused(tmp_path, monkeypatch):
    from pns_plugin.engine import run

    class Loader:
        def __init__(self, ids):
            self.dataset = type("D", (), {"samples": [type("S", (), {"sample_id": i})() for i in ids]})()

    with pytest.raises(ConfigError, match="share 1 samples"):
        run._check_disjoint(Loader(["a", "b"]), Loader(["b", "c"]), type("Spec", (), {"dataset": "x"})(), "test")
    run._check_disjoint(Loader(["a"]), Loader(["c"]), type("Spec", (), {"dataset": "x"})(), "test")


# ------------------------------------------------------------------------------------------ 3. moving targets
def _sample(future, history=None, future_mask=None):
    from pns_plugin.data.vehicle.sample import VehicleSample

    history = np.zeros((4, 2)) if history is None else np.asarray(history, dtype=float)
    future = np.asarray(future, dtype=float)
    return VehicleSample(agents=history[None], agent_mask=np.ones((1, len(history)), bool), agent_type=np.zeros(1),
                         future=future, future_mask=np.ones(len(future), bool) if future_mask is None else future_mask,
                         origin=np.zeros(2), rotation=0.0)


def test_the_moving_filter_against_a_hand_computed_count():
    from pns_plugin.data.vehicle.moving import filter_moving_targets, target_displacement

    parked = _sample([[0, 0.1], [0.1, 0.2], [0.0, 0.3]])  # 0.3 m
    slow = _sample([[0, 0.5], [0, 1.0], [0, 1.99]])  # 1.99 m: not moving
    moving = _sample([[0, 1.0], [0, 2.0], [0, 3.0]])  # 3 m
    exactly = _sample([[0.0, 1.0], [0.0, 2.0], [0.0, 0.5]])  # 2.0 m at step 2, back to 0.5 m at the end
    stopping = _sample([[0, 0.1], [0, 0.1], [0, 0.1]], history=[[0, -6.0], [0, -3.0], [0, -1.0], [0, 0]])  # 6 m ago
    masked = _sample([[0, 0.5], [0, 9.0], [0, 1.0]], future_mask=np.array([True, False, True]))  # 9 m is unknown
    samples = [parked, slow, moving, exactly, stopping, masked]
    assert target_displacement(exactly) == pytest.approx(2.0)
    assert target_displacement(stopping, "window") == pytest.approx(6.0)
    kept, dropped = filter_moving_targets(samples, 2.0, "future")
    assert kept == [moving, exactly] and dropped == 4
    kept, dropped = filter_moving_targets(samples, 2.0, "window")
    assert kept == [moving, exactly, stopping] and dropped == 3


def test_evaluation_reports_all_and_moving_targets_with_counts():
    from pns_plugin.data.vehicle.dataset import collate_vehicle
    from pns_plugin.engine.evaluation import evaluate, split_strata

    samples = [_sample([[0, 1.0], [0, 3.0]]), _sample([[0, 0.1], [0, 0.2]]), _sample([[0, 2.0], [0, 4.0]])]
    batch = collate_vehicle(samples)

    class Standing(nn.Module):  # one mode that stays at the origin: ADE = mean |future|, FDE = |last|
        def forward(self, b):
            n, t = b.future.shape[:2]
            return {"loc": torch.zeros(n, 1, t, 2), "pi": torch.zeros(n, 1), "target": b.future,
                    "target_mask": b.future_mask, "scene": torch.arange(n)}

    metrics = evaluate(Standing(), [batch], ks=(1,), moving_threshold=2.0)
    every, moving = split_strata(metrics)
    assert every["num_agents"] == 3 and moving["num_agents"] == 2
    assert every["minADE_1"] == pytest.approx((2.0 + 0.15 + 3.0) / 3)
    assert moving["minADE_1"] == pytest.approx((2.0 + 3.0) / 2) and moving["minFDE_1"] == pytest.approx(3.5)
    assert "num_moving" not in evaluate(Standing(), [batch], ks=(1,))  # off unless asked


def test_the_training_filter_applies_to_train_only(tmp_path):
    from pns_plugin.data.registry import build_loader, load_split
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.data.vehicle.moving import target_displacement

    spec = DataSpec("world_targets", None, batch_size=8, world={"num_scenes": 6}, min_target_displacement=5.5)
    every = load_split(spec, "train", progress=False)
    hand = sum(target_displacement(s) >= 5.5 for s in every)
    train = build_loader(spec, "train", train=True, progress=False)
    assert train.target_filter == {"min_target_displacement": 5.5, "span": "future", "kept": hand,
                                   "dropped": len(every) - hand}
    assert 0 < hand < len(every) and len(train.dataset) == hand
    val = build_loader(spec, "val", progress=False)
    assert val.target_filter is None and len(val.dataset) == len(load_split(spec, "val", progress=False))
    with pytest.raises(PnSError, match="scene data"):
        build_loader(DataSpec("world", None, world={"num_scenes": 4}, min_target_displacement=1.0), "train")


# ------------------------------------------------------------------------------------------ 4. reproducible runs
RERUNS = {
    "GATraj+PnS": ["--backbone", "gatraj", "--dataset", "world", "--world-scenes", "8", "--num-modes", "3"],
    "LAformer+PnS": ["--backbone", "laformer", "--dataset", "world_targets", "--world-scenes", "4", "--num-modes", "3",
                     "--pns-form", "paper"],
}


@pytest.mark.parametrize("name", sorted(RERUNS))
def test_the_same_command_and_threads_give_the_same_checkpoint_bit_for_bit(name, tmp_path):
    common = ["--batch-size", "4", "--hidden-dim", "8", "--epochs", "2", "--max-steps-per-epoch", "3",
              "--scheduler", "cosine", "--schedule-unit", "step", "--warmup-frac", "0.2", "--weight-decay", "1e-4",
              "--val-every", "1", "--threads", "1", "--device", "cpu", "--no-progress"]
    payloads = []
    for i in range(2):
        assert pns(["train", *RERUNS[name], *common, "--out", str(tmp_path / str(i))]) == 0
        payloads.append(load_checkpoint_file(tmp_path / str(i) / "last.pt"))
    a, b = payloads
    assert a["model"].keys() == b["model"].keys() and any(k.startswith("pns.") for k in a["model"])
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"]), name
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    strip = {"epoch_time_s", "data_time_s", "step_time_s", "samples_per_s"}
    assert [{k: v for k, v in h.items() if k not in strip} for h in a["history"]] == \
        [{k: v for k, v in h.items() if k not in strip} for h in b["history"]]
    assert a["environment"]["torch_threads"] == 1 and a["train_config"]["threads"] == 1


def _reproduction_jobs(number: int, argv: list[str]):
    """The jobs table ``number`` plans for its command line ``argv`` (no training, no data needed)."""
    from pns_reproductions import tables

    from pns_plugin.experiments.runner import Runner
    from pns_plugin.experiments.store import RunStore

    args = tables.parser(number).parse_args(argv)
    args.smoke, args.allow_dirty = getattr(args, "smoke", False), True
    runner = Runner(tables.experiment(number), tables.params_of(number, args),
                    RunStore("unused", code_version="v", clean=True), tables.paper(number))
    runner.args = args
    return [job for item in runner.plan() for _, _, job in item["jobs"]]


def test_reproduction_recipe_is_the_measured_competence_recipe(tmp_path):
    """``pns reproduce ... --recipe``: validation every epoch, LAformer's cosine to 1e-5 with weight decay, and
    ETH/UCY's validation carved from the training files (the published schedule stays the default)."""
    (tmp_path / "argoverse1_forecasting_subset" / "data").mkdir(parents=True)
    (tmp_path / "eth_ucy_srlstm").mkdir()
    root = ["--data-root", str(tmp_path)]
    cfg = _reproduction_jobs(5, ["--recipe", *root])[0].cfg
    assert (cfg.epochs, cfg.batch_size, cfg.max_steps_per_epoch) == (80, 16, None)
    assert (cfg.scheduler, cfg.eta_min, cfg.weight_decay, tuple(cfg.milestones), cfg.val_every) == (
        "cosine", 1e-5, 1e-4, (), 1)
    gatraj = _reproduction_jobs(1, ["--recipe", *root])[0]
    assert (gatraj.cfg.scheduler, gatraj.cfg.val_every, gatraj.cfg.epochs, gatraj.cfg.max_steps_per_epoch) == (
        "cosine", 1, 20, 150)
    assert gatraj.data.val_fraction == 0.1 and _reproduction_jobs(1, root)[0].data.val_fraction is None
    assert _reproduction_jobs(1, ["--recipe", "--protocol", "sgan", *root]) == []  # no sgan files here
    published = _reproduction_jobs(5, root)[0].cfg
    assert published.val_every == 0 and published.scheduler == TrainConfig.preset("laformer").scheduler
    assert tuple(published.milestones) == (16, 32, 48)


def test_table4_recipe_on_nuscenes_mini_selects_on_the_carved_validation_split(tmp_path):
    """Table 4 ``--recipe`` on nuScenes-mini: validation every epoch on the carved split (one whole mini_train scene
    held out, ``val_scenes = "carved"``), the test split still mini_val, each run exactly its ``pns train`` command;
    without ``--recipe`` the official split (no selection) as before."""
    from pns_plugin.apps.train_flags import FLAGS

    (tmp_path / "nuscenes_mini_scenarionet").mkdir()
    argv = ["--dataset", "nuscenes_scenarionet", "--data-root", str(tmp_path)]
    jobs = _reproduction_jobs(4, ["--recipe", *argv])
    assert len(jobs) == 4 and {job.spec.kwargs.get("use_map", False) for job in jobs} == {False, True}
    for job in jobs:
        assert job.data.dataset == "nuscenes_scenarionet" and job.data.val_scenes == "carved"
        assert job.cfg.val_every == 1 and job.split == "test"
        info = FLAGS.equivalence(job.data, job.spec, job.cfg, out="runs/x", portable=True)
        assert info["pns_train_equivalent"], info["differences"]
        assert "--val-scenes carved" in info["pns_train_command"] and "--val-every 1" in info["pns_train_command"]
    for flags in ([], ["--smoke"]):
        for job in _reproduction_jobs(4, [*flags, *argv]):
            assert job.data.val_scenes == "official" and job.cfg.val_every == 0
            assert "val_scenes" not in job.data.to_dict()
    from pns_reproductions import tables

    from pns_plugin.data.vehicle.nuscenes_scenarionet import CARVED_VAL_SCENES
    from pns_plugin.experiments.runner import Runner
    from pns_plugin.experiments.store import RunStore

    assert any("val_scenes = 'carved'" in note for note in tables.experiment(4).texts["notes"])
    for flags, carved in ((["--recipe"], True), ([], False)):
        args = tables.parser(4).parse_args([*flags, *argv])
        args.smoke, args.allow_dirty = False, True
        runner = Runner(tables.experiment(4), tables.params_of(4, args), RunStore("unused", code_version="v",
                                                                                   clean=True), tables.paper(4))
        (group,) = runner.hooks.groups([])
        block = runner.selected_blocks()[0]
        assert ("carved" in runner.recipe(block)[1].describe()) is carved
        assert any(CARVED_VAL_SCENES[0] in line for line in group["lines"]) is carved
        assert ("carved_split" in runner.hooks.block_card(block)) is carved


def test_every_recipe_run_is_exactly_its_pns_train_command(tmp_path):
    """Each run a recipe plans rebuilds its specs from its own command (the cosine run without milestones, the
    carved ETH/UCY validation split, the road map's map rows)."""
    from pns_plugin.apps.train_flags import FLAGS

    for folder in ("argoverse1_forecasting_subset/data", "argoverse1_navmap_osm", "eth_ucy_srlstm"):
        (tmp_path / folder).mkdir(parents=True)
    root = ["--data-root", str(tmp_path)]
    for number, argv in ((1, ["--recipe"]), (2, ["--recipe", "--dataset", "argoverse1"]), (5, ["--recipe"]),
                         (10, ["--recipe", "--seeds", "0", "1"])):
        jobs = _reproduction_jobs(number, argv + root)
        assert jobs, number
        for job in jobs:
            info = FLAGS.equivalence(job.data, job.spec, job.cfg, out="runs/x", portable=True)
            assert info["pns_train_equivalent"], (number, info["differences"])
            assert "--val-every 1" in info["pns_train_command"]


def test_an_effect_off_the_recipes_budget_names_what_changed_in_its_comparison(tmp_path):
    """``pns reproduce 1 --recipe --epochs 40``: its effects read "GATraj+PnS vs GATraj [zara1] (40 epochs)", so
    effects.json never holds two same-named effects of different budgets; the recipe's own budget adds nothing."""
    from pns_reproductions import tables

    from pns_plugin.experiments.runner import Runner
    from pns_plugin.experiments.store import RunStore

    def comparisons(argv):
        args = tables.parser(1).parse_args([*argv, "--subsets", "zara1", "--data-root", str(tmp_path)])
        args.smoke, args.allow_dirty = False, True
        runner = Runner(tables.experiment(1), tables.params_of(1, args), RunStore("unused", code_version="v",
                                                                                  clean=True), tables.paper(1))
        runner.args = args
        return {e.label for e in runner.effects() if "[zara1]" in e.label}

    assert comparisons(["--recipe"]) == {"GATraj+PnS vs GATraj [zara1]"}
    assert comparisons(["--recipe", "--epochs", "40"]) == {"GATraj+PnS vs GATraj [zara1] (40 epochs)"}
    assert comparisons(["--recipe", "--epochs", "20"]) == {"GATraj+PnS vs GATraj [zara1]"}  # the recipe's own
    assert comparisons(["--recipe", "--epochs", "40", "--batch-size", "32"]) == {
        "GATraj+PnS vs GATraj [zara1] (40 epochs, 32 a batch)"}
