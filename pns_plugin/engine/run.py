"""``run_training``: data, model and trainer from three specs; train, evaluate, write the run folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import ConfigError, StateError
from pns_plugin.data.vehicle.moving import MOVING_THRESHOLD, moving_rule
from pns_plugin.engine.environment import run_environment

__all__ = ["run_training", "describe_schedule"]


def run_training(data, model_spec, train_cfg, out: str | Path, resume: bool = False, eval_split: str = "test",
                 rule: str = "per_agent", ks: tuple[int, ...] | None = None,
                 resume_if_present: bool = False) -> dict[str, Any]:
    """Train and evaluate one configuration; returns ``{"history", "eval", "card", "checkpoint"}``.

    ``resume``: continue from ``<out>/last.pt``, which must exist and come from the same configuration
    (:meth:`~pns_plugin.engine.trainer.Trainer.resume`); ``resume_if_present``: continue from it when it
    exists, else train from scratch.

    The run folder is locked for the whole run (:mod:`pns_plugin.utils.run_lock`): a second run on the
    same ``out`` while this one is alive is refused with :class:`~pns_plugin.utils.run_lock.RunLockedError`
    naming this one. Before anything is trained, the specs are checked: the model's size
    (:func:`~pns_plugin.engine.spec_checks.check_model_size`), the generated world's memory, and ``ks``
    against the model's modes (:func:`~pns_plugin.engine.evaluation.check_ks`).

    ``train_cfg.threads`` is pinned first, before the model and the data are built: building them is not
    bit-identical between thread counts, so a run's numbers would otherwise depend on how many threads the
    process started with (``pns train --threads 1`` on a 2-core machine built them with 2).

    Under ``torchrun`` this initialises the process group (unless the caller already did) and
    destroys it at the end; rank 0 alone locks and writes the run folder."""
    import torch
    import torch.distributed as torch_dist

    if train_cfg.threads:
        torch.set_num_threads(train_cfg.threads)

    from pns_plugin.engine.distributed import init_distributed
    from pns_plugin.engine.runtime import resolve_device

    device = resolve_device(train_cfg.device)
    owns_group = not (torch_dist.is_available() and torch_dist.is_initialized())
    rank, world = init_distributed(device)
    lock = None
    try:
        lock = _lock_run_folder(out, rank, world)
        result = _train_and_evaluate(data, model_spec, train_cfg, out, resume, eval_split, rule, ks, device, rank,
                                     world, resume_if_present)
    except BaseException:
        if lock is not None:
            lock.release()
        if owns_group and torch_dist.is_available() and torch_dist.is_initialized():
            torch_dist.destroy_process_group()  # no barrier: the other ranks may never get there
        raise
    if lock is not None:
        lock.release()
    if owns_group:
        from pns_plugin.engine.distributed import cleanup_distributed

        cleanup_distributed()  # barrier (rank 0 has written everything), then destroy_process_group
    return result


def _lock_run_folder(out, rank: int, world: int):
    """Rank 0 locks ``out``; under DDP its answer is broadcast, so every rank fails alike when it is taken."""
    from pns_plugin.utils.run_lock import RunLockedError, acquire_run_lock

    lock, error = None, None
    if rank == 0:
        try:
            lock = acquire_run_lock(out)
        except RunLockedError as exc:
            error = str(exc)
    if world > 1:
        from pns_plugin.engine.distributed import dist_module

        box = [error]
        dist_module().broadcast_object_list(box, src=0)
        error = box[0]
    if error is not None:
        raise RunLockedError(error)
    return lock


def _train_and_evaluate(data, model_spec, train_cfg, out, resume, eval_split, rule, ks, device, rank, world,
                        resume_if_present=False):
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.transforms import train_transform
    from pns_plugin.engine.evaluation import check_ks, default_ks, evaluate, protocol_card
    from pns_plugin.engine.models import build_model, model_num_modes, run_label
    from pns_plugin.engine.runtime import seed_everything
    from pns_plugin.engine.spec_checks import check_model_size, check_world_size
    from pns_plugin.engine.trainer import Trainer

    check_world_size(data)
    check_model_size(model_spec)  # on the meta device, before seeding: no allocation, no random number
    ks = check_ks(ks or default_ks(model_spec), model_num_modes(model_spec), "ks")
    seed_everything(train_cfg.seed)
    model = build_model(model_spec)
    train_loader = build_loader(data, "train", train=True, rank=rank, world_size=world,
                                progress=train_cfg.progress and rank == 0)
    moving = MOVING_THRESHOLD if data.kind == "vehicle" else None
    validating = bool(train_cfg.val_every)
    eval_fn = val_fn = None
    val_loader = None
    if validating:
        if eval_split == "val":
            raise ConfigError("a validated run selects on the val split; evaluate it on another split (test)")
        val_loader = build_loader(data, "val", train=False, rank=rank, world_size=world, progress=False)

        def val_fn(net):
            return evaluate(net, val_loader, ks, rule, device)
    # Built now so that a val split that overlaps it fails before training; with validation it is
    # evaluated once, at the end, with the selected model.
    eval_loader = build_loader(data, eval_split, train=False, rank=rank, world_size=world, progress=False)
    recorder = _Recorders(model_spec) if world == 1 else None
    if validating:
        _check_disjoint(val_loader, eval_loader, data, eval_split)
    else:
        def eval_fn(net):
            return evaluate(net, eval_loader, ks, rule, device, moving_threshold=moving,
                            per_target=None if recorder is None else recorder.fresh())

    trainer = Trainer(model, train_cfg, out, transform=train_transform(data), eval_fn=eval_fn, val_fn=val_fn,
                      extra_state={"model_spec": model_spec.to_dict(), "data_spec": data.to_dict()})
    history = trainer.fit(train_loader, resume=resume, resume_if_present=resume_if_present)
    selection = None
    if validating:
        selection = _load_selected(trainer, Path(out))
        metrics = evaluate(trainer.model, eval_loader, ks, rule, device, moving_threshold=moving,
                           per_target=None if recorder is None else recorder.fresh())
    else:
        metrics = {k[len("eval_"):]: v for k, v in history[-1].items() if k.startswith("eval_")} if history else {}
    card = protocol_card(data, eval_loader, eval_split, rule, ks)
    card.update(model=run_label(model_spec, data), epochs=train_cfg.epochs, seed=train_cfg.seed, device=str(device),
                world_size=world, environment=run_environment(device), schedule=describe_schedule(train_cfg))
    if moving is not None:
        card.update(moving_targets=moving_rule(moving), num_moving=metrics.get("num_moving"))
    if getattr(train_loader, "target_filter", None):
        card["training_targets"] = train_loader.target_filter
    if selection is not None:
        card["selection"] = selection
    card.update(pns_card(model))
    checkpoint = Path(out) / ("best.pt" if selection is not None else "last.pt")
    result = {"history": history, "eval": metrics, "card": card, "checkpoint": str(checkpoint), "rank": rank}
    if recorder is not None and recorder.current is not None and recorder.current.rows:
        from pns_plugin.engine.strata import compact_rows

        result["per_target"] = compact_rows(recorder.current.rows)
    if rank == 0:
        from pns_plugin.utils.atomic import atomic_write_bytes

        atomic_write_bytes(Path(out) / f"eval_{eval_split}.json", json.dumps(
            {"metrics": metrics, "protocol_card": card}, indent=2, default=str).encode())
    return result


class _Recorders:
    """The per-target rows of the run's last evaluation of its evaluated split (a new
    :class:`~pns_plugin.engine.strata.PerTargetRecorder` for every evaluation; one process only: under DDP a rank
    sees its shard alone, so no rows are kept). They never enter the metrics, so a run's numbers are unchanged."""

    def __init__(self, model_spec) -> None:
        self.model_spec = model_spec
        self.current = None

    def fresh(self):
        from pns_plugin.engine.strata import PerTargetRecorder

        self.current = PerTargetRecorder.for_spec(self.model_spec)
        return self.current


