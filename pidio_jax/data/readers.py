"""Readers for the real datasets: KITTI raw (unsynced 100 Hz OXTS extract) and OxIOD.

Every format problem raises :class:`~pidio_jax.data.types.DataFormatError` naming the file and
(where one applies) the 1-based line: wrong column count, a non-number, NaN/inf, a truncated
last line, a missing file or folder. Defects real files have are repaired with a warning
naming the file and line: KITTI timestamps that go backwards or repeat (samples dropped) and
gaps (the drive is split); OxIOD Vicon dropouts (the recording is split) and the Vicon-to-IMU
frame rotation and time offset (estimated and removed).
"""

from __future__ import annotations

import datetime
import glob
import math
import os
import re
import warnings

import numpy as np

from pidio_jax import lie
from pidio_jax.constants import STANDARD_GRAVITY, UNITS
from pidio_jax.data.splits import OXIOD_HANDHELD_TEST  # noqa: F401  (re-exported)
from pidio_jax.data.types import DataFormatError, ImuSequence

EARTH_RADIUS = 6378137.0  # m, as the KITTI devkit


# --------------------------------------------------------------------------------------------
# Generic strict text parsing
# --------------------------------------------------------------------------------------------
def _read_lines(path: str) -> tuple[list[str], bool]:
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "file not found")
    with open(path, encoding="utf-8", errors="replace") as f:
        text = f.read()
    ends_with_newline = text.endswith("\n")
    lines = text.split("\n")
    if ends_with_newline:
        lines = lines[:-1]
    return lines, ends_with_newline


def parse_numeric_table(
    path: str, ncols: int, sep: str | None, names: tuple[str, ...] | None = None
) -> np.ndarray:
    """Parse a headerless numeric text table strictly.

    Args:
      path: file path.
      ncols: required number of values per line.
      sep: separator (None = any whitespace).
      names: optional column names, used in the message for a NaN or infinite value.

    Returns:
      (rows, ncols) float64 array.

    Raises:
      DataFormatError: naming the file and line for a wrong column count (a short last line
        without a final newline is reported as truncated), a non-number, NaN or inf, or an
        empty file.
    """
    lines, ends_nl = _read_lines(path)
    # strip trailing blank lines only
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise DataFormatError(path, None, "file is empty")
    rows = np.empty((len(lines), ncols))
    last = len(lines) - 1
    for i, line in enumerate(lines):
        parts = line.strip().split(sep)
        if sep is not None:
            parts = [p.strip() for p in parts]
        if len(parts) != ncols:
            if i == last and not ends_nl and len(parts) < ncols:
                raise DataFormatError(
                    path, i + 1, f"truncated last line: {len(parts)} of {ncols} values"
                )
            raise DataFormatError(path, i + 1, f"expected {ncols} values, found {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise DataFormatError(path, i + 1, f"not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in vals):
            j = next(j for j, v in enumerate(vals) if not math.isfinite(v))
            what = f"column {j + 1}" + (f" ({names[j]})" if names else "")
            raise DataFormatError(path, i + 1, f"NaN or infinite value {vals[j]!r} in {what}")
        rows[i] = vals
    return rows


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------------------------
# KITTI raw
# --------------------------------------------------------------------------------------------
# KITTI odometry sequence -> (date, drive, first frame, last frame) from the odometry devkit
# readme. Frames are indices of the 10 Hz *synced* raw drive (inclusive range).
KITTI_ODOMETRY_TO_RAW = {
    "00": ("2011_10_03", "0027", 0, 4540),
    "01": ("2011_10_03", "0042", 0, 1100),
    "02": ("2011_10_03", "0034", 0, 4660),
    "03": ("2011_09_26", "0067", 0, 800),
    "04": ("2011_09_30", "0016", 0, 270),
    "05": ("2011_09_30", "0018", 0, 2760),
    "06": ("2011_09_30", "0020", 0, 1100),
    "07": ("2011_09_30", "0027", 0, 1100),
    "08": ("2011_09_30", "0028", 1100, 5170),
    "09": ("2011_09_30", "0033", 0, 1590),
    "10": ("2011_09_30", "0034", 0, 1200),
}
KITTI_NO_EXTRACT = ("03",)  # 2011_09_26_drive_0067 was never released as an unsynced extract

