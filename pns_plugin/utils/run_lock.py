"""An exclusive lock on a run folder, so that two trainings never write into one folder at the same time.

:func:`run_lock` (a context manager) and :func:`acquire_run_lock` take ``<folder>/.pns_run.lock`` with
``fcntl.flock(LOCK_EX | LOCK_NB)``. The kernel holds the lock for as long as the holder's file stays
open, so a holder that dies (SIGKILL, power loss of a local disk) releases it by itself. The file
records the holder (``pid``, ``host``, ``since``, ``command``) for the message a refused second run
prints, and is removed on a clean release (an exception included).

A lock file that is still there when the lock is free was left by a holder that did not release it
(it was killed): the new holder takes it over and says so in one line on stderr, naming the dead
holder. A second process that finds the lock held gets :class:`RunLockedError`, naming the holder.

Where ``flock`` is not supported (some network file systems), the file alone decides: a holder that
is alive on this host (or on another host, which cannot be checked) keeps the folder; a dead one on
this host is taken over with the same notice.

The folder is created when missing; when the lock created it and it is still empty on release, it
is removed again, so a run refused before writing anything leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pns_plugin.core.errors import StateError

try:  # POSIX; on other systems the lock file alone decides
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "RunLock", "RunLockedError", "acquire_run_lock", "run_lock", "read_holder"]

#: The lock file's name inside the run folder.
LOCK_NAME = ".pns_run.lock"


class RunLockedError(StateError):
    """Another live process holds the run folder's lock (the message names it: PID, host, since when)."""


def read_holder(path: str | os.PathLike) -> dict[str, Any] | None:
    """The holder recorded in a lock file (``{"pid", "host", "since", "command"}``), ``None`` when the
    file is missing, empty or unreadable."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    try:
        holder = json.loads(text)
    except ValueError:
        return None
    return holder if isinstance(holder, dict) else None


def _describe(holder: dict[str, Any] | None) -> str:
    if not holder:
        return "an unknown process"
    since = holder.get("since")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if isinstance(since, (int, float)) else "?"
    return f"PID {holder.get('pid', '?')} on host {holder.get('host', '?')} (since {when})"


def _alive(pid: Any) -> bool:
    """Whether a process ``pid`` exists on this host (one owned by another user counts as alive)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


class RunLock:
    """A held lock on ``folder`` (from :func:`acquire_run_lock`); :meth:`release` gives it back (idempotent).

    Attributes:
        folder: the locked run folder.
        path: the lock file, ``folder / LOCK_NAME``.
        took_over: the dead holder's record when the lock was taken over from one, else ``None``.
    """

    def __init__(self, folder: Path, path: Path, fd: int, created: list[Path],
                 took_over: dict[str, Any] | None) -> None:
        self.folder, self.path, self._fd, self._created, self.took_over = folder, path, fd, created, took_over

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Remove the lock file, unlock, and remove the folders the lock created if they are still empty."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)  # before unlocking: a waiter then finds a fresh file (see _open_locked)
        finally:
            os.close(fd)  # closing the descriptor releases the flock
        for folder in reversed(self._created):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only succeeds when empty

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _open_locked(path: Path) -> tuple[int | None, bool]:
    """``(fd, flock_supported)``: an open descriptor of ``path`` holding its flock, or ``None`` when another
    process holds it. Retries when the file was replaced between open and lock (a holder released it)."""
    for _ in range(100):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if fcntl is None:
            return fd, False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                return None, True
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                return fd, False
            os.close(fd)
            raise
        try:  # the holder may have unlinked the file after we opened it: lock the file that is there now
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, True
        os.close(fd)
    raise StateError(f"could not lock {path}: it keeps being replaced")


def acquire_run_lock(folder: str | os.PathLike, command: str | None = None) -> RunLock:
    """Lock ``folder`` for one run (created when missing); see the module docstring.

    Args:
        folder: the run folder.
        command: what holds it, recorded for the message of a refused run (default: ``sys.argv``).

    Raises:
        RunLockedError: another live process holds the folder (the message names its PID, host and start).
    """
    folder = Path(folder)
    created = []
    probe = folder
    while not probe.exists():
        created.append(probe)
        probe = probe.parent
    if not probe.is_dir():
        raise StateError(f"run folder {folder}: {probe} exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    created.reverse()  # outermost first; released innermost first
    path = folder / LOCK_NAME
    fd, flock_ok = _open_locked(path)
    if fd is None:
        raise RunLockedError(f"run folder {folder} is in use by {_describe(read_holder(path))}: another run is "
                             f"writing there (lock file {path}); wait for it or choose another --out")
    previous = read_holder(path)
    host = socket.gethostname()
    if not flock_ok and previous is not None:  # no kernel lock: the file's holder decides
        same_host = previous.get("host") == host
        if previous.get("pid") != os.getpid() and (not same_host or _alive(previous.get("pid"))):
            os.close(fd)
            raise RunLockedError(f"run folder {folder} is in use by {_describe(previous)} (lock file {path}, "
                                 "no file locking on this file system); if that run is gone, remove the lock file")
    took_over = previous if previous else None
    if took_over is not None:
        print(f"pns: notice: taking over the lock of run folder {folder} from {_describe(previous)}, which "
              "ended without releasing it", file=sys.stderr)
    record = {"pid": os.getpid(), "host": host, "since": time.time(),
              "command": command if command is not None else " ".join(sys.argv)}
    data = (json.dumps(record) + "\n").encode()
    os.ftruncate(fd, 0)
    os.pwrite(fd, data, 0)
    os.fsync(fd)
    return RunLock(folder, path, fd, created, took_over)


@contextlib.contextmanager
def run_lock(folder: str | os.PathLike, command: str | None = None) -> Iterator[RunLock]:
    """``with run_lock(folder): ...``: :func:`acquire_run_lock` for the block, released however it ends."""
    lock = acquire_run_lock(folder, command)
    try:
        yield lock
    finally:
        lock.release()
