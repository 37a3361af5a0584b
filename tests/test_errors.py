"""Every exception the package raises is a ``PnSError`` (with the builtin base that describes it)."""

from __future__ import annotations

import ast
import builtins
import importlib
import importlib.util
from pathlib import Path

from pns_plugin.core.errors import PnSError

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"pns_plugin": "pns_plugin", "pns_backbones": "backbones", "pns_adapters": "adapters"}
#: Raised on purpose with a builtin type: abstract methods, unreachable branches, argparse's own exit.
ALLOWED = {"NotImplementedError", "AssertionError", "SystemExit", "KeyboardInterrupt", "StopIteration"}
#: Modules that need optional packages to import (checked where those are installed).
OPTIONAL = {"pns_plugin.apps.viz": "matplotlib", "pns_plugin.apps.plot_sample": "matplotlib"}


def modules():
    for name, folder in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            yield ".".join((name, *(parts[:-1] if parts[-1] == "__init__" else parts))), path


BUILTIN_ERRORS = {n for n in dir(builtins) if isinstance(getattr(builtins, n), type)
                  and issubclass(getattr(builtins, n), BaseException)}


def builtin_raises(paths) -> list[str]:
    """``path:line: raise Name(...)`` for every ``raise`` of a builtin exception class outside :data:`ALLOWED`."""
    bad = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and isinstance(node.exc.func, ast.Name):
                name = node.exc.func.id
                if name in BUILTIN_ERRORS and name not in ALLOWED:
                    bad.append(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{node.lineno}: "
                               f"raise {name}(...)")
    return bad


def test_no_bare_builtin_exception_is_raised():
    """``raise ValueError(...)`` and friends never appear: every raise names one of the package's classes."""
    bad = builtin_raises(path for _, path in modules())
    assert not bad, "raise a PnSError subclass instead:\n" + "\n".join(bad)


def test_every_exception_class_of_the_package_is_a_pns_error():
    bad, seen = [], 0
    for module, path in modules():
        classes = [n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.ClassDef)]
        if not classes:
            continue
        if module in OPTIONAL and importlib.util.find_spec(OPTIONAL[module]) is None:
            continue  # its optional dependency is missing: check every other module rather than skip them all
        mod = importlib.import_module(module)
        for name in classes:
            cls = getattr(mod, name)
            if isinstance(cls, type) and issubclass(cls, BaseException) and not issubclass(cls, Warning):
                seen += 1
                if not issubclass(cls, PnSError):
                    bad.append(f"{path.relative_to(ROOT)}: {name} is not a PnSError")
    assert seen >= 10 and not bad, "\n".join(bad)


def test_the_scan_finds_a_builtin_raise_in_a_file(tmp_path):
    """The same scan as above, run on a file that raises ``ValueError`` (the check can fail), an allowed builtin
    and a package error: exactly the ``ValueError`` line is reported."""
    path = tmp_path / "module.py"
    path.write_text("from pns_plugin.core.errors import InputError\n\n"
                    "def f(x):\n"
                    "    if x:\n"
                    "        raise InputError('fine')\n"
                    "    if x is None:\n"
                    "        raise NotImplementedError\n"
                    "    raise ValueError('x')\n")
    assert builtin_raises([path]) == [f"{path}:8: raise ValueError(...)"]