def describe_schedule(cfg) -> str:
    """One line: the learning-rate schedule of a ``TrainConfig`` (for cards)."""
    parts = [f"{cfg.scheduler} from lr {cfg.lr:g}", f"per {cfg.schedule_unit}"]
    if cfg.scheduler == "cosine":
        parts.append(f"to {cfg.eta_min:g}")
    if cfg.scheduler == "multistep":
        ms = (f"milestones {list(cfg.milestones_frac)} of the run" if cfg.milestones_frac
              else f"milestones at epochs {list(cfg.milestones)}")
        parts.append(f"{ms}, x{cfg.gamma:g}")
    if cfg.warmup_frac:
        parts.append(f"warm-up {cfg.warmup_frac:g} of the run")
    parts.append(f"weight decay {cfg.weight_decay:g}")
    parts.append("no clip" if cfg.clip is None else f"clip {cfg.clip:g}")
    return ", ".join(parts)


def _load_selected(trainer, out: Path) -> dict[str, Any]:
    """Put the best-validation weights into ``trainer.model``; returns the card's ``selection`` entry."""
    sel = trainer.selection
    if sel.best_epoch is None:
        raise StateError("no validation gave a finite selection metric: there is no best epoch to evaluate")
    from pns_plugin.engine.checkpoint import load_checkpoint_file

    payload = load_checkpoint_file(out / "best.pt", map_location="cpu")
    if not isinstance(payload.get("model"), dict):
        raise StateError(f"{out / 'best.pt'} holds no model weights")
    if payload.get("epoch") != sel.best_epoch:
        raise StateError(f"{out / 'best.pt'} holds epoch {payload.get('epoch')}, the selection says {sel.best_epoch}")
    trainer.model.load_state_dict(payload["model"])
    curve = [[row["epoch"], row.get(f"val_{sel.metric}")] for row in trainer.history if f"val_{sel.metric}" in row]
    return {"split": "val", "metric": f"{sel.metric} (lower is better)", "selected_epoch": sel.best_epoch,
            "value": sel.best, "checkpoint": "best.pt", "epochs_trained": trainer.epoch,
            "stopped_early": sel.stopped, "patience": sel.patience, "min_delta": sel.min_delta,
            "val_num_agents": next((row.get("val_num_agents") for row in reversed(trainer.history)
                                    if "val_num_agents" in row), None),
            "val_curve": curve}


def _check_disjoint(val_loader, test_loader, data, eval_split: str) -> None:
    """Refuse to select on a validation split that shares samples with the evaluated split."""
    val = getattr(val_loader.dataset, "samples", None)
    test = getattr(test_loader.dataset, "samples", None)
    if val is None or test is None:
        return
    shared = {s.sample_id for s in val} & {s.sample_id for s in test}
    if shared:
        raise ConfigError(f"{data.dataset}: its val and {eval_split} splits share {len(shared)} samples (e.g. "
                          f"{sorted(shared)[0]}); selecting on val would select on {eval_split}")


def pns_card(model) -> dict:
    """``{"pns": {"form", "decoder_path"}}`` for a card: the PnS form and how ``X^K`` reached the decoder in the
    model's last forward (``PnSOutput.decoder_path``); ``{}`` without PnS or before any forward."""
    from pns_plugin.attach import is_attached, pns_output

    out = pns_output(model) if is_attached(model) else None
    if out is None:
        return {}
    return {"pns": {"form": model.get_submodule("pns").config.form, "decoder_path": out.decoder_path}}
