"""Atomic, verified checkpoints that carry everything needed to rebuild and resume a run.

Two checks guard every file the package opens (``pns eval``, ``pns plot-sample --checkpoint``,
``--resume``, the reproductions):

- **integrity**: a header holds the payload's length and sha256, so a truncated or corrupted file is
  named and refused;
- **no code**: the payload is read by torch's restricted unpickler (``torch.load(weights_only=True)``),
  which builds only tensors, plain containers and primitives. A payload that names any other global
  (``os.system`` through ``__reduce__``, a class of some module) is refused with
  :class:`CheckpointError` naming the file and the global, and nothing in it runs. The checksum
  cannot do this: a file made to attack carries a matching checksum.

The writer holds itself to the same rule: :func:`save_checkpoint` refuses a payload with anything
but tensors, ``dict``/``list``/``tuple`` and ``str``/``int``/``float``/``bool``/``None`` in it,
naming the key path, so every checkpoint it writes loads through the safe path. Model, data and
training specs travel as plain dicts and are rebuilt by their classes on load.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import re
from collections import Counter, OrderedDict
from pathlib import Path
from typing import Any

import torch

from pns_plugin.core.errors import PnSError
from pns_plugin.utils.atomic import atomic_write_bytes

__all__ = ["save_checkpoint", "load_checkpoint_file", "check_plain_payload", "convert_checkpoint",
           "CheckpointError", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_MAGIC = b"PNSCKPT1"
_TENSORS = (torch.Tensor, torch.nn.Parameter)
_LEAVES = (str, int, float, bool, bytes, type(None), torch.dtype, torch.device, torch.Size)
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


class CheckpointError(PnSError, RuntimeError):
    """A checkpoint file is missing, truncated, corrupted, unsafe, or from an incompatible configuration."""


def check_plain_payload(value: Any, where: str = "payload") -> None:
    """Raise :class:`CheckpointError` unless ``value`` holds only what the safe loader rebuilds.

    Allowed: tensors (parameters included), ``dict`` / ``OrderedDict`` / ``Counter`` with ``str`` or ``int`` keys,
    ``list``, ``tuple``, and ``str``, ``int``, ``float``, ``bool``, ``bytes``, ``None``,
    ``torch.dtype``, ``torch.device``, ``torch.Size``. The message names the first offending key path
    (``payload['history'][3]['loss']: numpy.float64``).
    """
    kind = type(value)  # exact types: numpy.float64 is a float subclass, and the safe loader refuses it
    if kind in _TENSORS or kind in _LEAVES:
        return
    if kind in (dict, OrderedDict, Counter):  # Counter: MultiStepLR's milestones (torch's loader allows it)
        for key, item in value.items():
            if type(key) not in (str, int):
                raise CheckpointError(f"{where} has a key {key!r} of type {_qualname(key)}; checkpoint keys "
                                      "are str or int")
            check_plain_payload(item, f"{where}[{key!r}]")
        return
    if kind in (list, tuple):
        for i, item in enumerate(value):
            check_plain_payload(item, f"{where}[{i}]")
        return
    raise CheckpointError(
        f"{where} is a {_qualname(value)}: a checkpoint holds only tensors, dict/list/tuple and "
        "str/int/float/bool/None (store specs with .to_dict(), numbers with float()/int())"
    )


def _qualname(value: Any) -> str:
    kind = type(value)
    return f"{kind.__module__}.{kind.__qualname__}" if kind.__module__ != "builtins" else kind.__qualname__


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Serialise ``payload`` with ``torch.save`` behind a header holding its length and sha256.

    The payload is checked first (:func:`check_plain_payload`), so every file written here loads with
    ``torch.load(weights_only=True)``. The file is written atomically: a crash mid-write leaves the
    previous checkpoint untouched.

    Raises:
        CheckpointError: the payload holds an object the safe loader would refuse (nothing is written).
    """
    payload = {**payload, "format_version": FORMAT_VERSION}
    check_plain_payload(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    body = buffer.getvalue()
    header = _MAGIC + len(body).to_bytes(8, "little") + hashlib.sha256(body).digest()
    atomic_write_bytes(Path(path), header + body)
    return Path(path)


def load_checkpoint_file(path: str | os.PathLike, map_location: Any = "cpu", *,
                         trust: bool = False) -> dict[str, Any]:
    """Read and verify a checkpoint written by :func:`save_checkpoint`, running no code from it.

    Args:
        path: the file.
        map_location: as ``torch.load``'s.
        trust: read the payload with torch's full unpickler (``weights_only=False``), which runs
            whatever the file names. Off by default and never used by the package itself; it exists
            only for :func:`convert_checkpoint` on a user's *own* old file.

    Raises:
        CheckpointError: the file is missing, not a pns_plugin checkpoint, truncated, its checksum
            does not match, or its payload needs a global the safe loader refuses (the message names
            the file and the global; nothing of the payload has run).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    raw = path.read_bytes()
    if len(raw) < 48 or raw[:8] != _MAGIC:
        raise CheckpointError(f"{path} is not a pns_plugin checkpoint (bad header; {len(raw)} bytes)")
    length = int.from_bytes(raw[8:16], "little")
    digest, body = raw[16:48], raw[48:]
    if len(body) != length:
        raise CheckpointError(f"{path} is truncated: header says {length} bytes of payload, found {len(body)}")
    if hashlib.sha256(body).digest() != digest:
        raise CheckpointError(f"{path} is corrupted: sha256 of the payload does not match its header")
    try:
        payload = torch.load(io.BytesIO(body), map_location=map_location, weights_only=not trust)
    except pickle.UnpicklingError as exc:
        found = _GLOBAL.search(str(exc))
        what = f"the global {found.group(1)}" if found else "an object torch's safe unpickler does not allow"
        raise CheckpointError(
            f"{path} was refused: its payload asks for {what}, and a checkpoint may hold only tensors, plain "
            "containers and numbers (nothing of it was run). If this is your own file from an older pns_plugin, "
            "convert it once with `pns convert-checkpoint --trust OLD NEW`; never do that with a file you received"
        ) from None
    except (RuntimeError, EOFError, ValueError, OSError) as exc:
        raise CheckpointError(f"{path} has a payload torch cannot read: {' '.join(str(exc).split())[:300]}") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: the payload is a {_qualname(payload)}, expected a dict")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {payload.get('format_version')}, this version reads {FORMAT_VERSION}"
        )
    return payload


def convert_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, *, trust: bool = False) -> Path:
    """Re-save ``src`` as ``dst`` through the safe writer (the payload's tensors unchanged, bit for bit).

    With ``trust=False`` this only succeeds for a file that already loads safely. ``trust=True`` reads
    ``src`` with the full unpickler (it may run code: only for your own files) and then requires the
    payload to be plain data, as every new checkpoint is; anything else is named and nothing is written.
    """
    payload = load_checkpoint_file(src, trust=trust)
    payload.pop("format_version", None)
    try:
        return save_checkpoint(dst, payload)
    except CheckpointError as exc:
        raise CheckpointError(f"{src} cannot be converted: {exc}") from None
