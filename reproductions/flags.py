"""The command-line flags every reproduction script shares, and the clean-tree rule for writing results."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pns_reproductions.provenance import REPO_ROOT, tree_state

__all__ = ["DEFAULT_RESULTS", "DEFAULT_WORK", "PNS_FORMS", "make_parser", "parse_args", "data_root_or_none",
           "DirtyTreeError", "check_tree", "provenance_stamp"]

DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_WORK = REPO_ROOT / "runs" / "reproductions"
#: ``--pns-forms`` choices: the paper's Eq. 1–6 (``PnSConfig.paper()``) and today's defaults with extensions.
PNS_FORMS = ("paper", "extended")


class DirtyTreeError(SystemExit):
    """Raised (exit status 2) when results would be written from a dirty tree without ``--allow-dirty``."""


def data_root_or_none(data_root: str | None) -> Path | None:
    """The data root (``--data-root``, else ``$PNS_DATA_ROOT``) when it is an existing folder, else ``None``."""
    value = data_root or os.environ.get("PNS_DATA_ROOT") or ""
    if not value:
        return None
    path = Path(value).expanduser()
    return path if path.is_dir() else None


def make_parser(number: int | str, description: str, datasets: tuple[str, ...] = (), default_dataset: str | None = None,
                trains: bool = True) -> argparse.ArgumentParser:
    """The flags every script shares (plus ``--dataset`` when the table can run on several datasets)."""
    prog = f"python -m pns_reproductions.table{number}" if isinstance(number, int) else f"pns reproduce {number}"
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    if datasets:
        p.add_argument("--dataset", default=default_dataset or datasets[0], choices=list(datasets))
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="seeds; mean ± std over them when > 1, a 95 %% CI and a verdict per effect from 3 on")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda, cuda:1 ...")
    p.add_argument("--out", default=None,
                   help=f"results folder (default: {DEFAULT_RESULTS}, or {DEFAULT_WORK / 'smoke'} with --smoke)")
    p.add_argument("--smoke", action="store_true", help="every code path in seconds on tiny data (CI)")
    p.add_argument("--allow-dirty", action="store_true",
                   help="write results even though the working tree has uncommitted changes (stamped in the files)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a shared 2-core machine more threads oversubscribe the "
                        "cores and run many times slower; 0 leaves torch's default)")
    if trains:
        p.add_argument("--pns-forms", nargs="+", default=list(PNS_FORMS), choices=list(PNS_FORMS),
                       help="PnS forms to run: paper (PnSConfig.paper(), the paper's rows) and/or extended "
                            "(PnSConfig() defaults, extra rows); default both")
        p.add_argument("--paper-budget", action="store_true",
                       help="the paper's full settings (GATraj 1000 epochs / LAformer 50 epochs, whole splits)")
        p.add_argument("--recipe", action="store_true",
                       help="the competence recipe: the budget at which the model without PnS beat the trivial "
                            "baselines here, validation every epoch, the test split read once with the "
                            "validation-selected model (ETH/UCY: a validation split carved from the training files; "
                            "LAformer: 80 epochs, cosine to 1e-5, weight decay 1e-4)")
        p.add_argument("--epochs", type=int, default=None, help="override the budget's epochs")
        p.add_argument("--max-steps-per-epoch", type=int, default=None, help="override: batches per epoch (0 = all)")
        p.add_argument("--batch-size", type=int, default=None, help="override: scenes / samples per batch")
        p.add_argument("--limit", type=int, default=None, help="override: vehicle sequences per split (0 = all)")
        p.add_argument("--work-dir", default=None, help=f"cached runs (default: {DEFAULT_WORK})")
        p.add_argument("--run-store", default=None,
                       help="folder of finished runs' records (card, metrics, history; no checkpoint) reused on any "
                            "machine at the same code version (default: <out>/runs, committed with the results; "
                            "'none' disables it; never with --smoke)")
        p.add_argument("--no-reuse", dest="reuse", action="store_false",
                       help="retrain even when an identical configuration was already trained at this code version")
        p.add_argument("--reuse-only", action="store_true",
                       help="train nothing: rebuild the table from finished runs (work folder, run store) of this "
                            "code version; a seed without one is left out and named, a row without any reads "
                            "'not run'")
        p.add_argument("--progress", action="store_true", help="tqdm progress bars")
    return p


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None, allow_unknown: bool = False):
    """Parse, pin torch's threads, fill the default folders and apply :func:`check_tree`."""
    if allow_unknown:
        args, unknown = parser.parse_known_args(argv)
        args.ignored_args = unknown
    else:
        args = parser.parse_args(argv)
        args.ignored_args = []
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.out is None:
        args.out = str(DEFAULT_WORK / "smoke" if args.smoke else DEFAULT_RESULTS)
    if getattr(args, "work_dir", None) is None and hasattr(args, "reuse"):
        args.work_dir = str(DEFAULT_WORK / ("smoke-runs" if args.smoke else "runs"))
    if hasattr(args, "run_store"):
        if args.smoke or args.run_store == "none":
            args.run_store = None
        elif args.run_store is None:
            from pns_reproductions.run_cache import default_store

            args.run_store = str(default_store(args.out))
    args.tree = check_tree(args)
    return args


def check_tree(args: argparse.Namespace):
    """The :class:`~pns_reproductions.provenance.TreeState` at the start of the script.

    A dirty tree is refused (:class:`DirtyTreeError`, before anything trains) unless ``--allow-dirty``
    or ``--smoke`` (smoke output is never evidence; it is stamped all the same)."""
    state = tree_state()
    if state.dirty and not (getattr(args, "allow_dirty", False) or getattr(args, "smoke", False)):
        shown = ", ".join(state.changed[:8]) + (" ..." if len(state.changed) > 8 else "")
        print(f"pns reproduce: refusing to write results from a dirty working tree at {state.commit[:12]} "
              f"({len(state.changed)} changed or untracked file(s): {shown}). Commit first, or pass "
              f"--allow-dirty (stamped in every results file).", file=sys.stderr)
        raise DirtyTreeError(2)
    return state


def provenance_stamp(args: argparse.Namespace) -> dict:
    """``{"commit", "tree_clean"[, "allow_dirty", "changed_files"]}`` for the top of a results file."""
    state = getattr(args, "tree", None) or tree_state()
    stamp = {"commit": state.commit, "tree_clean": not state.dirty}
    if state.dirty:
        stamp["allow_dirty"] = bool(getattr(args, "allow_dirty", False))
        stamp["smoke"] = bool(getattr(args, "smoke", False))
        stamp["changed_files"] = list(state.changed[:50])
    return stamp
