"""Training budgets of the reproductions (smoke / default / paper) and the ``TrainConfig`` each one gives."""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["Budget", "BUDGETS", "resolve_budget", "train_config"]


@dataclass
class Budget:
    """How long each configuration trains (and on how much data)."""

    name: str  # "smoke", "default", "paper" (then "+overrides" when flags changed it)
    epochs: int
    max_steps_per_epoch: int | None
    batch_size: int
    limit: int | None = None  # vehicle sequences per split (None = all)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        steps = f", at most {self.max_steps_per_epoch} steps/epoch" if self.max_steps_per_epoch else ""
        limit = f", first {self.limit} sequences per split" if self.limit else ""
        return f"{self.name}: {self.epochs} epoch(s){steps}, batch {self.batch_size}{limit}"


#: Smoke and paper budgets per backbone (each table has its own default budget).
BUDGETS = {
    ("gatraj", "smoke"): Budget("smoke", 1, 2, 4),
    ("laformer", "smoke"): Budget("smoke", 1, 2, 8, limit=40),
    ("gatraj", "paper"): Budget("paper", 1000, None, 32),
    ("laformer", "paper"): Budget("paper", 50, None, 32),
}


def resolve_budget(args: argparse.Namespace, backbone: str, default: Budget) -> Budget:
    """``--smoke`` / ``--paper-budget`` / the table's default, then the explicit overrides."""
    if getattr(args, "smoke", False):
        budget = BUDGETS[(backbone, "smoke")]
    elif getattr(args, "paper_budget", False):
        budget = BUDGETS[(backbone, "paper")]
    else:
        budget = default
    budget = Budget(**budget.to_dict())
    changed = False
    if getattr(args, "epochs", None) is not None:
        budget.epochs, changed = args.epochs, True
    if getattr(args, "max_steps_per_epoch", None) is not None:
        budget.max_steps_per_epoch, changed = (args.max_steps_per_epoch or None), True
    if getattr(args, "batch_size", None) is not None:
        budget.batch_size, changed = args.batch_size, True
    if getattr(args, "limit", None) is not None and backbone == "laformer":
        budget.limit, changed = (args.limit or None), True
    if changed:
        budget.name += "+overrides"
    return budget


def train_config(backbone: str, budget: Budget, seed: int, device: str, progress: bool = False):
    """The backbone's published preset (``TrainConfig.preset``) with the budget's epochs, steps and batch.

    Exactly what ``pns train --backbone B --epochs E [--max-steps-per-epoch S] --batch-size N --seed s``
    builds: the preset's schedule is kept as it is (LAformer's ×0.3 milestones stay at epochs 16, 32
    and 48, so a 25-epoch budget decays once, as ``pns train --epochs 25`` does). Earlier versions
    scaled the milestones to the budget, which made reproduction rows differ from ``pns train``.
    """
    from pns_plugin.engine.config import TrainConfig

    return TrainConfig.preset(backbone, epochs=budget.epochs, batch_size=budget.batch_size, seed=seed, device=device,
                              max_steps_per_epoch=budget.max_steps_per_epoch, progress=progress)
