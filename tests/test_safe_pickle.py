"""The restricted unpickler: numpy arrays and builtin containers load; anything that would run code
is refused before it runs (a marker file that a malicious pickle would write never appears)."""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import require_dataset
from hypothesis import example, given
from hypothesis import strategies as st

from pns_plugin.data.errors import DataError, DataFormatError
from pns_plugin.data.safe_pickle import UnsafePickleError, pickle_globals, safe_load, safe_loads

NUSCENES = "nuscenes_mini_scenarionet"


class _RunsShell:
    """Unpickling this calls ``os.system(command)``."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _RunsEval:
    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        return (eval, (self.code,))


def _marker_pickle(marker: Path, protocol: int = pickle.HIGHEST_PROTOCOL, nested: bool = False) -> bytes:
    payload = _RunsShell(f"touch {marker}")
    if nested:  # legitimate arrays around it: the refusal still comes before anything runs
        payload = {"tracks": {"a": {"position": np.zeros((3, 2))}}, "evil": [1, 2, payload]}
    return pickle.dumps(payload, protocol=protocol)


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
@pytest.mark.parametrize("nested", [False, True])
def test_os_system_pickle_is_refused_and_never_runs(tmp_path, protocol, nested):
    marker = tmp_path / "PWNED"
    path = tmp_path / "evil.pkl"
    path.write_bytes(_marker_pickle(marker, protocol, nested))
    assert (os.system.__module__, "system") in pickle_globals(path.read_bytes())  # it really names os.system
    with pytest.raises(UnsafePickleError) as info:
        safe_load(path)
    err = info.value
    assert isinstance(err, DataError)
    assert err.path == str(path) and str(path) in str(err)
    assert err.field == f"{os.system.__module__}.system" and "refused global" in str(err)
    assert not marker.exists()


def test_the_marker_pickle_does_run_under_plain_pickle(tmp_path):
    """Control: the payload is live (plain ``pickle.loads`` writes the marker), so the refusal above matters."""
    marker = tmp_path / "PWNED"
    pickle.loads(_marker_pickle(marker))  # noqa: S301 - deliberate, on our own payload
    assert marker.exists()


@pytest.mark.parametrize("obj", [_RunsEval("1+1"), np.rec.array([(1, 2.0)], dtype=[("a", int), ("b", float)]),
                                 np.ma.masked_array([1, 2], mask=[0, 1]), Path("/tmp"), object()])
def test_other_globals_are_refused_by_name(obj):
    data = pickle.dumps(obj)
    with pytest.raises(UnsafePickleError, match=r"<bytes>.*refused global"):
        safe_loads(data)


def test_object_arrays_and_array_subtypes_are_refused():
    with pytest.raises(UnsafePickleError, match="object dtype"):
        safe_loads(pickle.dumps(np.array([1, "a"], dtype=object)))
    with pytest.raises(UnsafePickleError, match="object dtype"):
        safe_loads(pickle.dumps(np.array([1, "a"], dtype=object), protocol=5))
    # _reconstruct called with another (admitted) class as the array subtype
    fake = (b"\x80\x04\x8c\x15numpy.core.multiarray\x8c\x0c_reconstruct\x93\x8c\x08builtins\x8c\x03set\x93"
            b"K\x00\x85C\x01b\x87R.")
    with pytest.raises(UnsafePickleError, match="array subtype"):
        safe_loads(fake)


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_numpy_and_containers_round_trip(protocol):
    value = {
        "f": np.arange(6.0).reshape(2, 3), "i": np.arange(4, dtype=np.int32), "b": np.array([True, False]),
        "u": np.array(["ab", "c"]), "c": np.array([1 + 2j]), "t": np.arange(4).reshape(2, 2).T,
        "s": np.float32(1.5), "n": np.int64(7), "rec": np.zeros(2, dtype=[("x", "<f8"), ("y", "<i4")]),
        "set": {1, 2}, "frozen": frozenset({"a"}), "tuple": (1, "x", None), "bytes": b"\x00\x01",
        "bytearray": bytearray(b"ab"), "complex": 1 - 1j, "nested": [{"a": [np.ones(1)]}],
    }
    back = safe_loads(pickle.dumps(value, protocol=protocol))
    assert back.keys() == value.keys()
    for key, expected in value.items():
        got = back[key]
        if isinstance(expected, np.ndarray):
            assert got.dtype == expected.dtype and np.array_equal(got, expected)
        elif key == "nested":
            assert np.array_equal(got[0]["a"][0], expected[0]["a"][0])
        else:
            assert got == expected and type(got) is type(expected)


def test_truncated_or_non_pickle_is_a_format_error(tmp_path):
    path = tmp_path / "cut.pkl"
    path.write_bytes(pickle.dumps({"a": np.zeros(10)})[:-7])
    with pytest.raises(DataFormatError, match="cut.pkl: not a readable pickle"):
        safe_load(path)
    path.write_bytes(b"TIMESTAMP,TRACK_ID\n")
    with pytest.raises(DataFormatError, match="not a readable pickle"):
        safe_load(path)
    with pytest.raises(UnsafePickleError, match="persistent id"):
        safe_loads(b"\x80\x02X\x01\x00\x00\x00aQ.")  # BINPERSID


def _nuscenes_files():
    """The mini set's pickles (skip only without a data root; a missing folder fails: tests/conftest.py)."""
    return sorted(require_dataset(NUSCENES).rglob("*.pkl"))


def test_the_scenarionet_files_name_only_numpy_array_globals_and_load():
    files = _nuscenes_files()
    assert len(files) == 10
    for path in files:
        assert pickle_globals(path.read_bytes()) == {
            ("numpy.core.multiarray", "_reconstruct"), ("numpy", "ndarray"), ("numpy", "dtype")}
    scene = safe_load(files[0])
    assert isinstance(scene["tracks"], dict) and scene["metadata"]["sample_rate"] == pytest.approx(0.1)


_MARKER = Path(tempfile.mkdtemp(prefix="pns_pickle_fuzz_")) / "PWNED"
_BASE = _marker_pickle(_MARKER, 4, nested=True)
_GOOD = pickle.dumps({"position": np.arange(12.0).reshape(6, 2), "valid": np.ones(6), "ids": ["a", "b"]}, protocol=4)


@given(st.sampled_from([_BASE, _GOOD]), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)),
                                                 max_size=6), st.integers(0, 10_000))
@example(_GOOD, [(152, 3)], 365)  # a dtype byte that made numpy raise SystemError (found by this test)
def test_fuzzed_pickles_load_or_raise_a_data_error_and_never_run(base, flips, cut):
    data = bytearray(base[: max(cut, 1)] if cut < len(base) else base)
    for pos, value in flips:
        data[pos % len(data)] = value
    try:
        safe_loads(bytes(data), "fuzz.pkl")
    except DataError as exc:
        assert "fuzz.pkl" in str(exc)
    assert not _MARKER.exists()
