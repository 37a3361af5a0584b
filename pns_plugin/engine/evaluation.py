"""Evaluation of any model that follows the output contract: best-of-K displacement errors, reduced over ranks."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import torch
from torch import nn

from pns_plugin.attach import is_attached, pns_output
from pns_plugin.engine.metrics import BEST_OF_K_RULES, MetricAccumulator, displacement_errors, top_k_modes
from pns_plugin.engine.runtime import unwrap

__all__ = ["evaluate", "format_metrics", "protocol_card", "default_ks", "split_strata"]


@torch.no_grad()
def evaluate(
    model: nn.Module,
    loader: Iterable,
    ks: tuple[int, ...] = (20, 1),
    rule: str = "per_agent",
    device: torch.device | str = "cpu",
    progress: bool = False,
    miss_threshold: float = 2.0,
    moving_threshold: float | None = None,
) -> dict[str, float]:
    """minADE_K / minFDE_K / miss rates over a loader, plus PnS tracing accuracy when attached.

    For ``K`` smaller than the number of modes, the ``K`` most probable modes (softmax of ``pi``) are
    used; ``K = 1`` is the most probable mode. Under ``torch.distributed`` the sums are reduced.

    ``moving_threshold`` (vehicle batches, one target per sample): the same metrics again over the
    *moving* targets only, those whose future reaches that many metres from their current position
    (:func:`pns_plugin.data.vehicle.moving.moving_mask`), as ``moving_<metric>``, with their count
    ``num_moving``. Scene batches (pedestrians) have no such stratum.

    Returns:
        ``{"minADE_20": ..., "minFDE_20": ..., "MR_20": ..., "MRmax_20": ..., "num_agents": ...,
        "pns_top1_acc": ..., "world_pred_acc": ...}`` (PnS keys only with PnS attached; ``moving_*``
        and ``num_moving`` only with ``moving_threshold`` on vehicle data).
    """
    from tqdm.auto import tqdm

    from pns_plugin.utils.progress import bar_disabled

    device = torch.device(device)
    was_training = model.training
    model.eval()
    inner = unwrap(model)
    acc = MetricAccumulator()
    for batch in tqdm(loader, desc="eval", disable=bar_disabled(progress), leave=False):
        batch = batch.to(device)
        # The unwrapped module: a DDP forward would sync buffers, a collective that deadlocks when the
        # ranks' evaluation shards have different numbers of batches.
        out = inner(batch)
        modes, probs = out["loc"], out["pi"].softmax(-1)
        moving = _moving_of(batch, out, moving_threshold)
        for k in ks:
            sel, _ = top_k_modes(modes, probs, k) if k < modes.shape[1] else (modes, probs)
            err = displacement_errors(sel, out["target"], out.get("target_mask"), rule, out.get("scene"),
                                      miss_threshold)
            for prefix, rows in [("", None)] + ([("moving_", moving)] if moving is not None else []):
                for name, key in (("minADE", "ade"), ("minFDE", "fde"), ("MR", "miss_fde"), ("MRmax", "miss_max")):
                    acc.update(f"{prefix}{name}_{k}", err[key] if rows is None else err[key][rows])
        acc.add("num_agents", out["target"].shape[0], 1)
        if moving is not None:
            acc.add("num_moving", int(moving.sum()), 1)
        if is_attached(inner) and pns_output(inner) is not None:
            trace = pns_output(inner)
            acc.add("pns_top1_acc", trace.hits, trace.labelled)
            world = getattr(batch, "predecessor_ids", None)
            if world is not None and trace.top_edges.shape[0] == world.shape[0]:
                top1 = trace.top_candidates()[..., 0]
                valid = world >= 0
                acc.add("world_pred_acc", int(((top1 == world) & valid).sum()), int(valid.sum()))
    acc.all_reduce()
    result = acc.compute()
    result["num_agents"] = acc.sums.get("num_agents", 0)
    if moving_threshold is not None and "num_moving" in acc.sums:
        result["num_moving"] = int(acc.sums["num_moving"])
    model.train(was_training)
    return result


def _moving_of(batch: Any, out: dict[str, Any], threshold: float | None):
    """``[N]`` bool moving targets of a vehicle batch (``None``: no threshold, or not one target per sample)."""
    future = getattr(batch, "future", None)
    if threshold is None or future is None or future.dim() != 3 or out["target"].shape[0] != future.shape[0]:
        return None
    from pns_plugin.data.vehicle.moving import moving_mask

    return moving_mask(future, getattr(batch, "future_mask", None), threshold)


def split_strata(metrics: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(all targets, moving targets)`` of :func:`evaluate`'s result (``moving_`` prefix removed)."""
    moving = {k[len("moving_"):]: v for k, v in metrics.items() if k.startswith("moving_")}
    if "num_moving" in metrics:
        moving["num_agents"] = metrics["num_moving"]
    rest = {k: v for k, v in metrics.items() if not k.startswith("moving_") and k != "num_moving"}
    return rest, moving



def format_metrics(metrics: dict[str, float], keys: Iterable[str] | None = None) -> str:
    keys = list(keys) if keys is not None else sorted(metrics)
    return "  ".join(f"{k}={metrics[k]:.4f}" if isinstance(metrics[k], float) and not math.isnan(metrics[k])
                     else f"{k}={metrics[k]}" for k in keys if k in metrics)


def protocol_card(spec, loader, split: str, rule: str, ks) -> dict[str, Any]:
    """A JSON-ready protocol card for an evaluation (dataset, split, counts, best-of-K rule, K).

    A loader from :func:`pns_plugin.data.registry.build_loader` also gives ``skipped`` (``{reason:
    count}`` of the inputs its dataset loader left out, ``{}`` when none) and ``skipped_inputs``
    (``{reason: [the first few file names or sample ids]}``), so the card says what was not scored.
    """
    from pns_plugin.data.catalog import get_dataset

    entry = get_dataset(spec.dataset)
    windows = getattr(loader, "windows", None)
    if entry.full_card is not None and windows is not None:
        card = entry.full_card(spec, windows, split, BEST_OF_K_RULES[rule], max(ks))
    else:
        card = {"dataset": spec.dataset, "split": split, "num_samples": len(loader.dataset)}
        if windows is not None:
            card.update(num_windows=windows.num_windows, num_agents=windows.num_agents)
        if entry.card is not None:
            card.update(entry.card(spec))
        card.update(best_of_k_rule=BEST_OF_K_RULES[rule])
    card["ks"] = list(ks)
    if hasattr(loader, "skipped"):
        card["skipped"] = dict(loader.skipped)
        card["skipped_inputs"] = {k: list(v) for k, v in getattr(loader, "skipped_inputs", {}).items()}
    return card


def default_ks(spec) -> tuple[int, ...]:
    """The K values a model's evaluation reports: GATraj 20 and 1; LAformer its modes, 5 and 1."""
    modes = spec.kwargs.get("num_modes", 20)
    if spec.backbone == "gatraj":
        return (20, 1)
    return tuple(sorted({modes, 5, 1} & set(range(1, modes + 1)), reverse=True))
