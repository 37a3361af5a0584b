"""Packaging: the repository's top-level folders install under ``pns_*`` names, never shadowing a user's modules."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"pns_plugin": "pns_plugin", "pns_backbones": "backbones", "pns_adapters": "adapters",
           "pns_reproductions": "reproductions"}


def test_package_list_matches_the_folders():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = sorted(".".join((name, *init.parent.relative_to(ROOT / folder).parts))
                     for name, folder in FOLDERS.items() for init in (ROOT / folder).rglob("__init__.py"))
    assert sorted(config["packages"]) == on_disk
    assert config["package-dir"] == {k: v for k, v in FOLDERS.items() if k != "pns_plugin"}
    assert not {"adapters", "backbones", "reproductions"} & {p.split(".")[0] for p in config["packages"]}


def test_a_users_own_adapters_module_is_not_shadowed(tmp_path):
    """A user project with its own ``adapters``/``backbones`` modules imports them, after pns_plugin has
    loaded its bundled adapters through their entry points."""
    (tmp_path / "adapters.py").write_text("WHO = 'the user'\n")
    (tmp_path / "backbones").mkdir()
    (tmp_path / "backbones" / "__init__.py").write_text("WHO = 'the user too'\n")
    code = (
        "import pns_plugin\n"
        "names = [a.name for a in pns_plugin.list_adapters()]\n"
        "assert {'gatraj', 'laformer'} <= set(names), names\n"
        "import pns_backbones.gatraj, pns_adapters.gatraj\n"
        "import adapters, backbones\n"
        "print(adapters.WHO, '|', backbones.WHO)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                            env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "the user | the user too"
