"""``PnSError``: the base class of every exception pns_plugin raises, so ``except PnSError`` catches them all."""

from __future__ import annotations

__all__ = [
    "PnSError", "ConfigError", "InputError", "InputTypeError", "StateError", "MissingDependencyError", "NumericalError",
]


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


class StateError(PnSError, RuntimeError):
    """A call made in the wrong state or order (a missing compiler, a hook run outside its forward)."""


class MissingDependencyError(PnSError, ImportError):
    """An optional package a feature needs is not installed (the message says how to install it)."""


class NumericalError(PnSError, FloatingPointError):
    """A computation produced a non-finite value where a finite one is required (e.g. the training loss)."""