#: The 30 values of a KITTI OXTS data file, in order (KITTI raw devkit dataformat.txt).
OXTS_FIELDS = ("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax",
               "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy",
               "vel_accuracy", "navstat", "numsats", "posmode", "velmode", "orimode")
_OXTS_FILE_RE = re.compile(r"^\d{10}\.txt$")

_TS_RE = re.compile(r"^(\d{4})-(\d{2})-(\d{2}) (\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?$")


def read_kitti_timestamps(path: str) -> np.ndarray:
    """Parse a KITTI ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` per line).

    Returns:
      (N,) float64 seconds since the Unix epoch (UTC assumed).
    """
    lines, ends_nl = _read_lines(path)
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise DataFormatError(path, None, "file is empty")
    out = np.empty(len(lines))
    epoch = datetime.datetime(1970, 1, 1)
    for i, line in enumerate(lines):
        m = _TS_RE.match(line.strip())
        if not m:
            last_line = i == len(lines) - 1 and not ends_nl
            what = "truncated last line" if last_line else "malformed timestamp"
            raise DataFormatError(path, i + 1, f"{what}: {line.strip()!r}")
        y, mo, d, hh, mm, ss, frac = m.groups()
        try:
            dt = datetime.datetime(int(y), int(mo), int(d), int(hh), int(mm), int(ss))
        except ValueError as e:
            raise DataFormatError(path, i + 1, f"invalid date/time {line.strip()!r}: {e}") from None
        frac = (frac or "0").ljust(9, "0")
        if i == len(lines) - 1 and not ends_nl and m.group(7) is not None and len(m.group(7)) < 9:
            raise DataFormatError(path, i + 1, f"truncated last line: {line.strip()!r}")
        out[i] = (dt - epoch).total_seconds() + int(frac) * 1e-9
    return out


def monotonic_keep(t: np.ndarray) -> np.ndarray:
    """(N,) bool: True for the samples whose timestamp is later than every earlier one.

    This keeps a sample exactly when its timestamp is later than the latest *kept* timestamp (a
    dropped sample is never later than it), so after a backward step every sample up to the
    first one past the latest kept time is dropped; duplicates (equal timestamps) are dropped
    too. ``t``: (N,) seconds (any monotone unit).
    """
    t = np.asarray(t)
    if t.size == 0:
        return np.zeros(0, bool)
    prev_max = np.concatenate([[-np.inf], np.maximum.accumulate(t)[:-1]])
    return t > prev_max


def _check_oxts_truth(path: str, row: np.ndarray) -> None:
    """Raise DataFormatError (line 1 of ``path``) for an OXTS truth the Mercator pose cannot use.

    Latitude must lie in (-90, 90) degrees (the Mercator y is infinite at the poles), longitude
    in [-180, 180] degrees; NaN/inf values (alt, roll, pitch, yaw included) are already rejected
    by :func:`parse_numeric_table`.
    """
    lat, lon = float(row[0]), float(row[1])
    if not -90.0 < lat < 90.0:
        raise DataFormatError(path, 1, f"latitude (lat) {lat!r} deg is outside (-90, 90)")
    if not -180.0 <= lon <= 180.0:
        raise DataFormatError(path, 1, f"longitude (lon) {lon!r} deg is outside [-180, 180]")


def mercator_poses(lat, lon, alt, roll, pitch, yaw, scale: float | None = None):
    """KITTI devkit pose from OXTS values (degrees for lat/lon, metres, radians for angles).

    ``scale = cos(lat0 * pi / 180)`` from the first latitude unless given;
    ``x = scale * er * lon * pi / 180``, ``y = scale * er * log(tan((90 + lat) * pi / 360))``,
    ``z = alt``; ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Returns:
      (rot (N, 3, 3), pos (N, 3), scale).
    """
    lat, lon, alt = (np.asarray(a, np.float64) for a in (lat, lon, alt))
    if scale is None:
        scale = math.cos(lat[0] * math.pi / 180.0)
    x = scale * EARTH_RADIUS * lon * math.pi / 180.0
    y = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * math.pi / 360.0))
    pos = np.stack([x, y, alt], -1)
    return lie.euler_zyx_to_matrix_f64(roll, pitch, yaw), pos, scale


