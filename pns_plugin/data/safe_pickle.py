"""A restricted unpickler for data files: numpy arrays and builtin containers only, never code.

``pickle.load`` runs whatever callable a file names (``os.system`` through ``__reduce__``, …). Data
pickles such as ScenarioNet's scenarios only need numpy array reconstruction and Python containers,
so :class:`SafeUnpickler` resolves a global only if it is one of :data:`ALLOWED_GLOBALS`; any other
global is refused with :class:`UnsafePickleError` *before* it is imported or called, so no code of the
file runs. The admitted callables are guarded wrappers that build data and nothing else:

==========================================  =====================================================
global (module, name)                       admitted as
==========================================  =====================================================
``numpy.core.multiarray._reconstruct``      ``_reconstruct(ndarray, shape, typecode)``; the subtype
(and numpy 2's ``numpy._core.multiarray``)  must be exactly ``numpy.ndarray`` (no subclass)
``numpy.ndarray``                           the array type (argument of ``_reconstruct``)
``numpy.dtype``                             ``dtype(spec, align, copy)``; ``spec`` a string, never an
                                            object dtype (``"O…"``)
``numpy.core.multiarray.scalar`` (+ 2.x)    numpy scalars; never of an object dtype
``numpy.core.numeric._frombuffer`` (+ 2.x)  arrays of pickle protocol 5; never of an object dtype
``_codecs.encode``                          protocol-2 bytes: ``encode(str, "latin1")`` only
``builtins.set/frozenset/bytearray/complex``  containers and numbers of old protocols
==========================================  =====================================================

Everything else a pickle can hold (dict, list, tuple, str, bytes, int, float, bool, None; set and
frozenset in protocol 4+) is built by the pickle machine's own opcodes and needs no global.
Persistent ids (``PERSID``) and out-of-band buffers are refused too. The globals the ScenarioNet
nuScenes-mini files need were found with :func:`pickle_globals` (an opcode scan that loads
nothing): ``numpy.core.multiarray._reconstruct``, ``numpy.ndarray`` and ``numpy.dtype``.
"""

from __future__ import annotations

import io
import os
import pickle
import pickletools
from collections.abc import Callable
from typing import Any

import numpy as np

from pns_plugin.core.errors import PnSError
from pns_plugin.data.errors import DataFormatError

__all__ = ["UnsafePickleError", "ALLOWED_GLOBALS", "SafeUnpickler", "safe_load", "safe_loads", "pickle_globals"]


class UnsafePickleError(DataFormatError):
    """A pickle names a global outside :data:`ALLOWED_GLOBALS` (or a refused argument): not loaded.

    Attributes:
        path: the file; ``field``: the refused ``"module.name"``.
    """


def _multiarray_attr(name: str) -> Callable[..., Any]:
    core = getattr(np, "_core", None) or np.core  # numpy 2 / numpy 1, without the deprecated import
    return getattr(core.multiarray, name)


def _numeric_attr(name: str) -> Callable[..., Any]:
    core = getattr(np, "_core", None) or np.core
    return getattr(core.numeric, name)


class _Guard:
    """Raised inside a guarded constructor; turned into an :class:`UnsafePickleError` by the loader."""

    def __init__(self, global_name: str, detail: str) -> None:
        self.global_name, self.detail = global_name, detail


class _RefusedArgument(PnSError):
    def __init__(self, guard: _Guard) -> None:
        super().__init__(guard.detail)
        self.guard = guard


def _refuse(global_name: str, detail: str):
    raise _RefusedArgument(_Guard(global_name, detail))


def _plain_dtype(value: Any, global_name: str) -> np.dtype:
    dt = value if isinstance(value, np.dtype) else None
    if dt is None:
        _refuse(global_name, f"expected a numpy dtype, got {type(value).__name__}")
    if dt.hasobject:
        _refuse(global_name, f"object dtype {dt!r} (it would hold arbitrary Python objects)")
    return dt


def _safe_reconstruct(subtype, shape, typecode):
    if subtype is not np.ndarray:
        _refuse("numpy.core.multiarray._reconstruct", f"array subtype {subtype!r}; only numpy.ndarray is admitted")
    return _multiarray_attr("_reconstruct")(np.ndarray, shape, typecode)


def _safe_dtype(spec, align=False, copy=False):
    if not isinstance(spec, str):
        _refuse("numpy.dtype", f"dtype spec {type(spec).__name__} {spec!r}; only a type string is admitted")
    if spec.lstrip("<>|=!").startswith("O"):
        _refuse("numpy.dtype", f"object dtype {spec!r} (it would hold arbitrary Python objects)")
    return np.dtype(spec, bool(align), bool(copy))


def _safe_scalar(dtype, *data):
    _plain_dtype(dtype, "numpy.core.multiarray.scalar")
    return _multiarray_attr("scalar")(dtype, *data)


