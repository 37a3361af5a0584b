"""Training curves of a results file's runs (``pns reproduce curves RESULTS.json [--work-dir D] [--run-store D]``).

Every measured row of a ``table<N>.json`` names its runs (``protocol_card.runs[*].run_id``); each run's
per-epoch history is in its ``reproduction.json`` in ``<work-dir>/runs/<run_id>/`` or, when that folder is
gone, in its record ``<run_id>.json`` in the run store (``--run-store``, default ``<results folder>/runs``,
where ``pns reproduce`` commits them; the store a table was made with, ``pns reproduce N --run-store``).
This writes, beside the results file (or at ``--out``):

- ``<stem>_curves.png``: one panel per key (default the training ``loss`` and the regression term
  ``reg``), one line per (row, seed), the rows in distinct colours;
- ``<stem>_curves.json``: the same numbers, ``{"source", "commit", "keys", "rows": {row: {seed:
  {key: [[epoch, value], ...]}}}}``, and for each row the last-epoch change of each key over the
  last three epochs (``"tail_change"``: ``(v[-1] − v[-4]) / |v[-4]|``), a plain plateau indicator.

When a run's history has a validation curve (``pns train --val-every N``: ``val_<metric>`` per
validated epoch), the panel of its selection metric (``val_minADE_<largest K>``) is drawn beside the
training panels, each seed's selected (lowest) epoch marked with a star; the JSON lists it under
``"val_keys"`` and the rows' curves carry it like any other key. Runs without validation (the
reproductions so far evaluate once, at the end) have training panels only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import InputError
from pns_plugin.experiments.runner import Status

__all__ = ["collect_curves", "write_curves", "validation_key"]

DEFAULT_KEYS = ("loss", "reg")


def validation_key(history: list[dict[str, Any]]) -> str | None:
    """``val_minADE_<largest K>`` when ``history`` has a validation curve, else ``None``."""
    ks = {int(k.rsplit("_", 1)[1]) for h in history for k in h
          if k.startswith("val_minADE_") and k.rsplit("_", 1)[1].isdigit()}
    return f"val_minADE_{max(ks)}" if ks else None


def _runs_of(results: dict[str, Any], path: Path) -> list[tuple[str, int, str]]:
    """``(row, seed, run_id)`` of the runs of every measured row that has a protocol card."""
    out = []
    for i, row in enumerate(results.get("rows", [])):
        if Status.parse(row.get("status", "")) is not Status.MEASURED or row.get("protocol_card") is None:
            continue  # not run, or derived from other rows (e.g. Table 1's Improvement rows): nothing trained
        runs = row["protocol_card"].get("runs") or []
        if not runs:
            raise InputError(f"{path}: rows[{i}] ({row.get('row')!r}) is measured but its protocol_card has no runs")
        for j, run in enumerate(runs):
            if "run_id" not in run or "seed" not in run:
                raise InputError(f"{path}: rows[{i}].protocol_card.runs[{j}]: expected 'run_id' and 'seed'")
            out.append((row["row"], int(run["seed"]), run["run_id"]))
    return out


def collect_curves(results_path: str | Path, work_dir: str | Path, keys=DEFAULT_KEYS,
                   run_store: str | Path | None = None) -> dict[str, Any]:
    """The curve data of a results file (see the module docstring).

    Args:
        results_path: a ``table<N>.json``.
        work_dir: the folder whose ``runs/<run_id>/reproduction.json`` are read first.
        keys: history keys, one panel each.
        run_store: the folder of run records read when a run folder is missing (default
            ``<results folder>/runs``).
    """
    results_path = Path(results_path)
    store = Path(run_store) if run_store is not None else results_path.parent / "runs"
    try:
        results = json.loads(results_path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{results_path}: not a readable results file ({exc})") from exc
    rows: dict[str, dict[str, dict[str, list]]] = {}
    val_keys: list[str] = []
    for row, seed, run_id in _runs_of(results, results_path):
        summary = Path(work_dir) / "runs" / run_id / "reproduction.json"
        stored = store / f"{run_id}.json"  # the committed run store, or --run-store
        if not summary.is_file() and stored.is_file():
            summary = stored
        if not summary.is_file():
            raise InputError(f"{results_path}: row {row!r} seed {seed}: run {run_id} has no {summary} "
                                    f"and no stored record {stored} (pass the --work-dir the runs were made in, "
                                    f"or the --run-store their records are in)")
        history = json.loads(summary.read_text()).get("history") or []
        if not history:
            raise InputError(f"{summary}: field 'history' is empty (expected one entry per epoch)")
        val_key = validation_key(history)
        if val_key is not None and val_key not in val_keys:
            val_keys.append(val_key)
        rows.setdefault(row, {})[str(seed)] = {
            key: [[int(h.get("epoch", n + 1)), float(h[key])] for n, h in enumerate(history) if h.get(key) is not None]
            for key in (*keys, *([val_key] if val_key else []))}
    tail: dict[str, dict[str, float | None]] = {}
    for row, seeds in rows.items():
        tail[row] = {}
        for key in keys:
            changes = [(v[-1][1] - v[-4][1]) / abs(v[-4][1]) for v in (s[key] for s in seeds.values())
                       if len(v) >= 4 and v[-4][1] != 0]
            tail[row][key] = round(sum(changes) / len(changes), 4) if changes else None
    from pns_plugin.experiments.provenance import results_stamp

    commit = results_stamp(results).get("commit")
    return {"source": results_path.name, "commit": commit, "keys": list(keys), "val_keys": val_keys, "rows": rows,
            "tail_change": tail}


def write_curves(results_path: str | Path, work_dir: str | Path, out: str | Path | None = None,
                 keys=DEFAULT_KEYS, run_store: str | Path | None = None) -> tuple[Path, Path]:
    """Write ``<stem>_curves.png`` and ``<stem>_curves.json`` (arguments as :func:`collect_curves`); returns
    their paths."""
    from pns_plugin.apps.viz import new_figure, save_figure
    from pns_plugin.utils.atomic import atomic_write_text

    data = collect_curves(results_path, work_dir, keys, run_store)
    results_path = Path(results_path)
    png = Path(out) if out else results_path.with_name(f"{results_path.stem}_curves.png")
    panels = [*keys, *data["val_keys"]]
    fig, axes = new_figure(ncols=len(panels), size=(5.5 * len(panels), 4.2))
    axes = list(axes) if len(panels) > 1 else [axes]
    colours = [f"C{i}" for i in range(10)]
    for ax, key in zip(axes, panels):
        validation = key in data["val_keys"]
        for i, (row, seeds) in enumerate(data["rows"].items()):
            for j, (_seed, curves) in enumerate(sorted(seeds.items())):
                points = curves.get(key) or []
                xs = [e for e, _ in points]
                ys = [v for _, v in points]
                ax.plot(xs, ys, color=colours[i % 10], lw=1.3, alpha=0.85, marker="o", ms=2.5,
                        label=row if j == 0 else None)
                if validation and points:
                    best = min(points, key=lambda p: p[1])
                    ax.plot([best[0]], [best[1]], marker="*", ms=10, color=colours[i % 10])
        ax.set_xlabel("epoch")
        ax.set_ylabel(f"validation {key[len('val_'):]} (star: selected epoch)" if validation else f"training {key}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    kind = "training and validation curves" if data["val_keys"] else "training curves"
    fig.suptitle(f"{data['source']}: {kind} (one line per seed; commit {str(data['commit'])[:12]})", fontsize=10)
    save_figure(fig, png)
    js = png.with_suffix(".json")
    atomic_write_text(js, json.dumps(data, indent=2) + "\n")
    return png, js
