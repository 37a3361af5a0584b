"""Verify run records: rerun them from their own settings and say whether the numbers come back.

A record's seal (:mod:`pns_plugin.experiments.records`) shows it was not edited; only a rerun shows its numbers came
from its settings. For each chosen record this reruns :func:`pns_plugin.engine.run.run_training` with the
record's own data, model and optimisation specs (its data root replaced by this machine's), evaluated split,
best-of-K rule and K values, and compares every number of the new run (the evaluated metrics and the per-epoch
losses and validation metrics) with the record's.

Float rounding depends on the CPU's instruction set and the torch build (:func:`~pns_plugin.experiments.store.
machine_class`), so the verdict depends on where the record was made:

- **same machine class** (and thread count): ``bit-identical``, or ``differs`` with the largest difference;
- **other machine class**: ``within seed spread`` when the headline metric moved by at most 2 standard
  deviations of that metric over the record's other seeds in the store, else ``outside seed spread``.

A record whose family's numerics changed since it was made (the fingerprint ledger gives it another numerics
version: the ``numerics`` function a :class:`~pns_plugin.experiments.store.RunStore` takes) is not comparable with
this code and is reported as such without a rerun. ``pns reproduce verify`` is :func:`main` on the paper's store.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["compare_numbers", "compare_checkpoints", "check_shipped", "verify_record", "choose_records", "main"]

#: History fields compared (timing fields are measurements of the machine, not results).
_TIMING = ("_time_s", "_per_s")


def _numbers(prefix: str, value: Any, out: dict[str, float]) -> None:
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, (int, float)):
        out[prefix] = float(value)
    elif isinstance(value, dict):
        for k, v in value.items():
            if not str(k).endswith(_TIMING):
                _numbers(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _numbers(f"{prefix}[{i}]", v, out)


def _largest(a: dict[str, float], b: dict[str, float], fields: list[str]) -> dict[str, Any] | None:
    """The field of ``fields`` whose values differ most (relative, then absolute) between ``a`` and ``b``."""
    largest = None
    for field in fields:
        x, y = a[field], b[field]
        if x == y or (math.isnan(x) and math.isnan(y)):
            continue
        diff = abs(x - y)
        rel = diff / abs(x) if x else math.inf
        if largest is None or (rel, diff) > (largest["rel"], largest["abs"]):
            largest = {"field": field, "recorded": x, "rerun": y, "abs": diff, "rel": rel}
    return largest


def _selected_epoch(history: list[dict[str, Any]] | None) -> int | None:
    """The epoch validation selected, as the last history row states it (``val_best_epoch``)."""
    for row in reversed(history or []):
        if row.get("val_best_epoch") is not None:
            return int(row["val_best_epoch"])
    return None


def compare_numbers(recorded: dict[str, Any], rerun: dict[str, Any]) -> dict[str, Any]:
    """``{"identical", "compared", "largest", "largest_eval", "selected_epoch", "missing"}`` over the numbers of
    ``{"eval", "history"}`` of a record and of its rerun. ``largest`` (``{"field", "recorded", "rerun", "abs",
    "rel"}`` or ``None``) is over every number; on another machine class it is usually a mid-training validation
    number, the most volatile there is, so ``largest_eval`` is the same over the evaluated metrics alone, and
    ``selected_epoch`` (``{"recorded", "rerun"}``) says whether validation picked the same checkpoint."""
    a: dict[str, float] = {}
    b: dict[str, float] = {}
    _numbers("", {"eval": recorded.get("eval"), "history": recorded.get("history")}, a)
    _numbers("", {"eval": rerun.get("eval"), "history": rerun.get("history")}, b)
    shared = sorted(set(a) & set(b))
    missing = sorted(set(a) ^ set(b))
    largest = _largest(a, b, shared)
    return {"identical": largest is None and not missing, "compared": len(shared), "largest": largest,
            "largest_eval": _largest(a, b, [f for f in shared if f.startswith("eval.")]),
            "selected_epoch": {"recorded": _selected_epoch(recorded.get("history")),
                               "rerun": _selected_epoch(rerun.get("history"))},
            "missing": missing[:10]}


#: Settings of a checkpoint that say where it ran, not what it computes.
_NOT_SETTINGS = {"data_spec": ("data_root",), "train_config": ("progress",)}


def compare_checkpoints(shipped: str | Path, rerun: str | Path) -> dict[str, Any]:
    """Whether the checkpoint ``rerun`` (a rerun of the run ``shipped`` came from) is ``shipped`` again:
    ``{"identical", "settings_differ", "tensors", "tensors_differ", "max_abs", "epoch", "history"}``.

    ``identical`` needs the same settings (``model_spec``, ``data_spec`` but its data root, ``train_config`` but
    its progress bar), every model tensor bit-equal (same names, shapes, dtypes), the same selected ``epoch`` and
    every per-epoch number of ``history`` equal (:func:`compare_numbers`; times excluded). ``tensors_differ``
    names at most ten tensors; ``max_abs`` is the largest absolute difference over the tensors that differ."""
    import torch

    from pns_plugin.engine.checkpoint import load_checkpoint_file
    from pns_plugin.experiments.store import history_rows

    a, b = load_checkpoint_file(shipped), load_checkpoint_file(rerun)
    settings = []
    for key in ("model_spec", "data_spec", "train_config"):
        x, y = ({k: v for k, v in (c.get(key) or {}).items() if k not in _NOT_SETTINGS.get(key, ())} for c in (a, b))
        settings += [f"{key}.{k}: {x.get(k)!r} vs {y.get(k)!r}" for k in sorted(set(x) | set(y))
                     if x.get(k) != y.get(k)]
    ma, mb = a["model"], b["model"]
    differ, max_abs = sorted(set(ma) ^ set(mb)), 0.0
    for name in sorted(set(ma) & set(mb)):
        u, v = ma[name], mb[name]
        if u.shape != v.shape or u.dtype != v.dtype:
            differ.append(name)
        elif not torch.equal(u, v):
            differ.append(name)
            max_abs = max(max_abs, float((u.double() - v.double()).abs().max()))
    history = compare_numbers({"history": history_rows(a.get("history") or [])},
                              {"history": history_rows(b.get("history") or [])})
    same = not settings and not differ and a.get("epoch") == b.get("epoch") and history["identical"]
    return {"identical": same, "settings_differ": settings, "tensors": len(set(ma) | set(mb)),
            "tensors_differ": differ[:10], "max_abs": max_abs, "epoch": {"shipped": a.get("epoch"),
                                                                          "rerun": b.get("epoch")},
            "history": {"identical": history["identical"], "compared": history["compared"],
                        "largest": history["largest"]}}


def check_shipped(checks: list[str], folder: str | Path, report: str | Path | None = None) -> int:
    """``pns reproduce index --check NAME=PATH ...``: :func:`compare_checkpoints` of each rerun ``PATH`` with the
    shipped ``<folder>/NAME.pt``, printed and written to ``report`` (default ``<folder>/../results/checkpoints.json``)
    with the commit and this machine's class; exit status 1 when any differs."""
    from pns_plugin.engine.environment import run_environment
    from pns_plugin.experiments.provenance import tree_state
    from pns_plugin.experiments.store import machine_class
    from pns_plugin.utils.atomic import atomic_write_text

    entries = []
    for item in checks:
        name, eq, src = item.partition("=")
        if not eq or not name or not src:
            from pns_plugin.core.errors import ConfigError

            raise ConfigError(f"--check {item!r}: expected NAME=PATH (a shipped name, a rerun's checkpoint)")
        rerun = f"{Path(src).parent.name}/{Path(src).name}"  # the run's folder and file, not this machine's path
        entries.append({"name": name, "rerun": rerun, **compare_checkpoints(Path(folder) / f"{name}.pt", src)})
        e = entries[-1]
        print(f"{name}: {'bit-identical' if e['identical'] else 'DIFFERS'} ({e['tensors']} tensors, epoch "
              f"{e['epoch']['rerun']}; {'; '.join(e['settings_differ'] + e['tensors_differ'][:3]) or 'same'})")
    state = tree_state()
    out = Path(report) if report else Path(folder).parent / "results" / "checkpoints.json"
    payload = {"commit": state.commit, "tree_clean": not state.dirty, "machine": machine_class(run_environment()),
               "checks": entries}
    atomic_write_text(out, json.dumps(payload, indent=1) + "\n")
    print(f"report: {out}")
    return 0 if all(e["identical"] for e in entries) else 1


