"""Evaluation of any model that follows the output contract: best-of-K displacement errors, reduced over ranks."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor, nn

from pns_plugin.attach import is_attached, pns_output
from pns_plugin.core.errors import ConfigError, InputError, NumericalError
from pns_plugin.engine.metrics import BEST_OF_K_RULES, MetricAccumulator, displacement_errors, top_k_modes
from pns_plugin.engine.runtime import unwrap

__all__ = ["evaluate", "check_ks", "format_metrics", "protocol_card", "default_ks", "split_strata"]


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
    nonfinite_as_miss: bool = False,
    allow_fewer_modes: bool = False,
    tracers: bool = False,
    per_target: Any = None,
) -> dict[str, float]:
    """minADE_K / minFDE_K / miss rates over a loader, plus PnS tracing accuracy when attached.

    For ``K`` smaller than the number of modes, the ``K`` most probable modes (softmax of ``pi``) are
    used; ``K = 1`` is the most probable mode. Under ``torch.distributed`` the sums are reduced.

    ``moving_threshold`` (vehicle batches, one target per sample): the same metrics again over the
    *moving* targets only, those whose future reaches that many metres from their current position
    (:func:`pns_plugin.data.vehicle.moving.moving_mask`), as ``moving_<metric>``, with their count
    ``num_moving``. Scene batches (pedestrians) have no such stratum.

    Non-finite predictions (a NaN or infinity anywhere in a target's ``loc [M, T, 2]`` or ``pi [M]``) are
    an error, :class:`~pns_plugin.core.errors.NumericalError`, naming how many targets and values and the
    first sample, raised after the whole loader (and, under DDP, every rank) has been seen. With
    ``nonfinite_as_miss`` they are scored instead: each such target is a miss at every K (``MR`` and
    ``MRmax`` count it as 1), it is left out of ``minADE``/``minFDE`` (which are means over the finite
    targets), and ``num_nonfinite`` says how many there were. A NaN is never a hit either way.

    ``K`` larger than the model's modes is an error (``minADE_20`` of a 4-mode model would be a best-of-4
    labelled best-of-20) unless ``allow_fewer_modes`` (the trivial baselines: one deterministic mode scored
    at every K, as their tables state).

    ``tracers`` (PnS attached): the trivial tracers on the same labelled steps as ``pns_top1_acc``, as
    ``tracer_*_acc`` (:func:`pns_plugin.engine.probe.tracer_counts`). ``per_target``: called as
    ``per_target(batch, k, errors)`` for every batch and K (:class:`pns_plugin.engine.strata.PerTargetRecorder`).

    Returns:
        ``{"minADE_20": ..., "minFDE_20": ..., "MR_20": ..., "MRmax_20": ..., "num_agents": ...,
        "pns_top1_acc": ..., "world_pred_acc": ...}`` (PnS keys only with PnS attached; ``moving_*``
        and ``num_moving`` only with ``moving_threshold`` on vehicle data; ``num_nonfinite`` only with
        ``nonfinite_as_miss``).
    """
    from tqdm.auto import tqdm

    from pns_plugin.utils.progress import bar_disabled

    ks = check_ks(ks)
    device = torch.device(device)
    was_training = model.training
    model.eval()
    inner = unwrap(model)
    acc = MetricAccumulator()
    first_bad: str | None = None
    for index, batch in enumerate(tqdm(loader, desc="eval", disable=bar_disabled(progress), leave=False)):
        batch = batch.to(device)
        # The unwrapped module: a DDP forward would sync buffers, a collective that deadlocks when the
        # ranks' evaluation shards have different numbers of batches.
        out = inner(batch)
        modes, probs = out["loc"], out["pi"].softmax(-1)
        moving = _moving_of(batch, out, moving_threshold)
        target, mask, scene = out["target"], out.get("target_mask"), out.get("scene")
        bad = _nonfinite_rows(out["loc"], out["pi"])
        n_bad = 0 if bad is None else int(bad.sum())
        if n_bad:
            acc.add("nonfinite_targets", n_bad, 1)
            acc.add("nonfinite_values", _nonfinite_values(out["loc"], out["pi"], bad), 1)
            if first_bad is None:
                first_bad = _sample_name(batch, out, int(bad.nonzero()[0, 0]), index)
        scored = moving
        if n_bad and nonfinite_as_miss:
            keep = ~bad
            modes, probs, target = modes[keep], probs[keep], target[keep]
            mask = None if mask is None else mask[keep]
            scene = None if scene is None else scene[keep]
            scored = None if moving is None else moving[keep]
        for k in ks:
            if k > modes.shape[1] and not allow_fewer_modes:
                raise InputError(f"evaluate: K = {k} is more than the model's {modes.shape[1]} modes (minADE_{k} "
                                 f"would be a best of {modes.shape[1]}); give K <= {modes.shape[1]}")
            sel, _ = top_k_modes(modes, probs, k) if k < modes.shape[1] else (modes, probs)
            err = displacement_errors(sel, target, mask, rule, scene, miss_threshold)
            if per_target is not None:
                if n_bad and nonfinite_as_miss:
                    raise InputError(f"evaluate: per-target rows cannot be written while {n_bad} non-finite "
                                     "target(s) are left out (nonfinite_as_miss): drop one of the two")
                per_target(batch, k, err)
            for prefix, rows in [("", None)] + ([("moving_", scored)] if scored is not None else []):
                for name, key in (("minADE", "ade"), ("minFDE", "fde"), ("MR", "miss_fde"), ("MRmax", "miss_max")):
                    acc.update(f"{prefix}{name}_{k}", err[key] if rows is None else err[key][rows])
            if n_bad and nonfinite_as_miss:
                for prefix, rows in [("", None)] + ([("moving_", moving)] if moving is not None else []):
                    misses = int(bad.sum()) if rows is None else int((bad & rows).sum())
                    for name in ("MR", "MRmax"):
                        acc.add(f"{prefix}{name}_{k}", misses, misses)
        acc.add("num_agents", out["target"].shape[0], 1)
        if moving is not None:
            acc.add("num_moving", int(moving.sum()), 1)
        if is_attached(inner) and pns_output(inner) is not None:
            trace = pns_output(inner)
            acc.add("pns_top1_acc", trace.hits, trace.labelled)
            if tracers:  # trivial tracers beside the top-1 accuracy, on the same labelled steps
                from pns_plugin.engine.probe import add_tracer_counts

                add_tracer_counts(acc, batch, trace, inner)
            world = getattr(batch, "predecessor_ids", None)
            if world is not None and trace.top_edges.shape[0] == world.shape[0]:
                top1 = trace.top_candidates()[..., 0]
                valid = world >= 0
                acc.add("world_pred_acc", int(((top1 == world) & valid).sum()), int(valid.sum()))
    acc.all_reduce()
    bad_targets = int(acc.sums.pop("nonfinite_targets", 0))
    bad_values = int(acc.sums.pop("nonfinite_values", 0))
    acc.counts.pop("nonfinite_targets", None)
    acc.counts.pop("nonfinite_values", None)
    model.train(was_training)
    if bad_targets and not nonfinite_as_miss:
        total = int(acc.sums.get("num_agents", 0))
        first = f"first: {first_bad}" if first_bad is not None else "on another process"
        raise NumericalError(
            f"evaluate: {bad_targets} of {total} targets have non-finite predictions ({bad_values} NaN/inf values "
            f"in loc/pi; {first}); a NaN is never scored as a hit: fix the model, or count them as misses "
            "with nonfinite_as_miss=True (pns eval --nonfinite-as-miss)")
    result = acc.compute()
    result["num_agents"] = acc.sums.get("num_agents", 0)
    if moving_threshold is not None and "num_moving" in acc.sums:
        result["num_moving"] = int(acc.sums["num_moving"])
    if nonfinite_as_miss:
        result["num_nonfinite"] = bad_targets
    return result


def check_ks(ks: Iterable[int], num_modes: int | None = None, name: str = "K") -> tuple[int, ...]:
    """``ks`` as a tuple, after checking that there is at least one, that each is an integer >= 1 and, given
    ``num_modes``, that none is more than the model's modes (a metric is never labelled with a K the
    model cannot produce). Raises :class:`ConfigError` naming ``name`` (``"--k"``, ``"ks"``)."""
    ks = tuple(ks)
    if not ks:
        raise ConfigError(f"{name}: give at least one K")
    for k in ks:
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1:
            raise ConfigError(f"{name}: every K must be an integer >= 1, got {list(ks)}")
    if num_modes is not None and max(ks) > num_modes:
        raise ConfigError(f"{name}: K = {max(ks)} is more than the model's {num_modes} modes (minADE_{max(ks)} "
                          f"would be a best of {num_modes}); give K <= {num_modes}")
    return ks


def _nonfinite_rows(loc: Tensor, pi: Tensor) -> Tensor | None:
    """``[N]`` bool: targets with a non-finite value in ``loc [N, M, T, 2]`` or ``pi [N, M]`` (``None``: all
    finite, the common case, checked with one reduction)."""
    if bool(torch.isfinite(loc).all()) and bool(torch.isfinite(pi).all()):
        return None
    return ~(torch.isfinite(loc).flatten(1).all(1) & torch.isfinite(pi).flatten(1).all(1))


def _nonfinite_values(loc: Tensor, pi: Tensor, rows: Tensor) -> int:
    return int((~torch.isfinite(loc[rows])).sum()) + int((~torch.isfinite(pi[rows])).sum())


def _sample_name(batch: Any, out: dict[str, Any], row: int, index: int) -> str:
    """A readable name of target ``row`` of evaluation batch ``index``: the sample or scene id the batch
    carries (``sample 'xyz'``, ``scene 'world-s0:3' agent 2``), else its position in the loader."""
    sample_ids = getattr(batch, "sample_ids", None)
    if sample_ids and len(sample_ids) == out["target"].shape[0]:
        return f"sample {sample_ids[row]!r}"
    scene = out.get("scene")
    scene_of = getattr(batch, "batch", None) if scene is None else scene
    if scene_of is not None and row < scene_of.shape[0]:
        s = int(scene_of[row])
        agent = int((scene_of[:row] == s).sum())  # the agent's place among its scene's rows
        ids = getattr(batch, "scene_ids", None)
        name = f"scene {ids[s]!r}" if ids and s < len(ids) else f"scene {s} of evaluation batch {index}"
        return f"{name} agent {agent}"
    return f"target {row} of evaluation batch {index}"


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
    """The K values a model's evaluation reports: GATraj 20 (its modes when it has fewer) and 1; LAformer its
    modes, 5 and 1."""
    modes = spec.kwargs.get("num_modes", 20)
    if spec.backbone == "gatraj":
        return tuple(sorted({min(20, modes), 1}, reverse=True))
    return tuple(sorted({modes, 5, 1} & set(range(1, modes + 1)), reverse=True))
