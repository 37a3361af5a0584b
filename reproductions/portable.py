"""``pns reproduce portable [--check]``: rewrite the machine paths in committed records and results to portable forms.

Run records are sealed, so their path-bearing fields change only here, once, transparently
(:func:`pns_plugin.experiments.records.portable_store`): ``run_dir`` becomes ``runs/reproductions/runs/<run>``
(:data:`~pns_reproductions.tables.COMMAND_DIR`, the default work folder from the repository), the data root
``None``, the ``pns train`` / ``pns eval`` commands lose ``--data-root`` and use that folder; then the record is
resealed. No other field is touched (a test compares every record with its content before). Results files get
the same rewrite of their commands (a table's own ``pns reproduce`` command loses its folder flags and names its
results file with ``--name``), and any other absolute path their text holds becomes its file name (a file of the
same results folder); the Markdown beside each changes the same strings.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

from pns_reproductions.tables import COMMAND_DIR, DEFAULT_RESULTS, portable_argv

from pns_plugin.experiments.records import PATH_FIELDS as RECORD_FIELDS
from pns_plugin.experiments.records import portable_run_command, portable_store

__all__ = ["RECORD_FIELDS", "portable_command", "portable_record", "portable_results", "main"]

_ABSOLUTE = re.compile(r"(?<![\w.])/(?:work|tmp|root|home|mnt|data|scratch|Users)/[^\s`'\"),;]+")


def portable_command(command: str, stem: str | None = None) -> str:
    """``command`` with its machine paths in portable form (see the module docstring); ``stem``: the results file a
    ``pns reproduce`` command wrote (added as ``--name`` where the command named its output folder)."""
    if command.startswith(("pns train ", "pns eval ")):
        return portable_run_command(command, COMMAND_DIR)
    if command.startswith("pns reproduce "):
        head = command.split("  (= ")[0].split()
        number, words = head[2], head[3:]
        tail = portable_argv(words)
        if (any(w == "--out" or w.startswith("--out=") for w in words) and stem and number.isdigit()
                and stem != f"table{number}" and "--name" not in tail):
            tail += ["--name", stem]
        text = " ".join(head[:3] + tail)
        if "  (= " in command:
            text += f"  (= python -m pns_reproductions.table{number}{''.join(' ' + w for w in tail)})"
        return text
    if command.startswith("python -m "):
        words = command.split()
        return " ".join(words[:3] + portable_argv(words[3:]))
    return _ABSOLUTE.sub(lambda m: Path(m.group(0)).name, command)


def portable_record(record: dict[str, Any]) -> dict[str, Any]:
    """A sealed record with its path-bearing fields (:data:`RECORD_FIELDS`) portable and its seal recomputed."""
    from pns_plugin.experiments.records import portable_record

    return portable_record(record, COMMAND_DIR)


def _rewrite(value: Any, stem: str, pairs: dict[str, str]) -> Any:
    if isinstance(value, dict):
        return {k: _rewrite(v, stem, pairs) for k, v in value.items()}
    if isinstance(value, list):
        return [_rewrite(v, stem, pairs) for v in value]
    if isinstance(value, str) and _ABSOLUTE.search(value):
        new = portable_command(value, stem) if value.startswith(("pns ", "python -m ")) else \
            Path(value).name if _ABSOLUTE.fullmatch(value) else _ABSOLUTE.sub(lambda m: Path(m.group(0)).name, value)
        pairs[value] = new
        return new
    return value


def portable_results(path: Path) -> bool:
    """Rewrite one results JSON (and the Markdown beside it) in place; whether anything changed."""
    from pns_plugin.utils.atomic import atomic_write_text

    data = json.loads(path.read_text())
    stem = path.stem
    if isinstance(data, dict) and data.get("command") and stem == "summary":
        stem = None
    pairs: dict[str, str] = {}
    new = _rewrite(data, stem, pairs) if not (isinstance(data, dict) and "tables" in data) else {
        **_rewrite({k: v for k, v in data.items() if k != "tables"}, None, pairs),
        "tables": [_rewrite(t, f"table{t.get('table')}", pairs) for t in data["tables"]]}
    if not pairs:
        return False
    text = path.read_text()  # written back in its own layout: indent, trailing newline
    atomic_write_text(path, json.dumps(new, indent=2 if text.startswith(("{\n  ", "[\n  ")) else 1, default=str)
                      + ("\n" if text.endswith("\n") else ""))
    md = path.with_suffix(".md")
    if md.is_file():
        text = md.read_text()
        for old, replacement in sorted(pairs.items(), key=lambda p: -len(p[0])):
            text = text.replace(old, replacement)
        atomic_write_text(md, text)
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pns reproduce portable", description=__doc__.splitlines()[0])
    p.add_argument("--results", default=str(DEFAULT_RESULTS), help="results folder (default: reproductions/results)")
    p.add_argument("--check", action="store_true", help="exit 1 when a record or results file holds a machine path")
    args = p.parse_args(argv)
    results = Path(args.results)
    changed = portable_store(results / "runs", COMMAND_DIR, check=args.check)
    for path in sorted(results.rglob("*.json")):
        if "runs" in path.relative_to(results).parts:
            continue
        if _ABSOLUTE.search(path.read_text()):
            changed.append(path)
            if not args.check:
                portable_results(path)
    print(f"{len(changed)} file(s) {'hold machine paths' if args.check else 'made portable'} in {results}")
    return 1 if args.check and changed else 0