def _headline(record: dict[str, Any]) -> str | None:
    """The metric a record's run is judged by: its selection metric, else the first ``minADE`` of its eval."""
    selection = (record.get("card") or {}).get("selection") or {}
    metric = str(selection.get("metric", "")).split(" ")[0]
    evaluated = record.get("eval") or {}
    if metric in evaluated:
        return metric
    return next((k for k in sorted(evaluated) if k.startswith("minADE")), None)


def _seedless(key: dict[str, Any]) -> str:
    data = {k: v for k, v in key["data"].items() if k != "seed"}
    train = {k: v for k, v in key["train"].items() if k != "seed"}
    return json.dumps({**key, "data": data, "train": train}, sort_keys=True)


def _seed_spread(record: dict[str, Any], store: Path, metric: str) -> tuple[float | None, int]:
    """Sample standard deviation of ``metric`` over the records of ``store`` that differ from ``record`` only in
    their seed, and how many there are."""
    from pns_plugin.experiments.records import RecordError, read_record

    target = _seedless(json.loads(record["key_src"]))
    values = []
    for path in sorted(store.glob("*.json")):
        try:
            other = read_record(path)
        except RecordError:
            continue
        if _seedless(json.loads(other["key_src"])) == target and metric in (other.get("eval") or {}):
            values.append(float(other["eval"][metric]))
    return (statistics.stdev(values) if len(values) > 1 else None), len(values)