def _is_sync_name(drive_dir: str) -> bool:
    return os.path.basename(os.path.normpath(drive_dir)).endswith("_sync")


def _extract_for(drive_dir: str) -> str:
    base = os.path.normpath(drive_dir)
    return re.sub(r"_sync$", "_extract", base) if base.endswith("_sync") else base


def _sync_message(drive_dir: str, step: float) -> str:
    rate = f" (median timestamp step {step:.3f} s)" if step > 0 else ""
    return (
        f"this is a 10 Hz synced KITTI drive{rate}; PI features need the 100 Hz OXTS of the "
        f"unsynced extract release: expected the folder {_extract_for(drive_dir)} (download "
        "'<date>_drive_<NNNN>_extract.zip' from the KITTI raw data page)"
    )


def read_kitti_raw_drive(
    drive_dir: str,
    *,
    gap_threshold: float = 0.1,
    name: str | None = None,
    time_range: tuple[float, float] | None = None,
) -> list[ImuSequence]:
    """Read one unsynced KITTI raw drive (``<date>_drive_<NNNN>_extract``) at 100 Hz.

    Layout: ``<drive_dir>/oxts/timestamps.txt`` and ``<drive_dir>/oxts/data/%010d.txt`` with 30
    space-separated values (lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz
    wf wl wu pos_accuracy vel_accuracy navstat numsats posmode velmode orimode).

    IMU: gyro = (wx, wy, wz) rad/s, acc = (ax, ay, az) m/s^2 (vehicle body frame x forward,
    y left, z up; specific force including gravity). Truth: Mercator pose (see
    :func:`mercator_poses`) with the scale from the drive's first latitude, position relative to
    the first sample; velocity (ve, vn, vu) in the same east-north-up axes.

    A 10 Hz synced drive (a folder named ``*_sync``, or a median timestamp step over 0.05 s)
    raises :class:`DataFormatError` saying that PI features need the 100 Hz extract and naming
    the ``*_extract`` folder expected.

    Truth is validated: a latitude outside (-90, 90) deg, a longitude outside [-180, 180] deg or
    any NaN/inf value raises :class:`DataFormatError` naming the data file and line; so does a
    number of data files (``%010d.txt``) different from the number of lines of
    ``timestamps.txt`` (the message gives both counts and both paths).

    Timestamps (real extracts have both defects, e.g. 2011_10_03_drive_0027 has 5 backward
    steps of about -50 ms): every sample whose timestamp is not later than the latest kept one
    (a duplicate, or a sample after a backward step until the clock passes the latest kept
    time again) is dropped, with one warning naming ``timestamps.txt``, the first dropped
    1-based line and the count (see :func:`monotonic_keep`); then a gap larger than
    ``gap_threshold`` seconds between kept samples splits the drive into parts (named
    ``<name>_part<k>``) with a warning naming the file.

    Args:
      drive_dir: path of the ``*_extract`` folder.
      gap_threshold: split threshold in seconds.
      name: base sequence name (default: the folder name).
      time_range: optional (t_start, t_end) in Unix seconds; only samples inside are kept.

    Returns:
      List of ImuSequence (one per gap-free part), ``t`` relative to the drive's first
      timestamp (``meta['t0_unix']``).
    """
    oxts = os.path.join(drive_dir, "oxts")
    data_dir = os.path.join(oxts, "data")
    ts_path = os.path.join(oxts, "timestamps.txt")
    if not os.path.isdir(drive_dir):
        raise DataFormatError(drive_dir, None, "KITTI drive folder not found")
    if not os.path.isdir(data_dir):
        raise DataFormatError(data_dir, None, "OXTS data folder not found")
    t = read_kitti_timestamps(ts_path)
    n = t.shape[0]
    step = float(np.median(np.diff(t))) if n > 1 else 0.0
    if _is_sync_name(drive_dir) or step > 0.05:
        raise DataFormatError(drive_dir, None, _sync_message(drive_dir, step))
    data_files = {f for f in os.listdir(data_dir) if _OXTS_FILE_RE.match(f)}
    if len(data_files) != n:
        missing = next((f"{i:010d}.txt" for i in range(n) if f"{i:010d}.txt" not in data_files),
                       None)
        raise DataFormatError(
            ts_path, None,
            f"{n} timestamps (lines) but {len(data_files)} OXTS data files in {data_dir}"
            + (f" (first missing: {missing})" if missing else ""),
        )
    vals = np.empty((n, 30))
    for i in range(n):
        path = os.path.join(data_dir, f"{i:010d}.txt")
        vals[i] = parse_numeric_table(path, 30, None, OXTS_FIELDS)[0]
        _check_oxts_truth(path, vals[i])
    name = name or os.path.basename(os.path.normpath(drive_dir))
    keep = monotonic_keep(t)
    dropped = np.nonzero(~keep)[0]
    if dropped.size:
        back = int(np.count_nonzero(np.diff(t) < 0))
        warnings.warn(
            f"{ts_path}, line {dropped[0] + 1}: {dropped.size} sample(s) dropped whose timestamp "
            f"is not later than the latest kept one ({back} backward step(s), "
            f"{int(np.count_nonzero(np.diff(t) == 0))} duplicate timestamp(s))",
            stacklevel=2,
        )
    if time_range is not None:
        keep &= (t >= time_range[0] - 1e-6) & (t <= time_range[1] + 1e-6)
    idx = np.nonzero(keep)[0]
    if idx.size < 2:
        raise DataFormatError(ts_path, None, "fewer than 2 usable samples")
    t0 = t[0]
    v = vals[idx]
    rot, pos, scale = mercator_poses(v[:, 0], v[:, 1], v[:, 2], v[:, 3], v[:, 4], v[:, 5])
    pos = pos - pos[0]
    vel = np.stack([v[:, 7], v[:, 6], v[:, 10]], -1)
    tt = t[idx] - t0
    gaps = np.nonzero(np.diff(tt) > gap_threshold)[0]
    if gaps.size:
        warnings.warn(
            f"{ts_path}: {gaps.size} timestamp gap(s) over {gap_threshold} s "
            f"(first after line {idx[gaps[0]] + 1}); splitting {name} into {gaps.size + 1} parts",
            stacklevel=2,
        )
    bounds = np.concatenate([[0], gaps + 1, [idx.size]])
    files = [ts_path, data_dir]
    seqs = []
    for k in range(bounds.size - 1):
        a, b = bounds[k], bounds[k + 1]
        if b - a < 2:
            continue
        seqs.append(
            ImuSequence(
                name=name if gaps.size == 0 else f"{name}_part{k}",
                t=tt[a:b],
                gyro=v[a:b, 17:20].copy(),
                acc=v[a:b, 11:14].copy(),
                rot=rot[a:b],
                pos=pos[a:b],
                vel=vel[a:b],
                meta={
                    "domain": "driving",
                    "source": "kitti_raw",
                    "rate_hz": 100.0,
                    "units": dict(UNITS),
                    "files": files,
                    "t0_unix": float(t0),
                    "mercator_scale": float(scale),
                    "first_line": int(idx[a] + 1),
                },
            )
        )
    return seqs


