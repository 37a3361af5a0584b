"""Vectorised input checks shared by the loaders."""

from __future__ import annotations

import numpy as np

__all__ = ["first_duplicate", "first_lone_carriage_return"]


def first_duplicate(*keys: np.ndarray) -> tuple[int, int] | None:
    """The first repeated key tuple, as row indices ``(earlier, later)`` in file order, or ``None``.

    "First" is the duplicate whose *later* row comes earliest in the file, so the error names the
    line a reader reaches first. ``keys`` are equal-length 1-D arrays (one per key column).
    """
    order = np.lexsort(keys[::-1])  # stable: equal keys stay in file order
    same = np.ones(len(order) - 1 if len(order) else 0, dtype=bool)
    for key in keys:
        k = key[order]
        same &= k[1:] == k[:-1]
    dup = np.flatnonzero(same)
    if not dup.size:
        return None
    first, second = order[dup], order[dup + 1]
    j = int(np.argmin(second))
    return int(first[j]), int(second[j])


def first_lone_carriage_return(data: bytes) -> int | None:
    """1-based line of the first ``\\r`` that does not end its line (followed by neither ``\\n`` nor the end of
    the data), or ``None``.

    Text readers split rows on ``\\n`` and ``\\r\\n`` (and pyarrow on a lone ``\\r`` as well), so a
    carriage return inside a line would make line numbers ambiguous and rows split or glued silently.
    """
    buf = np.frombuffer(data, np.uint8)
    cr = np.flatnonzero(buf == 13)
    if not cr.size:
        return None
    nxt = np.append(buf, 10)[cr + 1]  # a carriage return that ends the data ends its line
    lone = cr[nxt != 10]
    if not lone.size:
        return None
    return int(np.count_nonzero(buf[: lone[0]] == 10)) + 1
