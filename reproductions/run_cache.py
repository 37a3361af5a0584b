"""Cached, resumable training runs keyed by configuration *and* code version.

A run is one ``run_training`` call (= one ``pns train`` command, stored on its card). Its folder is
``<work-dir>/<label>-<key>/`` where ``key`` hashes the data, model and optimisation settings, the K
values, the best-of-K rule, the evaluation split and :func:`~pns_reproductions.provenance.code_version`
(a hash of the training sources). The rules:

- a finished run (``reproduction.json``) is reused only when its key matches **and** it was made
  from a tree whose training sources were clean (committed); a run made from a dirty tree is never
  reused by another process. Within one process (or a campaign and its workers, which all run the
  code loaded at its start) a run is made once and shared by every table that needs it;
- an unfinished run (``run_info.json`` + ``last.pt``, no ``reproduction.json``) resumes from its
  checkpoint; ``--no-reuse`` trains from scratch;
- ``store``: a folder of finished runs' records (``<store>/<label>-<key>.json``: the card, metrics,
  history and commands, no checkpoint), by default ``<results>/runs/`` beside the results files, so it is
  committed with them. A run whose key (configuration and code version) and clean-tree flag match a
  stored record is reused from it on any machine, without its work folder: a table that spans several
  sessions never trains a finished run twice. Every finished run is written there.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from pns_reproductions.provenance import code_version, git_commit, training_sources_dirty

__all__ = ["run_key", "run_dir_for", "run_once", "remember", "session_runs", "clear_session", "STORE_DIR",
           "default_store", "store_path"]

#: Runs made (or collected from this process's workers) in this process: ``key_src → record``.
_SESSION: dict[str, dict[str, Any]] = {}
_CODE: dict[str, Any] = {}


def _code() -> tuple[str, bool]:
    """``(code_version, training sources clean)``, computed once per process (the code loaded at its start)."""
    if not _CODE:
        _CODE["version"], _CODE["clean"] = code_version(), not training_sources_dirty()
    return _CODE["version"], _CODE["clean"]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-").lower()


def _key(data, spec, cfg, ks, rule: str, eval_split: str) -> dict[str, Any]:
    """A run's key without its code version, as JSON reads it back (lists, not tuples)."""
    cfg_key = {k: v for k, v in cfg.to_dict().items() if k != "progress"}  # threads: float rounding differs
    data_key = {k: v for k, v in data.to_dict().items() if k not in ("num_workers", "data_root")}
    return json.loads(json.dumps({"data": data_key, "model": spec.to_dict(), "train": cfg_key, "ks": list(ks),
                                  "rule": rule, "split": eval_split}, default=str))


def _ledger() -> dict[str, Any]:
    """The fingerprint ledger (:mod:`pns_reproductions.fingerprint`), read once per process."""
    if "ledger" not in _CODE:
        from pns_reproductions.fingerprint import load_ledger

        _CODE["ledger"] = load_ledger()
    return _CODE["ledger"]


def run_key(data, spec, cfg, ks, rule: str = "per_agent", eval_split: str = "test") -> str:
    """The JSON text hashed into a run's key (the data root, workers and progress bars are not part of it; the
    thread count is, since float rounding and so the numbers depend on it).

    Its ``code_version`` is the run family's *numerics version* (:func:`~pns_reproductions.fingerprint.
    numerics_version`): the oldest code version that the fingerprint ledger shows computing this family's
    numbers identically to this checkout's code, so a record carries over until the family's numbers change."""
    from pns_reproductions.fingerprint import family_id, numerics_version

    version, _ = _code()
    key = _key(data, spec, cfg, ks, rule, eval_split)
    key["code_version"] = numerics_version(family_id(key), version, _ledger())
    return json.dumps(key, sort_keys=True, default=str)


def run_dir_for(work_dir: str | Path, spec, key_src: str) -> Path:
    return Path(work_dir) / f"{_slug(spec.label)}-{hashlib.sha256(key_src.encode()).hexdigest()[:16]}"


def remember(record: dict[str, Any]) -> None:
    """Make ``record`` (a finished run of this code version, e.g. from a campaign worker) reusable here."""
    _SESSION[record["key_src"]] = record


