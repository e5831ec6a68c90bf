"""KITTI raw and OxIOD readers on fixture folders written in the real on-disk formats."""

import datetime
import os
import warnings

import numpy as np
import pytest

from pidio_jax import lie
from pidio_jax.data import DataFormatError, euroc, kitti, oxiod


def _write_kitti_drive(root, date="2011_09_30", drive="0018", n=60, times=None, rng=None):
    rng = rng or np.random.default_rng(0)
    d = os.path.join(root, date, f"{date}_drive_{drive}_extract", "oxts")
    os.makedirs(os.path.join(d, "data"), exist_ok=True)
    t0 = datetime.datetime(2011, 9, 30, 12, 0, 0)
    if times is None:
        times = np.arange(n) * 0.01
    with open(os.path.join(d, "timestamps.txt"), "w") as f:
        for t in times:
            ts = t0 + datetime.timedelta(microseconds=int(round(t * 1e6)))
            f.write(ts.strftime("%Y-%m-%d %H:%M:%S.%f") + "000\n")
    vals = []
    for i in range(len(times)):
        v = np.zeros(30)
        v[0], v[1], v[2] = 49.0 + 1e-6 * i, 8.4 + 2e-6 * i, 110.0 + 0.01 * i
        v[3:6] = [0.01, -0.02, 0.3 + 0.001 * i]
        v[6:11] = [1.0, 2.0, 2.2, 0.0, 0.1]
        v[11:14] = [0.2, -0.1, 9.81]
        v[17:20] = [0.001, -0.002, 0.05]
        v[23:30] = [0.05, 0.02, 4, 10, 5, 5, 6]
        vals.append(v)
        with open(os.path.join(d, "data", f"{i:010d}.txt"), "w") as f:
            f.write(" ".join(repr(float(x)) for x in v) + "\n")
    return os.path.dirname(d), np.array(vals)


