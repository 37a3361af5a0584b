"""Model selection on a validation curve: the best epoch of a metric, and a plateau rule for stopping.

:class:`ValidationSelection` follows one metric (lower is better) over a run's validations:

- the *best* value so far is any strictly lower value (its epoch is the one ``best.pt`` holds);
- the plateau rule (``patience`` > 0) counts validations in a row whose value is not below the
  *reference* by more than the relative ``min_delta`` (``value < reference · (1 − min_delta)``);
  a value that is sets a new reference and resets the count. The run stops when the count reaches
  ``patience``. The reference is the best value at the last significant improvement, so a series
  of tiny improvements still ends in a plateau.

The state is plain numbers (it travels in checkpoints read with ``weights_only=True``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from pns_plugin.core.errors import ConfigError

__all__ = ["ValidationSelection", "plateau_stop", "default_select_metric"]


def default_select_metric(metrics: Mapping[str, Any]) -> str:
    """``minADE_<K>`` at the largest K among ``metrics``' keys (the selection metric when none is named)."""
    ks = [int(k.split("_", 1)[1]) for k in metrics if k.startswith("minADE_") and k.split("_", 1)[1].isdigit()]
    if not ks:
        raise ConfigError(f"no minADE_<K> among the validation metrics {sorted(metrics)}; name one with "
                          f"--select-metric")
    return f"minADE_{max(ks)}"


@dataclass
class ValidationSelection:
    """Best epoch and plateau state of one validation metric (see the module docstring).

    Attributes:
        metric: the metric minimised (``None`` until the first validation names it).
        patience: validations without a significant improvement before stopping (0 = never).
        min_delta: relative improvement that counts as significant.
        best / best_epoch: the lowest value so far and its epoch.
        reference: the value of the last significant improvement.
        stale: validations since then.
        stopped_epoch: the epoch after which the plateau rule stopped the run (``None``: not stopped).
    """

    metric: str | None = None
    patience: int = 0
    min_delta: float = 0.0
    best: float | None = None
    best_epoch: int | None = None
    reference: float | None = None
    stale: int = 0
    stopped_epoch: int | None = None

    def update(self, epoch: int, metrics: Mapping[str, Any]) -> bool:
        """Record the validation of ``epoch``; returns whether it is the best so far."""
        if self.metric is None:
            self.metric = default_select_metric(metrics)
        if self.metric not in metrics:
            raise ConfigError(f"selection metric {self.metric!r} is not among the validation metrics "
                              f"{sorted(metrics)}")
        value = float(metrics[self.metric])
        finite = math.isfinite(value)
        is_best = finite and (self.best is None or value < self.best)
        if is_best:
            self.best, self.best_epoch = value, int(epoch)
        if finite and (self.reference is None or value < self.reference * (1.0 - self.min_delta)):
            self.reference, self.stale = value, 0
        else:
            self.stale += 1
        if self.patience and self.stale >= self.patience:
            self.stopped_epoch = int(epoch)
        return is_best

    @property
    def stopped(self) -> bool:
        return self.stopped_epoch is not None

    def state_dict(self) -> dict[str, Any]:
        return asdict(self)

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for key, value in state.items():
            if key in ("patience", "min_delta"):
                continue  # the run's own settings win (they are its TrainConfig)
            setattr(self, key, value)


def plateau_stop(values: Iterable[float], patience: int, min_delta: float = 0.0) -> int | None:
    """The index (0-based) of the validation after which the plateau rule stops, or ``None``.

    >>> plateau_stop([3.0, 2.0, 1.99, 1.98, 1.985], patience=2, min_delta=0.01)
    3
    """
    sel = ValidationSelection(metric="m", patience=patience, min_delta=min_delta)
    for i, value in enumerate(values):
        sel.update(i, {"m": value})
        if sel.stopped:
            return i
    return None
