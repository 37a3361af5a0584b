"""How ``baselines.json`` names an evaluation: ``(DataSpec, split, best-of-K rule)`` → a short stable id.

A module of its own, below both :mod:`pns_reproductions.baselines` (which writes the file) and
:mod:`pns_reproductions.rendering` (which reads it beside each table), so neither imports the other.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

__all__ = ["BASELINES_FILE", "evaluation_id"]

BASELINES_FILE = "baselines.json"
#: DataSpec fields that never change which targets are evaluated or fitted.
_IGNORED = ("data_root", "batch_size", "num_workers")


def _canonical(spec) -> dict[str, Any]:
    values = {k: v for k, v in spec.to_dict().items() if k not in _IGNORED}
    if spec.dataset not in ("world", "world_targets"):
        values.pop("seed", None)  # shuffling only; the generated world is drawn from it
    return values


def evaluation_id(spec, split: str, rule: str) -> str:
    """A short stable id of ``(DataSpec, split, rule)``: the dataset, split and a hash of the rest."""
    payload = json.dumps({"spec": _canonical(spec), "split": split, "rule": rule}, sort_keys=True, default=str)
    sub = f"/{spec.subset}" if spec.dataset == "eth_ucy" else ""
    return f"{spec.dataset}{sub}:{split}:{hashlib.sha256(payload.encode()).hexdigest()[:10]}"


def _rule_name(text: str | None) -> str:
    from pns_plugin.engine.metrics import BEST_OF_K_RULES

    for name, description in BEST_OF_K_RULES.items():
        if text in (name, description):
            return name
    return "per_agent"
