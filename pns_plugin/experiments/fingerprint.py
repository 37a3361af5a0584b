"""The numerics fingerprint: which run families compute the same numbers at two commits, so whose records carry over.

A run record is reused only by code that computes what it computed. The code version (a hash of the training
sources, :func:`~pns_plugin.experiments.provenance.code_version`) changes with any edit, a comment included, so
on its own it would throw away every record at every commit. Instead:

- **Families.** A run's *family* is its configuration (data, model, optimisation, K, best-of-K rule, evaluated
  split) without the fields that only set its size or its draw: seeds, epochs, steps per epoch, the data root,
  the held-out ETH/UCY subset, sequence limits, thread count, device and progress bars (:data:`BUDGET_DATA`,
  :data:`BUDGET_TRAIN`; :func:`pns_plugin.experiments.store.family_id`). Every record of the run store belongs to one
  family.
- **Tiny runs.** A family's fingerprint at a commit is a tiny deterministic run of the family's own settings
  on a fixed slice of its real data (:data:`TINY`: 3 epochs of 2 steps, validation and selection as the family
  does them, one thread, seed 0, a fresh data cache), made with *that commit's* code in a subprocess
  (:func:`fingerprint_tree`). Its model and optimiser tensors, loss history and metrics are hashed bit for
  bit (:func:`run_digest`).
- **Comparisons.** :func:`main` (``pns reproduce fingerprint --against COMMIT`` on the paper's store) runs both
  commits on this machine and appends to the ledger (a JSON file committed beside the store) which families kept
  their numbers
  between the two code versions. Bit-identical tensors on one machine mean the same float operations, so a
  comparison holds on any machine.
- **Carry-over.** The run key holds a family's *numerics version* (:func:`numerics_version`): the oldest code
  version linked to the current one by comparisons in which that family stayed the same. A record of an
  unchanged family therefore keeps its key and is reused; a family whose numbers changed gets a new key and is
  rerun. A code version the ledger does not know is its own numerics version: nothing older carries over until
  a comparison says so.

What a fingerprint cannot see: code that runs only past the tiny run (a multistep milestone after epoch 3,
early stopping, mid-epoch checkpoints, data beyond the slice, batches that only a full split produces). What
guards it: :mod:`pns_plugin.experiments.verify` (``pns reproduce verify --per-family``) reruns one full record of
each carried-over family.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import PnSError
from pns_plugin.experiments.provenance import TRAINING_SOURCES
from pns_plugin.experiments.store import BUDGET_DATA, BUDGET_TRAIN, family_id, family_of, machine_class

__all__ = ["TINY", "BUDGET_DATA", "BUDGET_TRAIN", "FingerprintError", "Family", "family_of", "family_id",
           "store_families", "tiny_run_spec", "build_mini_root", "export_tree", "fingerprint_tree", "run_digest",
           "load_ledger", "numerics_version", "carry_over", "Ledger", "compare", "machine_class", "main"]

#: The tiny run: epochs, steps per epoch, vehicle sequences per split, ETH/UCY frames kept per file, world scenes.
TINY = {"epochs": 3, "max_steps_per_epoch": 2, "limit": 20, "eth_ucy_frames": 300, "world_scenes": 16,
        "world_eval_scenes": 8, "threads": 1, "seed": 0}


class FingerprintError(PnSError, RuntimeError):
    """A fingerprint could not be made (a tree that does not build, a tiny run that fails, a bad ledger)."""


# ------------------------------------------------------------------------------------------------ families
def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


@dataclass(frozen=True)
class Family:
    """One family of the run store: its id, a readable label, one record's key (the tiny run's template) and
    how many records it has."""

    id: str
    label: str
    key: dict[str, Any]
    records: int


def _form(pns: dict[str, Any]) -> str:
    from pns_plugin.core.config import PnSConfig

    try:
        return PnSConfig.from_dict(pns).form
    except (PnSError, TypeError, ValueError):
        return "?"


def _label(key: dict[str, Any]) -> str:
    model, data = key["model"], key["data"]
    pns = model.get("pns")
    name = model["backbone"] + ("" if pns is None else f"+pns[{_form(pns)}]")
    if model["kwargs"].get("use_map"):
        name += "+map"
    where = data["dataset"] + (f"/{data.get('protocol')}" if data["dataset"] == "eth_ucy" else "")
    if data.get("map") and data["dataset"] != "eth_ucy":
        where += f" map={data['map']}"
    if data["dataset"] != "eth_ucy":
        where += f" {data.get('targets')} {data.get('rate_hz')}Hz"
    if data.get("min_target_displacement") is not None:
        where += f" moving>={data['min_target_displacement']:g}m"
    extra = []
    if pns is not None:
        extra.append(f"k={pns.get('top_k')} lam={pns.get('loss_weight')} {pns.get('distance')}")
        if pns.get("max_distance") is not None or pns.get("field_of_view") is not None:
            extra.append(f"filter {pns.get('max_distance')} m / {pns.get('field_of_view')} rad")
    return f"{name} | {where}" + (f" | {', '.join(extra)}" if extra else "")


def store_families(store: str | Path) -> list[Family]:
    """The families of every record in ``store`` (sorted by label, then id); each keeps its first record's key."""
    found: dict[str, list[dict[str, Any]]] = {}
    for path in sorted(Path(store).glob("*.json")):
        try:
            record = json.loads(path.read_text())
            key = json.loads(record["key_src"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise FingerprintError(f"{path}: not a run record with a key_src ({exc})") from exc
        found.setdefault(family_id(key), []).append(key)
    families = [Family(fid, _label(keys[0]), keys[0], len(keys)) for fid, keys in found.items()]
    return sorted(families, key=lambda f: (f.label, f.id))


def tiny_run_spec(key: dict[str, Any], data_root: str | Path) -> dict[str, Any]:
    """The tiny run of a family: its own settings with :data:`TINY`'s size, on the mini data root."""
    data = {**key["data"], "data_root": str(data_root), "seed": TINY["seed"], "num_workers": 0}
    if data["dataset"] == "eth_ucy":
        data.update(subset="zara2", limit=None)
    elif data["dataset"] in ("world", "world_targets"):
        data.update(world={**(data.get("world") or {}), "num_scenes": TINY["world_scenes"]},
                    eval_scenes=TINY["world_eval_scenes"], limit=None)
    else:
        data["limit"] = TINY["limit"]
    train = {**key["train"], "epochs": TINY["epochs"], "max_steps_per_epoch": TINY["max_steps_per_epoch"],
             "seed": TINY["seed"], "threads": TINY["threads"], "progress": False, "device": "cpu", "patience": 0,
             "checkpoint_every_steps": 0, "eval_every": 0, "compile": False}
    return {"data": data, "model": key["model"], "train": train, "ks": list(key["ks"]), "rule": key["rule"],
            "split": key["split"]}


# ------------------------------------------------------------------------------------------------ the data slice
def _truncate_srlstm(src: Path, dst: Path, frames: int) -> None:
    """An SR-LSTM ``true_pos_.csv`` (4 rows x N columns) cut to the columns of its first ``frames`` frame ids."""
    rows = [line.rstrip("\n").split(",") for line in src.read_text().splitlines() if line.strip()]
    ids = sorted({float(x) for x in rows[0]})
    cut = ids[min(len(ids), frames) - 1]
    keep = [i for i, x in enumerate(rows[0]) if float(x) <= cut]
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("".join(",".join(row[i] for i in keep) + "\n" for row in rows))


def _truncate_sgan(src: Path, dst: Path, frames: int) -> None:
    """A Social-GAN text file (one ``frame ped x y`` row per line) cut to the rows of its first ``frames`` frames."""
    lines = [line for line in src.read_text().splitlines() if line.strip()]
    ids = sorted({float(line.split()[0]) for line in lines})
    cut = ids[min(len(ids), frames) - 1]
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("".join(line + "\n" for line in lines if float(line.split()[0]) <= cut))


def build_mini_root(data_root: str | Path, dest: str | Path, frames: int = TINY["eth_ucy_frames"]) -> Path:
    """The tiny runs' data root: ETH/UCY files cut to their first ``frames`` frames (both formats), every other
    dataset folder linked as it is (the tiny runs read only :data:`TINY`'s ``limit`` sequences of a split)."""
    src, dest = Path(data_root), Path(dest)
    if not src.is_dir():
        raise FingerprintError(f"data root {src} is not a folder (--data-root or $PNS_DATA_ROOT)")
    dest.mkdir(parents=True, exist_ok=True)
    for entry in sorted(src.iterdir()):
        target = dest / entry.name
        if entry.name == "eth_ucy_srlstm" and entry.is_dir():
            for f in sorted(entry.rglob("true_pos_.csv")):
                _truncate_srlstm(f, target / f.relative_to(entry), frames)
        elif entry.name == "eth_ucy_sgan" and entry.is_dir():
            for f in sorted(entry.rglob("*.txt")):
                _truncate_sgan(f, target / f.relative_to(entry), frames)
        elif not target.exists():
            target.symlink_to(entry.resolve(), target_is_directory=entry.is_dir())
    return dest


# ------------------------------------------------------------------------------------------------ trees
#: The importable packages of a tree: ``import name`` -> folder of the repository.
PACKAGES = {name: folder for folder, name in TRAINING_SOURCES.items()}


def export_tree(commit: str, dest: str | Path, root: Path | None = None) -> Path:
    """The source folders of ``commit`` (``git archive``) extracted into ``dest``; returns ``dest``."""
    from pns_plugin.experiments.provenance import REPO_ROOT

    root = root or REPO_ROOT
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    try:
        archive = subprocess.run(["git", "archive", "--format=tar", commit, *PACKAGES.values()], cwd=root,
                                 capture_output=True, timeout=120, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, capture_output=True, timeout=120, check=True)
    except (OSError, subprocess.SubprocessError) as exc:
        detail = getattr(exc, "stderr", b"") or b""
        raise FingerprintError(f"cannot export commit {commit!r}: {detail.decode(errors='replace').strip() or exc}") \
            from exc
    return dest


def _shim(tree: Path, dest: Path) -> Path:
    """A folder that makes ``import pns_plugin`` (and the two other packages) load ``tree``'s sources."""
    dest.mkdir(parents=True, exist_ok=True)
    for name, folder in PACKAGES.items():
        link, target = dest / name, (tree / folder).resolve()
        if not link.exists() and (tree / folder).is_dir():
            try:
                link.symlink_to(target, target_is_directory=True)
            except FileExistsError:  # the tiny runs go in threads: another one made the same link first
                if link.resolve() != target:
                    raise
    return dest


#: Runs one tiny run in a subprocess with the tree's own code; the same script for every commit (it uses only
#: the spec classes' ``from_dict`` and ``run_training``, which every commit with run records has).
_DRIVER = r'''
import json, sys
spec = json.load(open(sys.argv[1]))
from pns_plugin.data.spec import DataSpec
from pns_plugin.engine.config import TrainConfig
from pns_plugin.engine.models import ModelSpec
from pns_plugin.engine.run import run_training
run_training(DataSpec.from_dict(spec["data"]), ModelSpec.from_dict(spec["model"]), TrainConfig.from_dict(spec["train"]),
             spec["out"], eval_split=spec["split"], rule=spec["rule"], ks=tuple(spec["ks"]))
loaded = {name: getattr(sys.modules.get(name), "__file__", None) for name in sorted(sys.modules)
          if name.split(".")[0] in ("pns_plugin", "pns_backbones", "pns_adapters")}
json.dump(loaded, open(sys.argv[2], "w"))
'''


def _run_tiny(tree: Path, spec: dict[str, Any], work: Path, timeout: float) -> dict[str, Any]:
    """Run one tiny run with ``tree``'s code; returns its :func:`run_digest`."""
    work.mkdir(parents=True, exist_ok=True)
    out = work / "run"
    if out.exists():
        shutil.rmtree(out)
    (work / "spec.json").write_text(json.dumps({**spec, "out": str(out)}))
    (work / "driver.py").write_text(_DRIVER)
    shim = _shim(tree, work.parent / "shim")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PNS_", "PYTHON"))}
    env.update(PYTHONPATH=str(shim), PNS_CACHE_DIR=str(work / "cache"), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONHASHSEED="0", CUDA_VISIBLE_DEVICES="", MPLBACKEND="Agg")
    try:
        proc = subprocess.run([sys.executable, str(work / "driver.py"), str(work / "spec.json"),
                               str(work / "loaded.json")], cwd=work, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise FingerprintError(f"tiny run in {work} took more than {timeout:.0f} s") from exc
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise FingerprintError(f"tiny run of {tree} failed (rc {proc.returncode}; log {work / 'stderr.txt'}): {tail}")
    (work / "stderr.txt").write_text(proc.stderr)
    loaded = json.loads((work / "loaded.json").read_text())
    generated = Path(tempfile.gettempdir()).resolve()  # torch_geometric writes templated modules there
    foreign = sorted(n for n, f in loaded.items() if f and not Path(f).resolve().is_relative_to(tree.resolve())
                     and not Path(f).resolve().is_relative_to(generated))
    if foreign:
        raise FingerprintError(f"tiny run of {tree} imported {foreign[0]} from {loaded[foreign[0]]}, not from the "
                               "tree: an installed copy shadows it")
    return run_digest(out, spec["split"])


def _tensor_digests(state: Any, prefix: str = "") -> dict[str, str]:
    """``{path: sha256 of dtype, shape and bytes}`` of every tensor in a nested checkpoint structure."""
    import torch

    found: dict[str, str] = {}
    if isinstance(state, torch.Tensor):
        t = state.detach().cpu().contiguous().reshape(-1)
        h = hashlib.sha256(f"{state.dtype}{tuple(state.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        found[prefix] = h.hexdigest()
    elif isinstance(state, dict):
        for k in sorted(state, key=str):
            found.update(_tensor_digests(state[k], f"{prefix}/{k}"))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            found.update(_tensor_digests(v, f"{prefix}/{i}"))
    return found


#: History fields that are measurements of time, not results (``epoch_time_s``, ``samples_per_s``, ...).
_TIMING = ("_time_s", "_per_s")


def run_digest(run_dir: str | Path, split: str = "test") -> dict[str, Any]:
    """``{"digest", "parts"}``: sha256 of a finished run folder's numbers (the model and optimiser tensors of
    ``last.pt`` and ``best.pt``, the loss and metric history without times, the evaluated split's metrics),
    and the digest of each part (to say which part differs)."""
    from pns_plugin.engine.checkpoint import load_checkpoint_file

    run_dir = Path(run_dir)
    parts: dict[str, str] = {}
    for name in ("last.pt", "best.pt"):
        path = run_dir / name
        if path.is_file():
            payload = load_checkpoint_file(path, map_location="cpu")
            for field in ("model", "optimizer"):
                if field in payload:
                    parts[f"{name}:{field}"] = hashlib.sha256(
                        _canonical(_tensor_digests(payload[field])).encode()).hexdigest()
            parts[f"{name}:epoch"] = str(payload.get("epoch"))
    history = json.loads((run_dir / "metrics.json").read_text())
    numbers = [{k: v for k, v in row.items() if not k.endswith(_TIMING)} for row in history]
    parts["history"] = hashlib.sha256(_canonical(numbers).encode()).hexdigest()
    evaluated = json.loads((run_dir / f"eval_{split}.json").read_text())["metrics"]
    parts["eval"] = hashlib.sha256(_canonical(evaluated).encode()).hexdigest()
    return {"digest": hashlib.sha256(_canonical(parts).encode()).hexdigest(), "parts": parts}


def fingerprint_tree(tree: str | Path, specs: dict[str, dict[str, Any]], work: str | Path, jobs: int = 1,
                     timeout: float = 900.0, progress: bool = False) -> dict[str, dict[str, Any]]:
    """``{family id: run_digest}`` of every tiny run spec in ``specs`` made with ``tree``'s code (``jobs``
    subprocesses at a time, one thread each)."""
    tree, work = Path(tree), Path(work)
    results: dict[str, dict[str, Any]] = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(_run_tiny, tree, spec, work / fid, timeout): fid for fid, spec in specs.items()}
        for n, future in enumerate(concurrent.futures.as_completed(futures), 1):
            fid = futures[future]
            results[fid] = future.result()
            if progress:
                print(f"  [{n}/{len(specs)}] {tree.name}: {fid} {results[fid]['digest'][:12]}", flush=True)
    return dict(sorted(results.items()))


# ------------------------------------------------------------------------------------------------ the ledger
def load_ledger(path: str | Path) -> dict[str, Any]:
    """The ledger at ``path``; ``{"comparisons": []}`` when there is none."""
    path = Path(path)
    if not path.is_file():
        return {"comparisons": []}
    try:
        ledger = json.loads(path.read_text())
    except ValueError as exc:
        raise FingerprintError(f"{path}: the fingerprint ledger is not valid JSON: {exc}") from exc
    if not isinstance(ledger, dict) or not isinstance(ledger.get("comparisons"), list):
        raise FingerprintError(f"{path}: the fingerprint ledger has no 'comparisons' list")
    return ledger


def numerics_version(family: str, code_version: str, ledger: dict[str, Any]) -> str:
    """The oldest code version that ``code_version`` computes ``family``'s numbers identically to, following the
    ledger's comparisons from head to base; ``code_version`` itself when none links it."""
    seen, version = {code_version}, code_version
    while True:
        step = next((c["base"]["code_version"] for c in ledger["comparisons"]
                     if c["head"]["code_version"] == version and (c["families"].get(family) or {}).get("same")
                     and c["base"]["code_version"] not in seen), None)
        if step is None:
            return version
        seen.add(step)
        version = step


def carry_over(family: str, code_version: str, ledger: dict[str, Any]) -> list[dict[str, Any]]:
    """The comparisons that carry ``family``'s records from its numerics version to ``code_version`` (newest
    first): each ``{"base", "head", "fingerprint", "machine"}``."""
    chain, version, seen = [], code_version, {code_version}
    while True:
        c = next((c for c in ledger["comparisons"] if c["head"]["code_version"] == version
                  and (c["families"].get(family) or {}).get("same") and c["base"]["code_version"] not in seen), None)
        if c is None:
            return chain
        chain.append({"base": c["base"]["commit"], "head": c["head"]["commit"], "machine": c.get("machine"),
                      "fingerprint": c["families"][family]["head"]})
        version = c["base"]["code_version"]
        seen.add(version)


@dataclass(frozen=True)
class Ledger:
    """A ledger file read once; its :meth:`numerics` and :meth:`carry_over` are what a
    :class:`~pns_plugin.experiments.store.RunStore` takes (picklable: they travel to a pool's processes)."""

    path: Path
    comparisons: tuple = ()

    @classmethod
    def read(cls, path: str | Path) -> Ledger:
        return cls(Path(path), tuple(load_ledger(path)["comparisons"]))

    def numerics(self, family: str, code_version: str) -> str:
        return numerics_version(family, code_version, {"comparisons": list(self.comparisons)})

    def carry_over(self, family: str, code_version: str) -> list[dict[str, Any]]:
        return carry_over(family, code_version, {"comparisons": list(self.comparisons)})


# ------------------------------------------------------------------------------------------------ comparing
def compare(base_tree: Path, head_tree: Path, families: list[Family], data_root: str | Path, work: Path,
            jobs: int = 2, progress: bool = True) -> dict[str, dict[str, Any]]:
    """``{family id: {"label", "records", "base", "head", "same", "parts_differing"}}`` for two trees' code."""
    mini = build_mini_root(data_root, work / "data")
    specs = {f.id: tiny_run_spec(f.key, mini) for f in families}
    digests = {}
    for name, tree in (("base", base_tree), ("head", head_tree)):
        if progress:
            print(f"fingerprint of the {name} tree ({tree}): {len(specs)} tiny runs, {jobs} at a time", flush=True)
        digests[name] = fingerprint_tree(tree, specs, work / name, jobs=jobs, progress=progress)
    out = {}
    for f in families:
        b, h = digests["base"][f.id], digests["head"][f.id]
        out[f.id] = {"label": f.label, "records": f.records, "base": b["digest"], "head": h["digest"],
                     "same": b["digest"] == h["digest"],
                     "parts_differing": sorted(k for k in set(b["parts"]) | set(h["parts"])
                                               if b["parts"].get(k) != h["parts"].get(k))}
    return out


def main(argv: list[str] | None, store: Path, ledger: Path, prog: str = "pns reproduce fingerprint") -> int:
    """``PROG --against COMMIT [--jobs 2] [--store DIR] [--ledger FILE] [--no-write]``: compare the families of
    ``store`` at COMMIT and in this checkout, append the comparison to ``ledger``."""
    from pns_plugin.experiments.provenance import REPO_ROOT, code_version, tree_state

    p = argparse.ArgumentParser(prog=prog,
                                description="Which run families compute the same numbers at COMMIT and in this "
                                            "checkout (tiny runs of both on this machine); records of unchanged "
                                            "families carry over.")
    p.add_argument("--against", required=True, metavar="COMMIT", help="the commit to compare this checkout with")
    p.add_argument("--store", default=None, help=f"run store whose families are compared (default: {_shown(store)})")
    p.add_argument("--ledger", default=None, help=f"ledger to append to (default: {_shown(ledger)})")
    p.add_argument("--data-root", default=None, help="data folder (default: $PNS_DATA_ROOT)")
    p.add_argument("--jobs", type=int, default=2, help="tiny runs at a time (one thread each)")
    p.add_argument("--families", nargs="+", default=None, metavar="ID", help="only these family ids")
    p.add_argument("--work", default=None, help="keep the tiny runs in this folder (default: a temporary one)")
    p.add_argument("--no-write", action="store_true", help="print the comparison, do not append it to the ledger")
    args = p.parse_args(argv)
    if args.jobs < 1:
        raise FingerprintError(f"--jobs must be >= 1, got {args.jobs}")
    data_root = args.data_root or os.environ.get("PNS_DATA_ROOT")
    if not data_root:
        raise FingerprintError("no data root: pass --data-root or set PNS_DATA_ROOT")
    store = Path(args.store) if args.store else store
    families = store_families(store)
    if args.families:
        unknown = sorted(set(args.families) - {f.id for f in families})
        if unknown:
            raise FingerprintError(f"--families: {unknown[0]} is not a family of {store}")
        families = [f for f in families if f.id in args.families]
    state = tree_state()
    head_version = code_version()
    resolved = subprocess.run(["git", "rev-parse", "--verify", f"{args.against}^{{commit}}"], cwd=REPO_ROOT,
                              capture_output=True, text=True)
    if resolved.returncode != 0:
        raise FingerprintError(f"--against: {args.against!r} is not a commit of this repository")
    base_commit = resolved.stdout.strip()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pns-fingerprint-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        base_tree = export_tree(base_commit, work / "trees" / base_commit[:12])
        base_version = code_version(base_tree)
        rows = compare(base_tree, REPO_ROOT, families, data_root, work, jobs=args.jobs)
    changed = [r for r in rows.values() if not r["same"]]
    print(f"\n{'family':<18} {'records':>7}  {'base':<12} {'head':<12}  numbers  label")
    for fid, r in rows.items():
        print(f"{fid:<18} {r['records']:>7}  {r['base'][:12]} {r['head'][:12]}  "
              f"{'same' if r['same'] else 'CHANGED'}  {r['label']}")
    print(f"\n{len(rows) - len(changed)} of {len(rows)} families compute the same numbers at {base_commit[:12]} "
          f"(code version {base_version}) and here ({state.label[:12]}, code version {head_version}); "
          f"{sum(r['records'] for r in changed)} record(s) of {len(changed)} changed families will be rerun "
          f"({time.perf_counter() - t0:.0f} s)")
    if args.no_write:
        return 0
    if state.dirty:
        print("not written to the ledger: this checkout has uncommitted changes (commit, then rerun)",
              file=sys.stderr)
        return 1
    ledger_path = Path(args.ledger) if args.ledger else ledger
    ledger = load_ledger(ledger_path)
    ledger.setdefault("about", f"Comparisons of tiny deterministic runs ({prog}): a family whose numbers are the "
                               "same at base and head carries its records over; see pns_plugin/experiments/"
                               "fingerprint.py and docs/reproducing.md.")
    ledger["comparisons"].append({
        "base": {"commit": base_commit, "code_version": base_version},
        "head": {"commit": state.commit, "code_version": head_version},
        "machine": machine_class(), "made": time.strftime("%Y-%m-%d %H:%M:%S"),
        "command": f"{prog} --against {args.against}", "tiny_run": TINY,
        "families": rows,
    })
    from pns_plugin.utils.atomic import atomic_write_text

    atomic_write_text(ledger_path, json.dumps(ledger, indent=1) + "\n")
    print(f"ledger: {_shown(ledger_path)}")
    return 0


def _shown(path: Path) -> str:
    from pns_plugin.experiments.provenance import REPO_ROOT

    path = Path(path).resolve()
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)
