"""``LoadReport``: what a vehicle loader produced and why it skipped the rest."""

from __future__ import annotations

import contextlib
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

__all__ = ["LoadReport"]


@dataclass
class LoadReport:
    """What a dataset loader did: how many samples it produced and why it skipped the others.

    ``skipped`` counts skipped inputs by reason; ``examples`` keeps the first messages (with the
    file/line) of each reason and ``inputs`` the names (paths, sample ids) of the first skipped
    inputs of each reason, so that nothing is skipped silently. :meth:`card_fields` is what a
    protocol card records of it.
    """

    dataset: str = ""
    split: str = ""
    num_inputs: int = 0
    num_samples: int = 0
    skipped: Counter = field(default_factory=Counter)
    examples: dict[str, list[str]] = field(default_factory=dict)
    inputs: dict[str, list[str]] = field(default_factory=dict)
    dropped_neighbours: int = 0
    from_cache: bool = False
    cache_path: str | None = None
    seconds: float = 0.0

    max_examples = 5

    @property
    def num_skipped(self) -> int:
        return int(sum(self.skipped.values()))

    def skip(self, reason: str, message: str, name: str | os.PathLike | None = None, count: int = 1) -> None:
        """Count ``count`` skipped inputs (or parts of one, such as lane segments) under ``reason``;
        keep ``message`` and the input's ``name`` (its file or sample id) among the first few."""
        self.skipped[reason] += int(count)
        bucket = self.examples.setdefault(reason, [])
        if len(bucket) < self.max_examples:
            bucket.append(message)
        if name is not None:
            names = self.inputs.setdefault(reason, [])
            name = os.fspath(name)
            if len(names) < self.max_examples and name not in names:
                names.append(name)

    @contextlib.contextmanager
    def guard(self, strict: bool = False, fatal: tuple[type[BaseException], ...] = ()) -> Iterator[None]:
        """The one skip rule of the vehicle loaders, around the work on one input::

            for path in inputs:
                with report.guard(strict, fatal=(DataRootError,)):
                    samples += build(path)          # skipped as a whole when it raises

        A :class:`~pns_plugin.data.errors.DataError` inside the block is counted under its ``reason``
        (``"bad_format"`` when it has none) with its message, and the block is left; with ``strict``
        it is re-raised instead. Exceptions of the ``fatal`` types (setup problems such as a missing
        map file, or a pickle that tries to run code) and every non-data error always propagate.
        """
        from pns_plugin.data.errors import DataError

        try:
            yield
        except fatal:
            raise
        except DataError as exc:
            if strict:
                raise
            self.skip(getattr(exc, "reason", "bad_format"), str(exc), getattr(exc, "path", None))

    def to_dict(self) -> dict:
        return {
            "dataset": self.dataset,
            "split": self.split,
            "num_inputs": self.num_inputs,
            "num_samples": self.num_samples,
            "skipped": dict(self.skipped),
            "examples": self.examples,
            "inputs": self.inputs,
            "dropped_neighbours": self.dropped_neighbours,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LoadReport:
        return cls(
            dataset=d.get("dataset", ""),
            split=d.get("split", ""),
            num_inputs=int(d.get("num_inputs", 0)),
            num_samples=int(d.get("num_samples", 0)),
            skipped=Counter(d.get("skipped", {})),
            examples={k: list(v) for k, v in d.get("examples", {}).items()},
            inputs={k: list(v) for k, v in d.get("inputs", {}).items()},
            dropped_neighbours=int(d.get("dropped_neighbours", 0)),
        )

    def card_fields(self, root: str | os.PathLike | None = None) -> dict:
        """``{"skipped": {reason: count}, "skipped_inputs": {reason: [first names]}}`` for a protocol
        card; names under ``root`` (the data root) are written relative to it."""
        base = None if root is None else os.path.abspath(root)

        def rel(name: str) -> str:
            if base is None or not os.path.isabs(name) or not name.startswith(base + os.sep):
                return name
            return os.path.relpath(name, base)

        return {"skipped": {k: int(v) for k, v in sorted(self.skipped.items())},
                "skipped_inputs": {k: [rel(n) for n in v] for k, v in sorted(self.inputs.items())}}

    def summary(self) -> str:
        text = (
            f"{self.dataset}/{self.split}: {self.num_samples} samples from {self.num_inputs} inputs, "
            f"{self.num_skipped} skipped"
        )
        if self.skipped:
            text += " (" + ", ".join(f"{k}: {v}" for k, v in sorted(self.skipped.items())) + ")"
        return text + f", {self.dropped_neighbours} neighbours outside the extent dropped"


