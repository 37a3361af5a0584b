"""The training-step cases of issue 38: each model of the run records × {backbone, paper form, extended form}.

Shared by :mod:`benchmarks.training_steps` (timings, compiled vs eager, FLOPs, runs per hour) and
:mod:`benchmarks.training_profile` (where the time of a step goes).

Every case is the configuration of the committed run records (``reproductions/results/runs/*.json``,
their ``key_src``), at batch 16:

- ``gatraj_zara2``: GATraj (``hidden_dim 64``, 20 modes, 8 + 12 steps, the published attention, the
  official loss reduction) on ETH/UCY zara2, GATraj protocol, ``val_fraction 0.1``; Adam 5e-4, cosine, clip 1.0,
  random rotation;
- ``laformer_av1``: LAformer map-free (10 modes, 5 + 6 points at 2 Hz, no refinement) on the Argoverse 1
  forecasting subset, focal targets; Adam 1e-3, weight decay 1e-4, cosine, no clip;
- ``laformer_av1_roadmap``: the same with the lane module on the OpenStreetMap road graph (``map="osm_navmap"``,
  ``use_map``, ``lane_top_k 4``);
- ``laformer_av2s`` / ``laformer_av2s_hd``: LAformer map-free and with the lane module on the HD lanes of the
  Argoverse 2 sensor logs (``dataset="av2_sensor"``, 2 Hz), the Table 2 configuration.

The PnS forms: ``paper`` = :meth:`PnSConfig.paper` (its own successor-frame encoder ``encoder="own"`` and the
per-step decoder input ``decoder_input="per_step"``, concatenation, one head, no extension), ``extended`` =
``PnSConfig()`` (the backbone's encodings, relative trace, step embedding, attention aggregation, residual
fusion, extra injection, 4 heads). These are the ``pns`` dicts of the records' ``model`` keys.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from benchmarks import common

__all__ = ["CASES", "FORMS", "PACKED", "Case", "Runner", "prefetch", "pns_dict", "data_spec", "interleaved_steps"]

GATRAJ_KWARGS = {"hidden_dim": 64, "loss_reduction": "official", "num_modes": 20, "obs_len": 8, "pred_len": 12,
                 "published_attention": True}
LAFORMER_KWARGS = {"hidden_dim": 64, "num_modes": 10, "obs_len": 5, "pred_len": 6, "refinement": False,
                   "use_map": False}
LAFORMER_MAP_KWARGS = {**LAFORMER_KWARGS, "lane_top_k": 4, "use_map": True}
GATRAJ_TRAIN = {"lr": 5e-4, "scheduler": "cosine", "clip": 1.0, "weight_decay": 0.0, "epochs": 20,
                "max_steps_per_epoch": 150}
LAFORMER_TRAIN = {"lr": 1e-3, "scheduler": "cosine", "clip": None, "weight_decay": 1e-4, "epochs": 80}

#: The arms of every case: the backbone alone and the two PnS forms.
FORMS = ("backbone", "paper", "extended")
#: The opt-in, not bit-identical speed-up of the paper form (``PnSConfig.packed_encoder_attention``), measured as
#: an extra arm where the paper form's overhead has a target.
PACKED = "paper_packed"


@dataclass(frozen=True)
class Case:
    """One model on one dataset, as the run records train it."""

    name: str
    title: str
    backbone: str
    kwargs: dict[str, Any]
    data: dict[str, Any]
    train: dict[str, Any]
    #: the case whose backbone arm is this case's map-free counterpart (lane module ratio), or ``None``
    map_free: str | None = None
    smoke_limit: int | None = field(default=None)


CASES: dict[str, Case] = {c.name: c for c in (
    Case("gatraj_zara2", "GATraj, ETH/UCY zara2 (GATraj protocol), 16 scenes", "gatraj", GATRAJ_KWARGS,
         {"dataset": "eth_ucy", "subset": "zara2", "protocol": "gatraj", "min_agents": 1, "val_fraction": 0.1},
         GATRAJ_TRAIN),
    Case("laformer_av1", "LAformer map-free, Argoverse 1 focal, 2 Hz, 16 samples", "laformer", LAFORMER_KWARGS,
         {"dataset": "argoverse1", "rate_hz": 2, "map": None, "targets": "focal"}, LAFORMER_TRAIN, smoke_limit=40),
    Case("laformer_av1_roadmap", "LAformer + lane module on the OSM road map, Argoverse 1 focal, 2 Hz, 16 samples",
         "laformer", LAFORMER_MAP_KWARGS, {"dataset": "argoverse1", "rate_hz": 2, "map": "osm_navmap",
                                           "targets": "focal"}, LAFORMER_TRAIN, map_free="laformer_av1",
         smoke_limit=40),
    Case("laformer_av2s", "LAformer map-free, Argoverse 2 sensor logs, 2 Hz, 16 samples", "laformer",
         LAFORMER_KWARGS, {"dataset": "av2_sensor", "rate_hz": 2, "map": None}, LAFORMER_TRAIN, smoke_limit=40),
    Case("laformer_av2s_hd", "LAformer + lane module on the HD lanes, Argoverse 2 sensor logs, 2 Hz, 16 samples",
         "laformer", LAFORMER_MAP_KWARGS, {"dataset": "av2_sensor", "rate_hz": 2, "map": "hd"}, LAFORMER_TRAIN,
         map_free="laformer_av2s", smoke_limit=40),
)}


def pns_dict(form: str) -> dict[str, Any] | None:
    """The ``ModelSpec.pns`` of an arm (``None`` for the backbone alone)."""
    from pns_plugin import PnSConfig

    if form == "backbone":
        return None
    if form == PACKED:
        return PnSConfig.paper(packed_encoder_attention=True).to_dict()
    return PnSConfig.from_form(form).to_dict()


def data_spec(case: Case, root: str | None, batch_size: int, seed: int, smoke: bool):
    from pns_plugin.data.spec import DataSpec

    extra = {"limit": case.smoke_limit} if smoke and case.smoke_limit else {}
    return DataSpec(**case.data, data_root=root, batch_size=batch_size, num_workers=0, seed=seed, **extra)


def prefetch(case: Case, root: str | None, batch_size: int, seed: int, count: int, smoke: bool = False) -> list:
    """The first ``count`` training batches of ``case`` (epochs repeat when the split is shorter), built as
    ``pns train`` builds them (shuffled by the seed, ``num_workers = 0``); every arm of a case trains on the
    same batches in the same order, so the arms' steps are like for like."""
    from pns_plugin.data.registry import build_loader

    loader = build_loader(data_spec(case, root, batch_size, seed, smoke), "train", train=True, progress=False)
    out, epoch = [], 0
    while len(out) < count:
        for obj in (getattr(loader, "batch_sampler", None), getattr(loader, "sampler", None)):
            if obj is not None and hasattr(obj, "set_epoch"):
                obj.set_epoch(epoch)
                break
        for batch in loader:
            out.append(batch)
            if len(out) == count:
                break
        epoch += 1
    return out


