"""Vectorised input checks shared by the loaders."""

from __future__ import annotations

import numpy as np

__all__ = ["first_duplicate"]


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
