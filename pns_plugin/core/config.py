"""``PnSConfig``: every setting of the PnS module, with the paper's defaults."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

__all__ = ["PnSConfig"]


@dataclass(frozen=True)
class PnSConfig:
    """Configuration of predecessor tracing (paper Sec. 3, implementation details and Tables 5–10).

    Args:
        top_k: number of predecessors selected per future step (Eq. 5; paper K = 2). Clamped to the
            number of candidates of each successor.
        loss_weight: λ of Eq. 9, ``L = λ·L_PnS + L_cls + L_NLL`` (paper 0.5).
        distance: φ used for the ground-truth predecessor labels (Eq. 8), ``"l2"`` (paper) or ``"l1"``.
        num_heads: heads of the scaled dot-product attention of Eq. 1.
        hidden_dim: width of the tracing MLP of Eq. 2 and of the aggregation; ``None`` means the
            backbone's encoding width ``D``.
        max_distance: optional candidate filter (appendix Table 10): only candidates whose current
            position lies within this L2 distance (metres) of the successor's. ``None`` disables it.
        field_of_view: optional candidate filter: only candidates within ``±field_of_view/2`` radians
            of the successor's heading (the paper uses ``[-90°, 90°]``, i.e. ``math.pi``). ``None``
            disables it.
        label_max_distance: optional: a step whose closest candidate trace is farther than this from
            the ground-truth position has no predecessor (masked out of the loss). ``None`` means
            the paper's rule (always the arg-min).
        step_embedding: add a learned embedding of the future step to each selected token, so the
            decoder knows *when* a predecessor applies (the paper's Eq. 5 keeps one token per step).
        zero_init_fusion: start the fusion's output layer at zero so that attaching to a trained
            backbone leaves its predictions unchanged at step 0 (LoRA-style). Off by default, as in
            joint training from scratch.
        add_loss_to_output: let the adapter add ``λ·L_PnS`` to the loss the model returns (for
            models that compute their loss inside ``forward``). The PnS loss is always available
            through :func:`pns_plugin.pns_output` as well.
        dropout: dropout inside the PnS MLPs.
        relative_trace: add an embedding of each candidate's observed trace *as seen from the
            successor* (its frame: origin at the successor, heading along +x) to ``h^p`` in the
            tracer and the aggregation. An extension of the paper: backbones with
            translation-normalised encodings (GATraj) otherwise cannot tell where a predecessor's
            trace lies. ``False`` gives the paper's exact formulation (``h^p`` only).
    """

    top_k: int = 2
    loss_weight: float = 0.5
    distance: Literal["l2", "l1"] = "l2"
    num_heads: int = 4
    hidden_dim: int | None = None
    max_distance: float | None = None
    field_of_view: float | None = None
    label_max_distance: float | None = None
    step_embedding: bool = True
    zero_init_fusion: bool = False
    add_loss_to_output: bool = True
    dropout: float = 0.0
    relative_trace: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.top_k, int) or self.top_k < 1:
            raise ValueError(f"PnSConfig.top_k must be an integer >= 1, got {self.top_k!r}")
        if self.loss_weight < 0:
            raise ValueError(f"PnSConfig.loss_weight (λ) must be >= 0, got {self.loss_weight!r}")
        if self.distance not in ("l2", "l1"):
            raise ValueError(f"PnSConfig.distance must be 'l2' or 'l1', got {self.distance!r}")
        if self.num_heads < 1:
            raise ValueError(f"PnSConfig.num_heads must be >= 1, got {self.num_heads!r}")
        if self.max_distance is not None and self.max_distance <= 0:
            raise ValueError(f"PnSConfig.max_distance must be > 0 or None, got {self.max_distance!r}")
        if self.field_of_view is not None and not 0 < self.field_of_view <= 2 * math.pi:
            raise ValueError(
                f"PnSConfig.field_of_view must be in (0, 2π] radians or None, got {self.field_of_view!r}"
            )
        if not 0 <= self.dropout < 1:
            raise ValueError(f"PnSConfig.dropout must be in [0, 1), got {self.dropout!r}")

    @classmethod
    def paper_thresholds(cls, **overrides: Any) -> PnSConfig:
        """The thresholded variant of appendix Table 10: 20 m and ``[-90°, 90°]``."""
        return cls(**{"max_distance": 20.0, "field_of_view": math.pi, **overrides})

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PnSConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise TypeError(f"unknown PnSConfig field(s) {unknown}; valid fields: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
