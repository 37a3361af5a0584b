"""Training budgets of the reproductions (smoke / default / paper) and the ``TrainConfig`` each one gives."""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["Budget", "BUDGETS", "RECIPE_BUDGETS", "RECIPE_VAL_FRACTION", "SCHEDULES", "resolve_budget", "schedule_of",
           "train_config"]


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
    elif getattr(args, "recipe", False):
        budget = RECIPE_BUDGETS[backbone]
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


#: The competence recipes (``--recipe``, issue 22/23): the budget at which the model without PnS passed the
#: competence gate here, trained with validation-based selection (``best.pt``; the test split read once).
RECIPE_BUDGETS = {
    "gatraj": Budget("recipe", 20, 150, 16),
    "laformer": Budget("recipe", 80, None, 16),
}
#: ETH/UCY's GATraj protocol has no validation split: the recipe carves the last tenth of every
#: training file's frames (``DataSpec.val_fraction``, ``pns train --val-fraction 0.1``).
RECIPE_VAL_FRACTION = 0.1
RECIPE_DESCRIPTION = {
    "gatraj": "recipe: GATraj's cosine (5e-4 to 1e-5 over the run), validation every epoch on the last 10 % of "
              "every training file's frames, test read once with the validation-selected (minADE_20) model",
    "laformer": "recipe: cosine 1e-3 to 1e-5 over the run, weight decay 1e-4 (Adam's L2), validation every epoch, "
                "test read once with the validation-selected (minADE_10) model",
}

#: ``train_config(schedule=...)`` values.
SCHEDULES = ("published", "scaled", "recipe")


def schedule_of(args: argparse.Namespace) -> str:
    """``"recipe"`` with ``--recipe``, else ``"published"``."""
    return "recipe" if getattr(args, "recipe", False) else "published"


def train_config(backbone: str, budget: Budget, seed: int, device: str, progress: bool = False,
                 threads: int | None = None, schedule: str = "published"):
    """The backbone's published preset (``TrainConfig.preset``) with the budget's epochs, steps and batch.

    Exactly what ``pns train --backbone B --epochs E [--max-steps-per-epoch S] --batch-size N --seed s
    --threads T`` builds.

    Args:
        threads: the torch thread count the run computes with, stored in its config and so in its
            ``pns train`` command (``--threads``): float rounding, and so a run's numbers, depend on
            it. ``None``: this process's ``torch.get_num_threads()`` (``pns reproduce`` pins it from
            its ``--threads``, default 1).
        schedule: ``"published"`` keeps the preset's schedule as it is (LAformer's ×0.3 milestones
            stay at epochs 16, 32 and 48, so a 25-epoch budget decays once and a 3-epoch one never);
            ``"scaled"`` gives LAformer its milestones as fractions of the run
            (``--milestones-frac 0.32 0.64 0.96``: the published epochs at 50 epochs, the same
            fractions of any other budget). GATraj's cosine already spans the run either way.
            ``"recipe"`` (:data:`RECIPE_DESCRIPTION`): validation every epoch with ``best.pt``
            selection, and for LAformer cosine to 1e-5 with weight decay 1e-4 (``pns train
            --scheduler cosine --eta-min 1e-5 --weight-decay 1e-4 --val-every 1``).
    """
    import torch

    from pns_plugin.core.errors import ConfigError
    from pns_plugin.engine.config import LAFORMER_MILESTONES_FRAC, TrainConfig

    if schedule not in SCHEDULES:
        raise ConfigError(f"train_config: schedule must be one of {SCHEDULES}, got {schedule!r}")
    extra: dict = {}
    if schedule == "scaled" and backbone == "laformer":
        extra = {"milestones": (), "milestones_frac": LAFORMER_MILESTONES_FRAC}
    elif schedule == "recipe":
        extra = {"val_every": 1}
        if backbone == "laformer":
            extra.update(scheduler="cosine", eta_min=1e-5, weight_decay=1e-4, milestones=())
    return TrainConfig.preset(backbone, epochs=budget.epochs, batch_size=budget.batch_size, seed=seed, device=device,
                              max_steps_per_epoch=budget.max_steps_per_epoch, progress=progress,
                              threads=int(threads) if threads is not None else torch.get_num_threads(), **extra)
