"""When to draw progress bars: on a terminal only; piped or redirected output gets one line per epoch instead."""

from __future__ import annotations

import sys

__all__ = ["bar_disabled", "on_terminal"]


def on_terminal() -> bool:
    """Whether stderr (where tqdm draws) is a terminal."""
    stream = sys.stderr
    return bool(getattr(stream, "isatty", None) and stream.isatty())


def bar_disabled(progress: bool) -> bool | None:
    """tqdm's ``disable`` for a bar the caller wants when ``progress``: ``True`` (off) without it, else
    ``None``, tqdm's own rule, which draws on a terminal and stays silent when stderr is piped or
    redirected (a log file then gets no per-step redraws)."""
    return None if progress else True
