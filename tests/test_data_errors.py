"""Malformed ETH/UCY inputs fail with messages naming the file, the line (or row/column) and the problem."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pns_plugin.data.errors import DataError, DataFormatError, EmptySplitError
from pns_plugin.data.pedestrian.eth_ucy import load_eth_ucy, read_sgan_txt, read_srlstm_csv, read_trajectory_file

GOOD_TXT = "0\t1.0\t1.00\t2.00\n10\t1.0\t1.50\t2.10\n10\t2.0\t5.00\t5.00\n"


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def _at(path, where):
    return re.escape(str(path)) + ", " + where


# ------------------------------------------------------------------------------------------ SGAN txt
def test_good_txt_parses(tmp_path):
    table = read_sgan_txt(_write(tmp_path, "ok.txt", GOOD_TXT))
    assert table.shape == (3, 4) and table.dtype == np.float64
    np.testing.assert_array_equal(table[:, 0], [0, 10, 10])
    # Space-separated, CRLF line ends and blank lines are fine.
    t2 = read_sgan_txt(_write(tmp_path, "ok2.txt", "0 1 1 2\r\n\r\n10 1 1.5 2.1\r\n"))
    assert t2.shape == (2, 4)


def test_txt_wrong_column_count(tmp_path):
    p = _write(tmp_path, "cols.txt", GOOD_TXT + "20\t1.0\t2.0\n30\t1.0\n")
    with pytest.raises(DataFormatError, match=_at(p, r"line 4: found 3 columns .*expected 4")) as info:
        read_sgan_txt(p)
    assert info.value.line == 4 and info.value.path == str(p)


def test_txt_all_lines_with_five_columns(tmp_path):
    p = _write(tmp_path, "five.txt", "0 1 1 2 9\n10 1 1 2 9\n")
    with pytest.raises(DataFormatError, match=_at(p, r"line 1: found 5 columns")):
        read_sgan_txt(p)


def test_txt_non_numeric_cell(tmp_path):
    p = _write(tmp_path, "text.txt", GOOD_TXT + "20\t1.0\tabc\t2.0\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"line 4, column 3 \(field 'x'\): found 'abc', which is not")
    ):
        read_sgan_txt(p)


@pytest.mark.parametrize("bad, shown", [("nan", "nan"), ("inf", "inf"), ("-inf", "-inf"), ("NaN", "nan")])
def test_txt_nan_and_inf(tmp_path, bad, shown):
    p = _write(tmp_path, "nonfinite.txt", GOOD_TXT + f"20\t1.0\t2.0\t{bad}\n")
    with pytest.raises(
        DataFormatError, match=_at(p, rf"line 4, column 4 \(field 'y'\): found {shown}; expected a finite")
    ):
        read_sgan_txt(p)


def test_txt_line_numbers_count_blank_lines(tmp_path):
    p = _write(tmp_path, "blank.txt", "0 1 1 2\n\n   \n10 1 nan 2\n")
    with pytest.raises(DataFormatError, match=_at(p, r"line 4, column 3")):
        read_sgan_txt(p)


def test_txt_duplicated_frame_ped(tmp_path):
    p = _write(tmp_path, "dup.txt", GOOD_TXT + "20\t2.0\t1.0\t1.0\n10\t2.0\t6.0\t6.0\n10\t1.0\t7.0\t7.0\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"line 5: duplicated \(frame, ped\) pair \(10, 2\), also at line 3")
    ):
        read_sgan_txt(p)


def test_txt_non_integer_frame(tmp_path):
    p = _write(tmp_path, "frac.txt", "0 1 1 2\n10.5 1 1 2\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"line 2, column 1 \(field 'frame'\): found 10.5; expected an integer")
    ):
        read_sgan_txt(p)
    p2 = _write(tmp_path, "fracped.txt", "0 1.25 1 2\n")
    with pytest.raises(DataFormatError, match=_at(p2, r"line 1, column 2 \(field 'ped'\)")):
        read_sgan_txt(p2)


def test_txt_empty_file(tmp_path):
    for text in ("", "\n\n  \n"):
        p = _write(tmp_path, "empty.txt", text)
        with pytest.raises(
            EmptySplitError, match=re.escape(str(p)) + r".*split 'test'.*file is empty"
        ) as info:
            read_sgan_txt(p, split="test")
        assert info.value.path == str(p) and info.value.split == "test"


def test_txt_wrong_frame_step_in_sgan_split(tmp_path):
    folder = tmp_path / "eth_ucy_sgan" / "eth" / "test"
    folder.mkdir(parents=True)
    p = _write(folder, "seven.txt", "".join(f"{7 * k}\t1.0\t{k}.0\t0.0\n" for k in range(30)))
    msg = (
        re.escape(str(p))
        + r" \(field 'frame'\): found a most common per-pedestrian frame step of 7; expected 10"
    )
    with pytest.raises(DataFormatError, match=msg):
        load_eth_ucy("eth", "test", "sgan", data_root=tmp_path, use_cache=False, progress=False)


# ------------------------------------------------------------------------------------------ SR-LSTM csv
GOOD_CSV = "0,0,10\n1,2,1\n1.5,2.5,1.6\n3.0,4.0,3.1\n"


def test_good_csv_parses_and_uses_row2_as_x(tmp_path):
    table = read_srlstm_csv(_write(tmp_path, "true_pos_.csv", GOOD_CSV))
    np.testing.assert_array_equal(table, [[0, 1, 1.5, 3.0], [0, 2, 2.5, 4.0], [10, 1, 1.6, 3.1]])
    assert read_trajectory_file(tmp_path / "true_pos_.csv").shape == (3, 4)


def test_csv_wrong_row_count(tmp_path):
    p = _write(tmp_path, "rows.csv", "0,0,10\n1,2,1\n1.5,2.5,1.6\n")
    with pytest.raises(
        DataFormatError, match=re.escape(str(p)) + r": found 3 rows of 3 values; expected 4 rows"
    ):
        read_srlstm_csv(p)


def test_csv_ragged_row(tmp_path):
    p = _write(tmp_path, "ragged.csv", "0,0,10\n1,2,1\n1.5,2.5\n3.0,4.0,3.1\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"line 3 \(field 'x'\): found 2 comma-separated values; expected 3")
    ):
        read_srlstm_csv(p)


def test_csv_non_numeric_and_empty_cell(tmp_path):
    p = _write(tmp_path, "text.csv", "0,0,10\n1,2,1\n1.5,2.5,1.6\n3.0,abc,3.1\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"line 4, column 2 \(field 'y'\): found 'abc', which is not")
    ):
        read_srlstm_csv(p)
    p2 = _write(tmp_path, "hole.csv", "0,0,10\n1,,1\n1.5,2.5,1.6\n3.0,4.0,3.1\n")
    with pytest.raises(
        DataFormatError, match=_at(p2, r"line 2, column 2 \(field 'ped'\): found an empty cell")
    ):
        read_srlstm_csv(p2)


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_csv_nan_inf(tmp_path, bad):
    p = _write(tmp_path, "nonfinite.csv", f"0,0,10\n1,2,1\n1.5,{bad},1.6\n3.0,4.0,3.1\n")
    with pytest.raises(
        DataFormatError, match=_at(p, rf"line 3, column 2 \(field 'x'\): found {bad}")
    ) as info:
        read_srlstm_csv(p)
    assert (info.value.line, info.value.column, info.value.field) == (3, 2, "x")


def test_csv_duplicated_frame_ped(tmp_path):
    p = _write(tmp_path, "dup.csv", "0,0,10,0\n1,2,1,1\n1.5,2.5,1.6,9\n3.0,4.0,3.1,9\n")
    with pytest.raises(
        DataFormatError, match=_at(p, r"column 4: duplicated \(frame, ped\) pair \(0, 1\), also at column 1")
    ):
        read_srlstm_csv(p)


def test_csv_empty_file(tmp_path):
    p = _write(tmp_path, "empty.csv", "")
    with pytest.raises(EmptySplitError, match=re.escape(str(p)) + r".*file is empty"):
        read_srlstm_csv(p)


# ------------------------------------------------------------------------------------------ splits
def test_empty_sgan_split(tmp_path):
    folder = tmp_path / "eth_ucy_sgan" / "hotel" / "val"
    folder.mkdir(parents=True)
    (folder / "README").write_text("not a trajectory file")
    with pytest.raises(
        EmptySplitError, match=r"split 'val', folder " + re.escape(str(folder)) + r": no \*\.txt"
    ) as info:
        load_eth_ucy("hotel", "val", "sgan", data_root=tmp_path, use_cache=False, progress=False)
    assert info.value.split == "val" and info.value.folder == str(folder)


def test_empty_file_inside_split(tmp_path):
    folder = tmp_path / "eth_ucy_sgan" / "zara1" / "test"
    folder.mkdir(parents=True)
    p = _write(folder, "crowds_zara01.txt", "")
    with pytest.raises(EmptySplitError, match=re.escape(str(p)) + r", split 'test'"):
        load_eth_ucy("zara1", "test", "sgan", data_root=tmp_path, use_cache=False, progress=False)


def test_split_without_any_window(tmp_path):
    folder = tmp_path / "eth_ucy_sgan" / "zara2" / "train"
    folder.mkdir(parents=True)
    _write(folder, "short.txt", "".join(f"{10 * k}\t1.0\t{k}.0\t0.0\n" for k in range(5)))
    with pytest.raises(EmptySplitError, match=r"split 'train', folder .*no window of 20 consecutive samples"):
        load_eth_ucy("zara2", "train", "sgan", data_root=tmp_path, use_cache=False, progress=False)


def test_errors_are_value_errors():
    assert issubclass(DataFormatError, DataError) and issubclass(EmptySplitError, DataError)
    assert issubclass(DataError, ValueError)
    err = DataFormatError("/x/a.txt", "found 3 columns; expected 4", line=7)
    assert str(err) == "/x/a.txt, line 7: found 3 columns; expected 4" and err.line == 7
