"""Atomic, verified checkpoints that carry everything needed to rebuild and resume a run."""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import torch

from pns_plugin.core.errors import PnSError
from pns_plugin.utils.atomic import atomic_write_bytes

__all__ = ["save_checkpoint", "load_checkpoint_file", "CheckpointError", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_MAGIC = b"PNSCKPT1"


class CheckpointError(PnSError, RuntimeError):
    """A checkpoint file is missing, truncated, corrupted, or from an incompatible configuration."""



def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Serialise ``payload`` with ``torch.save`` behind a header holding its length and sha256.

    The file is written atomically: a crash mid-write leaves the previous checkpoint untouched.
    """
    buffer = io.BytesIO()
    torch.save({**payload, "format_version": FORMAT_VERSION}, buffer)
    body = buffer.getvalue()
    header = _MAGIC + len(body).to_bytes(8, "little") + hashlib.sha256(body).digest()
    atomic_write_bytes(Path(path), header + body)
    return Path(path)


def load_checkpoint_file(path: str | os.PathLike, map_location: Any = "cpu") -> dict[str, Any]:
    """Read and verify a checkpoint written by :func:`save_checkpoint`.

    Raises:
        CheckpointError: the file is missing, not a pns_plugin checkpoint, truncated, or its
            checksum does not match (the message names the file and what is wrong).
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
    payload = torch.load(io.BytesIO(body), map_location=map_location, weights_only=False)
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {payload.get('format_version')}, this version reads {FORMAT_VERSION}"
        )
    return payload