class Runner:
    """One arm: the model of ``case`` (± PnS ``form``) with the shared :class:`~pns_plugin.engine.trainer.Trainer`
    (``train_step``: seed, augmentation, forward, loss, backward, clipping, Adam), fed prefetched batches."""

    def __init__(self, case: Case, form: str, spec, seed: int, device, compile_: bool = False,
                 name: str | None = None) -> None:
        from pns_plugin.data.transforms import train_transform
        from pns_plugin.engine.config import TrainConfig
        from pns_plugin.engine.models import ModelSpec, build_model
        from pns_plugin.engine.runtime import seed_everything
        from pns_plugin.engine.trainer import Trainer

        seed_everything(seed)
        self.case, self.form, self.compiled = case, form, compile_
        self.name = name or f"{case.name}/{form}" + (" compiled" if compile_ else "")
        self.model_spec = ModelSpec(case.backbone, dict(case.kwargs), pns_dict(form))
        self.model = build_model(self.model_spec)
        cfg = TrainConfig(**case.train, seed=seed, device=str(device), progress=False, compile=compile_,
                          batch_size=spec.batch_size)
        self.trainer = Trainer(self.model, cfg, out_dir=None, transform=train_transform(spec))
        self.trainer.net.train()
        self.device = device
        self.parameters = common.count_parameters(self.model)

    def step(self, batch) -> float:
        """One training step on ``batch`` (moved to the device first, untimed); wall seconds."""
        batch = batch.to(self.device)
        common.sync(self.device)
        t0 = time.perf_counter()
        self.trainer.train_step(batch)
        common.sync(self.device)
        dt = time.perf_counter() - t0
        self.trainer.step += 1
        return dt


def interleaved_steps(runners: list[Runner], batches: list, rounds: int, steps: int,
                      warmup: int) -> dict[str, list[float]]:
    """``warmup`` untimed steps per runner, then ``rounds`` rounds of ``steps`` steps each, the runners of a
    round in rotating order; every runner gets batch ``k`` at its ``k``-th step. Returns each runner's summed
    step time per round."""
    per_round: dict[str, list[float]] = {r.name: [] for r in runners}
    for r in runners:
        for i in range(warmup):
            r.step(batches[i % len(batches)])
    for k in range(rounds):
        order = runners[k % len(runners):] + runners[: k % len(runners)]
        for r in order:
            idx = [(warmup + k * steps + j) % len(batches) for j in range(steps)]
            per_round[r.name].append(sum(r.step(batches[i]) for i in idx))
    return per_round
