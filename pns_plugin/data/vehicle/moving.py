"""Moving targets: a vehicle target's displacement, the training-target filter and the evaluation stratum.

**Displacement** of a target is the largest distance from its current position ("now", the origin of
the target frame) that it reaches at a valid step of a span:

- ``"future"`` (the default): the valid future steps, i.e. the training label itself;
- ``"window"``: the valid observed steps of the target and its valid future steps.

Both use only what a training label may use (the target's own track: its observations, an input,
and its future, the label); neither looks at another split. ``"future"`` is the default because it
is the rule of the evaluation stratum: a filtered training set is then exactly the stratum it is
reported on (moving = at least :data:`MOVING_THRESHOLD` m over the future). ``"window"`` keeps the
cars that moved earlier and stop (waiting at a light, braking to a halt) and drops only those that
stand still the whole window (parked cars, which dominate Argoverse 1 ``targets=all``), so the
model still learns stopping.

**Training filter** (``DataSpec.min_target_displacement`` / ``target_displacement_span``, ``pns
train --min-target-displacement 2.0``): applied to the ``train`` split only; validation and test keep
every target and are reported on all targets and on the moving ones (:func:`moving_mask`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from pns_plugin.data.errors import InvalidChoiceError

__all__ = ["SPANS", "MOVING_THRESHOLD", "target_displacement", "filter_moving_targets", "moving_mask",
           "moving_rule"]

#: ``DataSpec.target_displacement_span`` values.
SPANS = ("future", "window")
#: Metres over the future from which a target counts as moving in the evaluation stratum.
MOVING_THRESHOLD = 2.0


def target_displacement(sample, span: str = "future") -> float:
    """Largest distance (metres) from the current position at a valid step of ``span``.

    Args:
        sample: a :class:`~pns_plugin.data.vehicle.VehicleSample` (target frame: now is ``(0, 0)``,
            ``future [T_f, 2]`` with ``future_mask [T_f]``; ``agents[0] [T_h, 2]`` with ``agent_mask[0]``).
        span: ``"future"`` or ``"window"`` (observed + future).
    """
    if span not in SPANS:
        raise InvalidChoiceError("target_displacement_span", span, SPANS)
    now = np.asarray(sample.agents[0, -1], dtype=np.float64)
    points = [np.asarray(sample.future, dtype=np.float64)[np.asarray(sample.future_mask, dtype=bool)]]
    if span == "window":
        points.append(np.asarray(sample.agents[0], dtype=np.float64)[np.asarray(sample.agent_mask[0], dtype=bool)])
    pts = np.concatenate(points, axis=0)
    if len(pts) == 0:
        return 0.0
    return float(np.linalg.norm(pts - now, axis=-1).max())


def filter_moving_targets(samples: Sequence, min_displacement: float, span: str = "future") -> tuple[list, int]:
    """``(kept, dropped)``: the samples whose target's displacement over ``span`` is ``>= min_displacement``."""
    kept = [s for s in samples if target_displacement(s, span) >= min_displacement]
    return kept, len(samples) - len(kept)


def moving_mask(future: Tensor, future_mask: Tensor | None, threshold: float = MOVING_THRESHOLD) -> Tensor:
    """``[N]`` bool: targets whose future reaches ``threshold`` m from the current position (the origin).

    Args:
        future: ``[N, T_f, 2]`` ground-truth futures in each target's frame (now at the origin).
        future_mask: ``[N, T_f]`` bool valid steps, or ``None`` (all valid).
    """
    dist = future.norm(dim=-1)  # [N, T_f]
    if future_mask is not None:
        dist = dist.masked_fill(~future_mask.bool(), 0.0)
    return dist.amax(dim=-1) >= threshold if dist.shape[-1] else torch.zeros(dist.shape[0], dtype=torch.bool)


def moving_rule(threshold: float = MOVING_THRESHOLD) -> str:
    """The stratum's rule as a card states it."""
    return f"moving: the target's future reaches >= {threshold:g} m from its current position"