def verify_record(path: Path, data_root: str, work: Path, store: Path,
                  numerics: Callable[[str, str], str] | None = None, keep_per_target: bool = False) -> dict[str, Any]:
    """Rerun the record at ``path`` and judge it (see the module); returns the report entry. ``numerics``:
    ``(family id, code version) -> numerics version`` (default: the code version itself). ``keep_per_target``:
    when the rerun is bit-identical and the record keeps no per-target errors (made before records kept them), the
    rerun's are added to it and it is sealed again (``per_target_added``: the commit whose rerun gave them)."""
    from pns_plugin.data.spec import DataSpec
    from pns_plugin.engine.config import TrainConfig
    from pns_plugin.engine.environment import run_environment
    from pns_plugin.engine.models import ModelSpec
    from pns_plugin.engine.run import run_training
    from pns_plugin.experiments.provenance import code_version
    from pns_plugin.experiments.records import read_record
    from pns_plugin.experiments.store import family_id, history_rows, machine_class

    record = read_record(path)
    key = json.loads(record["key_src"])
    family = family_id(key)
    env = (record.get("card") or {}).get("environment") or {}
    entry: dict[str, Any] = {"record": path.name, "family": family, "trained_at": record.get("git_commit"),
                             "record_machine": machine_class(env), "record_threads": env.get("torch_threads"),
                             "recorded_wall_s": record.get("wall_s")}
    now = numerics(family, code_version()) if numerics else code_version()
    if now != key["code_version"]:
        entry.update(verdict="not comparable",
                     why=f"the family's numerics changed since the record (numerics version {key['code_version']} "
                         f"-> {now}): its table reruns it")
        return entry
    data = DataSpec.from_dict({**record["data_spec"], "data_root": data_root})
    cfg = TrainConfig.from_dict({**record["train_config"], "progress": False})
    out = work / path.stem
    if cfg.threads:  # as `pns reproduce --threads` does at its start: the model and data are built after it
        import torch

        torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    result = run_training(data, ModelSpec.from_dict(record["model_spec"]), cfg, out, eval_split=key["split"],
                          rule=key["rule"], ks=tuple(key["ks"]))
    rerun = {"eval": result["eval"], "history": history_rows(result["history"])}
    mine = run_environment()
    same_class = machine_class(env) == machine_class(mine) and env.get("torch_threads") == cfg.threads
    diff = compare_numbers(record, rerun)
    entry.update(machine=machine_class(mine), rerun_wall_s=round(time.perf_counter() - t0, 1), compared=diff,
                 same_machine_class=same_class)
    if same_class:
        entry["verdict"] = "bit-identical" if diff["identical"] else "differs"
        if keep_per_target and diff["identical"] and "per_target" not in record and result.get("per_target"):
            from pns_plugin.experiments.provenance import git_commit
            from pns_plugin.experiments.records import SEAL, write_record

            record = {k: v for k, v in record.items() if k != SEAL}
            record["per_target"] = result["per_target"]
            record["per_target_added"] = {"commit": git_commit(), "by": "a bit-identical rerun (pns reproduce verify "
                                                                        "--keep-per-target)"}
            write_record(path, record)
            entry["per_target_added"] = True
        return entry
    metric = _headline(record)
    sd, n = _seed_spread(record, store, metric) if metric else (None, 0)
    moved = abs(float(rerun["eval"][metric]) - float(record["eval"][metric])) if metric in rerun["eval"] else None
    entry.update(headline=metric, headline_moved=moved, seed_sd=sd, seeds_in_store=n)
    if moved is None or sd is None:
        entry["verdict"] = "other machine class: no seed spread to judge by"
    else:
        entry["verdict"] = ("other machine class: within seed spread" if moved <= 2 * sd
                            else "other machine class: outside seed spread")
    return entry


