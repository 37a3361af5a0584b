"""Per-target errors with sample ids, and the metrics split by whether a target has a predecessor (``pns eval``)."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import torch

from pns_plugin.core.errors import InputError
from pns_plugin.engine.probe import DEFAULT_BOX, PREDECESSOR_THRESHOLD, geometry_of, neighbor_box, predecessor_fraction

__all__ = ["PerTargetRecorder", "STRATA", "strata_metrics", "write_per_target", "format_strata", "compact_rows",
           "expand_rows", "PER_TARGET_ENCODING"]

#: ``pns eval --strata`` choices.
STRATA = ("predecessor",)


class PerTargetRecorder:
    """Collects, during :func:`~pns_plugin.engine.evaluation.evaluate` (its ``per_target`` argument), one row per
    evaluated target: sample id, agent id, best-of-K errors per K and the fraction of its future steps with a
    predecessor (d* ≤ :data:`~pns_plugin.engine.probe.PREDECESSOR_THRESHOLD` under the *data's* candidate rule,
    :func:`~pns_plugin.engine.probe.geometry_of`: the same for every model, with or without PnS, so two arms'
    strata hold the same targets).

    ``recorder(batch, k, err)`` is called once per batch and K with ``err`` of
    :func:`~pns_plugin.engine.metrics.displacement_errors` (``[N]`` tensors).
    """

    def __init__(self, neighbor_threshold: float = DEFAULT_BOX, distance: str = "l2") -> None:
        self.neighbor_threshold, self.distance = neighbor_threshold, distance
        self.rows: list[dict[str, Any]] = []
        self._ks: set[int] = set()
        self._start = 0

    @classmethod
    def for_spec(cls, model_spec: Any) -> PerTargetRecorder:
        """A recorder whose candidates are those of the model ``model_spec`` describes
        (:func:`~pns_plugin.engine.probe.neighbor_box`)."""
        return cls(neighbor_threshold=neighbor_box(model_spec))

    def __call__(self, batch: Any, k: int, err: dict[str, torch.Tensor]) -> None:
        n = int(err["ade"].shape[0])
        if not self._ks or k in self._ks:  # a K seen again: a new batch (each batch calls every K once)
            self._ks, self._start = set(), len(self.rows)
            self.rows.extend(self._identify(batch, n))
        self._ks.add(k)
        rows = self.rows[self._start : self._start + n]
        for row, ade, fde, miss in zip(rows, err["ade"].tolist(), err["fde"].tolist(), err["miss_fde"].tolist()):
            row[f"minADE_{k}"], row[f"minFDE_{k}"], row[f"MR_{k}"] = ade, fde, miss

    def _identify(self, batch: Any, n: int) -> list[dict[str, Any]]:
        g = geometry_of(batch.to("cpu"), self.neighbor_threshold)
        if g is None or g.num_successors != n:
            return [{"sample_id": str(len(self.rows) + i), "agent_id": 0, "has_predecessor_fraction": float("nan"),
                     "has_predecessor": None} for i in range(n)]
        fraction = predecessor_fraction(g, self.distance).tolist()
        out = []
        for sid, f in zip(g.sample_ids, fraction):
            sample, _, agent = sid.rpartition("#")
            sample, agent = (sample, int(agent)) if sample else (sid, 0)
            out.append({"sample_id": sample, "agent_id": agent, "has_predecessor_fraction": f,
                        "has_predecessor": None if math.isnan(f) else bool(f >= 0.5)})
        return out


def strata_metrics(rows: list[dict[str, Any]], ks: tuple[int, ...]) -> dict[str, dict[str, Any]]:
    """``{"with_predecessor": {...}, "without_predecessor": {...}}``: mean minADE/minFDE/MR per K over each
    stratum's targets and their count (a target is *with* when d* ≤ the threshold at ≥ half its future)."""
    out = {}
    for name, flag in (("with_predecessor", True), ("without_predecessor", False)):
        chosen = [r for r in rows if r["has_predecessor"] is flag]
        m: dict[str, Any] = {"num_agents": len(chosen)}
        for k in ks:
            for key in (f"minADE_{k}", f"minFDE_{k}", f"MR_{k}"):
                vals = [r[key] for r in chosen if key in r]
                m[key] = sum(vals) / len(vals) if vals else float("nan")
        out[name] = m
    out["rule"] = (f"with a predecessor: d* <= {PREDECESSOR_THRESHOLD:g} m (nearest candidate trace, the data's "
                   f"candidates) at no fewer than half of the target's future steps")
    return out


