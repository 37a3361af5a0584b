"""Shipped checkpoints: ``reproductions/checkpoints/<name>.pt`` and ``INDEX.json`` with the metrics ``pns eval`` prints.

``pns reproduce index --checkpoint NAME=RUN_DIR/last.pt [--split test]`` exports a trained run's
checkpoint for shipping (:func:`export_checkpoint`: the data root and every other absolute path removed,
the optimiser state dropped — ``pns eval`` needs only the model, its spec and the data spec), evaluates
the exported file exactly as ``pns eval <ckpt> --split S`` does, and records
``{"name", "command", "commit", "dataset", "split", "metrics"}`` in ``INDEX.json``. ``command`` is the
``pns train`` command of the run (read from its ``reproduction.json`` when the run was made by a
reproduction, else ``--command``), made portable by :func:`portable_command` (no ``--data-root``: the data
comes from ``$PNS_DATA_ROOT``; ``--out runs/<name>``); ``commit`` is the commit the run was trained at
(its ``reproduction.json``; the current tree's only for a run without one); ``metrics`` are the values
``pns eval`` prints (4 decimals), so ``pns eval reproductions/checkpoints/<name>.pt`` on any machine with
the data (``--data-root`` or ``$PNS_DATA_ROOT``) shows the same line.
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
           "parse_metrics", "index_entry", "update_index", "main"]

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
#: Payload keys a shipped checkpoint keeps (``pns eval`` reads model, model_spec, data_spec and epoch).
_KEEP = ("model", "model_spec", "data_spec", "train_config", "epoch", "step", "history", "world_size")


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


def portable_command(command: str, name: str) -> str:
    """``command`` without the machine it ran on: ``--data-root X`` dropped (the data comes from
    ``$PNS_DATA_ROOT``) and ``--out X`` replaced by ``--out runs/<name>``.

    >>> portable_command("pns train --data-root /data --epochs 2 --out /tmp/r", "a")
    'pns train --epochs 2 --out runs/a'
    """
    import shlex

    words, out, i = shlex.split(command), [], 0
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


def index_entry(name: str, checkpoint: str | Path, command: str, split: str = "test",
                data_root: str | None = None, commit: str | None = None) -> dict[str, Any]:
    """The ``INDEX.json`` entry of an (exported) checkpoint, its metrics from :func:`eval_as_printed`.

    ``commit`` is the commit the run was trained at (default: the current tree's); ``command`` is
    stored through :func:`portable_command`.
    """
    from pns_reproductions.provenance import tree_state

    from pns_plugin.engine.checkpoint import load_checkpoint_file

    data = load_checkpoint_file(checkpoint)["data_spec"]
    metrics, _ = eval_as_printed(checkpoint, split, data_root)
    dataset = data["dataset"] + (f"/{data['subset']}" if data.get("subset") and data["dataset"] == "eth_ucy" else "")
    return {"name": name, "command": portable_command(command, name), "commit": commit or tree_state().commit,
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
    from pns_reproductions.flags import check_tree

    p = argparse.ArgumentParser(prog="pns reproduce index", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, metavar="NAME=PATH",
                   help="a run's last.pt to ship as <out>/NAME.pt (repeatable)")
    p.add_argument("--command", default=None, help="its pns train command (default: from the run's reproduction.json)")
    p.add_argument("--split", default="test")
    p.add_argument("--data-root", default=None)
    p.add_argument("--out", default=str(CHECKPOINTS), help=f"folder of the shipped files (default {CHECKPOINTS})")
    p.add_argument("--allow-dirty", action="store_true")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    args.smoke = False
    check_tree(args)
    for item in args.checkpoint:
        name, _, src = item.partition("=")
        run = _reproduction(Path(src))
        command = args.command or run.get("pns_train", {}).get("pns_train_command")
        if not command:
            raise SystemExit(f"pns reproduce index: no pns train command for {src} (pass --command)")
        commit = run.get("git_commit")
        dst = export_checkpoint(src, Path(args.out) / f"{name}.pt")
        entry = index_entry(name, dst, command, args.split, args.data_root, commit)
        print(f"{name}: {entry['metrics']}")
        print(f"index: {update_index(entry, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