def load_kitti_odometry_sequence(
    root: str, seq: str, *, gap_threshold: float = 0.1
) -> list[ImuSequence]:
    """Read the 100 Hz extract covering a KITTI odometry sequence (00-10, not 03).

    The odometry frame range [first, last] is given in 10 Hz synced frames. It is mapped to the
    100 Hz extract by timestamp: if ``<root>/<date>/<date>_drive_<NNNN>_sync/oxts/timestamps.txt``
    exists, the synced timestamps of frames ``first`` and ``last`` bound the extract samples
    kept; otherwise frame k is taken at ``t0_extract + k / 10`` s (the synced frames are the
    10 Hz Velodyne sweeps, which start with the extract; error <= one frame) and a warning says
    so.

    Args:
      root: KITTI raw root holding the ``<date>`` folders.
      seq: odometry sequence id "00" ... "10".
      gap_threshold: see :func:`read_kitti_raw_drive`.

    Raises:
      ValueError: for an unknown id, or for "03", whose raw drive has no extract release.
      DataFormatError: naming the extract folder looked for when it is missing; when only the
        10 Hz ``*_sync`` drive is there, the message says that PI features need the 100 Hz
        extract.
    """
    seq = f"{int(seq):02d}"
    if seq not in KITTI_ODOMETRY_TO_RAW:
        raise ValueError(f"unknown KITTI odometry sequence {seq!r}; expected 00-10")
    date, drive, first, last = KITTI_ODOMETRY_TO_RAW[seq]
    if seq in KITTI_NO_EXTRACT:
        raise ValueError(
            f"KITTI odometry sequence {seq} ({date}_drive_{drive}) has no unsynced "
            "'_extract' release with 100 Hz OXTS data; it cannot be used"
        )
    extract = os.path.join(root, date, f"{date}_drive_{drive}_extract")
    sync_dir = os.path.join(root, date, f"{date}_drive_{drive}_sync")
    sync_ts = os.path.join(sync_dir, "oxts", "timestamps.txt")
    if not os.path.isdir(extract):
        if os.path.isdir(sync_dir):
            raise DataFormatError(
                extract, None,
                f"folder not found; only the 10 Hz synced drive {sync_dir} is there, but PI "
                "features need the 100 Hz OXTS of the unsynced extract release (download "
                f"'{date}_drive_{drive}_extract.zip' from the KITTI raw data page and unpack it "
                f"under {os.path.join(root, date)})",
            )
        raise DataFormatError(
            extract, None,
            f"KITTI drive folder not found (odometry sequence {seq} needs the 100 Hz extract "
            f"{date}_drive_{drive}_extract)",
        )
    if os.path.isfile(sync_ts):
        ts = read_kitti_timestamps(sync_ts)
        if last >= ts.size:
            raise DataFormatError(
                sync_ts, None, f"has {ts.size} frames; sequence {seq} needs frame {last}"
            )
        t_range = (ts[first], ts[last])
    else:
        t0 = read_kitti_timestamps(os.path.join(extract, "oxts", "timestamps.txt"))[0]
        warnings.warn(
            f"{sync_ts} not found: mapping odometry frames {first}-{last} of sequence {seq} to "
            "the extract as t0 + frame / 10 s",
            stacklevel=2,
        )
        t_range = (t0 + first / 10.0, t0 + last / 10.0)
    seqs = read_kitti_raw_drive(
        extract, gap_threshold=gap_threshold, name=f"kitti_{seq}", time_range=t_range
    )
    for s in seqs:
        s.meta.update({"odometry_sequence": seq, "frames": (first, last)})
    return seqs


