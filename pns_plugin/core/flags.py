"""Command-line metadata of a config field (its ``pns train`` flag and help), as plain data beside the field.

A config dataclass states the flag of each field it exposes once, in the field's ``metadata``::

    top_k: int = field(default=2, metadata=flag("--top-k", "predecessors per step, K (paper 2)"))

``pns train``'s parser and its command-line writer are both generated from these entries
(:mod:`pns_plugin.apps.train_flags`), so a new training setting is one field with its flag, plus its use. Nothing
here imports argparse: the entry is a dict under the key :data:`KEY`.
"""

from __future__ import annotations

from typing import Any

from pns_plugin.core.errors import ConfigError

__all__ = ["KEY", "flag", "cli_of"]

#: The metadata key that holds a field's command-line entry.
KEY = "pns_cli"

#: When the writer puts a field on a command line: ``"always"``; ``"default"`` when the value differs from the
#: reference (the dataclass default; for PnS fields, the value of the configuration's form); ``"preset"`` when
#: it differs from the backbone's published preset (``TrainConfig.preset``).
_WRITE = ("always", "default", "preset")


def flag(name: str, help: str, *, aliases: tuple[str, ...] = (), write: str = "default", preset: bool = False,
         off: Any = None, choices: tuple | None = None, nargs: str | None = None, metavar: str | None = None,
         minimum: float | None = None, unit: str | None = None, reads: tuple[str, ...] = (),
         backbones: tuple[str, ...] = (), backbone_default: dict[str, Any] | None = None, key: str | None = None,
         dest: str | None = None, shared: bool = False, negate: bool = False) -> dict[str, Any]:
    """The metadata of one field's flag (``field(metadata=flag(...))``).

    Args:
        name: the flag (``"--top-k"``); the writer uses it.
        help: the ``--help`` text.
        aliases: other spellings the parser accepts (``"--loss-weight"`` for ``--lam``).
        write: when the writer puts the field on a command (see :data:`_WRITE`).
        preset: the flag's absence means the backbone preset's value (``TrainConfig.preset``).
        off: the command-line token that stands for ``None`` (``0`` for ``--clip``, ``"none"`` for ``--map``).
        choices, nargs, metavar: as argparse's (``nargs="+"`` for tuple fields).
        minimum: the smallest value the flag accepts (an error names the flag).
        unit: ``"degrees"``: the flag takes degrees, the field holds radians.
        reads: dataset names or kinds (``"vehicle"``) that read the field: on their commands it is always written.
        backbones: the backbones a model option applies to (another backbone refuses a value off its default).
        backbone_default: a model option's value per backbone when the flag is absent.
        key: the field is a dict and the flag sets this one key of it (``--world-scenes`` → ``world["num_scenes"]``).
        dest: the parsed attribute's name when it is not the field's (``fov_deg``, ``world_scenes``).
        shared: another config declares the same flag (``--seed`` sets both the data's and the training's seed).
        negate: a bool field set to ``False`` by the flag (``--no-progress``).
    """
    if write not in _WRITE:
        raise ConfigError(f"flag {name}: write must be one of {_WRITE}, got {write!r}")
    if not name.startswith("--"):
        raise ConfigError(f"flag {name!r}: a flag starts with '--'")
    entry = {"flag": name, "help": help, "aliases": tuple(aliases), "write": write, "preset": preset, "off": off,
             "choices": None if choices is None else tuple(choices), "nargs": nargs, "metavar": metavar,
             "minimum": minimum, "unit": unit, "reads": tuple(reads), "backbones": tuple(backbones),
             "backbone_default": dict(backbone_default or {}), "key": key, "dest": dest, "shared": shared,
             "negate": negate}
    return {KEY: entry}


def cli_of(field_: Any) -> dict[str, Any] | None:
    """The command-line entry of a ``dataclasses.Field`` (``None`` when the field has no flag)."""
    return field_.metadata.get(KEY)
