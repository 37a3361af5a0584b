"""Learning-rate schedules defined as fractions of the run (cosine, multistep, warm-up), stepped per epoch or step.

A schedule is a closed-form function of the *position* ``p`` (epochs or optimiser steps taken so far)
and the run's *length* ``N`` (epochs, or epochs × steps per epoch), so a 3-epoch run decays over its
3 epochs exactly as a 50-epoch run decays over its 50 (:func:`learning_rate`):

- warm-up (``warmup_frac``): ``W = round(warmup_frac · N)`` positions; for ``p < W`` the rate is the
  schedule's rate times ``(p + 1) / W`` (from ``lr / W`` at the first position up to the full rate);
- ``"cosine"``: ``eta_min + (lr − eta_min) · (1 + cos(π · (p − W) / (N − W))) / 2`` for ``p ≥ W``
  (``lr`` during the warm-up); as torch's ``CosineAnnealingLR`` with ``T_max = N``, the rate reaches
  ``eta_min`` at ``p = N``, one position after the last one trained;
- ``"multistep"``: ``lr · gamma^j`` with ``j`` the number of milestones ``m ≤ p``; milestones are
  ``round(f · N)`` for fractions ``f`` (``milestones_frac``; LAformer's 16/32/48 of 50 epochs are
  0.32/0.64/0.96 and give back 16, 32, 48 at ``N = 50``) or epochs (``milestones``: ``m · steps per
  epoch`` when stepping per step);
- ``"none"``: ``lr``.

:class:`RunSchedule` applies it to an optimiser; its ``state_dict`` is plain numbers (checkpoints are
read with ``torch.load(weights_only=True)``), and the rate of a resumed run is recomputed from the
position, so a resume is bit-exact.
"""

from __future__ import annotations

import math
from typing import Any

from pns_plugin.core.errors import ConfigError, StateError

__all__ = ["learning_rate", "milestone_positions", "warmup_positions", "RunSchedule", "uses_run_schedule"]


def uses_run_schedule(cfg) -> bool:
    """Whether ``cfg`` (a :class:`~pns_plugin.engine.config.TrainConfig`) needs :class:`RunSchedule`.

    The published per-epoch schedules (``cosine`` / ``multistep`` with epoch milestones / ``none``,
    no warm-up) keep torch's own schedulers, so runs and checkpoints made before these schedules
    existed train and resume exactly as they did.
    """
    return cfg.schedule_unit == "step" or bool(cfg.milestones_frac) or cfg.warmup_frac > 0


def warmup_positions(cfg, total: int) -> int:
    """``W``: positions of the linear warm-up, ``round(warmup_frac · total)``."""
    return int(round(cfg.warmup_frac * total))


def milestone_positions(cfg, total: int, steps_per_epoch: int = 1) -> tuple[int, ...]:
    """Positions at which ``multistep`` multiplies the rate by ``gamma``.

    ``round(f · total)`` for each fraction of ``milestones_frac``; else each epoch milestone times
    ``steps_per_epoch`` when the schedule steps per step (``schedule_unit="step"``), as is otherwise.
    """
    if cfg.milestones_frac:
        return tuple(int(round(f * total)) for f in cfg.milestones_frac)
    scale = steps_per_epoch if cfg.schedule_unit == "step" else 1
    return tuple(int(m) * scale for m in cfg.milestones)


def learning_rate(cfg, position: int, total: int, steps_per_epoch: int = 1, base_lr: float | None = None) -> float:
    """The learning rate at ``position`` of a run of ``total`` positions (see the module docstring).

    Args:
        cfg: the run's ``TrainConfig``.
        position: epochs (``schedule_unit="epoch"``) or optimiser steps taken so far, ``>= 0``.
        total: the run's length in the same unit, ``>= 1``.
        steps_per_epoch: converts epoch milestones to steps (``schedule_unit="step"`` only).
        base_lr: the initial rate (default ``cfg.lr``).
    """
    if total < 1 or position < 0:
        raise ConfigError(f"learning_rate needs total >= 1 and position >= 0, got total={total}, position={position}")
    lr = cfg.lr if base_lr is None else base_lr
    warm = warmup_positions(cfg, total)
    if cfg.scheduler == "cosine":
        if position < warm:
            rate = lr
        else:
            span = max(total - warm, 1)
            progress = min((position - warm) / span, 1.0)
            rate = cfg.eta_min + (lr - cfg.eta_min) * (1.0 + math.cos(math.pi * progress)) / 2.0
    elif cfg.scheduler == "multistep":
        passed = sum(1 for m in milestone_positions(cfg, total, steps_per_epoch) if m <= position)
        rate = lr * cfg.gamma ** passed
    elif cfg.scheduler == "none":
        rate = lr
    else:
        raise ConfigError(f"unknown scheduler {cfg.scheduler!r}; use 'cosine', 'multistep' or 'none'")
    if position < warm:
        rate *= (position + 1) / warm
    return rate


class RunSchedule:
    """Sets an optimiser's rate from :func:`learning_rate` at the current position.

    The trainer calls :meth:`set_length` once it knows the run's length (steps per epoch come from the
    loader), then :meth:`step` after every epoch or every optimiser step (``unit``).
    """

    def __init__(self, optimizer, cfg) -> None:
        self.optimizer = optimizer
        self.cfg = cfg
        self.unit = cfg.schedule_unit
        self.base_lrs = [float(g["lr"]) for g in optimizer.param_groups]
        self.position = 0
        self.total: int | None = cfg.epochs if self.unit == "epoch" else None
        self.steps_per_epoch = 1
        if self.total is not None:
            self._apply()

    def set_length(self, steps_per_epoch: int) -> None:
        """Fix the run's length (``epochs × steps_per_epoch`` for a per-step schedule) and apply the rate."""
        if steps_per_epoch < 1:
            raise StateError(f"a schedule needs at least one step per epoch, got {steps_per_epoch}")
        self.steps_per_epoch = int(steps_per_epoch)
        if self.unit == "step":
            self.total = self.cfg.epochs * self.steps_per_epoch
        self._apply()

    def step(self) -> None:
        self.position += 1
        self._apply()

    def _apply(self) -> None:
        if self.total is None:
            raise StateError("RunSchedule.set_length must be called before a per-step schedule is used")
        for group, base in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = learning_rate(self.cfg, self.position, self.total, self.steps_per_epoch, base)

    def get_last_lr(self) -> list[float]:
        return [float(g["lr"]) for g in self.optimizer.param_groups]

    def state_dict(self) -> dict[str, Any]:
        """Plain numbers only: ``{"kind", "unit", "position", "total", "steps_per_epoch", "base_lrs"}``."""
        return {"kind": "run_schedule", "unit": self.unit, "position": self.position, "total": self.total,
                "steps_per_epoch": self.steps_per_epoch, "base_lrs": list(self.base_lrs)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("kind") != "run_schedule" or state.get("unit") != self.unit:
            raise StateError(f"checkpoint scheduler state {sorted(state)} is not a {self.unit}-stepped run schedule")
        self.position = int(state["position"])
        self.base_lrs = [float(v) for v in state["base_lrs"]]
        self.steps_per_epoch = int(state.get("steps_per_epoch", 1))
        if state.get("total") is not None:
            self.total = int(state["total"])
            self._apply()
