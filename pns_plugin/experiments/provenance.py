"""Where a result comes from: the git commit, whether the tree was clean, and the version of the training code.

Two questions, two answers:

- :func:`tree_state`: the commit and whether the *whole* working tree is clean (tracked changes and untracked,
  non-ignored files both count). Results files state it (:func:`stamp`).
- :func:`code_version`: a sha256 of the source files that affect training (:data:`TRAINING_SOURCES`: every
  ``*.py`` under ``pns_plugin/`` except the app layers :data:`EXCLUDED_SOURCES`, under ``backbones/`` and under
  ``adapters/``, named by those repository paths however the packages are installed), plus the sources of any
  extra modules an experiment names (a user's own model). It is part of every run key, so a run trained by other
  code is never reused as it is; :func:`training_sources_dirty` says whether those files differ from the commit
  (a run made then is never reused by another process).
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["REPO_ROOT", "TRAINING_SOURCES", "EXCLUDED_SOURCES", "TreeState", "tree_state", "git_commit",
           "newest_commit", "code_version", "training_source_files", "training_sources_dirty", "results_stamp",
           "stamp"]

#: The folder that holds ``pns_plugin/`` (the repository in a checkout).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: Folders (repository paths) whose ``*.py`` files affect a training run, and their importable package names.
TRAINING_SOURCES = {"pns_plugin": "pns_plugin", "backbones": "pns_backbones", "adapters": "pns_adapters"}
#: Layers of ``pns_plugin`` that never affect a run's numbers.
EXCLUDED_SOURCES = ("pns_plugin/apps", "pns_plugin/experiments")


def _git(*args: str, root: Path = REPO_ROOT) -> str | None:
    try:
        proc = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout if proc.returncode == 0 else None


@dataclass(frozen=True)
class TreeState:
    """``commit``: 40 hex digits (or ``"unknown"`` outside git); ``dirty``: uncommitted or untracked files."""

    commit: str
    dirty: bool
    changed: tuple[str, ...] = field(default=())

    @property
    def label(self) -> str:
        """``<commit>`` or ``<commit>+dirty``."""
        return self.commit + ("+dirty" if self.dirty else "")


def tree_state(root: Path = REPO_ROOT) -> TreeState:
    """The commit of ``root`` and whether its working tree is clean (untracked, non-ignored files count)."""
    head = _git("rev-parse", "HEAD", root=root)
    if not head or not head.strip():
        return TreeState("unknown", True, ("(not a git checkout)",))
    status = _git("status", "--porcelain", "--untracked-files=all", root=root)
    changed = tuple(line[3:] for line in (status or "").splitlines() if line.strip())
    return TreeState(head.strip(), status is None or bool(changed), changed)


def newest_commit(commits: list[str], root: Path = REPO_ROOT) -> str | None:
    """The one of ``commits`` that every other one is an ancestor of (``git merge-base --is-ancestor``), or
    ``None`` when there is no such commit (unrelated histories, or git cannot tell)."""
    unique = sorted(set(commits))
    for candidate in unique:
        if all(other == candidate or _git("merge-base", "--is-ancestor", other, candidate, root=root) is not None
               for other in unique):
            return candidate
    return None


def git_commit(root: Path = REPO_ROOT) -> str:
    """``git rev-parse HEAD`` (``"unknown"`` without git), with ``"+dirty"`` when the tree has changes."""
    state = tree_state(root)
    return "unknown" if state.commit == "unknown" else state.label


def _source_folders(root: Path | None) -> dict[str, Path]:
    """Repository path -> folder of each training source: under ``root``, else where the packages are imported
    from (the repository's folders in a checkout, ``site-packages/pns_backbones`` ... when installed)."""
    if root is not None:
        return {name: root / name for name in TRAINING_SOURCES}
    found = {}
    for name, package in TRAINING_SOURCES.items():
        spec = importlib.util.find_spec(package)
        locations = list(spec.submodule_search_locations or []) if spec is not None else []
        if locations:
            found[name] = Path(locations[0])
    return found


def training_source_files(root: Path | None = REPO_ROOT) -> list[tuple[str, Path]]:
    """``(repository path, file)`` of every ``*.py`` of :data:`TRAINING_SOURCES` (the app layers excluded), sorted."""
    files = []
    for name, folder in _source_folders(root).items():
        for path in sorted(folder.rglob("*.py")):
            rel = f"{name}/{path.relative_to(folder).as_posix()}"
            if "__pycache__" in rel or any(rel.startswith(ex + "/") for ex in EXCLUDED_SOURCES):
                continue
            files.append((rel, path))
    return files


def code_version(root: Path | None = REPO_ROOT, modules: tuple[str, ...] = ()) -> str:
    """sha256 (first 16 hex digits) over the repository paths and bytes of :func:`training_source_files`, then of
    the ``*.py`` files of ``modules`` (importable names: an experiment's own model code), named
    ``<module>/<path>``."""
    digest = hashlib.sha256()
    for rel, path in training_source_files(root):
        digest.update(rel.encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    for module in modules:
        spec = importlib.util.find_spec(module)
        if spec is None or spec.origin is None:
            from pns_plugin.core.errors import ConfigError

            raise ConfigError(f"code module {module!r} is not importable (an experiment's [experiment] code entry)")
        base = Path(spec.origin).parent if spec.submodule_search_locations else Path(spec.origin)
        paths = sorted(base.rglob("*.py")) if base.is_dir() else [base]
        for path in paths:
            if "__pycache__" not in path.parts:
                rel = path.relative_to(base).as_posix() if base.is_dir() else path.name
                digest.update(f"{module}/{rel}".encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def training_sources_dirty(root: Path = REPO_ROOT) -> bool:
    """Whether any training source differs from the commit (modified, staged or untracked ``*.py``); ``False`` for
    an installed copy that is no git checkout."""
    if _git("rev-parse", "--show-toplevel", root=root) is None:
        return False  # an installed copy: its files are the release's (code_version still hashes them)
    paths = [p for p in TRAINING_SOURCES if (root / p).exists()]
    status = _git("status", "--porcelain", "--untracked-files=all", "--", *paths, root=root)
    if status is None:
        return True
    for line in status.splitlines():
        rel = line[3:].strip().strip('"')
        if rel.endswith(".py") and not any(rel.startswith(ex + "/") for ex in EXCLUDED_SOURCES):
            return True
    return False


def stamp(state: TreeState, allow_dirty: bool = False, smoke: bool = False) -> dict:
    """``{"commit", "tree_clean"[, "allow_dirty", "smoke", "changed_files"]}`` for the top of a results file."""
    out = {"commit": state.commit, "tree_clean": not state.dirty}
    if state.dirty:
        out.update(allow_dirty=bool(allow_dirty), smoke=bool(smoke), changed_files=list(state.changed[:50]))
    return out


def results_stamp(data: dict) -> dict:
    """The provenance stamp of a results file's payload (top level, else under ``setup``; ``{}`` if none)."""
    return data.get("provenance") or (data.get("setup") or {}).get("provenance") or {}
