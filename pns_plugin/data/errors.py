"""Exceptions raised by the pns_plugin data layer.

Every error is a :class:`DataError`, which subclasses :class:`ValueError`, so callers that already
catch ``ValueError`` keep working. Messages always name the file (or folder), the place inside it
(1-based line, or row and column for the transposed SR-LSTM csv), what was found and what was
expected.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from pns_plugin.core.errors import PnSError

__all__ = [
    "DataError",
    "DataFormatError",
    "DataRootError",
    "EmptySplitError",
    "InvalidChoiceError",
]


class DataError(PnSError, ValueError):
    """Base class of every data-layer error (a :class:`~pns_plugin.core.errors.PnSError` and a ``ValueError``)."""


class DataFormatError(DataError):
    """A data file is malformed.

    Attributes:
        path: the offending file.
        line: 1-based line number in the file, or ``None`` when the problem is not tied to one line.
        column: 1-based column (cell) number, or ``None``.
        field: name of the field involved (``"frame"``, ``"ped"``, ``"x"``, ``"y"``), or ``None``.
        detail: what was found and what was expected.
        reason: set only when given: the tag under which a split loader counts the skipped file
            (:class:`~pns_plugin.data.vehicle.LoadReport`; ``"bad_format"`` when there is none).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        detail: str,
        *,
        line: int | None = None,
        column: int | None = None,
        field: str | None = None,
        reason: str | None = None,
    ) -> None:
        if reason is not None:
            self.reason = reason
        self.path = os.fspath(path)
        self.line = line
        self.column = column
        self.field = field
        self.detail = detail
        where = [self.path]
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column}")
        loc = ", ".join(where)
        if field is not None:
            loc += f" (field {field!r})"
        super().__init__(f"{loc}: {detail}")


class DataRootError(DataError):
    """The data root (or a dataset folder inside it) is missing or was not given."""


class EmptySplitError(DataError):
    """A split, a folder or a file holds no usable data.

    Attributes:
        split: the split name (``"train"``, ``"val"``, ``"test"``), or ``None``.
        folder: the folder that was searched, or ``None``.
        path: the empty file, or ``None`` when the whole split is empty.
    """

    def __init__(
        self,
        detail: str,
        *,
        split: str | None = None,
        folder: str | os.PathLike | None = None,
        path: str | os.PathLike | None = None,
    ) -> None:
        self.split = split
        self.folder = None if folder is None else os.fspath(folder)
        self.path = None if path is None else os.fspath(path)
        parts = []
        if self.path is not None:
            parts.append(self.path)
        if split is not None:
            parts.append(f"split {split!r}")
        if self.folder is not None:
            parts.append(f"folder {self.folder}")
        prefix = ", ".join(parts)
        super().__init__(f"{prefix}: {detail}" if prefix else detail)


class InvalidChoiceError(DataError):
    """An unknown subset, split or protocol name was requested.

    Attributes:
        kind: what was being chosen (``"subset"``, ``"split"``, ``"protocol"``).
        value: the rejected value.
        valid: the accepted values.
    """

    def __init__(self, kind: str, value: object, valid: Iterable[str], hint: str = "") -> None:
        self.kind = kind
        self.value = value
        self.valid = tuple(valid)
        msg = f"unknown {kind} {value!r}; valid {kind}s are: {', '.join(map(repr, self.valid))}"
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)