def session_runs() -> dict[str, dict[str, Any]]:
    return dict(_SESSION)


def clear_session() -> None:
    _SESSION.clear()
    _CODE.pop("ledger", None)


def _extensions(pns: dict[str, Any] | None) -> list[str] | None:
    """The extensions switched on in a stored ``PnSConfig`` (``[]``: the paper form; ``None``: no PnS)."""
    if pns is None:
        return None
    from pns_plugin.core.config import PnSConfig

    config = PnSConfig.from_dict(pns)
    return config.extensions() if hasattr(config, "extensions") else None


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


_HISTORY_KEYS = ("epoch", "step", "loss", "reg", "cls", "pns_loss", "lr", "epoch_time_s", "val_selected",
                 "val_best_epoch")


def _history(history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The per-epoch rows a record keeps: the loss parts, lr, time, and the ``eval_*`` / ``val_*`` metrics."""
    return [{k: v for k, v in row.items() if k in _HISTORY_KEYS or k.startswith(("eval_", "val_"))}
            for row in history]


def _evaluated(cfg) -> str:
    """The checkpoint whose test numbers a run reports: ``best.pt`` when it selects on validation."""
    return "best.pt" if getattr(cfg, "val_every", 0) else "last.pt"


def _with_commands(record: dict[str, Any], run_dir: Path, data, spec, cfg, ks, rule: str,
                   eval_split: str) -> dict[str, Any]:
    """A reused record with its ``pns eval`` and ``pns train`` commands derived again (as this checkout writes
    and reads them), and its history read again from the run's own ``metrics.json`` when the run folder is
    here (records of older code kept no validation curve); text and logged values only, no number is
    recomputed."""
    from pns_reproductions.commands import equivalence, eval_command

    out = {**record, "pns_eval_command": eval_command(str(run_dir), eval_split, tuple(ks), rule, _evaluated(cfg))}
    out["pns_train"] = equivalence(data, spec, cfg, out=str(run_dir))  # as this checkout's pns train reads it
    logged = _read(run_dir / "metrics.json") if (run_dir / "metrics.json").is_file() else None
    if isinstance(logged, list) and len(logged) == len(record.get("history") or []):
        out["history"] = _history(logged)
    return out


from pns_reproductions.records import STORE_DIR  # noqa: E402  (``--run-store`` default: ``<out>/runs``)


def default_store(results: str | Path) -> Path:
    """The run store of the results folder ``results``."""
    return Path(results) / STORE_DIR


def store_path(store: str | Path, run_dir: str | Path) -> Path:
    """The stored record of the run in ``run_dir`` (``<store>/<run folder name>.json``)."""
    return Path(store) / f"{Path(run_dir).name}.json"


def _reusable(path: Path, key_src: str) -> dict[str, Any] | None:
    """The record at ``path`` when it is this run (same key) made from a clean tree, else ``None``.

    Raises:
        RecordError: the record's seal is missing or does not match its content (it was edited).
    """
    from pns_reproductions.records import read_record

    stored = read_record(path) if path.is_file() else None
    return stored if stored and stored.get("key_src") == key_src and stored.get("training_sources_clean") else None


def _to_store(store: str | Path | None, run_dir: Path, record: dict[str, Any]) -> None:
    from pns_reproductions.records import write_record

    if store is None or not record.get("training_sources_clean"):
        return  # a dirty-tree run is never reused by another process, so never stored
    Path(store).mkdir(parents=True, exist_ok=True)
    write_record(store_path(store, run_dir), record)


def _carried_over(record: dict[str, Any]) -> dict[str, Any] | None:
    """How a record of another code version reaches this one: ``{"from_code_version", "to_code_version",
    "family", "by"}`` (``by``: the ledger's comparisons, newest first), or ``None`` for a record of this code."""
    from pns_reproductions.fingerprint import carry_over, family_id

    version, _ = _code()
    if record.get("code_version") in (None, version):
        return None
    family = family_id(json.loads(record["key_src"]))
    return {"from_code_version": record["code_version"], "to_code_version": version, "family": family,
            "by": carry_over(family, version, _ledger())}


def finished_run(data, spec, cfg, ks: tuple[int, ...], work_dir: str | Path, rule: str = "per_agent",
                 eval_split: str = "test", store: str | Path | None = None) -> dict[str, Any] | None:
    """The record of this configuration's finished clean run at this code version (this session's, the work
    folder's or the store's, as :func:`run_once` reuses them), or ``None``: never trains."""
    key_src = run_key(data, spec, cfg, ks, rule, eval_split)
    run_dir = run_dir_for(work_dir, spec, key_src)
    if key_src in _SESSION:
        return {**_SESSION[key_src], "reused": True}
    local = _reusable(run_dir / "reproduction.json", key_src)
    in_store = store_path(store, run_dir) if store is not None else None
    stored = local or (_reusable(in_store, key_src) if in_store is not None else None)
    if not stored:
        return None
    record = _with_commands({**stored, "reused": True}, run_dir, data, spec, cfg, ks, rule, eval_split)
    moved = _carried_over(stored)
    if moved is not None:
        record["carried_over"] = moved
    if local is None:
        record["reused_from"] = in_store.name
    elif in_store is not None and not in_store.is_file():  # a run of this work folder joins the store
        _to_store(store, run_dir, {**record, "reused": False})
    _SESSION[key_src] = record
    return record


def run_once(data, spec, cfg, ks: tuple[int, ...], work_dir: str | Path, reuse: bool = True,
             rule: str = "per_agent", eval_split: str = "test", store: str | Path | None = None) -> dict[str, Any]:
    """Train + evaluate one configuration through ``run_training`` (or reuse / resume it, see the module).

    Returns the run record: ``eval``, ``card``, ``wall_s``, ``reused``, ``run_dir``, ``history``, ``key_src``,
    ``git_commit``, ``code_version``, ``training_sources_clean``, the three specs, ``pns_form`` and
    ``pns_train`` (the equivalent ``pns train`` command and whether it rebuilds identical specs).
    """
    from pns_reproductions.commands import equivalence, eval_command
    from pns_reproductions.fingerprint import family_id, machine_class
    from pns_reproductions.forms import form_of
    from pns_reproductions.records import write_record

    from pns_plugin.engine.run import run_training
    from pns_plugin.utils.atomic import atomic_write_bytes

    key_src = run_key(data, spec, cfg, ks, rule, eval_split)
    run_dir = run_dir_for(work_dir, spec, key_src)
    summary, info_path = run_dir / "reproduction.json", run_dir / "run_info.json"
    if reuse:
        record = finished_run(data, spec, cfg, ks, work_dir, rule, eval_split, store)
        if record is not None:
            return record
    version, clean = _code()
    info = _read(info_path) if info_path.is_file() else None
    resume = bool(reuse and not summary.is_file() and info and info.get("key_src") == key_src
                  and (run_dir / "last.pt").is_file())
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        atomic_write_bytes(info_path, json.dumps({"key_src": key_src, "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                                                  "git_commit": git_commit()}, indent=2).encode())
    t0 = time.perf_counter()
    result = run_training(data, spec, cfg, run_dir, resume=resume, eval_split=eval_split, rule=rule, ks=ks)
    wall = time.perf_counter() - t0
    history = result["history"]
    record = {
        "eval": result["eval"], "card": result["card"], "wall_s": round(wall, 2), "reused": False, "resumed": resume,
        "run_dir": str(run_dir), "last_epoch": history[-1] if history else None, "key_src": key_src,
        "history": _history(history),
        "git_commit": git_commit(), "code_version": version, "training_sources_clean": clean,
        "family": family_id(json.loads(key_src)), "numerics_version": json.loads(key_src)["code_version"],
        "machine_class": machine_class(result["card"].get("environment")),
        "data_spec": data.to_dict(), "model_spec": spec.to_dict(), "train_config": cfg.to_dict(),
        "pns_form": form_of(spec.pns), "pns_extensions": _extensions(spec.pns),
        "pns_train": equivalence(data, spec, cfg, out=str(run_dir)),
        "pns_eval_command": eval_command(str(run_dir), eval_split, tuple(ks), rule, _evaluated(cfg)),
    }
    record = write_record(summary, record)
    _to_store(store, run_dir, record)
    _SESSION[key_src] = record
    return record
