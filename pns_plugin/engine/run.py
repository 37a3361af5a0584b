"""``run_training``: data, model and trainer from three specs; train, evaluate, write the run folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["run_training"]


def run_training(data, model_spec, train_cfg, out: str | Path, resume: bool = False, eval_split: str = "test",
                 rule: str = "per_agent", ks: tuple[int, ...] | None = None) -> dict[str, Any]:
    """Train and evaluate one configuration; returns ``{"history", "eval", "card", "checkpoint"}``.

    Under ``torchrun`` this initialises the process group (unless the caller already did) and
    destroys it at the end; rank 0 alone writes the run folder."""
    import torch.distributed as torch_dist

    from pns_plugin.engine.distributed import init_distributed
    from pns_plugin.engine.runtime import resolve_device

    device = resolve_device(train_cfg.device)
    owns_group = not (torch_dist.is_available() and torch_dist.is_initialized())
    rank, world = init_distributed(device)
    try:
        result = _train_and_evaluate(data, model_spec, train_cfg, out, resume, eval_split, rule, ks, device, rank,
                                     world)
    except BaseException:
        if owns_group and torch_dist.is_available() and torch_dist.is_initialized():
            torch_dist.destroy_process_group()  # no barrier: the other ranks may never get there
        raise
    if owns_group:
        from pns_plugin.engine.distributed import cleanup_distributed

        cleanup_distributed()  # barrier (rank 0 has written everything), then destroy_process_group
    return result


def _train_and_evaluate(data, model_spec, train_cfg, out, resume, eval_split, rule, ks, device, rank, world):
    from pns_plugin.data.registry import build_loader
    from pns_plugin.data.transforms import train_transform
    from pns_plugin.engine.evaluation import default_ks, protocol_card
    from pns_plugin.engine.models import build_model, run_label
    from pns_plugin.engine.runtime import seed_everything
    from pns_plugin.engine.trainer import Trainer

    seed_everything(train_cfg.seed)
    model = build_model(model_spec)
    train_loader = build_loader(data, "train", train=True, rank=rank, world_size=world,
                                progress=train_cfg.progress and rank == 0)
    eval_loader = build_loader(data, eval_split, train=False, rank=rank, world_size=world, progress=False)
    ks = ks or default_ks(model_spec)
    from pns_plugin.engine.evaluation import evaluate

    def eval_fn(net):
        return evaluate(net, eval_loader, ks, rule, device)

    trainer = Trainer(model, train_cfg, out, transform=train_transform(data), eval_fn=eval_fn,
                      extra_state={"model_spec": model_spec.to_dict(), "data_spec": data.to_dict()})
    history = trainer.fit(train_loader, resume=resume)
    metrics = {k[len("eval_"):]: v for k, v in history[-1].items() if k.startswith("eval_")} if history else {}
    card = protocol_card(data, eval_loader, eval_split, rule, ks)
    card.update(model=run_label(model_spec, data), epochs=train_cfg.epochs, seed=train_cfg.seed, device=str(device),
                world_size=world)
    result = {"history": history, "eval": metrics, "card": card, "checkpoint": str(Path(out) / "last.pt"),
              "rank": rank}
    if rank == 0:
        from pns_plugin.utils.atomic import atomic_write_bytes

        atomic_write_bytes(Path(out) / f"eval_{eval_split}.json", json.dumps(
            {"metrics": metrics, "protocol_card": card}, indent=2, default=str).encode())
    return result
