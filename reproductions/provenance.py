"""Where a result comes from: the git commit, whether the tree was clean, and the version of the training code.

Two different questions, two answers:

- :func:`tree_state` — the commit and whether the *whole* working tree is clean (tracked changes and
  untracked, non-ignored files both count). Results files state it; ``pns reproduce`` refuses to write
  results from a dirty tree unless ``--allow-dirty`` (then stamped in the file).
- :func:`code_version` — a sha256 of the source files that affect training (:data:`TRAINING_SOURCES`:
  every ``*.py`` under ``pns_plugin/`` except ``pns_plugin/apps/``, under ``backbones/`` and under
  ``adapters/``). It is part of every run-cache key, so a run trained by other code is never reused;
  :func:`training_sources_dirty` says whether those files differ from the commit (a run made then is
  never reused by another process, see :mod:`pns_reproductions.run_cache`).
"""

from __future__ import annotations

import hashlib
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["REPO_ROOT", "TRAINING_SOURCES", "TreeState", "tree_state", "git_commit", "code_version",
           "training_source_files", "training_sources_dirty", "results_stamp"]

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Folders (relative to the repository) whose ``*.py`` files affect a training run, and the ones left out.
TRAINING_SOURCES = ("pns_plugin", "backbones", "adapters")
EXCLUDED_SOURCES = ("pns_plugin/apps",)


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


def git_commit() -> str:
    """``git rev-parse HEAD`` (``"unknown"`` without git), with ``"+dirty"`` when the tree has changes."""
    state = tree_state()
    return "unknown" if state.commit == "unknown" else state.label


def training_source_files(root: Path = REPO_ROOT) -> list[Path]:
    """Every ``*.py`` file of :data:`TRAINING_SOURCES` (``pns_plugin/apps/`` excluded), sorted."""
    files = []
    for folder in TRAINING_SOURCES:
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if "__pycache__" in rel or any(rel.startswith(ex + "/") for ex in EXCLUDED_SOURCES):
                continue
            files.append(path)
    return files


def code_version(root: Path = REPO_ROOT) -> str:
    """sha256 (first 16 hex digits) over the relative paths and bytes of :func:`training_source_files`."""
    digest = hashlib.sha256()
    for path in training_source_files(root):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def training_sources_dirty(root: Path = REPO_ROOT) -> bool:
    """Whether any training source differs from the commit (modified, staged or untracked ``*.py``)."""
    paths = [p for p in TRAINING_SOURCES if (root / p).exists()]
    status = _git("status", "--porcelain", "--untracked-files=all", "--", *paths, root=root)
    if status is None:
        return True
    for line in status.splitlines():
        rel = line[3:].strip().strip('"')
        if rel.endswith(".py") and not any(rel.startswith(ex + "/") for ex in EXCLUDED_SOURCES):
            return True
    return False


def results_stamp(data: dict) -> dict:
    """The provenance stamp of a results file's payload (top level, else under ``setup``; ``{}`` if none)."""
    return data.get("provenance") or (data.get("setup") or {}).get("provenance") or {}
