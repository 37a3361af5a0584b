"""Stable ids of an evaluation: which targets a ``DataSpec``, split and best-of-K rule evaluate, as a short key
shared by the results files, ``baselines.json`` and the learning curves (no import of the report layer, so the
commands that write those files and the report that reads them import it alike)."""

from __future__ import annotations

import json
from typing import Any

__all__ = ["canonical_data", "evaluation_id", "rule_name"]

_IGNORED = ("data_root", "batch_size", "num_workers")


def canonical_data(spec) -> dict[str, Any]:
    """The ``DataSpec`` fields that decide which targets are evaluated or fitted (the seed only where the data is
    drawn from it: the generated world)."""
    values = {k: v for k, v in spec.to_dict().items() if k not in _IGNORED}
    if spec.dataset not in ("world", "world_targets"):
        values.pop("seed", None)
    return values


def evaluation_id(spec, split: str, rule: str) -> str:
    """A short stable id of ``(DataSpec, split, rule)``: the dataset, split and a hash of the rest."""
    import hashlib

    payload = json.dumps({"spec": canonical_data(spec), "split": split, "rule": rule}, sort_keys=True, default=str)
    sub = f"/{spec.subset}" if spec.dataset == "eth_ucy" else ""
    return f"{spec.dataset}{sub}:{split}:{hashlib.sha256(payload.encode()).hexdigest()[:10]}"


def rule_name(text: str | None) -> str:
    from pns_plugin.engine.metrics import BEST_OF_K_RULES

    for name, description in BEST_OF_K_RULES.items():
        if text in (name, description):
            return name
    return "per_agent"