def _safe_frombuffer(buffer, dtype, shape, order):
    _plain_dtype(dtype, "numpy.core.numeric._frombuffer")
    return _numeric_attr("_frombuffer")(buffer, dtype, shape, order)


def _safe_codecs_encode(obj, encoding="utf-8", errors="strict"):
    if not isinstance(obj, str) or encoding not in ("latin1", "latin-1"):
        _refuse("_codecs.encode", f"encode({type(obj).__name__}, {encoding!r}); only encode(str, 'latin1') is admitted")
    return obj.encode("latin1")


#: ``(module, name)`` → the guarded object the unpickler returns for it.
ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): _safe_reconstruct for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "scalar"): _safe_scalar for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "_frombuffer"): _safe_frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _safe_dtype,
    ("_codecs", "encode"): _safe_codecs_encode,
    # protocol 0-2 pickles name the builtins ``__builtin__`` (Python 2 spelling, also written by Python 3)
    **{(m, c.__name__): c for m in ("builtins", "__builtin__") for c in (set, frozenset, bytearray, complex)},
}


class SafeUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that admits only :data:`ALLOWED_GLOBALS` (see the module docstring).

    Args:
        file: a binary file object.
        path: the name used in error messages.
    """

    def __init__(self, file, path: str | os.PathLike = "<pickle>") -> None:
        super().__init__(file)
        self.path = os.fspath(path)

    def find_class(self, module: str, name: str) -> Any:
        target = ALLOWED_GLOBALS.get((module, name))
        if target is None:
            raise UnsafePickleError(
                self.path,
                f"refused global {module}.{name}: a data pickle may only reconstruct numpy arrays and builtin "
                "containers (numpy.core.multiarray._reconstruct, numpy.ndarray, numpy.dtype, numpy scalars); "
                "nothing was executed",
                field=f"{module}.{name}",
            )
        return target

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(self.path, f"refused persistent id {pid!r}; a data pickle has none", field="PERSID")


def safe_loads(data: bytes, path: str | os.PathLike = "<bytes>") -> Any:
    """Unpickle ``data`` with :class:`SafeUnpickler`.

    Raises:
        UnsafePickleError: a refused global or argument (nothing of it was executed).
        DataFormatError: a truncated or corrupt pickle (naming ``path``).
    """
    try:
        return SafeUnpickler(io.BytesIO(data), path).load()
    except UnsafePickleError:
        raise
    except _RefusedArgument as exc:
        raise UnsafePickleError(path, f"refused argument of {exc.guard.global_name}: {exc.guard.detail}",
                                field=exc.guard.global_name) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, KeyError,
            AttributeError, MemoryError, OverflowError, UnicodeDecodeError, SystemError, RuntimeError) as exc:
        # SystemError / RuntimeError: numpy's array reconstruction fails that way on some corrupt dtype
        # bytes ("error return without exception set"; found by the fuzz test)
        raise DataFormatError(path, f"not a readable pickle ({type(exc).__name__}: {exc})") from None


def safe_load(path: str | os.PathLike) -> Any:
    """Read and unpickle the file at ``path`` with :class:`SafeUnpickler` (errors as :func:`safe_loads`)."""
    with open(path, "rb") as fh:
        data = fh.read()
    return safe_loads(data, path)


_STRING_OPS = {"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "SHORT_BINSTRING", "BINSTRING", "STRING"}
_GET_OPS = {"GET", "BINGET", "LONG_BINGET"}
_PUT_OPS = {"PUT", "BINPUT", "LONG_BINPUT"}


def pickle_globals(data: bytes) -> set[tuple[str, str]]:
    """The ``(module, name)`` globals a pickle names, read from its opcodes (nothing is loaded).

    ``GLOBAL`` carries its name; for ``STACK_GLOBAL`` the two strings pushed last (directly or
    through the memo) are taken, which is how every standard pickler writes it. Names that cannot be
    resolved that way come back as ``("?", "?")``.
    """
    found: set[tuple[str, str]] = set()
    pushed: list[Any] = []
    memo: dict[int, Any] = {}
    for op, arg, _pos in pickletools.genops(data):
        name = op.name
        if name == "GLOBAL":
            module, _, attr = str(arg).partition(" ")
            found.add((module, attr))
            pushed.append(None)
        elif name == "STACK_GLOBAL":
            a, b = (pushed[-2], pushed[-1]) if len(pushed) >= 2 else (None, None)
            found.add((a, b) if isinstance(a, str) and isinstance(b, str) else ("?", "?"))
            pushed.append(None)
        elif name in _STRING_OPS:
            pushed.append(arg if isinstance(arg, str) else arg.decode("latin1") if isinstance(arg, bytes) else None)
        elif name in _GET_OPS:
            pushed.append(memo.get(arg))
        elif name == "MEMOIZE":
            memo[len(memo)] = pushed[-1] if pushed else None
        elif name in _PUT_OPS:
            memo[arg] = pushed[-1] if pushed else None
        elif op.stack_after:
            pushed.append(None)
    return found
