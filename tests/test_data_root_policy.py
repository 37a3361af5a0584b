"""The data-root policy of ``tests/conftest.py``: a real-data test skips only when no data root is given at all;
a given root that is not a folder, lacks the dataset folder (a misnamed one), or whose loader raises, fails."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_data_root, require_dataset

ROOT = Path(__file__).resolve().parents[1]


def outcome(fn, *args) -> tuple[str, str]:
    """``("skip" | "fail" | "ok", message)`` of calling ``fn``: pytest's outcome exceptions caught, so that a skip
    where a failure is expected fails this test instead of skipping it."""
    try:
        fn(*args)
    except pytest.skip.Exception as err:
        return "skip", str(err)
    except pytest.fail.Exception as err:
        return "fail", str(err)
    return "ok", ""


@pytest.mark.parametrize("value", [None, ""])
def test_no_data_root_at_all_is_the_only_skip(monkeypatch, value):
    if value is None:
        monkeypatch.delenv("PNS_DATA_ROOT", raising=False)
    else:
        monkeypatch.setenv("PNS_DATA_ROOT", value)
    kind, message = outcome(require_data_root)
    assert kind == "skip" and "PNS_DATA_ROOT is not set" in message
    assert outcome(require_dataset, "eth_ucy_srlstm")[0] == "skip"


def test_a_given_root_that_is_not_a_folder_or_lacks_the_dataset_fails(monkeypatch, tmp_path):
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path / "missing"))
    kind, message = outcome(require_data_root)
    assert kind == "fail" and "is given but is not a folder" in message
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path / "file"))
    assert outcome(require_dataset, "eth_ucy_srlstm")[0] == "fail"
    (tmp_path / "root" / "eth_ucy_SRLSTM").mkdir(parents=True)  # misnamed
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path / "root"))
    kind, message = outcome(require_dataset, "eth_ucy_srlstm")
    assert kind == "fail" and "has no dataset folder eth_ucy_srlstm/" in message and "'eth_ucy_SRLSTM'" in message
    (tmp_path / "root" / "eth_ucy_srlstm").mkdir()
    assert require_dataset("eth_ucy_srlstm") == tmp_path / "root" / "eth_ucy_srlstm"


def test_a_loader_that_raises_is_a_failure_not_a_skip(monkeypatch, tmp_path):
    """The Argoverse 1 helper of test_laformer_adapter used to turn any loader error into a skip."""
    from test_laformer_adapter import _av1_files

    (tmp_path / "argoverse1_forecasting_subset").mkdir()  # the folder is there, without a single CSV
    monkeypatch.setenv("PNS_DATA_ROOT", str(tmp_path))
    try:
        _av1_files(3)
    except pytest.skip.Exception as err:
        pytest.fail(f"the loader's error became a skip: {err}")
    except Exception as err:  # noqa: BLE001 - any error is the expected outcome; it must name the folder
        assert "argoverse1_forecasting_subset" in str(err)
    else:
        pytest.fail("no error for an Argoverse 1 folder without any CSV")


def test_a_misnamed_dataset_folder_fails_the_suite_instead_of_skipping(tmp_path):
    """One real data test run as CI runs it (a pytest process), with the nuScenes mini folder misnamed: exit
    status 1, a failure naming the folder, nothing skipped."""
    (tmp_path / "nuscenes_mini_ScenarioNet").mkdir()
    env = {**os.environ, "PNS_DATA_ROOT": str(tmp_path), "PNS_CACHE_DIR": str(tmp_path / "cache")}
    test_id = "tests/test_safe_pickle.py::test_the_scenarionet_files_name_only_numpy_array_globals_and_load"
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfEs", test_id],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out[-3000:]  # 1: tests failed (not 0, which "all skipped" would give)
    summary = out.strip().splitlines()[-1]
    assert ("1 failed" in summary or "1 error" in summary) and "skipped" not in summary, summary
    assert "has no dataset folder nuscenes_mini_scenarionet/" in out, out[-3000:]
