"""The content-addressed run store: one run per key (configuration and numerics version), resumable, reusable.

A run is one ``run_training`` call (= one ``pns train`` command, stored on its record). Its folder is
``<work_dir>/<label>-<key>/`` where ``key`` hashes the data, model and optimisation settings, the K values, the
best-of-K rule, the evaluation split and the run family's *numerics version* (:func:`run_key`). The rules:

- a finished run (``reproduction.json`` in its folder, or ``<store>/<label>-<key>.json``: the card, metrics,
  history and commands, no checkpoint, sealed: :mod:`pns_plugin.experiments.records`) is reused only when its
  key matches **and** it was made from a tree whose training sources were clean; a run made from a dirty tree
  is never reused by another process. Within one :class:`RunStore` (one process, or a pool of workers that all
  run the code loaded at its start) a run is made once and shared;
- an unfinished run (``run_info.json`` + ``last.pt``, no ``reproduction.json``) resumes from its checkpoint;
- the numerics version is, by default, the code version (:func:`~pns_plugin.experiments.provenance.
  code_version`); a caller that knows which families kept their numbers between code versions (the paper's
  fingerprint ledger) passes ``numerics`` so that those families' records carry over.

The commands on a record name the run folder as :attr:`RunStore.command_dir` ``/<label>-<key>`` (relative: a
reader reruns them from the repository or the results folder) and leave the data root out (``$PNS_DATA_ROOT``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = ["BUDGET_DATA", "BUDGET_TRAIN", "key_fields", "family_of", "family_id", "run_folder_name", "eval_command",
           "history_rows", "evaluated_checkpoint", "RunStore", "Job", "auto_workers", "AUTO_WORKERS_MEASURED"]

#: Why :func:`auto_workers` runs one-thread processes side by side (``benchmarks/training_steps.py``'s runs/h).
AUTO_WORKERS_MEASURED = ("on this project's 2-core CPU machines two one-thread runs side by side made 223 runs/h "
                         "against 176 for one run on two threads (GATraj+PnS paper form on zara2, "
                         "benchmarks/results/summary.json runs_per_hour), and a record made at one thread keeps its "
                         "numbers whatever the machine's core count")


def auto_workers(device: str | None = "cpu", smoke: bool = False, cores: int | None = None) -> int:
    """The default number of one-thread training processes (``--jobs`` unset): one per usable core on a CPU
    (:data:`AUTO_WORKERS_MEASURED`), 0 (one after the other, in this process) with one core, on a GPU (the
    processes would share one device) and for ``smoke`` runs (a tiny run costs less than spawning a process)."""
    if smoke:
        return 0
    if device not in (None, "cpu"):
        import torch

        if device != "auto" or torch.cuda.is_available():
            return 0
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores if cores >= 2 else 0


#: Fields of a run's key that set only its size, its draw or where it runs (not what its code computes).
BUDGET_DATA = ("seed", "limit", "data_root", "num_workers", "subset", "eval_scenes")
BUDGET_TRAIN = ("seed", "epochs", "max_steps_per_epoch", "threads", "progress", "device", "patience", "min_delta",
                "checkpoint_every_steps", "eval_every", "compile")
#: The per-epoch fields a record keeps (with every ``eval_*`` / ``val_*`` metric).
_HISTORY_KEYS = ("epoch", "step", "loss", "reg", "cls", "pns_loss", "lr", "epoch_time_s", "val_selected",
                 "val_best_epoch")


def key_fields(data, spec, cfg, ks, rule: str, eval_split: str) -> dict[str, Any]:
    """A run's key without its code version, as JSON reads it back (lists, not tuples): the data root, workers and
    progress bars are not part of it; the thread count is (float rounding, and so the numbers, depend on it)."""
    cfg_key = {k: v for k, v in cfg.to_dict().items() if k != "progress"}
    data_key = {k: v for k, v in data.to_dict().items() if k not in ("num_workers", "data_root")}
    return json.loads(json.dumps({"data": data_key, "model": spec.to_dict(), "train": cfg_key, "ks": list(ks),
                                  "rule": rule, "split": eval_split}, default=str))


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def family_of(key: dict[str, Any]) -> dict[str, Any]:
    """A run key (``json.loads(record["key_src"])``) without its code version and budget fields: what its code
    computes, whatever its size, draw or machine."""
    data = {k: v for k, v in key["data"].items() if k not in BUDGET_DATA}
    data["world"] = {k: v for k, v in (data.get("world") or {}).items() if k != "num_scenes"}
    train = {k: v for k, v in key["train"].items() if k not in BUDGET_TRAIN}
    return {"data": data, "model": key["model"], "train": train, "ks": list(key["ks"]), "rule": key["rule"],
            "split": key["split"]}


def family_id(key: dict[str, Any]) -> str:
    """16 hex digits naming the family of a run key."""
    return hashlib.sha256(_canonical(family_of(key)).encode()).hexdigest()[:16]


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text).strip("-").lower()


def run_folder_name(spec, key_src: str) -> str:
    """``<label>-<first 16 hex digits of sha256(key)>``: a run's folder and record name."""
    return f"{_slug(spec.label)}-{hashlib.sha256(key_src.encode()).hexdigest()[:16]}"


