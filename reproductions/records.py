"""Sealed run records: a sha256 of each record's canonical content, written with it and checked wherever it is read.

A run record (``<store>/<label>-<key>.json``, or ``reproduction.json`` in a run folder) is the only trace of a
finished run that the results are rebuilt from, so an edited number in one must never reach a table. Every
record carries ``record_sha256``: the sha256 of its canonical JSON (:func:`canonical_bytes`: every field but
``record_sha256`` itself, keys sorted, no whitespace, floats as Python writes them, which round-trips exactly).
:func:`read_record` refuses a record whose seal is missing or does not match, naming the file;
``pns reproduce seal`` seals the records that have none (once, for records written before seals existed).

A seal proves that a record was not edited after it was sealed; it does not prove that its numbers came from
its command. A record edited *and* resealed is caught by rerunning it: ``pns reproduce verify``
(:mod:`pns_reproductions.verify`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import PnSError

__all__ = ["SEAL", "RecordError", "canonical_bytes", "record_sha256", "seal", "check_seal", "read_record",
           "write_record", "check_cited_runs", "seal_main", "STORE_DIR", "DEFAULT_STORE"]

#: The field that holds a record's seal.
SEAL = "record_sha256"
#: The run store's folder inside a results folder, and the package's own store (the committed records).
STORE_DIR = "runs"
DEFAULT_STORE = Path(__file__).resolve().parent / "results" / STORE_DIR


class RecordError(PnSError, ValueError):
    """A run record that cannot be used as evidence: unreadable, unsealed, or not matching its seal."""


def canonical_bytes(record: dict[str, Any]) -> bytes:
    """The bytes a record's seal hashes: its JSON without :data:`SEAL`, keys sorted, compact separators."""
    content = {k: v for k, v in record.items() if k != SEAL}
    return json.dumps(content, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=str,
                      allow_nan=True).encode("ascii")


def record_sha256(record: dict[str, Any]) -> str:
    """Hex sha256 of :func:`canonical_bytes`."""
    return hashlib.sha256(canonical_bytes(record)).hexdigest()


def seal(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with its seal (computed over a JSON round trip, so that what is written is what was sealed)."""
    plain = json.loads(json.dumps({k: v for k, v in record.items() if k != SEAL}, default=str))
    return {**plain, SEAL: record_sha256(plain)}


def check_seal(record: dict[str, Any], where: str | Path) -> dict[str, Any]:
    """``record`` when its seal matches its content; :class:`RecordError` naming ``where`` otherwise."""
    stated = record.get(SEAL)
    if stated is None:
        raise RecordError(f"{where}: run record has no {SEAL} (unsealed; a record written before seals existed is "
                          f"sealed once with `pns reproduce seal`)")
    actual = record_sha256(record)
    if stated != actual:
        raise RecordError(f"{where}: run record does not match its {SEAL} (stated {str(stated)[:16]}..., content "
                          f"hashes to {actual[:16]}...): it was edited after it was written; refused as evidence")
    return record


def read_record(path: str | Path) -> dict[str, Any]:
    """The sealed record at ``path``; :class:`RecordError` naming the file when it is unreadable or its seal fails."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: cannot read run record: {exc}") from exc
    except ValueError as exc:
        raise RecordError(f"{path}: run record is not valid JSON: {exc}") from exc
    if not isinstance(record, dict):
        raise RecordError(f"{path}: run record is a JSON {type(record).__name__}, expected an object")
    return check_seal(record, path)


def write_record(path: str | Path, record: dict[str, Any]) -> dict[str, Any]:
    """Seal ``record`` and write it to ``path`` atomically; returns the sealed record."""
    from pns_plugin.utils.atomic import atomic_write_bytes

    sealed = seal(record)
    atomic_write_bytes(Path(path), json.dumps(sealed, indent=1, default=str).encode())
    return sealed


def _metric_values(record: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in (record.get("eval") or {}).items() if isinstance(v, (int, float))}


def check_cited_runs(path: str | Path, results: dict[str, Any], store: str | Path) -> list[str]:
    """Check every stored run a results file cites (``rows[].protocol_card.runs[]`` whose card says it was made
    from clean training sources, the runs the store keeps): its record in ``store`` must match its seal, and every
    per-seed number of the row must be that seed's record's number. Returns the cited runs that have no record
    in ``store`` (the caller decides: such a file cannot be verified).

    Raises:
        RecordError: naming the results file, the row and the run (a failed seal, or a per-seed value that no
            record of that seed holds).
    """
    path, store = Path(path), Path(store)
    missing: list[str] = []
    for row in results.get("rows") or []:
        card = row.get("protocol_card") if isinstance(row, dict) else None
        runs = [r for r in ((card or {}).get("runs") or []) if isinstance(r, dict) and r.get("run_id")
                and r.get("training_sources_clean")]
        if not runs:
            continue
        name = row.get("row", "?")
        by_seed: dict[Any, list[dict[str, float]]] = {}
        for run in runs:
            where = store / f"{run['run_id']}.json"
            if not where.is_file():
                missing.append(run["run_id"])
                continue
            by_seed.setdefault(run.get("seed"), []).append(_metric_values(read_record(where)))
        seeds = list(card.get("seeds") or [])
        for metric, cell in (row.get("metrics") or {}).items():
            values = cell.get("per_seed") if isinstance(cell, dict) else None
            if not values or len(values) != len(seeds):
                continue
            plain = metric.rsplit(":", 1)[-1]  # Table 1 names its metrics "hotel:minADE_20"
            for seed, value in zip(seeds, values):
                held = [m[plain] for m in by_seed.get(seed, []) if plain in m]
                if held and float(value) not in held:
                    raise RecordError(f"{path}: row {name!r}, {metric} of seed {seed} reads {value!r}, but its run "
                                      f"record holds {held[0]!r}: the results file does not match its records")
    return missing


def seal_main(argv: list[str]) -> int:
    """``pns reproduce seal [--store DIR] [--check]``: seal every record of the store that has no seal (records
    with a seal are checked, never resealed); ``--check`` only checks and exits 1 on any unsealed record."""
    import argparse

    p = argparse.ArgumentParser(prog="pns reproduce seal")
    p.add_argument("--store", default=None, help="run store (default: reproductions/results/runs)")
    p.add_argument("--check", action="store_true", help="check every seal, write nothing")
    args = p.parse_args(argv)
    store = Path(args.store) if args.store else DEFAULT_STORE
    sealed = checked = unsealed = 0
    for path in sorted(store.glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path}: cannot read run record: {exc}") from exc
        if SEAL in record:
            check_seal(record, path)
            checked += 1
        elif args.check:
            unsealed += 1
            print(f"unsealed: {path}")
        else:
            write_record(path, record)
            sealed += 1
    print(f"{store}: {checked} record(s) match their seal, {sealed} sealed now"
          + (f", {unsealed} unsealed" if args.check else ""))
    return 1 if unsealed else 0