def format_strata(strata: dict[str, Any], ks: tuple[int, ...]) -> str:
    """Two lines, ``with a predecessor (n = …): minADE_20=…`` and ``without …``."""
    from pns_plugin.engine.evaluation import format_metrics

    keys = [f"{m}_{k}" for k in ks for m in ("minADE", "minFDE")]
    lines = []
    for name, label in (("with_predecessor", "with a predecessor"), ("without_predecessor", "without")):
        m = strata[name]
        lines.append(f"{label} (n = {m['num_agents']}): {format_metrics(m, keys)}")
    return "\n".join(lines)


def write_per_target(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """``rows`` as JSON lines (``.jsonl``) or CSV (``.csv``), written atomically."""
    from pns_plugin.utils.atomic import atomic_write_text

    path = Path(path)
    if path.suffix == ".jsonl":
        text = "".join(json.dumps(r) + "\n" for r in rows)
    elif path.suffix == ".csv":
        fields = list(dict.fromkeys(k for r in rows for k in r))
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        text = buf.getvalue()
    else:
        raise InputError(f"--per-target {path}: the file must end in .jsonl or .csv")
    return atomic_write_text(path, text)


#: How a run record stores its per-target rows (:func:`compact_rows`).
PER_TARGET_ENCODING = ("zlib + base64 of a JSON object of columns: sample_id, agent_id, has_predecessor "
                       "(1 / 0 / null), has_predecessor_fraction (4 decimals) and, per K, minADE_K / minFDE_K in "
                       "whole millimetres and MR_K as 0 / 1")
_MM = ("minADE_", "minFDE_")


def compact_rows(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A run record's ``per_target`` entry: ``rows`` (:class:`PerTargetRecorder`'s) as compressed columns.

    Errors are kept in whole millimetres (the stratum means they give differ from the exact ones by < 0.5 mm), so
    a record of a 25,000-target split stays a few hundred kB. :func:`expand_rows` is the inverse (up to that
    rounding). Returns ``{"encoding", "num_targets", "columns", "data"}``.
    """
    import base64
    import zlib

    keys = list(dict.fromkeys(k for r in rows for k in r))
    columns: dict[str, list[Any]] = {}
    for key in keys:
        values = [r.get(key) for r in rows]
        if key.startswith(_MM):
            values = [None if v is None or not math.isfinite(v) else round(v * 1000) for v in values]
        elif key.startswith("MR_"):
            values = [None if v is None else int(v) for v in values]
        elif key == "has_predecessor":
            values = [None if v is None else int(bool(v)) for v in values]
        elif key == "has_predecessor_fraction":
            values = [None if v is None or not math.isfinite(v) else round(v, 4) for v in values]
        columns[key] = values
    raw = json.dumps(columns, separators=(",", ":")).encode()
    return {"encoding": PER_TARGET_ENCODING, "num_targets": len(rows), "columns": keys,
            "data": base64.b64encode(zlib.compress(raw, 9)).decode("ascii")}


def expand_rows(entry: dict[str, Any], where: str = "per_target") -> list[dict[str, Any]]:
    """The rows of a :func:`compact_rows` entry (errors in metres again, ``has_predecessor`` a bool or ``None``).

    Raises:
        InputError: naming ``where`` when the entry is not such an object or its columns disagree in length.
    """
    import base64
    import binascii
    import zlib

    if not isinstance(entry, dict) or entry.get("encoding") != PER_TARGET_ENCODING or "data" not in entry:
        raise InputError(f"{where}: expected a per-target entry written by compact_rows (encoding "
                         f"{PER_TARGET_ENCODING!r})")
    try:
        columns = json.loads(zlib.decompress(base64.b64decode(entry["data"])))
    except (binascii.Error, zlib.error, ValueError) as exc:
        raise InputError(f"{where}: its data does not decode ({exc})") from exc
    n = entry.get("num_targets")
    if any(len(v) != n for v in columns.values()):
        raise InputError(f"{where}: columns of {sorted({len(v) for v in columns.values()})} rows, expected {n}")
    rows: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, values in columns.items():
        for row, v in zip(rows, values):
            if key.startswith(_MM):
                v = float("nan") if v is None else v / 1000
            elif key == "has_predecessor":
                v = None if v is None else bool(v)
            elif key == "has_predecessor_fraction" and v is None:
                v = float("nan")
            row[key] = v
    return rows
