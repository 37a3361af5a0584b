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


def test_no_bare_builtin_exception_is_raised():
    """``raise ValueError(...)`` and friends never appear: every raise names one of the package's classes."""
    bad = []
    for _, path in modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and isinstance(node.exc.func, ast.Name):
                name = node.exc.func.id
                if name in BUILTIN_ERRORS and name not in ALLOWED:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: raise {name}(...)")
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


def test_the_check_sees_a_builtin_raise():
    """The scan finds ``raise ValueError(...)`` (the test can fail)."""
    tree = ast.parse("def f():\n    raise ValueError('x')\n")
    raised = [n.exc.func.id for n in ast.walk(tree) if isinstance(n, ast.Raise)]
    assert raised == ["ValueError"] and "ValueError" in BUILTIN_ERRORS and not issubclass(ValueError, PnSError)
