"""Trivial baselines (stationary, constant velocity, multi-modal constant velocity fitted on train) as models.

Each baseline is a :class:`ConstantVelocityModes`: an ``nn.Module`` with no parameters whose forward
returns the model output contract (``loc [N, M, T_f, 2]``, ``pi [N, M]``, ``target [N, T_f, 2]``,
``target_mask``, ``scene``), in the frame the bundled backbones predict in, so
:func:`pns_plugin.engine.evaluation.evaluate` scores it with the same code, metrics, best-of-K rule and
evaluated targets as a trained model:

- scene batches (:class:`~pns_plugin.data.types.SceneBatch`, GATraj): every agent is a target; the
  frame is the agent's last observed position (``target = future − current``, as GATraj's output);
- vehicle batches (:class:`~pns_plugin.data.types.VehicleBatch`, LAformer): the target of each sample
  (row 0 of ``agents``) in the sample's target-centric frame; ``target = future`` with ``future_mask``.

**Last observed velocity** (per agent, from the observed history ``h [T_h, 2]`` and its valid mask):
``j1`` is the last valid observed step and ``j0`` the valid step before it; ``v = (h[j1] − h[j0]) /
(j1 − j0)`` metres per step (missing steps in between are bridged; ``v = 0`` with fewer than two valid
steps). A mode ``(s, θ)`` — speed factor ``s``, heading offset ``θ`` (radians, counter-clockwise) —
predicts future step ``t = 1..T_f`` at ``h[j1] + (T_h − 1 − j1 + t) · s · R(θ) v``, i.e. it continues
from the last valid position as if the missing final steps had been observed moving the same way.

- :func:`stationary`: one mode ``(0, 0)``: the agent stays where it was last seen.
- :func:`constant_velocity`: one mode ``(1, 0)``.
- :func:`fit_multimodal_cv`: ``K`` modes ``(s_k, θ_k)`` chosen greedily on the training split (below).

**Fitting rule** (:func:`fit_multimodal_cv`). Candidate grid (:func:`default_grid`): speed factors
``s ∈ {0, 0.1, …, 2.0}`` (21 values) × heading offsets ``θ ∈ {−90°, −85°, …, 90°}`` (37 values), with
``s = 0`` kept once (``θ`` is irrelevant there): 741 candidates. Every candidate's ADE and FDE is
computed on every training target (:func:`pns_plugin.engine.metrics.displacement_errors`, one mode at a
time; the training loader is the evaluation one: no augmentation, fixed order). Greedy: starting from
the empty set, add the candidate that most lowers ``minADE_k + minFDE_k`` of the set on the training
split under the evaluation's best-of-K rule (``per_agent``: ADE and FDE minimised independently;
``per_agent_fde``: the mode of lowest FDE and its ADE; ``per_scene``: one mode per scene for each,
from the scene sums); ties go to the first candidate in grid order (speed, then heading, ascending).
Deterministic: no randomness, float64 sums. The modes are ranked by the order they were picked
(``pi`` strictly decreasing), so the ``k`` most probable modes of a fit with ``K ≥ k`` are exactly the
greedy fit with ``k`` modes: one fit at the largest ``K`` serves every smaller ``K``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from pns_plugin.core.errors import InputError, InputTypeError
from pns_plugin.data.types import SceneBatch, VehicleBatch
from pns_plugin.engine.metrics import BEST_OF_K_RULES, displacement_errors

__all__ = ["TrackView", "track_view", "last_velocity", "ConstantVelocityModes", "stationary", "constant_velocity",
           "default_grid", "fit_multimodal_cv", "greedy_select", "evaluate_baselines", "BASELINE_NAMES"]

#: The baselines' names, as commands and results files print them.
BASELINE_NAMES = ("stationary", "constant velocity", "multi-modal CV (fitted on train)")


@dataclass
class TrackView:
    """The evaluated targets of a batch, in the frame their model predicts in.

    Attributes:
        history: ``[N, T_h, 2]`` observed positions.
        history_mask: ``[N, T_h]`` bool, valid observed steps.
        target: ``[N, T_f, 2]`` ground-truth future.
        target_mask: ``[N, T_f]`` bool valid future steps, or ``None`` (complete tracks).
        scene: ``[N]`` long scene index (scene batches), or ``None``.
    """

    history: Tensor
    history_mask: Tensor
    target: Tensor
    target_mask: Tensor | None
    scene: Tensor | None


def track_view(batch: Any) -> TrackView:
    """The targets of a :class:`SceneBatch` (every agent, frame at its current position, as GATraj) or a
    :class:`VehicleBatch` (row 0, the sample's target-centric frame, as LAformer)."""
    if isinstance(batch, SceneBatch):
        local = batch.positions - batch.current[:, None]
        history = local[:, : batch.obs_len]
        mask = torch.ones(history.shape[:2], dtype=torch.bool, device=history.device)
        return TrackView(history, mask, local[:, batch.obs_len:], None, batch.batch)
    if isinstance(batch, VehicleBatch):
        return TrackView(batch.agents[:, 0], batch.agent_mask[:, 0].bool(), batch.future,
                         batch.future_mask.bool(), None)
    raise InputTypeError(f"trivial baselines take a SceneBatch or a VehicleBatch, got {type(batch).__name__}")


def last_velocity(history: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(anchor [N, 2], velocity [N, 2], lag [N])`` of the last observed velocity (module docstring).

    ``anchor = h[j1]`` (zeros when no step is valid), ``velocity = (h[j1] − h[j0]) / (j1 − j0)`` metres per
    step (zeros with fewer than two valid steps), ``lag = T_h − 1 − j1`` steps between the last valid
    observation and "now"."""
    if history.dim() != 3 or history.shape[-1] != 2 or mask.shape != history.shape[:2]:
        raise InputError(f"last_velocity: history must be [N, T_h, 2] with mask [N, T_h], got "
                         f"{list(history.shape)} and {list(mask.shape)}")
    n, t_h, _ = history.shape
    steps = torch.arange(t_h, device=history.device)
    valid = mask.bool()
    j1 = torch.where(valid, steps, -1).amax(1)  # [N], -1 without any valid step
    before = valid & (steps[None] < j1[:, None])
    j0 = torch.where(before, steps, -1).amax(1)
    rows = torch.arange(n, device=history.device)
    anchor = torch.where((j1 >= 0)[:, None], history[rows, j1.clamp(min=0)], history.new_zeros(()))
    prev = history[rows, j0.clamp(min=0)]
    gap = (j1 - j0).clamp(min=1).to(history.dtype)
    velocity = torch.where((j0 >= 0)[:, None], (anchor - prev) / gap[:, None], history.new_zeros(()))
    lag = torch.where(j1 >= 0, t_h - 1 - j1, 0)
    return anchor, velocity, lag


def _extrapolate(view: TrackView, pairs: Tensor) -> Tensor:
    """``[N, M, T_f, 2]`` trajectories of the modes ``pairs [M, 2]`` = (speed factor, heading offset rad)."""
    anchor, velocity, lag = last_velocity(view.history, view.history_mask)
    pairs = pairs.to(device=velocity.device, dtype=velocity.dtype)
    cos, sin = pairs[:, 1].cos(), pairs[:, 1].sin()
    vx, vy = velocity[:, None, 0], velocity[:, None, 1]  # [N, 1]
    mode_v = pairs[None, :, 0, None] * torch.stack([cos * vx - sin * vy, sin * vx + cos * vy], -1)  # [N, M, 2]
    t_f = view.target.shape[1]
    steps = lag[:, None].to(velocity.dtype) + torch.arange(1, t_f + 1, device=velocity.device, dtype=velocity.dtype)
    return anchor[:, None, None] + steps[:, None, :, None] * mode_v[:, :, None]


class ConstantVelocityModes(nn.Module):
    """A trivial baseline with ``M`` modes ``(speed factor, heading offset)`` on the last observed velocity.

    ``forward(batch)`` returns ``loc [N, M, T_f, 2]``, ``pi [N, M]`` (logits ``0, −1, −2, …``: mode 0 is
    the most probable), ``target [N, T_f, 2]``, ``target_mask`` and ``scene`` exactly as the backbone of
    that batch type (see :func:`track_view`); no loss, no parameters.

    Args:
        pairs: ``[M, 2]`` (speed factor, heading offset in radians), most probable first.
        name: what tables call it.
    """

    def __init__(self, pairs: Tensor | Sequence[Sequence[float]], name: str) -> None:
        super().__init__()
        pairs = torch.as_tensor(pairs, dtype=torch.float64)
        if pairs.dim() != 2 or pairs.shape[1] != 2 or pairs.shape[0] < 1:
            raise InputError(f"baseline modes must be [M >= 1, 2] (speed factor, heading offset), got "
                             f"{list(pairs.shape)}")
        if not bool(torch.isfinite(pairs).all()) or bool((pairs[:, 0] < 0).any()):
            raise InputError("baseline modes need finite values and speed factors >= 0")
        self.register_buffer("pairs", pairs)
        self.name = name
        self.num_fit_targets: int | None = None  # set by fit_multimodal_cv

    @property
    def num_modes(self) -> int:
        return int(self.pairs.shape[0])

    def describe(self) -> list[dict[str, float]]:
        """The modes as ``[{"speed_factor", "heading_offset_deg"}, ...]``, most probable first."""
        return [{"speed_factor": round(float(s), 6), "heading_offset_deg": round(math.degrees(float(h)), 6)}
                for s, h in self.pairs.tolist()]

    def forward(self, batch: Any) -> dict[str, Any]:
        view = track_view(batch)
        loc = _extrapolate(view, self.pairs).to(view.target.dtype)
        pi = -torch.arange(self.num_modes, device=loc.device, dtype=loc.dtype).expand(loc.shape[0], -1)
        return {"loc": loc, "pi": pi, "target": view.target, "target_mask": view.target_mask, "scene": view.scene}


def stationary() -> ConstantVelocityModes:
    """One mode: stay at the last observed position."""
    return ConstantVelocityModes([[0.0, 0.0]], "stationary")


def constant_velocity() -> ConstantVelocityModes:
    """One mode: the last observed velocity, unchanged."""
    return ConstantVelocityModes([[1.0, 0.0]], "constant velocity")


def default_grid() -> Tensor:
    """``[741, 2]`` candidates (speed factor, heading offset rad): ``s ∈ {0, 0.1, …, 2}`` × ``θ ∈ {−90°, −85°, …,
    90°}``, ``s = 0`` once; sorted by speed, then heading."""
    speeds = [round(0.1 * i, 10) for i in range(21)]
    headings = [math.radians(-90.0 + 5.0 * j) for j in range(37)]
    pairs = [(0.0, 0.0)] + [(s, h) for s in speeds[1:] for h in headings]
    return torch.tensor(pairs, dtype=torch.float64)


def _candidate_errors(loader: Iterable, grid: Tensor, progress: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-target ADE and FDE of every candidate, ``[N, C]`` each (float64), and the global scene index ``[N]``
    (one scene per target for vehicle batches)."""
    from tqdm.auto import tqdm

    from pns_plugin.utils.progress import bar_disabled

    ades, fdes, scenes = [], [], []
    offset = 0
    model = ConstantVelocityModes(grid, "candidates")
    for batch in tqdm(loader, desc="fit multi-modal CV", disable=bar_disabled(progress), leave=False):
        out = model(batch)
        loc, target, mask = out["loc"], out["target"], out["target_mask"]
        n, c, t_f, _ = loc.shape
        # the package's own errors, each (target, candidate) pair scored as a one-mode prediction
        flat_target = target[:, None].expand(n, c, t_f, 2).reshape(n * c, t_f, 2)
        flat_mask = None if mask is None else mask[:, None].expand(n, c, t_f).reshape(n * c, t_f)
        err = displacement_errors(loc.reshape(n * c, 1, t_f, 2), flat_target, flat_mask, "per_agent")
        ades.append(err["ade"].double().reshape(n, c).cpu().numpy())
        fdes.append(err["fde"].double().reshape(n, c).cpu().numpy())
        scene = out["scene"]
        local = torch.arange(n) if scene is None else scene.cpu()
        scenes.append(local.numpy() + offset)
        offset += int(local.max()) + 1 if n else 0
    if not ades:
        raise InputError("fit_multimodal_cv: the training loader yielded no batch")
    return np.concatenate(ades), np.concatenate(fdes), np.concatenate(scenes)


def greedy_select(ade: np.ndarray, fde: np.ndarray, k: int, rule: str = "per_agent",
                  scene: np.ndarray | None = None) -> list[int]:
    """Indices of ``k`` candidates chosen greedily to minimise ``minADE + minFDE`` (module docstring).

    Args:
        ade, fde: ``[N, C]`` per-target errors of each candidate.
        k: modes to choose (``1 ≤ k ≤ C``).
        rule: the best-of-K rule of :data:`~pns_plugin.engine.metrics.BEST_OF_K_RULES`.
        scene: ``[N]`` scene index (needed by ``per_scene``).

    Returns:
        ``k`` distinct column indices, in the order picked.
    """
    if rule not in BEST_OF_K_RULES:
        raise InputError(f"unknown best-of-K rule {rule!r}; valid: {sorted(BEST_OF_K_RULES)}")
    ade, fde = np.asarray(ade, dtype=np.float64), np.asarray(fde, dtype=np.float64)
    if ade.ndim != 2 or ade.shape != fde.shape or ade.shape[0] == 0:
        raise InputError(f"greedy_select: ade and fde must be the same non-empty [N, C], got {ade.shape}, {fde.shape}")
    n, c = ade.shape
    if not 1 <= int(k) <= c:
        raise InputError(f"greedy_select: k must be in 1..{c} (the candidates), got {k}")
    if rule == "per_scene":
        if scene is None:
            raise InputError("greedy_select: rule 'per_scene' needs the scene index [N]")
        _, inverse = np.unique(np.asarray(scene), return_inverse=True)
        sums_a = np.zeros((inverse.max() + 1, c))
        sums_f = np.zeros_like(sums_a)
        np.add.at(sums_a, inverse, ade)
        np.add.at(sums_f, inverse, fde)
        ade, fde = sums_a, sums_f  # per_scene = per_agent on the scene sums
    cur_a = np.full(ade.shape[0], np.inf)
    cur_f = np.full(ade.shape[0], np.inf)
    chosen: list[int] = []
    for _ in range(int(k)):
        new_f = np.minimum(cur_f[:, None], fde)
        if rule == "per_agent_fde":
            new_a = np.where(fde < cur_f[:, None], ade, cur_a[:, None])
        else:
            new_a = np.minimum(cur_a[:, None], ade)
        objective = (new_a.sum(0) + new_f.sum(0)) / n
        objective[chosen] = np.inf
        best = int(np.argmin(objective))  # the first of equal minima: grid order
        chosen.append(best)
        cur_a, cur_f = new_a[:, best], new_f[:, best]
    return chosen


def fit_multimodal_cv(loader: Iterable, k: int, rule: str = "per_agent", grid: Tensor | None = None,
                      progress: bool = False) -> ConstantVelocityModes:
    """Multi-modal constant velocity with ``k`` modes, fitted greedily on ``loader`` (a training split's
    evaluation loader: fixed order, no augmentation). See the module docstring for the grid and rule."""
    grid = default_grid() if grid is None else torch.as_tensor(grid, dtype=torch.float64)
    ade, fde, scene = _candidate_errors(loader, grid, progress)
    chosen = greedy_select(ade, fde, k, rule, scene)
    model = ConstantVelocityModes(grid[chosen], f"multi-modal CV (fitted on train, K = {k})")
    model.num_fit_targets = int(ade.shape[0])
    return model


def evaluate_baselines(spec: Any, split: str = "test", ks: Sequence[int] = (20, 1), rule: str = "per_agent",
                       progress: bool = False, fit_split: str = "train") -> dict[str, Any]:
    """Every trivial baseline on one split of a :class:`~pns_plugin.data.spec.DataSpec`.

    The multi-modal CV is fitted once on ``fit_split`` with ``max(ks)`` modes (its top-``k`` modes are the
    ``k``-mode fit, see the module docstring) and every baseline is scored by
    :func:`~pns_plugin.engine.evaluation.evaluate` on ``split``.

    Returns:
        ``{"metrics": {name: evaluate's dict}, "modes": {name: [{speed_factor, heading_offset_deg}]},
        "best": {"minADE_k": {"name", "value"}, ...}, "protocol_card": {...}}``; ``best`` names, for every
        metric, the baseline with the lowest value at that ``K``.
    """
    from pns_plugin.data.registry import build_loader
    from pns_plugin.engine.evaluation import evaluate, protocol_card

    ks = tuple(int(k) for k in ks)
    if not ks or min(ks) < 1:
        raise InputError(f"baselines: every K must be >= 1, got {list(ks)}")
    if rule not in BEST_OF_K_RULES:
        raise InputError(f"unknown best-of-K rule {rule!r}; valid: {sorted(BEST_OF_K_RULES)}")
    if split == fit_split:
        raise InputError(f"baselines: the multi-modal CV is fitted on {fit_split!r}; evaluate another split")
    fit_loader = build_loader(spec, fit_split, train=False, progress=False)
    eval_loader = build_loader(spec, split, train=False, progress=False)
    models = [stationary(), constant_velocity(), fit_multimodal_cv(fit_loader, max(ks), rule, progress=progress)]
    models[-1].name = BASELINE_NAMES[2]
    # allow_fewer_modes: a one-mode baseline is scored at every K (its best of K is its one mode), as its
    # tables say; the multi-modal CV is fitted with max(ks) modes.
    metrics = {m.name: evaluate(m, eval_loader, ks, rule, allow_fewer_modes=True) for m in models}
    best: dict[str, dict[str, Any]] = {}
    for key in (f"{m}_{k}" for k in ks for m in ("minADE", "minFDE")):
        name = min(metrics, key=lambda n: metrics[n][key])  # ties: the simpler baseline (listed first)
        best[key] = {"name": name, "value": metrics[name][key]}
    card = protocol_card(spec, eval_loader, split, rule, ks)
    card.update(fitted_on=fit_split, num_fit_targets=models[-1].num_fit_targets,
                fit_rule="greedy over 741 (speed factor, heading offset) pairs minimising minADE_K + minFDE_K "
                         "on the fit split (pns_plugin.engine.baselines)")
    return {"metrics": metrics, "modes": {m.name: m.describe() for m in models}, "best": best, "protocol_card": card}
