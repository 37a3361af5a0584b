"""The package's one cache-folder rule: a given folder, else ``$PNS_CACHE_DIR``, else ``~/.cache/pns_plugin``."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CACHE_DIR_ENV", "resolve_cache_dir"]

#: Environment variable that overrides the default cache folder.
CACHE_DIR_ENV = "PNS_CACHE_DIR"


def resolve_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir`` if given, else ``$PNS_CACHE_DIR`` if set, else ``~/.cache/pns_plugin`` (not created)."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    env = os.environ.get(CACHE_DIR_ENV, "")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "pns_plugin"
