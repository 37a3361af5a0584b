"""The shared helpers: the parameter counter, atomic writes and the cache-folder rule."""

from __future__ import annotations

import pytest
from torch import nn

from pns_plugin.utils.atomic import atomic_open, atomic_write_text
from pns_plugin.utils.params import count_parameters
from pns_plugin.utils.paths import resolve_cache_dir


def test_count_parameters_hand_counted():
    model = nn.Sequential(nn.Linear(3, 4), nn.Sequential(nn.Linear(4, 2, bias=False), nn.ReLU()))
    model[0].weight.requires_grad_(False)
    assert count_parameters(model) == 3 * 4 + 4 + 4 * 2
    assert count_parameters(model, trainable_only=True) == 4 + 4 * 2
    assert count_parameters(model, depth=1) == {"0": 16, "1": 8, "total": 24}
    assert count_parameters(model, depth=2) == {"0": 16, "1": 8, "1.0": 8, "total": 24}
    assert count_parameters(None) == 0


def test_atomic_open_leaves_the_old_file_on_error(tmp_path):
    path = tmp_path / "sub" / "f.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError), atomic_open(path) as fh:
        fh.write(b"half")
        raise RuntimeError("boom")
    assert path.read_text() == "old" and sorted(p.name for p in path.parent.iterdir()) == ["f.txt"]


def test_cache_folder_rule(tmp_path, monkeypatch):
    monkeypatch.setenv("PNS_CACHE_DIR", str(tmp_path / "env"))
    assert resolve_cache_dir() == tmp_path / "env"
    assert resolve_cache_dir(tmp_path / "given") == tmp_path / "given"
    monkeypatch.delenv("PNS_CACHE_DIR")
    assert resolve_cache_dir().parts[-2:] == (".cache", "pns_plugin")
    from pns_plugin.data import cache
    from pns_plugin.data.vehicle import cache as vehicle_cache

    assert cache.default_cache_dir is resolve_cache_dir and vehicle_cache.resolve_cache_dir is resolve_cache_dir


def test_load_report_guard_is_the_one_skip_rule():
    from pns_plugin.data.errors import DataFormatError, DataRootError
    from pns_plugin.data.vehicle.report import LoadReport

    report, done = LoadReport(), []
    for item in ("a", "bad", "c"):
        with report.guard():
            if item == "bad":
                raise DataFormatError("f.csv", "no TRACK_ID column", line=1)
            done.append(item)
    assert done == ["a", "c"] and report.skipped == {"bad_format": 1}
    assert report.examples["bad_format"] == ["f.csv, line 1: no TRACK_ID column"]
    with pytest.raises(DataFormatError), report.guard(strict=True):
        raise DataFormatError("g.csv", "x")
    with pytest.raises(DataRootError), report.guard(fatal=(DataRootError,)):
        raise DataRootError("no folder")
    with pytest.raises(KeyError), report.guard():  # not a data error: never swallowed
        raise KeyError("bug")
    assert report.num_skipped == 1
