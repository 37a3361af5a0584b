"""On-disk cache of processed vehicle samples (settings digest, atomic save, verified load)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pns_plugin.data.vehicle.report import LoadReport
from pns_plugin.data.vehicle.sample import VehicleSample
from pns_plugin.utils.atomic import atomic_open
from pns_plugin.utils.paths import resolve_cache_dir

__all__ = ["save_samples", "load_samples", "resolve_cache_dir", "settings_digest", "file_digests", "cached_split",
           "finish_split"]

#: Bump when the processing changes, so that old caches are not reused. 2: the cached report also keeps
#: the names of the first skipped inputs per reason (``LoadReport.inputs``), and Argoverse 1 files whose
#: timestamps run backwards are refused (no sample of the shipped data changes).
CACHE_FORMAT_VERSION = 2


def settings_digest(settings: dict, inputs: Sequence[tuple[str, str]] = ()) -> str:
    """sha256 of the JSON of ``settings`` (plus the cache format version) and ``(name, digest)`` inputs."""
    h = hashlib.sha256()
    h.update(json.dumps({"_v": CACHE_FORMAT_VERSION, **settings}, sort_keys=True, default=str).encode())
    for name, digest in inputs:
        h.update(f"\0{name}\0{digest}".encode())
    return h.hexdigest()


def file_digests(files: Sequence[tuple[str, str | os.PathLike]], progress: str | None = None) -> list[tuple[str, str]]:
    """``[(name, sha256 of the file's bytes)]`` for ``(name, path)`` pairs, in order: the input half of
    :func:`settings_digest`'s key. ``progress``: a tqdm label (``None``: no bar)."""
    from tqdm.auto import tqdm

    out = []
    for name, path in tqdm(files, desc=progress, disable=progress is None, leave=False):
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        out.append((name, h.hexdigest()))
    return out


def save_samples(path: str | os.PathLike, samples: Sequence[VehicleSample], meta: dict | None = None) -> None:
    """Write samples (and a JSON-able ``meta`` dict) to one ``.npz`` atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    samples = list(samples)
    n_agents = np.array([s.num_agents for s in samples], dtype=np.int64)
    has_map = np.array([s.lanes is not None for s in samples], dtype=bool)
    n_lanes = np.array([s.num_lanes for s in samples], dtype=np.int64)
    t_h = samples[0].history_len if samples else 0
    arrays = {
        "n_agents": n_agents,
        "has_map": has_map,
        "n_lanes": n_lanes,
        "agents": np.concatenate([s.agents for s in samples])
        if samples
        else np.zeros((0, t_h, 2), np.float32),
        "agent_mask": np.concatenate([s.agent_mask for s in samples])
        if samples
        else np.zeros((0, t_h), bool),
        "agent_type": np.concatenate([s.agent_type for s in samples]) if samples else np.zeros(0, np.int64),
        "future": np.stack([s.future for s in samples]) if samples else np.zeros((0, 0, 2), np.float32),
        "future_mask": np.stack([s.future_mask for s in samples]) if samples else np.zeros((0, 0), bool),
        "origin": np.stack([s.origin for s in samples]) if samples else np.zeros((0, 2)),
        "rotation": np.array([s.rotation for s in samples], dtype=np.float64),
        "dt": np.array([s.dt for s in samples], dtype=np.float64),
        "sample_id": np.array([s.sample_id for s in samples], dtype=str),
        "meta": np.array(json.dumps(meta or {})),
    }
    mapped = [s for s in samples if s.lanes is not None]
    if mapped:
        arrays["lanes"] = np.concatenate([s.lanes for s in mapped])
        arrays["lane_mask"] = np.concatenate([s.lane_mask for s in mapped])
        arrays["lane_attrs"] = np.concatenate([s.lane_attrs for s in mapped])
    with atomic_open(path) as fh:
        np.savez(fh, **arrays)


def load_samples(path: str | os.PathLike) -> tuple[list[VehicleSample], dict]:
    """Read a file written by :func:`save_samples`; returns ``(samples, meta)``."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    meta = json.loads(str(d["meta"]))
    a_off = np.concatenate([[0], np.cumsum(d["n_agents"])])
    m_counts = np.where(d["has_map"], d["n_lanes"], 0)
    m_off = np.concatenate([[0], np.cumsum(m_counts)])
    samples = []
    for i in range(len(d["n_agents"])):
        a0, a1 = a_off[i], a_off[i + 1]
        lanes = lane_mask = lane_attrs = None
        if d["has_map"][i]:
            m0, m1 = m_off[i], m_off[i + 1]
            lanes, lane_mask, lane_attrs = d["lanes"][m0:m1], d["lane_mask"][m0:m1], d["lane_attrs"][m0:m1]
        samples.append(
            VehicleSample(
                agents=d["agents"][a0:a1],
                agent_mask=d["agent_mask"][a0:a1],
                agent_type=d["agent_type"][a0:a1],
                future=d["future"][i],
                future_mask=d["future_mask"][i],
                origin=d["origin"][i],
                rotation=float(d["rotation"][i]),
                lanes=lanes,
                lane_mask=lane_mask,
                lane_attrs=lane_attrs,
                sample_id=str(d["sample_id"][i]),
                dt=float(d["dt"][i]),
            )
        )
    return samples, meta


def cached_split(cache_path: str | os.PathLike | None, start: float) -> tuple[list[VehicleSample], LoadReport] | None:
    """The samples and report a loader cached at ``cache_path``, or ``None`` when there is none.

    A damaged or unreadable cache file is rebuilt, never trusted (``None`` as well). ``start`` is the
    loader's ``time.perf_counter()`` at entry (for ``report.seconds``).
    """
    if cache_path is None or not Path(cache_path).is_file():
        return None
    try:
        samples, meta = load_samples(cache_path)
    except Exception:  # noqa: BLE001 - a damaged cache is rebuilt, not trusted
        return None
    report = LoadReport.from_dict(meta.get("report", {}))
    report.from_cache, report.cache_path = True, str(cache_path)
    report.seconds = time.perf_counter() - start
    return samples, report


def finish_split(samples: list[VehicleSample], report: LoadReport, cache_path: str | os.PathLike | None,
                 settings: dict, start: float) -> tuple[list[VehicleSample], LoadReport]:
    """Count the samples, write them to ``cache_path`` (atomically, with the report and the settings)
    when caching is on, time the load and return ``(samples, report)``."""
    report.num_samples = len(samples)
    if cache_path is not None:
        save_samples(cache_path, samples, meta={"report": report.to_dict(), "settings": settings})
        report.cache_path = str(cache_path)
    report.seconds = time.perf_counter() - start
    return samples, report
