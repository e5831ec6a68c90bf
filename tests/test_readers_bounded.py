"""The text readers hold bounded memory and refuse what cannot be a recording: a line over
64 KiB or a file over 1 GiB is one error naming the file (not an OOM), a value outside the
physical bounds names file, line and column, and a plain CSV is split at its time gaps with
one warning (as predict reads it; tests/test_predict_outputs.py runs predict on it)."""

import os
import warnings

import numpy as np
import pytest

from pidio_jax.data import euroc, kitti, parsing, plain_csv
from pidio_jax.data.types import DataFormatError

HEADER = "t,wx,wy,wz,ax,ay,az\n"


def _csv(path, t, value="0"):
    """A plain CSV with samples at times ``t`` (s): zero rates, 9.8 m/s^2 up."""
    lines = [f"{float(x)!r},{value},0,0,0,0,9.8\n" for x in t]
    path.write_text(HEADER + "".join(lines))
    return path


def test_a_file_without_line_breaks_is_refused_at_the_line_limit(tmp_path):
    path = tmp_path / "blob.csv"
    path.write_bytes(b"1" * (parsing.MAX_LINE_CHARS + 10))  # 64 KiB of one line, no newline
    for read in (plain_csv.read_plain_csv,
                 lambda p: parsing.parse_numeric_table(p, 16, ","),
                 lambda p: euroc.parse_asl_csv(p, ("timestamp", "a")),
                 kitti.read_kitti_timestamps):
        with pytest.raises(DataFormatError) as e:
            read(str(path))
        assert e.value.path == str(path) and e.value.line == 1
        assert "line longer than 65536 characters" in str(e.value)


def test_a_long_line_after_good_ones_names_its_line(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text(HEADER + "0,0,0,0,0,0,9.8\n" + "0.01," * 20000 + "\n")
    with pytest.raises(DataFormatError, match=r"rec\.csv, line 3: line longer than"):
        plain_csv.read_plain_csv(path)


def test_a_file_larger_than_any_recording_is_refused_before_reading(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as f:  # sparse: no disk used, 2 GiB of zero bytes, no newline
        f.truncate(2 << 30)
    for read in (plain_csv.read_plain_csv, lambda p: parsing.parse_numeric_table(p, 16, ",")):
        with pytest.raises(DataFormatError, match=r"huge\.csv: file is 2147483648 bytes, "
                           r"larger than any recording \(1073741824 bytes at most\)"):
            read(str(path))


@pytest.mark.parametrize("row, column, text", [
    ("0.01,1e300,0,0,0,0,9.8", 2, r"wx \(column 2\) = 1e\+300 rad/s is outside the physical "
     r"bound \|wx\| <= 100 rad/s"),
    ("0.01,0,0,0,0,-2000,9.8", 6, r"ay \(column 6\) = -2000\.0 m/s\^2 is outside the physical "
     r"bound \|ay\| <= 1000 m/s\^2"),
])
def test_a_value_outside_its_physical_bound_names_file_line_and_column(tmp_path, row, column,
                                                                       text):
    path = tmp_path / "rec.csv"
    path.write_text(HEADER + "0,0,0,0,0,0,9.8\n" + row + "\n0.02,0,0,0,0,0,9.8\n")
    with pytest.raises(DataFormatError, match=r"rec\.csv, line 3: " + text) as e:
        plain_csv.read_plain_csv(path)
    assert e.value.line == 3 and f"column {column}" in str(e.value)


def test_a_gap_longer_than_max_bridge_s_splits_a_plain_csv_with_one_warning(tmp_path):
    t = np.concatenate([np.arange(300) * 0.01, 8.0 + np.arange(300) * 0.01,
                        20.0 + np.arange(100) * 0.01])  # gaps of 5.01 s and 9.01 s
    path = _csv(tmp_path / "rec.csv", t)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = plain_csv.read_plain_csv_parts(path, 0.2)
    assert len(w) == 1
    msg = str(w[0].message)
    assert msg.startswith(f"{path}, line 302: 2 time gap(s) over 0.2 s (the first 5.01 s")
    assert "split there into 3 parts" in msg
    assert [p[0].size for p in parts] == [300, 300, 100]
    assert [p[0][0] for p in parts] == [0.0, 8.0, 20.0]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), t)


def test_gaps_up_to_max_bridge_s_and_jitter_do_not_split(tmp_path):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.009, 0.011, 500))
    t[250:] += 0.15  # one 0.16 s gap: bridged with max_bridge_s = 0.2
    path = _csv(tmp_path / "rec.csv", t)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parts = plain_csv.read_plain_csv_parts(path, 0.2)
        assert len(parts) == 1 and parts[0][0].size == 500
        # max_bridge_s = 0 (an old OxIOD config) still keeps ordinary jitter together
        parts = plain_csv.read_plain_csv_parts(_csv(tmp_path / "j.csv", t[:250]), 0.0)
    assert len(parts) == 1


def test_streamed_tables_keep_the_strict_errors(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("1 2 3\n\n4 5 6\n")  # a blank line inside the table
    with pytest.raises(DataFormatError, match=r"t\.txt, line 2: expected 3 values, found 0"):
        parsing.parse_numeric_table(str(path), 3, None)
    path.write_text("1 2 3\n4 5 6\n\n\n")  # blank lines at the end are fine
    np.testing.assert_array_equal(parsing.parse_numeric_table(str(path), 3, None),
                                  [[1, 2, 3], [4, 5, 6]])
    path.write_text("1 2 3\n4 5")  # a short last line without its newline
    with pytest.raises(DataFormatError, match=r"line 2: truncated last line: 2 of 3"):
        parsing.parse_numeric_table(str(path), 3, None)
    asl = tmp_path / "data.csv"
    asl.write_text("#timestamp,a\n# more\n10,1.5\n20,2.5\n")
    ts, vals, head = euroc.parse_asl_csv(str(asl), ("timestamp", "a"))
    assert ts.tolist() == [10, 20] and vals.tolist() == [[1.5], [2.5]] and head == 2
    asl.write_text("#timestamp,a\n1403636579758555392,1\n1403636579763555584,2\n")
    ts, _, _ = euroc.parse_asl_csv(str(asl), ("timestamp", "a"))
    assert ts.dtype == np.int64  # nanoseconds kept exactly (float64 would round them)
    assert ts.tolist() == [1403636579758555392, 1403636579763555584]
    asl.write_text("#timestamp,a\n99999999999999999999,1\n")
    with pytest.raises(DataFormatError, match=r"line 2: timestamp '99999999999999999999' does "
                       "not fit 64 bits"):
        euroc.parse_asl_csv(str(asl), ("timestamp", "a"))


def test_a_large_table_is_read_whole(tmp_path):
    n = 5000  # more rows than the first buffer holds
    path = tmp_path / "big.txt"
    data = np.arange(n * 3, dtype=np.float64).reshape(n, 3)
    np.savetxt(path, data)
    np.testing.assert_array_equal(parsing.parse_numeric_table(str(path), 3, None), data)
    assert os.path.getsize(path) < parsing.MAX_FILE_BYTES
