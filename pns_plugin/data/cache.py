"""On-disk cache of preprocessed :class:`~pns_plugin.data.windows.WindowSet` objects (``.npz``).

The cache key is a sha256 over the sha256 of every input file (in order) and every setting that
changes the result (obs/pred length, skips, ``min_agents``, protocol, file names, ...), plus
:data:`FORMAT_VERSION`. Files are written atomically (a temporary file in the same folder, then
``os.replace``). A cache file that cannot be read, or whose stored key does not match, is reported
with a warning and rebuilt.

Default folder: ``$PNS_CACHE_DIR``, else ``~/.cache/pns_plugin``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pathlib
import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from pns_plugin.data.windows import WindowSet
from pns_plugin.utils.atomic import atomic_open
from pns_plugin.utils.paths import CACHE_DIR_ENV, resolve_cache_dir

__all__ = [
    "FORMAT_VERSION",
    "CACHE_DIR_ENV",
    "CacheWarning",
    "default_cache_dir",
    "file_sha256",
    "cache_key",
    "cache_path",
    "load_cached",
    "save_cached",
    "cached_windowset",
]

#: Bump whenever the window extraction or the cache layout changes.
FORMAT_VERSION = 1

_log = logging.getLogger(__name__)


class CacheWarning(UserWarning):
    """A cache file was unreadable or stale and is being rebuilt."""


#: ``default_cache_dir()`` is the package's one cache-folder rule, :func:`pns_plugin.utils.paths.resolve_cache_dir`.
default_cache_dir = resolve_cache_dir


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def cache_key(file_hashes: Sequence[str], settings: Mapping[str, object]) -> str:
    """Hex sha256 of the input files' hashes, every setting and :data:`FORMAT_VERSION`.

    ``settings`` must be JSON-serialisable; key order does not matter.
    """
    payload = {"format_version": FORMAT_VERSION, "files": list(file_hashes), "settings": dict(settings)}
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def cache_path(cache_dir: str | os.PathLike, key: str, prefix: str = "windows") -> pathlib.Path:
    """Where the entry for ``key`` lives: ``<cache_dir>/<prefix>-<key[:32]>.npz``."""
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in prefix)
    return pathlib.Path(cache_dir) / f"{safe}-{key[:32]}.npz"


def load_cached(path: str | os.PathLike, key: str) -> WindowSet | None:
    """The cached set at ``path`` if it exists and was stored under ``key``, else ``None``.

    A file that exists but cannot be read or carries another key triggers a :class:`CacheWarning`
    (the caller then rebuilds and overwrites it).
    """
    path = pathlib.Path(path)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = str(data["cache_key"])
            version = int(data["format_version"])
            ws = WindowSet.from_arrays(data) if (stored, version) == (key, FORMAT_VERSION) else None
    except Exception as exc:  # noqa: BLE001 - any failure means "rebuild"
        warnings.warn(
            f"cache file {path} is unreadable ({type(exc).__name__}: {exc}); rebuilding it",
            CacheWarning,
            stacklevel=2,
        )
        return None
    if ws is None:
        warnings.warn(
            f"cache file {path} holds key {stored[:16]}... (format {version}), expected "
            f"{key[:16]}... (format {FORMAT_VERSION}); rebuilding it",
            CacheWarning,
            stacklevel=2,
        )
    return ws


def save_cached(path: str | os.PathLike, key: str, windows: WindowSet) -> pathlib.Path:
    """Write ``windows`` to ``path`` atomically (temporary file in the same folder + ``os.replace``)."""
    path = pathlib.Path(path)
    with atomic_open(path) as fh:
        np.savez(
            fh,
            cache_key=np.array(key),
            format_version=np.array(FORMAT_VERSION, dtype=np.int64),
            **windows.to_arrays(),
        )
    return path


def cached_windowset(
    cache_dir: str | os.PathLike,
    key: str,
    build: Callable[[], WindowSet],
    prefix: str = "windows",
) -> tuple[WindowSet, bool]:
    """Load the entry for ``key`` from ``cache_dir`` or ``build()`` and store it.

    Returns:
        ``(windows, hit)``; ``hit`` is True when the cache was used.
    """
    path = cache_path(cache_dir, key, prefix)
    ws = load_cached(path, key)
    if ws is not None:
        _log.debug("window cache hit: %s", path)
        return ws, True
    ws = build()
    try:
        save_cached(path, key, ws)
    except OSError as exc:
        warnings.warn(f"could not write cache file {path}: {exc}", CacheWarning, stacklevel=2)
    return ws, False
