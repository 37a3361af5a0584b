"""The data of the reproductions: which ``DataSpec`` each table trains on, or why it cannot run here.

Every ``DataSpec`` is built by ``pns train``'s own argument parser (:mod:`pns_reproductions.commands`),
so a reproduction row trains on exactly the data ``pns train`` would.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pns_reproductions.budgets import Budget
from pns_reproductions.commands import build_specs
from pns_reproductions.flags import data_root_or_none

__all__ = ["VEHICLE_PROTOCOL_AV1", "NOT_RUN_NO_NUSCENES", "NO_HD_MAP_AV1", "eth_ucy_available", "eth_data",
           "vehicle_data"]

VEHICLE_PROTOCOL_AV1 = (
    "Argoverse 1 forecasting subset (2,000 real sequences, hash split 1,382 train / 411 test) resampled to "
    "2 Hz: 5 observed + 6 predicted points (2 s + 3 s). The paper's nuScenes protocol is 5 + 12 points at 2 Hz "
    "(2 s + 6 s), so absolute errors are NOT comparable (different data, half the horizon): compare the "
    "relative effects (the 'effects' table)."
)
NOT_RUN_NO_NUSCENES = "not run: nuScenes not available under the data root"
NO_HD_MAP_AV1 = ("not run: no HD map in this dataset (the Argoverse 1 forecasting subset ships without its maps; "
                 "Argoverse 2 has a map here but only ONE scenario, 74 sliding windows of one 11 s log: not "
                 "trainable)")


def eth_ucy_available(root: Path | None, protocol: str) -> str | None:
    """``None`` when the ETH/UCY files of ``protocol`` exist under ``root``, else the "not run" reason."""
    folder = "eth_ucy_srlstm" if protocol == "gatraj" else "eth_ucy_sgan"
    if root is None:
        return "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    if not (root / folder).is_dir():
        return f"not run: ETH/UCY ({folder}/) not available under the data root {root}"
    return None


def eth_data(root: Path | None, subset: str, protocol: str, batch_size: int):
    """The ETH/UCY ``DataSpec`` of ``pns train --dataset eth_ucy --subset S --protocol P`` (sgan: ≥ 2 agents)."""
    argv = ["--backbone", "gatraj", "--dataset", "eth_ucy", "--subset", subset, "--protocol", protocol,
            "--batch-size", str(batch_size), "--min-agents", "2" if protocol == "sgan" else "1"]
    if root is not None:
        argv += ["--data-root", str(root)]
    return build_specs(argv)[0]


def vehicle_data(args: argparse.Namespace, budget: Budget, rate_hz: int = 2):
    """``(DataSpec | None, description, not-run reason | None)`` for ``--dataset`` (argoverse1 / nuscenes)."""
    root = data_root_or_none(args.data_root)
    dataset = getattr(args, "dataset", "argoverse1")
    if root is None:
        return None, dataset, "not run: no data root (pass --data-root or set PNS_DATA_ROOT)"
    argv = ["--backbone", "laformer", "--data-root", str(root), "--batch-size", str(budget.batch_size)]
    if budget.limit is not None:
        argv += ["--limit", str(budget.limit)]
    if dataset == "nuscenes":
        version = getattr(args, "nuscenes_version", "v1.0-trainval")
        if not (root / version).is_dir():
            return None, "nuScenes", NOT_RUN_NO_NUSCENES + f" ({root / version} missing)"
        fields = {"nuscenes_version": version} if version != "v1.0-trainval" else None
        spec = build_specs(argv + ["--dataset", "nuscenes"], data_fields=fields)[0]
        return spec, f"nuScenes {version} (train -> val), 5 + 12 points at 2 Hz", None
    if not (root / "argoverse1_forecasting_subset" / "data").is_dir():
        return None, "Argoverse 1", f"not run: Argoverse 1 (argoverse1_forecasting_subset/data) not under {root}"
    spec = build_specs(argv + ["--dataset", "argoverse1", "--rate-hz", str(rate_hz)])[0]
    return spec, f"Argoverse 1 at {rate_hz} Hz ({'5 + 6' if rate_hz == 2 else '20 + 30'} points)", None