# --------------------------------------------------------------------------------------------
# OxIOD
# --------------------------------------------------------------------------------------------
_OXIOD_IMU_FIELDS = ("time", "roll", "pitch", "yaw", "wx", "wy", "wz", "gx", "gy", "gz", "ux",
                     "uy", "uz", "mx", "my", "mz")
_OXIOD_VI_FIELDS = ("time", "header", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
_MIN_QUAT_NORM = 1e-3  # Vicon quaternions are unit to the printed precision; ~0 is a dropout


def oxiod_specific_force(gravity_g: np.ndarray, user_acc_g: np.ndarray) -> np.ndarray:
    """Specific force (m/s^2) from iOS CoreMotion gravity and userAcceleration (both in g).

    CoreMotion reports gravity pointing down in the device frame (a phone lying flat, screen
    up: gravity = (0, 0, -1) g) and userAcceleration with the same sign, so the accelerometer's
    specific force is ``-(gravity + userAcceleration) * STANDARD_GRAVITY`` (9.80665 m/s^2;
    +9.8 m/s^2 along +z when flat and still).
    """
    return -(np.asarray(gravity_g) + np.asarray(user_acc_g)) * STANDARD_GRAVITY


def read_oxiod_sequence(
    imu_path: str, vi_path: str, *, name: str | None = None, domain: str = "handheld"
) -> ImuSequence:
    """Read one OxIOD synchronised pair ``syn/imu<j>.csv`` + ``syn/vi<j>.csv``.

    imu (16 columns, no header): time, attitude roll pitch yaw, rotation rate xyz (rad/s),
    gravity xyz (g), user acceleration xyz (g), magnetic field xyz (uT).
    vi (9 columns): time, header, translation xyz (m), rotation quaternion x y z w.

    The syn timestamps are unreliable, so ``t = arange(N) / 100``. If the two files differ in
    length the common prefix is used (warning naming both files).

    Truth is validated: a quaternion whose norm is below ``1e-3`` (e.g. an all-zero Vicon
    dropout) or not finite cannot be normalised and raises :class:`DataFormatError` naming the
    vi file and line, as does any NaN/inf value in either file.

    Returns:
      ImuSequence with gyro = rotation rate, acc = :func:`oxiod_specific_force`, rot from the
      Vicon quaternion (world-from-body), pos = Vicon translation, vel None.
    """
    imu = parse_numeric_table(imu_path, 16, ",", _OXIOD_IMU_FIELDS)
    vi = parse_numeric_table(vi_path, 9, ",", _OXIOD_VI_FIELDS)
    with np.errstate(over="ignore"):  # a huge quaternion has norm inf: rejected below
        qnorm = np.linalg.norm(vi[:, 5:9], axis=-1)
    bad = np.nonzero(~(np.isfinite(qnorm) & (qnorm >= _MIN_QUAT_NORM)))[0]
    if bad.size:
        i = int(bad[0])
        raise DataFormatError(
            vi_path, i + 1,
            f"rotation quaternion (x y z w) {tuple(vi[i, 5:9].tolist())} has norm {qnorm[i]:.3g} "
            f"and cannot be normalised ({bad.size} such line(s))",
        )
    n = min(imu.shape[0], vi.shape[0])
    if imu.shape[0] != vi.shape[0]:
        warnings.warn(
            f"{imu_path} has {imu.shape[0]} rows but {vi_path} has {vi.shape[0]}; using {n}",
            stacklevel=2,
        )
    imu, vi = imu[:n], vi[:n]
    return ImuSequence(
        name=name or os.path.splitext(imu_path)[0],
        t=np.arange(n) / 100.0,
        gyro=imu[:, 4:7].copy(),
        acc=oxiod_specific_force(imu[:, 7:10], imu[:, 10:13]),
        rot=lie.quat_xyzw_to_matrix_f64(vi[:, 5:9]),
        pos=vi[:, 2:5].copy(),
        vel=None,
        meta={
            "domain": domain,
            "source": "oxiod",
            "rate_hz": 100.0,
            "units": {k: u for k, u in UNITS.items() if k != "vel"},  # vel is None
            "files": [imu_path, vi_path],
        },
    )


def list_oxiod_sequences(root: str, domain: str = "handheld") -> list[tuple[str, int]]:
    """(data folder, sequence number) pairs found under ``<root>/<domain>/data*/syn/imu*.csv``."""
    base = os.path.join(root, domain)
    if not os.path.isdir(base):
        raise DataFormatError(base, None, "OxIOD domain folder not found")
    out = []
    for path in glob.glob(os.path.join(base, "data*", "syn", "imu*.csv")):
        m = re.search(r"(data\d+)[/\\]syn[/\\]imu(\d+)\.csv$", path)
        if m:
            out.append((m.group(1), int(m.group(2))))
    if not out:
        raise DataFormatError(base, None, "no data*/syn/imu*.csv files found")
    return sorted(out, key=lambda x: (int(x[0][4:]), x[1]))


def load_oxiod(root: str, items, domain: str = "handheld") -> list[ImuSequence]:
    """Read the given (data folder, sequence number) pairs of an OxIOD domain.

    Raises:
      DataFormatError: naming a missing folder or file.
    """
    out = []
    for folder, j in items:
        syn = os.path.join(root, domain, folder, "syn")
        if not os.path.isdir(syn):
            raise DataFormatError(syn, None, "OxIOD syn folder not found")
        out.append(
            read_oxiod_sequence(
                os.path.join(syn, f"imu{j}.csv"),
                os.path.join(syn, f"vi{j}.csv"),
                name=f"{domain}/{folder}/imu{j}",
                domain=domain,
            )
        )
    return out
