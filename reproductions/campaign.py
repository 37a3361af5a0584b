"""``pns reproduce campaign``: Table 1 at full budget as concurrent, resumable processes sharing one device.

The plan: every ETH/UCY split (``--subsets``, default all five) × {published GATraj, GATraj+PnS paper form,
GATraj+PnS extended form} (``--with-fixed`` adds our fixed-attention GATraj) × ``--seeds`` (default 0 1 2), each
trained with GATraj's published schedule (``--paper-budget``: 1,000 epochs, batch 32, all steps; ``--epochs`` etc.
override it). Every run is one ``pns train`` command run by the run store in a pool of ``--jobs`` spawned processes
(default 2; one CUDA context each); an interrupted campaign resumes each run from its last checkpoint when started
again with the same flags. Then the same results files as ``pns reproduce 1`` and ``pns reproduce 3`` are written
from those runs (``table1``, ``table3``, ``effects.json``), without training anything again. ``--smoke`` runs the
whole plan on the CPU in seconds (one step per run, a tiny generated world standing in for each split).
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["campaign_argv", "main"]


def campaign_argv(argv: list[str]) -> list[str]:
    """The campaign's arguments with its defaults made explicit for Tables 1 and 3."""
    out = list(argv)
    for flag, default in (("--seeds", ["0", "1", "2"]), ("--subsets", ["all"]), ("--jobs", ["2"])):
        if flag not in out:
            out += [flag, *default]
    if "--smoke" in out:
        out += [f for f in ("--world-standin",) if f not in out]
        if "--max-steps-per-epoch" not in out:  # one step per run: the plan's machinery, in seconds
            out += ["--max-steps-per-epoch", "1"]
    elif "--paper-budget" not in out:
        out.append("--paper-budget")
    return out


def main(argv: list[str] | None = None) -> int:
    from pns_reproductions import tables

    table_argv = campaign_argv(list(sys.argv[1:] if argv is None else argv))
    args = tables._parse(1, table_argv, False)
    store = tables.run_store(args, Path(args.out))
    rc = tables.run_table(1, table_argv, store=store)
    return int(tables.run_table(3, table_argv, allow_unknown=True, store=store) or rc)


if __name__ == "__main__":
    sys.exit(main())
