"""Shipped checkpoints: ``reproductions/checkpoints/<name>.pt`` and ``INDEX.json`` with the metrics ``pns eval`` prints.

``pns reproduce index --checkpoint NAME=RUN_DIR/last.pt [--split test]`` exports a trained run's
checkpoint for shipping (:func:`export_checkpoint`: the data root and every other absolute path removed,
the optimiser state dropped — ``pns eval`` needs only the model, its spec and the data spec), evaluates
the exported file exactly as ``pns eval <ckpt> --split S`` does, and records
``{"name", "command", "commit", "dataset", "split", "metrics"}`` in ``INDEX.json``. ``command`` is the
``pns train`` command of the run (read from its ``reproduction.json`` when the run was made by a
reproduction, else ``--command``), made portable by :func:`portable_command` (no ``--data-root``: the data
comes from ``$PNS_DATA_ROOT``; ``--out runs/<name>``; ``--threads N`` added when the command lacks it,
N being the thread count the run trained with, :func:`run_threads`: float rounding depends on it);
``commit`` is the commit the run was trained at (its ``reproduction.json``; the current tree's only for a
run without one); ``metrics`` are the values ``pns eval`` prints (4 decimals), so ``pns eval
reproductions/checkpoints/<name>.pt`` on any machine with the data (``--data-root`` or ``$PNS_DATA_ROOT``)
shows the same line.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["CHECKPOINTS", "export_checkpoint", "absolute_paths", "portable_command", "eval_as_printed",
           "parse_metrics", "run_threads", "index_entry", "update_index", "main"]

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
#: Payload keys a shipped checkpoint keeps (``pns eval`` reads model, model_spec, data_spec and epoch).
_KEEP = ("model", "model_spec", "data_spec", "train_config", "epoch", "step", "history", "world_size", "environment",
         "selection")


def absolute_paths(value: Any, where: str = "") -> list[str]:
    """Every string in ``value`` (nested dicts / lists) that is an absolute path, as ``"where: text"``."""
    found = []
    if isinstance(value, dict):
        for k, v in value.items():
            found += absolute_paths(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found += absolute_paths(v, f"{where}[{i}]")
    elif isinstance(value, str) and (value.startswith("/") or value.startswith("~") or value[1:3] == ":\\"):
        found.append(f"{where}: {value}")
    return found


def export_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy a ``pns train`` checkpoint for shipping: no data root, no absolute path, no optimiser state."""
    from pns_plugin.engine.checkpoint import load_checkpoint_file, save_checkpoint

    payload = load_checkpoint_file(src)
    shipped = {k: payload[k] for k in _KEEP if k in payload}
    shipped["data_spec"] = {**shipped["data_spec"], "data_root": None}
    bad = absolute_paths({k: v for k, v in shipped.items() if k != "model"})
    if bad:
        raise ValueError(f"{src}: absolute paths left in the checkpoint: {bad}")
    return save_checkpoint(dst, shipped)


def portable_command(command: str, name: str, threads: int | None = None) -> str:
    """``command`` without the machine it ran on: ``--data-root X`` dropped (the data comes from
    ``$PNS_DATA_ROOT``) and ``--out X`` replaced by ``--out runs/<name>``; with ``threads``, a command
    that has no ``--threads`` gets ``--threads <threads>`` before its ``--out``.

    >>> portable_command("pns train --data-root /data --epochs 2 --out /mnt/r", "a")
    'pns train --epochs 2 --out runs/a'
    >>> portable_command("pns train --epochs 2 --out /mnt/r", "a", threads=1)
    'pns train --epochs 2 --threads 1 --out runs/a'
    """
    import shlex

    words, out, i = shlex.split(command), [], 0
    if threads is not None and not any(w == "--threads" or w.startswith("--threads=") for w in words):
        at = next((j for j, w in enumerate(words) if w == "--out" or w.startswith("--out=")), len(words))
        words = words[:at] + ["--threads", str(int(threads))] + words[at:]
    while i < len(words):
        word = words[i]
        flag, eq, value = word.partition("=")
        if flag == "--data-root":
            i += 1 if eq else 2
            continue
        if flag == "--out":
            out += ["--out", f"runs/{name}"]
            i += 1 if eq else 2
            continue
        out.append(word)
        i += 1
    return shlex.join(out)


def parse_metrics(line: str) -> dict[str, Any]:
    """The ``k=v  k=v`` line of ``pns eval`` as a dict (floats as printed, 4 decimals; integers as integers)."""
    out: dict[str, Any] = {}
    for item in line.split():
        key, _, text = item.partition("=")
        try:
            out[key] = int(text)
        except ValueError:
            try:
                out[key] = float(text)
            except ValueError:
                out[key] = text
    return out


def eval_as_printed(checkpoint: str | Path, split: str = "test", data_root: str | None = None) -> tuple[dict, str]:
    """``(metrics, printed line)`` of ``pns eval <checkpoint> --split <split>`` (run in-process; ``data_root``
    is given to it as ``$PNS_DATA_ROOT``)."""
    import os

    from pns_plugin.apps.cli import main as pns

    old = os.environ.get("PNS_DATA_ROOT")
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["eval", str(checkpoint), "--split", split, "--out", str(Path(tmp) / "eval.json"), "--device", "cpu"]
        buffer = io.StringIO()
        try:
            if data_root:  # as $PNS_DATA_ROOT: the shipped file names no data root
                os.environ["PNS_DATA_ROOT"] = str(data_root)
            with contextlib.redirect_stdout(buffer):
                rc = pns(argv)
        finally:
            if data_root:
                os.environ.pop("PNS_DATA_ROOT", None) if old is None else os.environ.__setitem__("PNS_DATA_ROOT", old)
    if rc != 0:
        raise RuntimeError(f"pns eval {checkpoint} failed (exit {rc})")
    lines = buffer.getvalue().splitlines()
    line = next(ln for ln in lines if "=" in ln and not ln.startswith("saved:"))
    return parse_metrics(line), line


