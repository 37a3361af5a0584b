"""The layer rule: imports point one way (core ← contract ← engine, data ← apps), with no cycle.

Every import of every module is read with ``ast`` — function-level and ``TYPE_CHECKING`` ones
included — and mapped to the module it names. A module may import its own layer and the layers
below it; ``pns_plugin/core`` imports only torch, numpy, the standard library and itself; the library
never imports ``pns_reproductions`` or ``benchmarks``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: installed package name → folder of the repository.
PACKAGES = {"pns_plugin": "pns_plugin", "pns_backbones": "backbones", "pns_adapters": "adapters",
            "pns_reproductions": "reproductions", "benchmarks": "benchmarks"}

#: layer of a module (longest prefix wins) and the layers it may import.
LAYERS = {
    "pns_plugin.core": "core",
    "pns_plugin.utils": "utils",
    "pns_plugin": "contract",  # the package facade and the contract modules (adapter, attach, hookspecs, registry)
    "pns_plugin.data": "data",
    "pns_backbones": "backbones",
    "pns_adapters": "adapters",
    "pns_plugin.engine": "engine",
    "pns_plugin.apps": "apps",
    "pns_plugin.experiments": "apps",
    "pns_plugin.__main__": "apps",
    "pns_reproductions": "reproductions",
    "benchmarks": "benchmarks",
}
ALLOWED = {
    "core": {"core"},
    "utils": {"core", "utils"},
    "contract": {"core", "utils", "contract"},
    "data": {"core", "utils", "data"},
    "backbones": {"core", "utils", "data", "backbones"},
    "adapters": {"core", "utils", "contract", "data", "backbones", "adapters"},
    "engine": {"core", "utils", "contract", "data", "backbones", "adapters", "engine"},
    "apps": {"core", "utils", "contract", "data", "backbones", "adapters", "engine", "apps"},
    "reproductions": {"core", "utils", "contract", "data", "backbones", "adapters", "engine", "apps", "reproductions"},
    "benchmarks": {"core", "utils", "contract", "data", "backbones", "adapters", "engine", "apps", "benchmarks"},
}
CORE_THIRD_PARTY = {"torch", "numpy"}


def layer_of(module: str) -> str:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def modules() -> dict[str, Path]:
    found = {}
    for name, folder in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join((name, *parts))] = path
    return found


def imports_of(module: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import in the file (names resolved to submodules)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.append((sub if sub in known else target, node.lineno))
    return out


def graph() -> tuple[dict[str, list[tuple[str, int]]], dict[str, Path]]:
    known = modules()
    edges = {}
    for module, path in known.items():
        edges[module] = imports_of(module, path, known)
    return edges, known


def _local(target: str, known: dict[str, Path]) -> str | None:
    while target:
        if target in known:
            return target
        target = target.rpartition(".")[0]
    return None


def test_every_import_points_down():
    edges, known = graph()
    bad = []
    for module, targets in edges.items():
        mine = layer_of(module)
        for target, line in targets:
            local = _local(target, known)
            if local is None:
                continue
            theirs = layer_of(local)
            if theirs not in ALLOWED[mine]:
                bad.append(f"{known[module].relative_to(ROOT)}:{line}: {mine} module {module} imports {theirs} "
                           f"module {local}")
    assert not bad, "upward or sideways imports:\n" + "\n".join(bad)


def test_core_imports_only_torch_numpy_stdlib_and_itself():
    edges, known = graph()
    bad = []
    for module, targets in edges.items():
        if layer_of(module) != "core":
            continue
        for target, line in targets:
            top = target.split(".")[0]
            if target.startswith("pns_plugin.core") or target == "__future__":
                continue
            if top in CORE_THIRD_PARTY or top in sys.stdlib_module_names:
                continue
            bad.append(f"{known[module].relative_to(ROOT)}:{line}: imports {target}")
    assert not bad, "pns_plugin/core may import only torch, numpy, the standard library and itself:\n" + "\n".join(bad)


def test_no_import_cycle():
    edges, known = graph()
    adjacency = {m: sorted({loc for t, _ in ts if (loc := _local(t, known)) and loc != m}) for m, ts in edges.items()}
    # A package's __init__ re-exporting its submodules is not a cycle with them: drop edges from a
    # submodule to its own ancestors' facades only when the ancestor is a pure re-export package.
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in adjacency.get(node, []):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(adjacency):
        if node not in state:
            visit(node)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_library_never_imports_reproductions_or_benchmarks():
    edges, known = graph()
    bad = [f"{known[m].relative_to(ROOT)}:{line}: {t}" for m, ts in edges.items() if m.startswith("pns_plugin")
           for t, line in ts if t.split(".")[0] in ("pns_reproductions", "benchmarks", "reproductions")]
    assert not bad, "\n".join(bad)


def test_the_checker_catches_an_upward_import(tmp_path):
    """The rule table itself: a core module importing the engine is flagged (the test can fail)."""
    assert "engine" not in ALLOWED[layer_of("pns_plugin.core.module")]
    assert layer_of("pns_plugin.data.vehicle.build") == "data" and layer_of("pns_plugin.attach") == "contract"
    fake = tmp_path / "mod.py"
    fake.write_text("def f():\n    from pns_plugin.engine.trainer import Trainer\n")
    known = {**modules(), "pns_plugin.core.fake": fake}
    targets = imports_of("pns_plugin.core.fake", fake, known)
    assert targets == [("pns_plugin.engine.trainer", 2)]


@pytest.mark.parametrize("module", ["pns_plugin", "pns_plugin.core.module", "pns_plugin.data.registry"])
def test_light_modules_do_not_import_pyg_or_devkits(module):
    import subprocess

    code = (f"import sys, {module}; bad = [m for m in ('torch_geometric', 'nuscenes', 'pyarrow', 'matplotlib') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