def choose_records(store: Path, names: list[str], sample: int | None, seed: int, max_wall: float | None,
                   per_family: bool) -> list[Path]:
    """The records to verify: ``names`` (files or names in ``store``), or ``sample`` of the store's records
    (``random.Random(seed)``; only those whose recorded wall time is at most ``max_wall``), or the cheapest record
    of every family (``per_family``)."""
    from pns_plugin.experiments.records import RecordError
    from pns_plugin.experiments.store import family_id

    if names:
        paths = []
        for name in names:
            path = Path(name) if Path(name).is_file() else store / (name if name.endswith(".json") else name + ".json")
            if not path.is_file():
                raise RecordError(f"{name}: no such run record (a file, or a name in {store})")
            paths.append(path)
        return paths
    records = {p: json.loads(p.read_text()) for p in sorted(store.glob("*.json"))}
    if max_wall is not None:
        records = {p: r for p, r in records.items() if float(r.get("wall_s") or math.inf) <= max_wall}
    if per_family:
        cheapest: dict[str, Path] = {}
        for p, r in records.items():
            fid = family_id(json.loads(r["key_src"]))
            if fid not in cheapest or float(r.get("wall_s") or 0) < float(records[cheapest[fid]].get("wall_s") or 0):
                cheapest[fid] = p
        return sorted(cheapest.values())
    if not records:
        raise RecordError(f"{store}: no run record to sample" + (f" took <= {max_wall:g} s" if max_wall else ""))
    n = min(sample or 1, len(records))
    return sorted(random.Random(seed).sample(sorted(records), n))


def _detail(compared: dict[str, Any]) -> str:
    """One line of a comparison: the largest difference, over the evaluated metrics too when that is elsewhere,
    and the selected epochs when they differ."""
    largest = compared.get("largest")
    if not largest:
        return f"{compared.get('compared', 0)} numbers compared"
    parts = [f"largest difference {largest['field']}: {largest['recorded']!r} -> {largest['rerun']!r}"]
    evaluated = compared.get("largest_eval")
    if evaluated and evaluated["field"] != largest["field"]:
        parts.append(f"of the evaluated metrics {evaluated['field']}: {evaluated['recorded']!r} -> "
                     f"{evaluated['rerun']!r}")
    epochs = compared.get("selected_epoch") or {}
    if epochs.get("recorded") != epochs.get("rerun"):
        parts.append(f"selected epoch {epochs.get('recorded')} -> {epochs.get('rerun')}")
    return "; ".join(parts)


def main(argv: list[str] | None, store: Path, out: Path, numerics: Callable[[str, str], str] | None = None,
         prog: str = "pns reproduce verify", command: Callable[[list[str]], str] | None = None) -> int:
    """``PROG [RECORD ...] [--sample N [--seed S] [--max-wall S] | --per-family]``: verify records of ``store``
    (default), write the report to ``out`` (default); ``command(argv)``: the command line the report states."""
    from pns_plugin.experiments.provenance import tree_state
    from pns_plugin.experiments.records import RecordError
    from pns_plugin.utils.atomic import atomic_write_text

    p = argparse.ArgumentParser(prog=prog,
                                description="Rerun run records from their own settings; bit-identical on the same "
                                            "machine class, else judged against the seed spread.")
    p.add_argument("records", nargs="*", help="record files, or names in the store (default: --sample 1)")
    p.add_argument("--sample", type=int, default=None, help="this many records drawn from the store")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw")
    p.add_argument("--max-wall", type=float, default=None, metavar="SECONDS",
                   help="draw only records whose run took at most this long")
    p.add_argument("--per-family", action="store_true", help="the cheapest record of every family")
    p.add_argument("--store", default=None, help=f"run store (default: {store.name} of the results)")
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    p.add_argument("--work", default=None, help="folder for the reruns (default: a temporary one)")
    p.add_argument("--out", default=None, help=f"report JSON (default: {out.name} of the results)")
    p.add_argument("--keep-per-target", action="store_true",
                   help="add a bit-identical rerun's per-target errors to a record that keeps none (sealed again)")
    args = p.parse_args(argv)
    if args.sample is not None and args.sample < 1:
        raise RecordError(f"--sample must be >= 1, got {args.sample}")
    data_root = args.data_root or os.environ.get("PNS_DATA_ROOT")
    if not data_root:
        raise RecordError("no data root: pass --data-root or set PNS_DATA_ROOT")
    store = Path(args.store) if args.store else store
    paths = choose_records(store, args.records, args.sample, args.seed, args.max_wall, args.per_family)
    entries = []
    with tempfile.TemporaryDirectory(prefix="pns-verify-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        for i, path in enumerate(paths, 1):
            print(f"[{i}/{len(paths)}] rerunning {path.name} ...", flush=True)
            entry = verify_record(path, data_root, work, store, numerics, args.keep_per_target)
            entries.append(entry)
            detail = _detail(entry.get("compared") or {})
            print(f"  {entry['verdict']} ({entry.get('record_machine')} -> {entry.get('machine', '-')}; {detail})",
                  flush=True)
    state = tree_state()
    out = Path(args.out) if args.out else out
    text = command(argv or []) if command else " ".join([prog, *(argv or [])])
    atomic_write_text(out, json.dumps({"commit": state.commit, "tree_clean": not state.dirty, "command": text,
                                       "records": entries}, indent=1) + "\n")
    print(f"report: {out}")
    bad = [e for e in entries if e["verdict"] in ("differs", "other machine class: outside seed spread")]
    return 1 if bad else 0
