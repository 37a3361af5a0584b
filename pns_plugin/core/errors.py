"""``PnSError``: the base class of every exception pns_plugin raises, so ``except PnSError`` catches them all."""

from __future__ import annotations

__all__ = ["PnSError", "ConfigError", "InputError", "InputTypeError"]


class PnSError(Exception):
    """Base class of every pns_plugin error.

    Subclasses also derive from the built-in class that describes them (``ValueError`` for bad
    values, ``TypeError`` for an unknown model, ``RuntimeError`` for a wrong call order), so code
    that catches those keeps working.
    """


class ConfigError(PnSError, ValueError):
    """A setting is out of range or unknown (``PnSConfig``, ``TrainConfig``, ``WorldConfig`` …)."""


class InputError(PnSError, ValueError):
    """A value handed to a function has the wrong shape, range or content."""


class InputTypeError(PnSError, TypeError):
    """An argument has the wrong type."""
