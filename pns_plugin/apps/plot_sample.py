"""What ``pns plot-sample`` and :func:`pns_plugin.apps.viz.plot_sample` draw: one sample of a split
as a batch of one, a checkpoint's model rebuilt, its modes and PnS's top predecessors for a target.

No drawing here (the figures are :mod:`pns_plugin.apps.viz`'s); the data loaders and models are
imported when used.

Vehicle data (``VehicleBatch``) is drawn in the target frame (origin at the target's current
position, its heading along ``+y``), scene data (``SceneBatch``: ETH/UCY, the generated world) in the
dataset's own frame; both in metres with equal axes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pns_plugin.core.errors import InputError

__all__ = ["SampleFigure", "load_sample", "load_model", "predict", "scene_target", "lane_label"]


@dataclass
class SampleFigure:
    """What :func:`pns_plugin.apps.viz.plot_sample` drew.

    Attributes:
        path: the PNG written.
        dataset, split, index, sample_id: which sample (``index`` into the split).
        num_samples: samples (vehicle data) or scenes (scene data) in the split.
        kind: ``"vehicle"`` or ``"scene"``; ``target``: row of the target agent.
        frame: the frame's description (as in the title).
        num_lanes: lane segments drawn (0 without a map).
        model: the checkpoint's model label, or ``None``.
        mode_probs: probabilities of the drawn modes (empty without a checkpoint).
        predecessors: ``[(row, probability)]`` drawn at future step ``step`` (0-based).
    """

    path: str
    dataset: str
    split: str
    index: int
    sample_id: str
    num_samples: int
    kind: str
    target: int
    frame: str
    num_lanes: int = 0
    model: str | None = None
    mode_probs: list[float] = field(default_factory=list)
    predecessors: list[tuple[int, float]] = field(default_factory=list)
    step: int | None = None


def lane_label(spec) -> str:
    """Legend entry of ``VehicleBatch.lanes`` for a spec's map (road centre lines are not lanes)."""
    if spec.map == "osm_navmap":
        return "OpenStreetMap road centre lines (not lanes)"
    return "HD-map lane centre lines"


def load_sample(spec, split: str, index: int):
    """``(batch, num_samples)``: sample ``index`` of ``split`` as a batch of one.

    Raises:
        InputError: ``index`` outside ``[0, num_samples)`` (the message names the range).
    """
    from pns_plugin.data.registry import build_loader

    loader = build_loader(spec, split, train=False, progress=False)
    n = len(loader.dataset)
    if not 0 <= int(index) < n:
        unit = "scenes" if spec.kind == "scene" else "samples"
        raise InputError(f"--index {index} is out of range: {spec.dataset} {split} has {n} {unit}, "
                         f"valid indices 0..{n - 1}")
    return loader.collate_fn([loader.dataset[int(index)]]), n


def load_model(checkpoint: str | os.PathLike):
    """``(model, model_spec, data_spec)`` rebuilt from a ``pns train`` checkpoint (as ``pns eval`` does): its
    specs are validated first (:func:`~pns_plugin.engine.spec_checks.checked_checkpoint_specs`: types,
    ranges, the model's size), so a bad file is a :class:`CheckpointError` naming the field before any
    model is built."""
    from pns_plugin.engine.checkpoint import CheckpointError, load_checkpoint_file
    from pns_plugin.engine.models import build_model
    from pns_plugin.engine.spec_checks import checked_checkpoint_specs

    payload = load_checkpoint_file(checkpoint)
    spec, data = checked_checkpoint_specs(checkpoint, payload)
    try:
        model = build_model(spec)
        model.load_state_dict(payload["model"])
    except (ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{checkpoint}: cannot rebuild its model {spec.label}: {exc}") from exc
    model.eval()
    return model, spec, data


def predict(model, batch, target: int = 0, top_k: int | None = None) -> dict[str, Any]:
    """The target's modes (in the batch's frame), their probabilities and PnS's per-step top-K.

    Returns ``{"modes": [M, T_f, 2], "probs": [M], "pred_rows": [T_f, K] or None,
    "pred_probs": [T_f, K] or None}`` as numpy arrays; ``pred_rows`` index the sample's agents
    (``-1`` = none). Scene models predict relative to each agent's last observation; the modes are
    moved back to the batch's frame here.
    """
    import torch

    from pns_plugin.attach import is_attached, pns_output
    from pns_plugin.data.types import SceneBatch

    model.eval()
    try:
        with torch.no_grad():
            out = model(batch)
    except (ValueError, RuntimeError, TypeError, AttributeError) as exc:
        raise InputError(f"the checkpoint's model cannot run on this sample: {exc}") from exc
    loc = out["loc"][target].float()
    scene = isinstance(batch, SceneBatch)
    if scene:
        loc = loc + batch.current[target].to(loc)  # GATraj: relative to the last observation
    result: dict[str, Any] = {"modes": loc.cpu().numpy(), "probs": out["pi"][target].softmax(-1).cpu().numpy(),
                              "pred_rows": None, "pred_probs": None}
    trace = pns_output(model) if is_attached(model) else None
    if trace is not None and trace.top_edges.shape[0] > target:
        rows = trace.top_candidates()[target]  # [T_f, K] pool indices
        if not scene:
            rows = torch.where(rows >= 0, rows - target * batch.agents.shape[1], rows)  # pool = b·A + row
        probs = trace.top_probs[target]
        if top_k is not None:
            rows, probs = rows[:, :top_k], probs[:, :top_k]
        result["pred_rows"], result["pred_probs"] = rows.cpu().numpy(), probs.float().cpu().numpy()
    return result


def scene_target(batch) -> int:
    """The scene agent to draw as the target: one that has a labelled predecessor (generated data),
    else the one that travels farthest over its history and future (a walker, not a bystander)."""
    pos = batch.positions.numpy()
    path = np.linalg.norm(np.diff(pos, axis=1), axis=-1).sum(1)
    if batch.predecessor_ids is not None:
        has = (batch.predecessor_ids >= 0).any(1).numpy()
        if has.any():
            path = np.where(has, path, -1.0)
    return int(np.argmax(path))