def evaluated_checkpoint(cfg) -> str:
    """The checkpoint whose test numbers a run reports: ``best.pt`` when it selects on validation."""
    return "best.pt" if getattr(cfg, "val_every", 0) else "last.pt"


def eval_command(run_dir: str, split: str, ks: tuple[int, ...], rule: str, checkpoint: str = "last.pt") -> str:
    """The ``pns eval`` command that re-evaluates a run's checkpoint the way its experiment did."""
    return "pns eval " + shlex.join([f"{run_dir}/{checkpoint}", "--split", split, "--k", *[str(k) for k in ks],
                                     "--rule", rule])


def history_rows(history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The per-epoch rows a record keeps: the loss parts, lr, time, and the ``eval_*`` / ``val_*`` metrics."""
    return [{k: v for k, v in row.items() if k in _HISTORY_KEYS or k.startswith(("eval_", "val_"))}
            for row in history]


def _extensions(pns: dict[str, Any] | None) -> list[str] | None:
    """The extensions switched on in a stored ``PnSConfig`` (``[]``: the paper form; ``None``: no PnS)."""
    if pns is None:
        return None
    from pns_plugin.core.config import PnSConfig

    return PnSConfig.from_dict(pns).extensions()


def _form(pns: dict[str, Any] | None) -> str | None:
    if pns is None:
        return None
    from pns_plugin.core.config import PnSConfig

    return PnSConfig.from_dict(pns).form


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class Job:
    """One run to make: its specs, K values, best-of-K rule and evaluated split."""

    data: Any
    spec: Any
    cfg: Any
    ks: tuple[int, ...]
    rule: str = "per_agent"
    split: str = "test"


@dataclass
class RunStore:
    """Where runs live and which of them count as made (see the module docstring).

    Attributes:
        work_dir: the run folders (checkpoints, logs).
        store: the folder of sealed run records reused on any machine (``None``: none).
        command_dir: how a record's commands name the work folder (relative; default: ``work_dir`` relative to
            the current folder).
        code_version: the training code's version (default: computed once, from the loaded packages and
            ``code_modules``).
        clean: whether the training sources are committed (default: asked of git once).
        numerics: ``(family id, code version) -> numerics version`` (default: the code version itself).
        carry_over: ``(family id, code version) -> [comparison, ...]``: how a record of an older version reaches
            this one (stored on the reused record's card); default: none.
        reuse: reuse finished runs (``False``: retrain every run asked for).
        code_modules: importable modules whose sources join the code version (an experiment's own model).
    """

    work_dir: Path
    store: Path | None = None
    command_dir: str | None = None
    code_version: str | None = None
    clean: bool | None = None
    numerics: Callable[[str, str], str] | None = None
    carry_over: Callable[[str, str], list] | None = None
    reuse: bool = True
    code_modules: tuple[str, ...] = ()
    session: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.work_dir = Path(self.work_dir)
        self.store = None if self.store is None else Path(self.store)
        if self.command_dir is None:
            self.command_dir = os.path.relpath(self.work_dir, Path.cwd()).replace(os.sep, "/")
        if self.code_version is None or self.clean is None:
            from pns_plugin.experiments.provenance import code_version, training_sources_dirty

            if self.code_version is None:
                self.code_version = code_version(None, self.code_modules)
            if self.clean is None:
                self.clean = not training_sources_dirty()

    def __getstate__(self) -> dict:  # a worker gets the configuration, not this process's session
        return {**self.__dict__, "session": {}}

    # ------------------------------------------------------------------------------------------------ keys
    def key(self, job: Job) -> str:
        """The JSON text hashed into the run's key; its ``code_version`` is the family's numerics version. Under
        ``torchrun`` (``WORLD_SIZE`` > 1) the world size joins the key (a one-process run's key is unchanged)."""
        key = key_fields(job.data, job.spec, job.cfg, job.ks, job.rule, job.split)
        version = self.code_version
        key["code_version"] = self.numerics(family_id(key), version) if self.numerics else version
        world = int(os.environ.get("WORLD_SIZE", "1") or 1)
        if world > 1:
            key["world_size"] = world
        return json.dumps(key, sort_keys=True, default=str)

    def run_dir(self, job: Job, key_src: str | None = None) -> Path:
        return self.work_dir / run_folder_name(job.spec, key_src or self.key(job))

    def command_path(self, name: str) -> str:
        """The run folder ``name`` as a record's commands name it."""
        return f"{self.command_dir}/{name}" if self.command_dir not in ("", ".") else name

    def commands(self, job: Job, name: str) -> dict[str, Any]:
        """``{"pns_train", "pns_eval_command"}`` of a run, as this checkout writes and reads them."""
        from pns_plugin.apps.train_flags import FLAGS

        where = self.command_path(name)
        return {"pns_train": FLAGS.equivalence(job.data, job.spec, job.cfg, out=where, portable=True),
                "pns_eval_command": eval_command(where, job.split, tuple(job.ks), job.rule,
                                                 evaluated_checkpoint(job.cfg))}

    # ------------------------------------------------------------------------------------------------ records
    def remember(self, record: dict[str, Any]) -> None:
        """Make ``record`` (a finished run of this code version, e.g. from a worker) reusable here."""
        self.session[record["key_src"]] = record

    def _reusable(self, path: Path, key_src: str) -> dict[str, Any] | None:
        from pns_plugin.experiments.records import read_record

        stored = read_record(path) if path.is_file() else None
        return stored if stored and stored.get("key_src") == key_src and stored.get("training_sources_clean") \
            else None

    def _to_store(self, name: str, record: dict[str, Any]) -> None:
        from pns_plugin.experiments.records import write_record

        if self.store is None or not record.get("training_sources_clean"):
            return  # a dirty-tree run is never reused by another process, so never stored
        self.store.mkdir(parents=True, exist_ok=True)
        write_record(self.store / f"{name}.json", record)

    def finished(self, job: Job) -> dict[str, Any] | None:
        """The record of this configuration's finished clean run at this numerics version (this session's, the
        work folder's or the store's), or ``None``: never trains."""
        key_src = self.key(job)
        if key_src in self.session:
            return {**self.session[key_src], "reused": True}
        run_dir = self.run_dir(job, key_src)
        local = self._reusable(run_dir / "reproduction.json", key_src)
        in_store = self.store / f"{run_dir.name}.json" if self.store is not None else None
        stored = local or (self._reusable(in_store, key_src) if in_store is not None else None)
        if not stored:
            return None
        record = {**stored, "reused": True, **self.commands(job, run_dir.name)}
        logged = _read(run_dir / "metrics.json") if (run_dir / "metrics.json").is_file() else None
        if isinstance(logged, list) and len(logged) == len(stored.get("history") or []):
            record["history"] = history_rows(logged)  # records of older code kept no validation curve
        if stored.get("code_version") not in (None, self.code_version):
            family = family_id(json.loads(stored["key_src"]))
            record["carried_over"] = {"from_code_version": stored["code_version"],
                                      "to_code_version": self.code_version, "family": family,
                                      "by": self.carry_over(family, self.code_version) if self.carry_over else []}
        if local is None:
            record["reused_from"] = in_store.name
        elif in_store is not None and not in_store.is_file():  # a run of this work folder joins the store
            self._to_store(run_dir.name, {**record, "reused": False})
        self.session[key_src] = record
        return record

    def run(self, job: Job) -> dict[str, Any]:
        """Train + evaluate one configuration through ``run_training`` (or reuse / resume it, see the module).

        Returns the run record: ``eval``, ``card``, ``wall_s``, ``reused``, ``run_dir``, ``history``, ``key_src``,
        ``git_commit``, ``code_version``, ``training_sources_clean``, ``family``, ``numerics_version``, the three
        specs, ``pns_form``, ``pns_extensions``, ``pns_train`` (the equivalent ``pns train`` command and whether it
        rebuilds identical specs) and ``pns_eval_command``; ``per_target`` (the evaluated split's errors per target
        with sample ids and predecessor flags, :func:`~pns_plugin.engine.strata.compact_rows`) where the run kept
        them (one process: not under DDP).
        """
        from pns_plugin.engine.environment import run_environment
        from pns_plugin.engine.run import run_training
        from pns_plugin.experiments.provenance import git_commit
        from pns_plugin.experiments.records import seal, write_record
        from pns_plugin.utils.atomic import atomic_write_bytes

        key_src = self.key(job)
        run_dir = self.run_dir(job, key_src)
        summary, info_path = run_dir / "reproduction.json", run_dir / "run_info.json"
        if self.reuse:
            record = self.finished(job)
            if record is not None:
                return record
        info = _read(info_path) if info_path.is_file() else None
        resume = bool(self.reuse and not summary.is_file() and info and info.get("key_src") == key_src
                      and (run_dir / "last.pt").is_file())
        run_dir.mkdir(parents=True, exist_ok=True)
        if not resume:
            atomic_write_bytes(info_path, json.dumps({"key_src": key_src, "started": time.strftime(
                "%Y-%m-%d %H:%M:%S"), "git_commit": git_commit()}, indent=2).encode())
        t0 = time.perf_counter()
        result = run_training(job.data, job.spec, job.cfg, run_dir, resume=resume, eval_split=job.split,
                              rule=job.rule, ks=job.ks)
        history = result["history"]
        key = json.loads(key_src)
        record = {
            "eval": result["eval"], "card": result["card"], "wall_s": round(time.perf_counter() - t0, 2),
            "reused": False, "resumed": resume, "run_dir": self.command_path(run_dir.name),
            "last_epoch": history[-1] if history else None, "key_src": key_src, "history": history_rows(history),
            "git_commit": git_commit(), "code_version": self.code_version,
            "training_sources_clean": self.clean, "family": family_id(key), "numerics_version": key["code_version"],
            "machine_class": machine_class(result["card"].get("environment") or run_environment()),
            "data_spec": {**job.data.to_dict(), "data_root": None}, "model_spec": job.spec.to_dict(),
            "train_config": job.cfg.to_dict(), "pns_form": _form(job.spec.pns),
            "pns_extensions": _extensions(job.spec.pns), **self.commands(job, run_dir.name),
        }
        if result.get("per_target") is not None:  # the evaluated split's errors per target, with sample ids
            record["per_target"] = result["per_target"]
        if result.get("rank", 0) != 0:  # under torchrun rank 0 alone writes
            return seal(record)
        record = write_record(summary, record)
        self._to_store(run_dir.name, record)
        self.session[key_src] = record
        return record

    def run_all(self, jobs: list[Job], workers: int = 0, threads: int = 1, progress: bool = True,
                reuse_only: bool = False) -> list[dict[str, Any] | None]:
        """Every job's record, in order: here one after the other (``workers`` 0), else in a pool of ``workers``
        spawned processes that share the device (each with ``threads`` torch threads); with ``reuse_only`` a job
        without a finished run is ``None`` and nothing trains."""
        if reuse_only:
            return [self.finished(job) for job in jobs]
        todo = [i for i, job in enumerate(jobs) if not (self.reuse and self.finished(job) is not None)]
        records: list[dict[str, Any] | None] = [None] * len(jobs)
        for i, job in enumerate(jobs):
            if i not in todo:
                records[i] = self.finished(job)
        if workers <= 0 or len(todo) <= 1:
            for i in todo:
                records[i] = self.run(jobs[i])
            return records
        import multiprocessing

        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_worker, self, jobs[i], threads): i for i in todo}
            for n, future in enumerate(as_completed(futures), 1):
                i = futures[future]
                records[i] = future.result()
                self.remember(records[i])
                if progress:
                    state = "resumed" if records[i].get("resumed") else "trained"
                    print(f"  [{n}/{len(todo)} {time.perf_counter() - t0:6.0f} s] {Path(records[i]['run_dir']).name}"
                          f" ({state})", flush=True)
        return records


def _worker(store: RunStore, job: Job, threads: int) -> dict[str, Any]:
    """One run in a worker process (top level, so a spawned process can import it); the store's code modules are
    imported first, so a backbone or dataset they register exists here too."""
    import importlib

    import torch

    for module in store.code_modules:
        importlib.import_module(module)
    if threads:
        torch.set_num_threads(threads)
    return store.run(job)


def machine_class(env: dict[str, Any] | None = None) -> str:
    """``"<torch version> <ISA>"`` (e.g. ``"2.13.0+cpu AVX512"``): what float rounding depends on besides the code
    and the thread count. ``env``: a card's ``environment`` (default: this machine's)."""
    if env is None:
        from pns_plugin.engine.environment import run_environment

        env = run_environment()
    build = str(env.get("torch_build", ""))
    isa = next((part.split("=", 1)[1] for part in build.split() if part.startswith("cpu_capability=")), "unknown")
    cls = f"{env.get('torch_version', 'unknown')} {isa}"
    return cls + (f" {env['cuda_device']}" if env.get("cuda_device") else "")


def with_seed(job: Job, seed: int) -> Job:
    """``job`` for another seed (its data's and its training's)."""
    return replace(job, data=replace(job.data, seed=seed), cfg=replace(job.cfg, seed=seed))
