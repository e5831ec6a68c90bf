"""pidio_jax.data.plain_csv on hand-written files: the values read back bit for bit, the header,
comments and blank lines skipped, and each malformed file named with its line."""

import numpy as np
import pytest

from pidio_jax.data.plain_csv import read_plain_csv, write_plain_csv
from pidio_jax.data.types import DataFormatError


def test_written_values_read_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.004, 0.016, 50))  # uneven clock
    gyro, acc = rng.normal(0, 0.3, (50, 3)), rng.normal(0, 1, (50, 3)) + [0, 0, 9.81]
    for header in (True, False):
        path = tmp_path / f"imu_{header}.csv"
        write_plain_csv(path, t, gyro, acc, header=header)
        first = path.read_text().splitlines()[0]
        assert (first == "t,wx,wy,wz,ax,ay,az") == header
        got = read_plain_csv(path)
        for a, b in zip(got, (t, gyro, acc), strict=True):
            assert a.dtype == np.float64
            np.testing.assert_array_equal(a, b)


def test_hand_written_file_with_header_comments_blank_lines_and_spaces(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text("time,gx,gy,gz,fx,fy,fz\n# a comment\n\n0.0, 1, 2, 3, 4, 5, 6\n"
                    "  0.5 ,-1,-2,-3,-4,-5,-6.25  \n")
    t, gyro, acc = read_plain_csv(str(path))
    np.testing.assert_array_equal(t, [0.0, 0.5])
    np.testing.assert_array_equal(gyro, [[1, 2, 3], [-1, -2, -3]])
    np.testing.assert_array_equal(acc, [[4, 5, 6], [-4, -5, -6.25]])


@pytest.mark.parametrize("text, line, what", [
    ("t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,0,x,0,0,9.8\n", 3, "not a number"),
    ("0,0,0,0,0,0,9.8\n0.01,0,0,0,0,9.8\n", 2, "6 fields, want 7"),
    ("0,0,0,0,0,0,9.8\n# skipped\n0.01,0,nan,0,0,0,9.8\n", 3, "value is not finite"),
    ("0,0,0,0,0,0,9.8\n\n0.02,0,0,0,0,0,9.8\n0.02,0,0,0,0,0,9.8\n", 4,
     r"timestamp 0\.02 s does not increase \(previous 0\.02 s\)"),
    ("t,wx,wy,wz,ax,ay,az\n0.5,0,0,0,0,0,9.8\n0.25,0,0,0,0,0,9.8\n", 3,
     r"timestamp 0\.25 s does not increase"),
])
def test_malformed_line_is_named(tmp_path, text, line, what):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataFormatError, match=rf"bad\.csv, line {line}: {what}") as e:
        read_plain_csv(path)
    assert e.value.line == line and e.value.path == str(path)


@pytest.mark.parametrize("text", [None, "", "t,wx,wy,wz,ax,ay,az\n# nothing\n"])
def test_missing_or_empty_file_is_named(tmp_path, text):
    path = tmp_path / "imu.csv"
    if text is not None:
        path.write_text(text)
    with pytest.raises(DataFormatError, match=r"imu\.csv: (no such file|no samples)") as e:
        read_plain_csv(path)
    assert e.value.line is None
