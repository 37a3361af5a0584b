"""The training loop shared by every backbone, dataset and command.

Models follow one output contract: ``model(batch)`` returns a dict with ``loc [N, M, T, 2]``,
``pi [N, M]`` (mode logits), ``target [N, T, 2]``, ``target_mask [N, T]`` or ``None``, ``scene
[N]``, and ``loss`` (with ``reg``/``cls``/``pns_loss`` parts when present).

Determinism and resumption: every step re-seeds torch from ``(seed, global_step)`` and every epoch's
batch order comes from ``(seed, epoch)``, so a run resumed from any checkpoint (epoch end or
mid-epoch) takes exactly the steps an uninterrupted run takes; with the same thread count on the same
machine two runs of one command give the same weights bit for bit. Under ``torchrun`` the loop uses
DistributedDataParallel (gloo on CPU, NCCL on CUDA); rank 0 alone writes logs and checkpoints, and
evaluation reduces sums of errors and counts across ranks.

Validation and selection: with ``val_every`` and a ``val_fn``, the validation metrics go into the
history as ``val_<metric>`` and the epoch with the lowest ``select_metric`` is saved as ``best.pt``
(:mod:`pns_plugin.engine.selection`); with ``patience`` the run stops on a plateau.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from pns_plugin.core.errors import InputError, NumericalError, StateError
from pns_plugin.engine.checkpoint import CheckpointError, load_checkpoint_file, save_checkpoint
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.distributed import (
    agreed_num_batches,
    barrier,
    dist_module,
    init_distributed,
    reduce_sums,
    set_epoch,
)
from pns_plugin.engine.environment import run_environment
from pns_plugin.engine.runtime import resolve_device, seed_everything, step_seed
from pns_plugin.engine.schedules import RunSchedule, uses_run_schedule
from pns_plugin.engine.selection import ValidationSelection
from pns_plugin.utils.atomic import atomic_write_bytes
from pns_plugin.utils.progress import bar_disabled, on_terminal

__all__ = ["Trainer", "compile_training_forward"]


@dataclass
class Trainer:
    """Adam + schedule + clipping over a loader of batches, with atomic checkpoints and CSV/JSON logs.

    Args:
        model: the model (± PnS); wrapped in DDP automatically under ``torchrun``.
        config: :class:`TrainConfig`.
        out_dir: where ``metrics.csv``, ``metrics.json``, ``last.pt`` (and ``best.pt``) go (``None`` =
            nothing written).
        extra_state: JSON-serialisable metadata stored in checkpoints (model spec, data settings).
        transform: applied to each training batch on the device (e.g. random rotation).
        eval_fn: ``eval_fn(model) -> dict`` run every ``eval_every`` epochs and after the last
            (logged as ``eval_<metric>``; never used for selection).
        val_fn: ``val_fn(model) -> dict`` on the validation split, run every ``val_every`` epochs and
            after the last (logged as ``val_<metric>``); selects ``best.pt``.
    """

    model: nn.Module
    config: TrainConfig
    out_dir: str | os.PathLike | None = None
    extra_state: dict[str, Any] = field(default_factory=dict)
    transform: Callable[[Any], Any] | None = None
    eval_fn: Callable[[nn.Module], dict[str, float]] | None = None
    val_fn: Callable[[nn.Module], dict[str, float]] | None = None

    def __post_init__(self) -> None:
        if self.config.threads:
            torch.set_num_threads(self.config.threads)
        self.device = resolve_device(self.config.device)
        self.rank, self.world_size = init_distributed(self.device)
        self.model.to(self.device)
        seed_everything(self.config.seed)
        # foreach: one multi-tensor update instead of a Python loop over ~100 parameter tensors. On the
        # CPU (where torch defaults to the loop) it gave bit-identical parameters and 14 % faster steps
        # for the demo's GATraj+PnS (0.090 -> 0.078 s); on CUDA it is torch's default anyway.
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.config.lr,
                                          weight_decay=self.config.weight_decay, foreach=True)
        cfg = self.config
        if uses_run_schedule(cfg):
            self.scheduler = RunSchedule(self.optimizer, cfg)
        elif cfg.scheduler == "cosine":
            self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, max(cfg.epochs, 1), cfg.eta_min)
        elif cfg.scheduler == "multistep":
            self.scheduler = torch.optim.lr_scheduler.MultiStepLR(self.optimizer, list(cfg.milestones), cfg.gamma)
        elif cfg.scheduler == "none":
            self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda _: 1.0)
        else:
            raise InputError(f"unknown scheduler {cfg.scheduler!r}; use 'cosine', 'multistep' or 'none'")
        self.net = self.model
        if self.world_size > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = nn.parallel.DistributedDataParallel(self.model, device_ids=ids, find_unused_parameters=True)
        # ``compile``: the training forward (and the loss the model computes in it) runs through
        # torch.compile; AOTAutograd compiles the matching backward. Evaluation, checkpoints and the
        # optimiser keep using the eager module (the compiled one shares its parameters).
        self.step_net: nn.Module = self.net
        if cfg.compile:
            self.step_net = compile_training_forward(self.net)
        self.epoch, self.step, self.step_in_epoch = 0, 0, 0
        self.history: list[dict[str, Any]] = []
        self.selection = ValidationSelection(cfg.select_metric, int(cfg.patience), float(cfg.min_delta))
        # Running sums of the current epoch's logged step values on this rank, and the (already
        # reduced over ranks) sums of its steps taken before a mid-epoch resume.
        self._sums: dict[str, float] = {}
        self._n_steps = 0
        self._carry: tuple[dict[str, float], int] = ({}, 0)
        self.out_path = Path(self.out_dir) if self.out_dir is not None else None

    # ------------------------------------------------------------------ checkpoints
    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def state(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epoch": self.epoch,
            "step": self.step,
            "step_in_epoch": self.step_in_epoch,
            "train_config": self.config.to_dict(),
            "history": self.history,
            "world_size": self.world_size,
            # The RNG-derived state is (seed, step, epoch): every step re-seeds from (seed, step, rank)
            # and every epoch's order comes from (seed, epoch), so nothing else needs storing.
            "epoch_partial": self._epoch_partial(reduce=False),
            "selection": self.selection.state_dict(),
            "environment": run_environment(self.device),
            **self.extra_state,
        }

    def _epoch_partial(self, reduce: bool) -> dict[str, Any]:
        """Sums and step count of the current epoch so far (over every rank when ``reduce``)."""
        sums, n = reduce_sums(self._sums, self._n_steps) if reduce else (dict(self._sums), self._n_steps)
        carry, n_carry = self._carry
        for k, v in carry.items():
            sums[k] = sums.get(k, 0.0) + v
        return {"sums": sums, "steps": n + n_carry}

    def save(self, name: str = "last.pt") -> Path | None:
        """Write ``out_dir/name`` from rank 0 (atomically). Every rank must call it: the epoch's partial
        sums are reduced over the ranks first, and a barrier after the write keeps the other ranks
        from racing ahead (e.g. into a resume or the end of the run) before the file is complete."""
        partial = self._epoch_partial(reduce=True)
        path = None
        if self.out_path is not None and self.is_main:
            path = save_checkpoint(self.out_path / name, {**self.state(), "epoch_partial": partial})
        barrier()
        return path

    def check_compatible(self, path: str | os.PathLike, payload: dict[str, Any]) -> None:
        """Raise :class:`CheckpointError` when ``payload`` comes from another configuration than this
        run (model spec: backbone, its settings, PnS on/off and settings; data spec; world size of a
        mid-epoch checkpoint), naming both sides."""
        problems = []
        if "model_spec" in self.extra_state and "model_spec" in payload:
            ours, theirs = self.extra_state["model_spec"], payload["model_spec"]
            diffs = _differences(theirs, ours)
            if diffs:
                problems.append(f"model {_model_label(theirs)} (checkpoint) vs {_model_label(ours)} (this run): "
                                + "; ".join(diffs))
        if "data_spec" in self.extra_state and "data_spec" in payload:
            ignore = {"data_root", "num_workers"}
            ours = {k: v for k, v in self.extra_state["data_spec"].items() if k not in ignore}
            # A field added after the checkpoint was written has its default there.
            theirs = {**{k: v for k, v in _data_spec_defaults().items() if k in ours},
                      **{k: v for k, v in payload["data_spec"].items() if k not in ignore}}
            diffs = _differences(theirs, ours)
            if diffs:
                problems.append("data: " + "; ".join(diffs))
        stored = payload.get("train_config")
        if stored is not None:
            from pns_plugin.engine.config import resume_differences

            diffs = resume_differences(stored, self.config) if isinstance(stored, dict) else [
                f"train_config is a {type(stored).__name__}, not a dict"]
            if diffs:
                problems.append("optimisation settings (resuming would run the checkpoint's schedule under this run's "
                                "card): " + "; ".join(diffs))
        ckpt_world = int(payload.get("world_size", 1))
        if payload.get("step_in_epoch", 0) and ckpt_world != self.world_size:
            problems.append(f"it was written mid-epoch by {ckpt_world} process(es), this run has {self.world_size} "
                            "(a mid-epoch checkpoint resumes only with the same number of processes)")
        if problems:
            raise CheckpointError(f"{path} is from another configuration: " + " | ".join(problems))

    def resume(self, path: str | os.PathLike | None = None) -> bool:
        """Restore from ``path`` (default ``out_dir/last.pt``); False when there is nothing to resume.

        The checkpoint must come from this configuration (:meth:`check_compatible`: model and data specs,
        and every ``TrainConfig`` field that changes numbers, :func:`~pns_plugin.engine.config.
        resume_differences`) and hold a complete training state; otherwise :class:`CheckpointError`.

        Under ``torch.distributed`` rank 0 reads and verifies the file and broadcasts it, so the other
        ranks (other machines included) need no access to it and every rank restores the same state.
        """
        path = Path(path) if path is not None else (self.out_path / "last.pt" if self.out_path else None)
        dist = dist_module() if self.world_size > 1 else None
        payload, error = None, None
        if dist is None or self.is_main:
            if path is not None and path.exists():
                try:
                    payload = load_checkpoint_file(path, map_location="cpu")
                    _check_resume_payload(path, payload)
                    self.check_compatible(path, payload)
                except CheckpointError as exc:
                    payload, error = None, str(exc)
        if dist is not None:
            box = [(payload, error)]
            dist.broadcast_object_list(box, src=0)
            payload, error = box[0]
        if error is not None:
            raise CheckpointError(error)
        if payload is None:
            return False
        try:
            self.model.load_state_dict(payload["model"])
        except RuntimeError as exc:
            raise CheckpointError(f"{path} does not fit this model: {exc}") from exc
        self.optimizer.load_state_dict(payload["optimizer"])
        try:
            self.scheduler.load_state_dict(payload["scheduler"])
        except (StateError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: its learning-rate schedule does not fit this run's "
                                  f"({self.config.scheduler}, per {self.config.schedule_unit}): {exc}") from exc
        if payload.get("selection"):
            self.selection.load_state_dict(payload["selection"])
        self.epoch, self.step = payload["epoch"], payload["step"]
        self.step_in_epoch = payload.get("step_in_epoch", 0)
        self.history = list(payload.get("history", []))
        partial = payload.get("epoch_partial") or {}
        self._carry = (dict(partial.get("sums", {})), int(partial.get("steps", 0))) if self.step_in_epoch else ({}, 0)
        self._sums, self._n_steps = {}, 0
        return True

    def _write_logs(self) -> None:
        if self.out_path is None or not self.is_main:
            return
        self.out_path.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.out_path / "metrics.json", json.dumps(self.history, indent=2).encode())
        keys: list[str] = []
        for row in self.history:
            keys += [k for k in row if k not in keys]
        lines = [",".join(keys)]
        for row in self.history:
            lines.append(",".join("" if row.get(k) is None else str(row.get(k)) for k in keys))
        atomic_write_bytes(self.out_path / "metrics.csv", ("\n".join(lines) + "\n").encode())

    # ------------------------------------------------------------------ training
    def train_step(self, batch: Any) -> dict[str, float]:
        torch.manual_seed(step_seed(self.config.seed, self.step, self.rank))
        if self.transform is not None:
            batch = self.transform(batch)
        out = self.step_net(batch)
        loss = out["loss"]
        if not torch.isfinite(loss):
            raise NumericalError(
                f"non-finite training loss {float(loss.detach())} in epoch {self.epoch + 1} of {self.config.epochs}, "
                f"batch {self.step_in_epoch + 1} of the epoch (global step {self.step + 1}){_first_sample(batch)}: "
                "nothing of this step was applied; lower the learning rate, set a gradient clip, or check the data")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.step_net is not self.net:
            _unalias_grads(self.model.parameters())
        if self.config.clip:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.config.clip)
        self.optimizer.step()
        row = {k: float(out[k].detach()) for k in ("loss", "reg", "cls", "pns_loss", "lane_loss") if k in out}
        row["agents"] = int(out["target"].shape[0])
        return row

    def fit(self, train_loader: Iterable, resume: bool = False,
            resume_if_present: bool = False) -> list[dict[str, Any]]:
        """Train for ``config.epochs`` epochs.

        ``resume``: continue from ``out_dir/last.pt``, which must exist (:class:`CheckpointError` naming it
        otherwise). ``resume_if_present``: continue from it when it exists, else start from scratch.
        """
        from tqdm.auto import tqdm

        if resume or resume_if_present:
            if not self.resume() and not resume_if_present:
                where = self.out_path / "last.pt" if self.out_path is not None else "last.pt (no out_dir)"
                raise CheckpointError(f"nothing to resume: {where} does not exist (--resume-if-present starts from "
                                      "scratch when it is missing)")
        cfg = self.config
        per_step = isinstance(self.scheduler, RunSchedule) and self.scheduler.unit == "step"
        if isinstance(self.scheduler, RunSchedule):
            steps = agreed_num_batches(train_loader, cfg.max_steps_per_epoch)
            if steps is None and per_step:
                raise InputError("schedule_unit='step' needs a loader with a length (or max_steps_per_epoch)")
            self.scheduler.set_length(steps or 1)
        while self.epoch < cfg.epochs and not self.selection.stopped:
            set_epoch(train_loader, self.epoch)
            self.net.train()
            data_time, step_time, t_epoch = 0.0, 0.0, time.perf_counter()
            skip = self.step_in_epoch
            limit = agreed_num_batches(train_loader, cfg.max_steps_per_epoch)
            bar = tqdm(total=limit, desc=f"epoch {self.epoch + 1}/{cfg.epochs}",
                       disable=bar_disabled(cfg.progress and self.is_main), leave=False)
            t_data = time.perf_counter()
            for i, batch in enumerate(train_loader):
                if limit is not None and i >= limit:
                    break
                if i < skip:
                    continue
                batch = batch.to(self.device)
                t0 = time.perf_counter()
                data_time += t0 - t_data
                row = self.train_step(batch)
                step_time += time.perf_counter() - t0
                for k, v in row.items():
                    self._sums[k] = self._sums.get(k, 0.0) + v
                self._n_steps += 1
                self.step += 1
                if per_step:
                    self.scheduler.step()
                self.step_in_epoch = i + 1
                bar.update(1 if i >= skip else 0)
                bar.set_postfix(loss=f"{row['loss']:.3f}")
                if cfg.checkpoint_every_steps and self.step % cfg.checkpoint_every_steps == 0:
                    self.save()
                t_data = time.perf_counter()
            bar.close()
            if not per_step:
                self.scheduler.step()
            self.epoch += 1
            self.step_in_epoch = 0
            elapsed = time.perf_counter() - t_epoch
            lr = self.optimizer.param_groups[0]["lr"]
            record: dict[str, Any] = {"epoch": self.epoch, "step": self.step, "lr": lr}
            partial = self._epoch_partial(reduce=True)  # every rank's steps: sums and counts, not means
            self._sums, self._n_steps, self._carry = {}, 0, ({}, 0)
            sums, n_steps = partial["sums"], partial["steps"]
            agents = sums.pop("agents", 0.0)
            record.update({k: v / max(n_steps, 1) for k, v in sums.items()})
            throughput = agents / max(step_time + data_time, 1e-9)
            record.update(epoch_time_s=round(elapsed, 4), data_time_s=round(data_time, 4),
                          step_time_s=round(step_time, 4), samples_per_s=round(throughput, 2))
            last = self.epoch == cfg.epochs
            if self.eval_fn is not None and (last or (cfg.eval_every and self.epoch % cfg.eval_every == 0)):
                record.update({f"eval_{k}": v for k, v in self.eval_fn(self.net).items()})
            is_best = False
            if self.val_fn is not None and cfg.val_every and (last or self.epoch % cfg.val_every == 0):
                metrics = self.val_fn(self.net)
                record.update({f"val_{k}": v for k, v in metrics.items()})
                is_best = self.selection.update(self.epoch, metrics)
                record.update(val_selected=is_best, val_best_epoch=self.selection.best_epoch)
                if self.selection.stopped:
                    record["stopped_early"] = True
            self.history.append(record)
            if cfg.progress and self.is_main and not on_terminal():
                print(epoch_line(record, cfg.epochs), flush=True)  # a log gets a line per epoch, not bar redraws
            self._write_logs()
            self.save()
            if is_best:
                self.save("best.pt")
        return self.history


def epoch_line(record: dict[str, Any], epochs: int) -> str:
    """One epoch of the history as a log line: ``epoch 3/20  loss 3.381  reg 0.552 ...  lr 2.84e-03  15.1 s``
    (validation and evaluation metrics at the largest K, when the epoch has them)."""
    parts = [f"epoch {record['epoch']}/{epochs}"]
    for key in ("loss", "reg", "cls", "pns_loss", "lane_loss"):
        if key in record:
            parts.append(f"{key} {record[key]:.4g}")
    for prefix in ("val_", "eval_"):
        shown = [k for k in record if k.startswith(prefix + "minADE_") or k.startswith(prefix + "minFDE_")]
        ks = sorted({int(k.rsplit("_", 1)[1]) for k in shown if k.rsplit("_", 1)[1].isdigit()})
        if ks:
            k = ks[-1]
            parts.append(f"{prefix}minADE_{k} {record[f'{prefix}minADE_{k}']:.4f} "
                         f"{prefix}minFDE_{k} {record[f'{prefix}minFDE_{k}']:.4f}")
    parts.append(f"lr {record['lr']:.3g}")
    parts.append(f"{record.get('epoch_time_s', 0.0):.1f} s")
    if record.get("val_selected"):
        parts.append("(best so far)")
    return "  ".join(parts)


def compile_training_forward(net: nn.Module) -> nn.Module:
    """``torch.compile(net)`` for training steps (inductor; shapes that change from batch to batch, the
    number of agents, become dynamic after the first recompilation, torch's default).

    The first step compiles (tens of seconds on a CPU); steps after a new shape may recompile once.
    Raises a clear error where no compiler backend works (inductor on the CPU needs a C++ compiler).
    """
    if not hasattr(torch, "compile"):
        raise StateError("TrainConfig.compile needs torch.compile (torch >= 2.0)")
    return torch.compile(net)


def _unalias_grads(parameters: Iterable[nn.Parameter]) -> None:
    """Give every parameter its own gradient tensor.

    A compiled backward may return one tensor as the gradient of several parameters (e.g. of two
    biases that are only used as their sum); the in-place gradient clip and optimiser updates would
    then apply to it once per parameter.
    """
    seen: set[int] = set()
    for p in parameters:
        if p.grad is not None:
            ptr = p.grad.untyped_storage().data_ptr()
            if ptr in seen:
                p.grad = p.grad.clone()
            else:
                seen.add(ptr)


def _first_sample(batch: Any) -> str:
    """``", first sample 'xyz'"`` of a batch that carries sample or scene ids, else ``""``."""
    for name in ("sample_ids", "scene_ids"):
        ids = getattr(batch, name, None)
        if ids:
            return f", first sample {ids[0]!r}"
    return ""


#: The entries of a checkpoint that :meth:`Trainer.resume` reads, with their types.
_RESUME_ENTRIES: dict[str, tuple[type, ...]] = {
    "model": (dict,), "optimizer": (dict,), "scheduler": (dict,), "epoch": (int,), "step": (int,),
}


def _check_resume_payload(path: Any, payload: dict[str, Any]) -> None:
    """:class:`CheckpointError` naming the entry when ``payload`` lacks part of a training state (or holds
    it in the wrong type, or a negative epoch/step), before anything of it is loaded."""
    for name, kinds in _RESUME_ENTRIES.items():
        if name not in payload:
            raise CheckpointError(f"{path}: {name} is missing: the checkpoint holds no complete training state to "
                                  "resume from")
        value = payload[name]
        if not isinstance(value, kinds) or isinstance(value, bool):
            raise CheckpointError(f"{path}: {name} must be a {kinds[0].__name__}, got a {type(value).__name__}")
        if isinstance(value, int) and value < 0:
            raise CheckpointError(f"{path}: {name} must be >= 0, got {value}")
    for name in ("model_spec", "data_spec", "train_config"):
        if name in payload and not isinstance(payload[name], dict):
            raise CheckpointError(f"{path}: {name} must be a dict, got a {type(payload[name]).__name__}")
    if not all(isinstance(v, torch.Tensor) for v in payload["model"].values()):
        raise CheckpointError(f"{path}: model must be a state dict (parameter name -> tensor)")
    sie = payload.get("step_in_epoch", 0)
    if isinstance(sie, bool) or not isinstance(sie, int) or sie < 0:
        raise CheckpointError(f"{path}: step_in_epoch must be an integer >= 0, got {sie!r}")


def _data_spec_defaults() -> dict[str, Any]:
    from dataclasses import MISSING, fields

    from pns_plugin.data.spec import DataSpec

    return {f.name: f.default for f in fields(DataSpec) if f.default is not MISSING}


def _model_label(spec: dict[str, Any]) -> str:
    try:
        from pns_plugin.engine.models import ModelSpec

        return ModelSpec.from_dict(spec).label
    except Exception:  # noqa: BLE001 - a label is only for the message
        return str(spec.get("backbone", "?"))


def _differences(theirs: Any, ours: Any, prefix: str = "") -> list[str]:
    """``"key: <checkpoint> vs <this run>"`` for every differing (nested) entry."""
    if isinstance(theirs, dict) and isinstance(ours, dict):
        out = []
        for k in sorted(set(theirs) | set(ours), key=str):
            out += _differences(theirs.get(k), ours.get(k), f"{prefix}{k}.")
        return out
    if theirs == ours or (isinstance(theirs, (list, tuple)) and isinstance(ours, (list, tuple))
                          and list(theirs) == list(ours)):
        return []
    name = prefix[:-1]
    if name == "pns" and (theirs is None or ours is None):
        return [f"PnS {'off' if theirs is None else 'on'} (checkpoint) vs {'off' if ours is None else 'on'} (this run)"]
    return [f"{name}: {theirs!r} (checkpoint) vs {ours!r} (this run)"]


