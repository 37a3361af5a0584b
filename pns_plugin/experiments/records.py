"""Sealed run records: a sha256 of each record's canonical content, written with it and checked wherever it is read.

A run record (``<store>/<label>-<key>.json``, or ``reproduction.json`` in a run folder) is the only trace of a
finished run that the results are rebuilt from, so an edited number in one must never reach a table. Every
record carries ``record_sha256``: the sha256 of its canonical JSON (:func:`canonical_bytes`: every field but
``record_sha256`` itself, keys sorted, no whitespace, floats as Python writes them, which round-trips exactly).
:func:`read_record` refuses a record whose seal is missing or does not match, naming the file;
:func:`seal_store` (``pns reproduce seal``) seals the records that have none (once, for records written before
seals existed).

Records written before their commands were portable held the machine's paths; :func:`portable_store` rewrites
exactly their path-bearing fields (:data:`PATH_FIELDS`) to portable forms and reseals them, once, transparently
(``pns reproduce portable``); no other field, and never a number, changes.

A seal proves that a record was not edited after it was sealed; it does not prove that its numbers came from
its command. A record edited *and* resealed is caught by rerunning it (``pns reproduce verify``).
"""

from __future__ import annotations

import hashlib
import json
import shlex
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import PnSError

__all__ = ["SEAL", "RecordError", "canonical_bytes", "record_sha256", "seal", "check_seal", "read_record",
           "write_record", "check_cited_runs", "seal_store", "PATH_FIELDS", "portable_run_command", "portable_record",
           "portable_store"]

#: The field that holds a record's seal.
SEAL = "record_sha256"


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


def check_cited_runs(path: str | Path, results: dict[str, Any], store: str | Path,
                     work_dir: str | Path | None = None) -> list[str]:
    """Check every stored run a results file cites (``rows[].protocol_card.runs[]`` whose card says it was made from
    clean training sources: the runs the store keeps): its record in ``store`` must match its seal, and every
    per-seed number of the row must be that seed's record's number. A run of a dirty tree (never stored) is checked
    against its own ``<work_dir>/<run>/reproduction.json`` when that is there. Returns the cited stored runs that
    have no record in ``store`` (the caller decides: such a file cannot be verified).

    Raises:
        RecordError: naming the results file, the row and the run (a failed seal, or a per-seed value that no
            record of that seed holds).
    """
    path, store = Path(path), Path(store)
    missing: list[str] = []
    for row in results.get("rows") or []:
        card = row.get("protocol_card") if isinstance(row, dict) else None
        runs = [r for r in ((card or {}).get("runs") or []) if isinstance(r, dict) and r.get("run_id")]
        if not runs:
            continue
        name = row.get("row", "?")
        by_seed: dict[Any, list[dict[str, float]]] = {}
        for run in runs:
            where = store / f"{run['run_id']}.json"
            if not run.get("training_sources_clean"):
                where = Path(work_dir) / run["run_id"] / "reproduction.json" if work_dir is not None else None
                if where is None or not where.is_file():
                    continue  # never stored: nothing to check it against
            elif not where.is_file():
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


def seal_store(store: str | Path, check: bool = False) -> tuple[int, int, list[Path]]:
    """Seal every record of ``store`` that has no seal (records with a seal are checked, never resealed);
    ``check``: only check. Returns ``(checked, sealed now, unsealed)``.

    Raises:
        RecordError: a record that is unreadable or does not match its seal.
    """
    sealed, checked, unsealed = 0, 0, []
    for path in sorted(Path(store).glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path}: cannot read run record: {exc}") from exc
        if SEAL in record:
            check_seal(record, path)
            checked += 1
        elif check:
            unsealed.append(path)
        else:
            write_record(path, record)
            sealed += 1
    return checked, sealed, unsealed


# ------------------------------------------------------------------------------------------------ portable paths
#: The fields of a run record that :func:`portable_record` may change (and the seal over them).
PATH_FIELDS = ("run_dir", "data_spec.data_root", "pns_train.pns_train_command", "pns_eval_command", SEAL)


def portable_run_command(command: str, command_dir: str) -> str:
    """A record's ``pns train`` command without ``--data-root`` and writing to ``--out <command_dir>/<run>``, or its
    ``pns eval`` command reading that folder's checkpoint; any other command as it is."""
    if command.startswith("pns train "):
        words, out, i = shlex.split(command)[2:], [], 0
        while i < len(words):
            if words[i] in ("--data-root", "--out"):
                out += [] if words[i] == "--data-root" else ["--out", f"{command_dir}/{Path(words[i + 1]).name}"]
                i += 2
                continue
            out.append(words[i])
            i += 1
        return "pns train " + shlex.join(out)
    if command.startswith("pns eval "):
        words = shlex.split(command)
        checkpoint = Path(words[2])
        words[2] = f"{command_dir}/{checkpoint.parent.name}/{checkpoint.name}"
        return shlex.join(words)
    return command


def portable_record(record: dict[str, Any], command_dir: str) -> dict[str, Any]:
    """A sealed record with its path-bearing fields (:data:`PATH_FIELDS`) portable, resealed: ``run_dir``
    ``<command_dir>/<run>``, ``data_spec.data_root`` ``None`` (the data comes from ``$PNS_DATA_ROOT``), the
    commands by :func:`portable_run_command`."""
    out = json.loads(json.dumps(record))
    out["run_dir"] = f"{command_dir}/{Path(record['run_dir']).name}"
    out["data_spec"]["data_root"] = None
    out["pns_train"]["pns_train_command"] = portable_run_command(record["pns_train"]["pns_train_command"], command_dir)
    out["pns_eval_command"] = portable_run_command(record["pns_eval_command"], command_dir)
    return seal(out)


def portable_store(store: str | Path, command_dir: str, check: bool = False) -> list[Path]:
    """Make every record of ``store`` portable (:func:`portable_record`; a record whose seal fails is refused, never
    resealed); ``check``: only say which are not. Returns the records that were (or would be) rewritten."""
    changed = []
    for path in sorted(Path(store).glob("*.json")):
        record = read_record(path)
        new = portable_record(record, command_dir)
        if new != record:
            changed.append(path)
            if not check:
                write_record(path, new)
    return changed