def _reproduction(checkpoint: Path) -> dict[str, Any]:
    """The ``reproduction.json`` beside a run's checkpoint (``{}`` for a run a reproduction did not make)."""
    summary = checkpoint.parent / "reproduction.json"
    return json.loads(summary.read_text()) if summary.is_file() else {}


def run_threads(payload: dict[str, Any], reproduction: dict[str, Any] | None = None) -> int | None:
    """The torch thread count a checkpoint's run trained with: its ``TrainConfig.threads``, else the count
    its trainer recorded (``environment.torch_threads``), else the count on its ``reproduction.json``
    card; ``None`` when none of them says."""
    threads = (payload.get("train_config") or {}).get("threads")
    if threads is None:
        threads = (payload.get("environment") or {}).get("torch_threads")
    if threads is None and reproduction:
        card = reproduction.get("card") or {}
        threads = (card.get("environment") or {}).get("torch_threads", card.get("torch_threads"))
    return None if threads is None else int(threads)


def index_entry(name: str, checkpoint: str | Path, command: str, split: str = "test",
                data_root: str | None = None, commit: str | None = None,
                threads: int | None = None) -> dict[str, Any]:
    """The ``INDEX.json`` entry of an (exported) checkpoint, its metrics from :func:`eval_as_printed`.

    ``commit`` is the commit the run was trained at (default: the current tree's); ``command`` is
    stored through :func:`portable_command` with ``--threads`` (``threads``, default
    :func:`run_threads` of the checkpoint). A command without ``--threads`` whose thread count is
    unknown is refused: it would not say how to re-make the numbers.
    """
    from pns_plugin.engine.checkpoint import load_checkpoint_file
    from pns_plugin.experiments.provenance import tree_state

    payload = load_checkpoint_file(checkpoint)
    data = payload["data_spec"]
    threads = threads if threads is not None else run_threads(payload)
    portable = portable_command(command, name, threads)
    if "--threads" not in portable.split():
        raise ValueError(f"{checkpoint}: its command has no --threads and the checkpoint does not record its thread "
                         f"count; pass --threads (pns reproduce index) with the count it trained with")
    metrics, _ = eval_as_printed(checkpoint, split, data_root)
    dataset = data["dataset"] + (f"/{data['subset']}" if data.get("subset") and data["dataset"] == "eth_ucy" else "")
    return {"name": name, "command": portable, "commit": commit or tree_state().commit,
            "dataset": dataset, "split": split, "metrics": metrics}


def update_index(entry: dict[str, Any], folder: str | Path = CHECKPOINTS) -> Path:
    """Add (or replace, by name) ``entry`` in ``<folder>/INDEX.json``."""
    from pns_plugin.utils.atomic import atomic_write_text

    path = Path(folder) / "INDEX.json"
    entries = json.loads(path.read_text()) if path.is_file() else []
    entries = [e for e in entries if e["name"] != entry["name"]] + [entry]
    atomic_write_text(path, json.dumps(sorted(entries, key=lambda e: e["name"]), indent=2) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    from pns_reproductions.tables import check_tree

    p = argparse.ArgumentParser(prog="pns reproduce index", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                   help="a run's last.pt to ship as <out>/NAME.pt (repeatable)")
    p.add_argument("--check", action="append", default=[], metavar="NAME=PATH", help="a rerun's checkpoint: is it "
                   "<out>/NAME.pt bit for bit (settings, tensors, epoch, history)? Writes --report (repeatable)")
    p.add_argument("--report", default=None, help="report of --check (default: <out>/../results/checkpoints.json)")
    p.add_argument("--command", default=None, help="its pns train command (default: from the run's reproduction.json)")
    p.add_argument("--split", default="test")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads the run trained with, for a command without --threads (default: recorded in "
                        "the checkpoint or its reproduction.json)")
    p.add_argument("--data-root", default=None)
    p.add_argument("--out", default=str(CHECKPOINTS), help=f"folder of the shipped files (default {CHECKPOINTS})")
    p.add_argument("--allow-dirty", action="store_true")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    args.smoke = False
    check_tree(args)
    if bool(args.check) == bool(args.checkpoint):
        p.error("give --checkpoint (to ship a run) or --check (to compare a rerun), not both or neither")
    if args.check:
        from pns_plugin.experiments.verify import check_shipped

        return check_shipped(args.check, args.out, args.report)
    for item in args.checkpoint:
        name, _, src = item.partition("=")
        run = _reproduction(Path(src))
        command = args.command or run.get("pns_train", {}).get("pns_train_command")
        if not command:
            raise SystemExit(f"pns reproduce index: no pns train command for {src} (pass --command)")
        commit = run.get("git_commit")
        from pns_plugin.engine.checkpoint import load_checkpoint_file

        threads = args.threads if args.threads is not None else run_threads(load_checkpoint_file(src), run)
        dst = export_checkpoint(src, Path(args.out) / f"{name}.pt")
        entry = index_entry(name, dst, command, args.split, args.data_root, commit, threads)
        print(f"{name}: {entry['metrics']}")
        print(f"index: {update_index(entry, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