def test_kitti_reads_values_and_mercator(tmp_path):
    drive, vals = _write_kitti_drive(str(tmp_path))
    (seq,) = kitti.read_kitti_raw_drive(drive)
    assert len(seq) == 60 and seq.meta["source"] == "kitti_raw"
    np.testing.assert_allclose(seq.t, np.arange(60) * 0.01, atol=2e-6)
    np.testing.assert_allclose(seq.gyro, vals[:, 17:20])
    np.testing.assert_allclose(seq.acc, vals[:, 11:14])
    s = np.cos(49.0 * np.pi / 180)
    er = 6378137.0
    x = s * er * vals[:, 1] * np.pi / 180
    y = s * er * np.log(np.tan((90 + vals[:, 0]) * np.pi / 360))
    np.testing.assert_allclose(seq.pos[:, 0], x - x[0], atol=1e-6)
    np.testing.assert_allclose(seq.pos[:, 1], y - y[0], atol=1e-6)
    np.testing.assert_allclose(seq.pos[:, 2], vals[:, 2] - vals[0, 2], atol=1e-9)
    r, p, yw = vals[5, 3:6]
    rz = np.array([[np.cos(yw), -np.sin(yw), 0], [np.sin(yw), np.cos(yw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    np.testing.assert_allclose(seq.rot[5], rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(seq.vel[0], [2.0, 1.0, 0.1])  # (ve, vn, vu)


def test_kitti_gap_split_and_duplicates(tmp_path):
    times = np.concatenate([np.arange(30) * 0.01, 0.29 + 0.5 + np.arange(30) * 0.01])
    times = np.insert(times, 10, times[9])  # a duplicate at line 11
    drive, _ = _write_kitti_drive(str(tmp_path), times=times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        seqs = kitti.read_kitti_raw_drive(drive)
    msgs = " | ".join(str(x.message) for x in w)
    assert "timestamps.txt" in msgs and "duplicate" in msgs and "line 11" in msgs and "gap" in msgs
    assert [len(s) for s in seqs] == [30, 30]


def test_kitti_backwards_timestamp_is_dropped(tmp_path):
    times = np.arange(20) * 0.01
    times[7] = 0.02
    drive, vals = _write_kitti_drive(str(tmp_path), times=times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        (seq,) = kitti.read_kitti_raw_drive(drive)
    assert any("timestamps.txt, line 8: 1 sample(s) dropped" in str(x.message) for x in w)
    assert len(seq) == 19
    np.testing.assert_allclose(seq.gyro, np.delete(vals, 7, axis=0)[:, 17:20])


@pytest.mark.parametrize(
    "content, msg",
    [
        ("1 2 3\n", "line 1: expected 30 values, found 3"),
        (" ".join(["1.0"] * 29) + " abc\n", "line 1: not a number: 'abc'"),
        (" ".join(["1.0"] * 29) + " nan\n", "line 1: NaN"),
        (" ".join(["1.0"] * 12), "line 1: truncated last line"),
    ],
)
def test_kitti_malformed_data_file(tmp_path, content, msg):
    drive, _ = _write_kitti_drive(str(tmp_path), n=10)
    bad = os.path.join(drive, "oxts", "data", "0000000004.txt")
    with open(bad, "w") as f:
        f.write(content)
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(drive)
    assert "0000000004.txt" in str(e.value) and msg in str(e.value)


def test_kitti_missing_file_and_timestamp_errors(tmp_path):
    drive, _ = _write_kitti_drive(str(tmp_path), n=10)
    data = os.path.join(drive, "oxts", "data")
    # as many data files as timestamps, but 6 missing (10 is extra)
    os.rename(os.path.join(data, "0000000006.txt"), os.path.join(data, "0000000010.txt"))
    with pytest.raises(DataFormatError, match=r"0000000006\.txt: file not found"):
        kitti.read_kitti_raw_drive(drive)
    ts = os.path.join(drive, "oxts", "timestamps.txt")
    lines = open(ts).read().splitlines()
    with open(ts, "w") as f:
        f.write("\n".join(lines[:9]) + "\n" + lines[9][:15])
    with pytest.raises(DataFormatError, match=r"timestamps\.txt, line 10: truncated last line"):
        kitti.read_kitti_raw_drive(drive)
    with pytest.raises(DataFormatError, match="folder not found"):
        kitti.read_kitti_raw_drive(str(tmp_path / "nope"))


def test_kitti_odometry_mapping(tmp_path):
    assert kitti.KITTI_ODOMETRY_TO_RAW["08"] == ("2011_09_30", "0028", 1100, 5170)
    assert len(kitti.KITTI_ODOMETRY_TO_RAW) == 11
    with pytest.raises(ValueError, match="03.*2011_09_26_drive_0067.*extract"):
        kitti.load_kitti_odometry_sequence(str(tmp_path), "03")
    # seq 05 = 2011_09_30_drive_0018 frames 0-2760: with a sync timestamps file the range is by time
    drive, _ = _write_kitti_drive(str(tmp_path), n=80)
    sync = tmp_path / "2011_09_30" / "2011_09_30_drive_0018_sync" / "oxts"
    sync.mkdir(parents=True)
    ext_ts = open(os.path.join(drive, "oxts", "timestamps.txt")).read().splitlines()
    # fake sync: frame k at extract line 5 + k (only the needed endpoints matter)
    rows = [ext_ts[min(5 + k, 60)] for k in range(2761)]
    (sync / "timestamps.txt").write_text("\n".join(rows) + "\n")
    (seq,) = kitti.load_kitti_odometry_sequence(str(tmp_path), "05")
    assert len(seq) == 56 and seq.name == "kitti_05"
    np.testing.assert_allclose(seq.t[0], 0.05, atol=2e-6)


def _write_oxiod(root, folder="data1", j=1, n=50, flat=True):
    syn = os.path.join(root, "handheld", folder, "syn")
    os.makedirs(syn, exist_ok=True)
    imu = np.zeros((n, 16))
    imu[:, 0] = 1000.0 + np.arange(n) * 0.0103  # unreliable timestamps
    imu[:, 4:7] = [0.01, 0.02, -0.03]
    imu[:, 7:10] = [0.0, 0.0, -1.0] if flat else [0.0, -1.0, 0.0]
    imu[:, 13:16] = [20.0, -5.0, 40.0]
    vi = np.zeros((n, 9))
    vi[:, 0] = imu[:, 0]
    vi[:, 2:5] = np.arange(n)[:, None] * [0.01, 0.0, 0.0]
    vi[:, 5:9] = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    np.savetxt(os.path.join(syn, f"imu{j}.csv"), imu, delimiter=",", fmt="%.9f")
    np.savetxt(os.path.join(syn, f"vi{j}.csv"), vi, delimiter=",", fmt="%.9f")
    return syn


def test_oxiod_flat_still_phone_reads_plus_g_up(tmp_path):
    syn = _write_oxiod(str(tmp_path))
    s = oxiod.read_oxiod_sequence(os.path.join(syn, "imu1.csv"), os.path.join(syn, "vi1.csv"),
                                    align=False)
    np.testing.assert_allclose(s.acc, np.tile([0, 0, 9.80665], (50, 1)), atol=1e-9)
    np.testing.assert_allclose(s.t, np.arange(50) / 100.0)
    np.testing.assert_allclose(s.gyro[0], [0.01, 0.02, -0.03])
    np.testing.assert_allclose(s.rot[0], lie.so3_exp_f64(np.array([0, 0, 0.5])), atol=1e-9)
    np.testing.assert_allclose(s.pos[10], [0.1, 0, 0], atol=1e-9)
    # user acceleration adds with the same sign as gravity
    f = oxiod.oxiod_specific_force(np.array([0, 0, -1.0]), np.array([0.1, 0, 0]))
    np.testing.assert_allclose(f, [-0.980665, 0, 9.80665])


def test_oxiod_discovery_and_split(tmp_path):
    for folder, j in [("data1", 1), ("data1", 2), ("data3", 1), ("data2", 1)]:
        _write_oxiod(str(tmp_path), folder, j)
    found = oxiod.list_oxiod_sequences(str(tmp_path))
    assert found == [("data1", 1), ("data1", 2), ("data2", 1), ("data3", 1)]
    from pidio_jax.data import get_data_config, load_splits

    c = get_data_config("oxiod")
    c.root = str(tmp_path)
    c.splits.test = ("data1/imu2", "data3/imu1")
    # 50-sample recordings: short windows, so that a validation tail holds one
    c.window, c.chunk, c.val_fraction = 20, 10, 0.5
    sp = load_splits(c)
    assert sorted(s.name for s in sp["test"]) == ["handheld/data1/imu2", "handheld/data3/imu1"]
    assert [s.name for s in sp["train"]] == ["handheld/data1/imu1", "handheld/data2/imu1"]
    assert get_data_config("oxiod").splits.test == (
        "data1/imu2", "data1/imu5", "data1/imu6", "data3/imu1", "data4/imu1", "data4/imu3",
        "data5/imu1")


@pytest.mark.parametrize(
    "edit, msg",
    [
        (lambda L_: L_.__setitem__(7, ",".join(L_[7].split(",")[:15])),
         "line 8: expected 16 values, found 15"),
        (lambda L_: L_.__setitem__(3, L_[3].replace("0.010000000", "x1", 1)),
         "line 4: not a number: 'x1'"),
        (lambda L_: L_.__setitem__(5, L_[5].replace("0.010000000", "nan", 1)), "line 6: NaN"),
    ],
)
def test_oxiod_malformed_imu(tmp_path, edit, msg):
    syn = _write_oxiod(str(tmp_path))
    p = os.path.join(syn, "imu1.csv")
    lines = open(p).read().splitlines()
    edit(lines)
    open(p, "w").write("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError) as e:
        oxiod.read_oxiod_sequence(p, os.path.join(syn, "vi1.csv"))
    assert "imu1.csv" in str(e.value) and msg in str(e.value)


def test_oxiod_truncated_vi_and_missing(tmp_path):
    syn = _write_oxiod(str(tmp_path))
    p = os.path.join(syn, "vi1.csv")
    text = open(p).read()
    open(p, "w").write(text[: text.rstrip("\n").rfind(",")])
    with pytest.raises(DataFormatError, match=r"vi1\.csv, line 50: truncated last line"):
        oxiod.read_oxiod_sequence(os.path.join(syn, "imu1.csv"), p)
    with pytest.raises(DataFormatError, match=r"imu9\.csv: file not found"):
        oxiod.read_oxiod_sequence(os.path.join(syn, "imu9.csv"), p)
    with pytest.raises(DataFormatError, match=r"data7.*syn folder not found"):
        oxiod.load_oxiod(str(tmp_path), [("data7", 1)])


# --------------------------------------------------------------------------------------------
# Ground truth is validated like the IMU data


@pytest.mark.parametrize(
    "col, value, msg",
    [
        (0, 91.0, "latitude (lat) 91.0 deg is outside (-90, 90)"),
        (0, -90.5, "latitude (lat) -90.5 deg is outside (-90, 90)"),
        (0, 90.0, "latitude (lat) 90.0 deg is outside (-90, 90)"),  # Mercator y is infinite
        (1, 180.5, "longitude (lon) 180.5 deg is outside [-180, 180]"),
        (1, -200.0, "longitude (lon) -200.0 deg is outside [-180, 180]"),
        (2, "nan", "NaN or infinite value nan in column 3 (alt)"),
        (3, "nan", "NaN or infinite value nan in column 4 (roll)"),
        (4, "-inf", "NaN or infinite value -inf in column 5 (pitch)"),
        (5, "inf", "NaN or infinite value inf in column 6 (yaw)"),
    ],
)
def test_kitti_rejects_bad_truth(tmp_path, col, value, msg):
    drive, vals = _write_kitti_drive(str(tmp_path), n=10)
    row = [repr(float(x)) for x in vals[4]]
    row[col] = str(value)
    with open(os.path.join(drive, "oxts", "data", "0000000004.txt"), "w") as f:
        f.write(" ".join(row) + "\n")
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(drive)
    assert "0000000004.txt, line 1: " in str(e.value) and msg in str(e.value)
    assert e.value.line == 1 and e.value.path.endswith("0000000004.txt")


def _drop_last_timestamp(drive):
    ts = os.path.join(drive, "oxts", "timestamps.txt")
    with open(ts) as f:
        lines = f.read().splitlines()
    with open(ts, "w") as f:
        f.write("\n".join(lines[:-1]) + "\n")


def _add_data_file(drive):
    data = os.path.join(drive, "oxts", "data")
    with open(os.path.join(data, "0000000009.txt")) as f:
        text = f.read()
    with open(os.path.join(data, "0000000010.txt"), "w") as f:
        f.write(text)


@pytest.mark.parametrize(
    "edit, msg",
    [
        (_add_data_file, "10 timestamps (lines) but 11 OXTS data files in "),
        (_drop_last_timestamp, "9 timestamps (lines) but 10 OXTS data files in "),
        (lambda d: os.remove(os.path.join(d, "oxts", "data", "0000000009.txt")),
         "10 timestamps (lines) but 9 OXTS data files in "),
    ],
)
def test_kitti_timestamp_and_data_file_counts_must_match(tmp_path, edit, msg):
    drive, _ = _write_kitti_drive(str(tmp_path), n=10)
    edit(drive)
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(drive)
    text = str(e.value)
    ts, data = os.path.join(drive, "oxts", "timestamps.txt"), os.path.join(drive, "oxts", "data")
    assert text.startswith(ts + ": ") and msg + data in text
    if "9 OXTS" in msg:
        assert "first missing: 0000000009.txt" in text


@pytest.mark.parametrize(
    "quat, line, msg",
    [
        ("1e200,1e200,0,0", 50, "has norm inf and cannot be normalised"),
        ("0,0,0,nan", 7, "NaN or infinite value nan in column 9 (qw)"),
    ],
)
def test_oxiod_rejects_infinite_quaternion(tmp_path, quat, line, msg):
    syn = _write_oxiod(str(tmp_path))
    p = os.path.join(syn, "vi1.csv")
    with open(p) as f:
        lines = f.read().splitlines()
    lines[line - 1] = ",".join(lines[line - 1].split(",")[:5] + quat.split(","))
    with open(p, "w") as f:
        f.write("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError) as e:
        oxiod.read_oxiod_sequence(os.path.join(syn, "imu1.csv"), p)
    assert f"vi1.csv, line {line}: " in str(e.value) and msg in str(e.value)


# --------------------------------------------------------------------------------------------
# KITTI odometry sequences -> raw drives

# The table of the KITTI odometry devkit readme (devkit_odometry.zip, readme.txt), as printed
# there: sequence, raw drive, first and last frame of the synced raw drive.
KITTI_DEVKIT_TABLE = """
Nr.     Sequence name     Start   End
---------------------------------------
00: 2011_10_03_drive_0027 000000 004540
01: 2011_10_03_drive_0042 000000 001100
02: 2011_10_03_drive_0034 000000 004660
03: 2011_09_26_drive_0067 000000 000800
04: 2011_09_30_drive_0016 000000 000270
05: 2011_09_30_drive_0018 000000 002760
06: 2011_09_30_drive_0020 000000 001100
07: 2011_09_30_drive_0027 000000 001100
08: 2011_09_30_drive_0028 001100 005170
09: 2011_09_30_drive_0033 000000 001590
10: 2011_09_30_drive_0034 000000 001200
"""


def test_kitti_odometry_table_matches_devkit():
    rows = {}
    for line in KITTI_DEVKIT_TABLE.strip().splitlines()[2:]:
        seq, name, start, end = line.replace(":", " ").split()
        date, drive = name.split("_drive_")
        rows[seq] = (date, drive, int(start), int(end))
    assert len(rows) == 11
    assert kitti.KITTI_ODOMETRY_TO_RAW == rows


def test_kitti_odometry_no_sync_fallback_maps_frames_at_10hz(tmp_path):
    """Sequence 08 is frames 1100-5170 of 2011_09_30_drive_0028: without the synced drive's
    timestamps, frame k is taken at t0 + k / 10 s, so the samples kept span [110 s, 517 s]."""
    assert kitti.KITTI_ODOMETRY_TO_RAW["08"][2:] == (1100, 5170)
    # sparse extract around t0, frame 1100 (110 s) and frame 5170 (517 s), 10 ms steps
    times = np.concatenate([np.arange(5) * 0.01, 109.95 + np.arange(10) * 0.01,
                            516.96 + np.arange(8) * 0.01])
    drive, _ = _write_kitti_drive(str(tmp_path), drive="0028", times=times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        seqs = kitti.load_kitti_odometry_sequence(str(tmp_path), "08")
    msgs = " | ".join(str(x.message) for x in w)
    assert "2011_09_30_drive_0028_sync" in msgs and "t0 + frame / 10 s" in msgs
    # the 407 s jump between the two kept stretches splits the sequence (gap > 0.1 s)
    assert [s.name for s in seqs] == ["kitti_08_part0", "kitti_08_part1"]
    np.testing.assert_allclose(seqs[0].t, 110.0 + np.arange(5) * 0.01, atol=2e-6)
    np.testing.assert_allclose(seqs[1].t, 516.96 + np.arange(5) * 0.01, atol=2e-6)
    assert seqs[0].meta["first_line"] == 11  # line of t0 + 110.00 s in timestamps.txt
    assert seqs[0].meta["frames"] == (1100, 5170)


# --------------------------------------------------------------------------------------------
# Missing data roots


@pytest.mark.parametrize("source, env", [("kitti", "KITTI_RAW_ROOT"), ("oxiod", "OXIOD_ROOT")])
@pytest.mark.parametrize("given", [False, True])
def test_missing_data_root_raises_data_root_error(tmp_path, source, env, given):
    from pidio_jax.data import get_data_config, load_splits
    from pidio_jax.errors import DataRootError

    c = get_data_config(source)
    c.root = str(tmp_path / "no_such_root") if given else ""
    with pytest.raises(DataRootError) as e:
        load_splits(c)
    text = str(e.value)
    assert env in text and "--config.data.root=/path" in text
    if given:
        assert str(tmp_path / "no_such_root") in text and "does not exist" in text
    else:
        assert "is not set" in text


# --------------------------------------------------------------------------------------------
# Physical bounds: values no IMU or position on the planet can have are format errors


@pytest.mark.parametrize(
    "col, value, msg",
    [
        (11, "1e300", "ax (column 12) = 1e+300 m/s^2 is outside the physical bound |ax| <= 1000"),
        (16, "-1000.5", "au (column 17) = -1000.5 m/s^2 is outside"),
        (19, "-150.0", "wz (column 20) = -150.0 rad/s is outside the physical bound |wz| <= 100"),
        (2, "2e7", "alt (column 3) = 20000000.0 m is outside the physical bound |alt| <= 1e+07"),
    ],
)
def test_kitti_rejects_values_outside_physical_bounds(tmp_path, col, value, msg):
    drive, vals = _write_kitti_drive(str(tmp_path), n=10)
    row = [repr(float(x)) for x in vals[6]]
    row[col] = value
    path = os.path.join(drive, "oxts", "data", "0000000006.txt")
    with open(path, "w") as f:
        f.write(" ".join(row) + "\n")
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(drive)
    assert str(e.value).startswith(f"{path}, line 1: ") and msg in str(e.value)
    # at the bound itself the value is accepted
    row[col] = {11: "1000.0", 16: "-1000.0", 19: "-100.0", 2: "1e7"}[col]
    with open(path, "w") as f:
        f.write(" ".join(row) + "\n")
    assert len(kitti.read_kitti_raw_drive(drive)[0]) == 10


def test_kitti_oxts_file_with_a_second_line_is_an_error(tmp_path):
    drive, vals = _write_kitti_drive(str(tmp_path), n=10)
    path = os.path.join(drive, "oxts", "data", "0000000003.txt")
    with open(path, "a") as f:
        f.write(" ".join(repr(float(x)) for x in vals[4]) + "\n")
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(drive)
    assert str(e.value) == (f"{path}, line 2: an OXTS data file holds one line of 30 values; "
                            "found 2 lines")


@pytest.mark.parametrize(
    "file, line, col, value, msg",
    [
        ("imu1.csv", 9, 4, "1e300", "wx (column 5) = 1e+300 rad/s is outside the physical bound"),
        ("imu1.csv", 12, 6, "-100.5", "wz (column 7) = -100.5 rad/s is outside"),
        ("imu1.csv", 20, 10, "103.0", "ux (column 11) = 103.0 g is outside the physical bound "
         "|ux| <= 101.972 g"),
        ("vi1.csv", 30, 3, "-2e7", "position (tx ty tz, columns 3-5) has norm 2e+07 m, over the "
         "physical bound 1e+07 m"),
    ],
)
def test_oxiod_rejects_values_outside_physical_bounds(tmp_path, file, line, col, value, msg):
    syn = _write_oxiod(str(tmp_path))
    p = os.path.join(syn, file)
    with open(p) as f:
        lines = f.read().splitlines()
    parts = lines[line - 1].split(",")
    parts[col] = value
    lines[line - 1] = ",".join(parts)
    with open(p, "w") as f:
        f.write("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError) as e:
        oxiod.read_oxiod_sequence(os.path.join(syn, "imu1.csv"), os.path.join(syn, "vi1.csv"))
    assert str(e.value).startswith(f"{p}, line {line}: ") and msg in str(e.value)


def _write_euroc_rows(seq_dir, n=40):
    """A still EuRoC sequence (ASL format) with n IMU and truth rows at 200 Hz."""
    imu_dir = os.path.join(seq_dir, "mav0", "imu0")
    gt_dir = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0")
    os.makedirs(imu_dir)
    os.makedirs(gt_dir)
    t = 1403636579758555392 + 5_000_000 * np.arange(n)
    with open(os.path.join(imu_dir, "data.csv"), "w") as f:
        f.write("#timestamp [ns],w_RS_S_x,w_RS_S_y,w_RS_S_z,a_RS_S_x,a_RS_S_y,a_RS_S_z\n")
        f.writelines(f"{k},0.01,-0.02,0.03,0.1,0.2,9.81\n" for k in t)
    with open(os.path.join(gt_dir, "data.csv"), "w") as f:
        f.write("#timestamp,p_RS_R_x,p_RS_R_y,p_RS_R_z,q_RS_w,q_RS_x,q_RS_y,q_RS_z,v_RS_R_x,"
                "v_RS_R_y,v_RS_R_z,b_w_x,b_w_y,b_w_z,b_a_x,b_a_y,b_a_z\n")
        f.writelines(f"{k},4.6,-1.8,0.8,1,0,0,0,0,0,0,0,0,0,0,0,0\n" for k in t)
    return imu_dir, gt_dir


@pytest.mark.parametrize(
    "which, line, col, value, msg",
    [
        ("imu", 5, 2, "250.0", "w_RS_S_y (column 3) = 250.0 rad/s is outside the physical "
         "bound |w_RS_S_y| <= 100 rad/s"),
        ("imu", 11, 4, "1e300", "a_RS_S_x (column 5) = 1e+300 m/s^2 is outside"),
        ("gt", 7, 3, "1.5e7", "position (p_RS_R_x p_RS_R_y p_RS_R_z, columns 2-4) has norm "
         "1.5e+07 m, over the physical bound 1e+07 m"),
    ],
)
def test_euroc_rejects_values_outside_physical_bounds(tmp_path, which, line, col, value, msg):
    seq = str(tmp_path / "MH_01")
    imu_dir, gt_dir = _write_euroc_rows(seq)
    assert len(euroc.read_euroc_sequence(seq)) == 40
    p = os.path.join(imu_dir if which == "imu" else gt_dir, "data.csv")
    with open(p) as f:
        lines = f.read().splitlines()
    parts = lines[line - 1].split(",")
    parts[col] = value
    lines[line - 1] = ",".join(parts)
    with open(p, "w") as f:
        f.write("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError) as e:
        euroc.read_euroc_sequence(seq)
    assert str(e.value).startswith(f"{p}, line {line}: ") and msg in str(e.value)
