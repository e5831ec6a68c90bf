"""Readers for the real datasets: KITTI raw (unsynced 100 Hz OXTS extract), OxIOD and EuRoC.

Every format problem raises :class:`~pidio_jax.data.types.DataFormatError` naming the file and
(where one applies) the 1-based line: wrong column count, a non-number, NaN/inf, a value outside
the physical bounds (:data:`MAX_ACC`, :data:`MAX_GYRO`, :data:`MAX_POSITION`, latitude and
longitude), a truncated last line, a missing file or folder, a line longer than
:data:`MAX_LINE_CHARS` or a file larger than :data:`MAX_FILE_BYTES` (files are read one line at
a time, :func:`iter_lines`, so neither is ever held whole). Defects real files have are
repaired with a warning naming the file and line: KITTI timestamps that go backwards or repeat
(samples dropped) and gaps (the drive is split); OxIOD Vicon dropouts (short runs of repeated
poses bridged by interpolation, zero poses and longer dropouts split the recording) and the
Vicon-to-IMU frame rotation and time offset (estimated and removed). See
``docs/datasets_defects.md``.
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
from pidio_jax.data.types import DataFormatError, ImuSequence

EARTH_RADIUS = 6378137.0  # m, as the KITTI devkit


# --------------------------------------------------------------------------------------------
# Generic strict text parsing
# --------------------------------------------------------------------------------------------
#: Longest line (characters, its newline excluded) a reader accepts: a text line of any of
#: the formats holds at most a few hundred; a longer one (a binary file, a file without line
#: breaks) is a format error, found before more of it is read.
MAX_LINE_CHARS = 64 * 1024
#: Largest file (bytes) a reader accepts: 1 GiB, about 17 h of a 100 Hz plain CSV written with
#: full float64 precision; no recording of the supported formats comes near it.
MAX_FILE_BYTES = 1 << 30


def iter_lines(path: str):
    """The lines of a text file, read one at a time with bounded memory.

    Args:
      path: the file (UTF-8; undecodable bytes are replaced; universal newlines).

    Yields:
      ``(lineno, text, ends_with_newline)``: the 1-based line number, the line without its
      newline, and whether a newline ended it (only the file's last line may lack one).

    Raises:
      DataFormatError: the file is missing, larger than :data:`MAX_FILE_BYTES`, or holds a
        line longer than :data:`MAX_LINE_CHARS` (naming the file and the line).
    """
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "file not found")
    with open(path, encoding="utf-8", errors="replace") as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_FILE_BYTES:
            raise DataFormatError(path, None, f"file is {size} bytes, larger than any recording "
                                  f"({MAX_FILE_BYTES} bytes at most)")
        lineno = 0
        while True:
            text = f.readline(MAX_LINE_CHARS + 2)
            if not text:
                return
            lineno += 1
            newline = text.endswith("\n")
            if newline:
                text = text[:-1]
            if len(text) > MAX_LINE_CHARS:
                raise DataFormatError(path, lineno, f"line longer than {MAX_LINE_CHARS} "
                                      "characters (not a text table of this format)")
            yield lineno, text, newline


def _read_lines(path: str) -> tuple[list[str], bool]:
    """All lines of a small file (:func:`iter_lines`) and whether the last one ended with a
    newline."""
    lines, ends_with_newline = [], False
    for _, text, newline in iter_lines(path):
        lines.append(text)
        ends_with_newline = newline
    return lines, ends_with_newline


class RowBuffer:
    """A growing (n, ncols) table of ``dtype`` (a doubling buffer: rows are held as packed
    numbers, never as Python objects)."""

    def __init__(self, ncols: int, dtype=np.float64):
        self.buf = np.empty((256, ncols), dtype)
        self.n = 0

    def append(self, values) -> None:
        if self.n == self.buf.shape[0]:
            grown = np.empty((2 * self.n, self.buf.shape[1]), self.buf.dtype)
            grown[: self.n] = self.buf
            self.buf = grown
        self.buf[self.n] = values
        self.n += 1

    def array(self) -> np.ndarray:
        return self.buf[: self.n].copy()


def parse_numeric_table(
    path: str, ncols: int, sep: str | None, names: tuple[str, ...] | None = None
) -> np.ndarray:
    """Parse a headerless numeric text table strictly, one line at a time
    (:func:`iter_lines`: bounded line length and file size).

    Args:
      path: file path.
      ncols: required number of values per line.
      sep: separator (None = any whitespace).
      names: optional column names, used in the message for a NaN or infinite value.

    Returns:
      (rows, ncols) float64 array.

    Raises:
      DataFormatError: naming the file and line for a wrong column count (a short last line
        without a final newline is reported as truncated), a non-number, NaN or inf, a line
        over :data:`MAX_LINE_CHARS`, a file over :data:`MAX_FILE_BYTES`, or an empty file.
    """
    rows = RowBuffer(ncols)
    blank = None  # first of the blank lines since the last row (fine only at the end)
    for lineno, line, newline in iter_lines(path):
        if not line.strip():
            blank = lineno if blank is None else blank
            continue
        if blank is not None:
            raise DataFormatError(path, blank, f"expected {ncols} values, found "
                                  f"{0 if sep is None else 1}")
        parts = line.strip().split(sep)
        if sep is not None:
            parts = [p.strip() for p in parts]
        if len(parts) != ncols:
            if not newline and len(parts) < ncols:
                raise DataFormatError(
                    path, lineno, f"truncated last line: {len(parts)} of {ncols} values"
                )
            raise DataFormatError(path, lineno, f"expected {ncols} values, found {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise DataFormatError(path, lineno, f"not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in vals):
            j = next(j for j, v in enumerate(vals) if not math.isfinite(v))
            what = f"column {j + 1}" + (f" ({names[j]})" if names else "")
            raise DataFormatError(path, lineno, f"NaN or infinite value {vals[j]!r} in {what}")
        rows.append(vals)
    if not rows.n:
        raise DataFormatError(path, None, "file is empty")
    return rows.array()


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


#: Physical bounds of the values the readers accept (larger magnitudes are format errors):
#: acceleration (m/s^2, per axis), angular rate (rad/s, per axis), position norm (m; the Earth's
#: radius is 6.4e6 m).
MAX_ACC = 1000.0
MAX_GYRO = 100.0
MAX_POSITION = 1e7


def check_bounds(
    path: str,
    values: np.ndarray,
    columns,
    limit: float,
    names: tuple[str, ...],
    *,
    unit: str,
    norm: bool = False,
    column_offset: int = 0,
    first_line: int = 1,
) -> None:
    """Raise :class:`DataFormatError` for the first row of a table outside a physical bound.

    Args:
      path: the file the table was read from.
      values: (N, C) table; row i is line ``first_line + i`` of the file.
      columns: indices of the checked columns of ``values``.
      limit: bound on each value's magnitude (or, with ``norm``, on the columns' norm), in
        ``unit``.
      names: names of the file's columns (file column ``c + column_offset + 1`` is
        ``names[c + column_offset]``).
      unit: unit of the bound, for the message.
      norm: bound the Euclidean norm of the columns together (positions) instead of each value.
      column_offset: file columns before ``values``' first column.
      first_line: 1-based file line of row 0.
    """
    cols = list(columns)
    x = np.abs(values[:, cols])
    if norm:
        with np.errstate(over="ignore"):
            x = np.linalg.norm(x, axis=-1)[:, None]
    over = np.nonzero((x > limit).any(-1))[0]
    if not over.size:
        return
    i = int(over[0])
    if norm:
        c0, c1 = cols[0] + column_offset, cols[-1] + column_offset
        raise DataFormatError(
            path, first_line + i,
            f"position ({' '.join(names[c0:c1 + 1])}, columns {c0 + 1}-{c1 + 1}) has norm "
            f"{float(x[i, 0]):.6g} {unit}, over the physical bound {limit:g} {unit}")
    c = cols[int(np.argmax(x[i] > limit))]
    name = names[c + column_offset]
    raise DataFormatError(
        path, first_line + i,
        f"{name} (column {c + column_offset + 1}) = {float(values[i, c])!r} {unit} is outside "
        f"the physical bound |{name}| <= {limit:g} {unit}")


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

    Values are validated (:func:`read_oxts_file`): a data file of more than one line, a
    latitude outside (-90, 90) deg, a longitude outside [-180, 180] deg, an altitude over
    ``MAX_POSITION`` m, an acceleration over ``MAX_ACC`` m/s^2, an angular rate over
    ``MAX_GYRO`` rad/s or any NaN/inf value raises :class:`DataFormatError` naming the data
    file, line and column; so does a number of data files (``%010d.txt``) different from the
    number of lines of ``timestamps.txt`` (the message gives both counts and both paths).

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
    t, vals, ts_path, data_dir = _read_kitti_oxts(drive_dir)
    name = name or os.path.basename(os.path.normpath(drive_dir))
    keep = _kitti_keep(t, ts_path)
    if time_range is not None:
        keep &= (t >= time_range[0] - 1e-6) & (t <= time_range[1] + 1e-6)
    idx = np.nonzero(keep)[0]
    if idx.size < 2:
        raise DataFormatError(ts_path, None, "fewer than 2 usable samples")
    return _kitti_parts(t, vals, idx, name, gap_threshold, ts_path, data_dir)


def _kitti_parts(t, vals, idx, name, gap_threshold, ts_path, data_dir) -> list[ImuSequence]:
    """The gap-free parts of the kept samples ``idx`` of a drive (see
    :func:`read_kitti_raw_drive`), with the Mercator truth."""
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
            stacklevel=3,
        )
    bounds = np.concatenate([[0], gaps + 1, [idx.size]])
    meta = {"domain": "driving", "source": "kitti_raw", "rate_hz": 100.0,
            "files": [ts_path, data_dir], "t0_unix": float(t0), "mercator_scale": float(scale)}
    return [
        ImuSequence(
            name=name if gaps.size == 0 else f"{name}_part{k}",
            t=tt[a:b], gyro=v[a:b, 17:20].copy(), acc=v[a:b, 11:14].copy(),
            rot=rot[a:b], pos=pos[a:b], vel=vel[a:b],
            meta={**meta, "units": dict(UNITS), "first_line": int(idx[a] + 1)},
        )
        for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True))
        if b - a >= 2
    ]


def _read_kitti_oxts(drive_dir: str) -> tuple[np.ndarray, np.ndarray, str, str]:
    """The timestamps (N,) s and OXTS values (N, 30) of an extract drive, checked.

    Returns:
      (t, vals, timestamps.txt path, data folder path).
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
        vals[i] = read_oxts_file(os.path.join(data_dir, f"{i:010d}.txt"))
    return t, vals, ts_path, data_dir


def read_oxts_file(path: str) -> np.ndarray:
    """The 30 values (30,) of one KITTI OXTS data file (one line; see :data:`OXTS_FIELDS`).

    Raises:
      DataFormatError: naming the file and line for a malformed value, a second line, a
        latitude or longitude off the planet, an altitude over ``MAX_POSITION`` m, an
        acceleration over ``MAX_ACC`` m/s^2 or an angular rate over ``MAX_GYRO`` rad/s.
    """
    rows = parse_numeric_table(path, 30, None, OXTS_FIELDS)
    if rows.shape[0] != 1:
        raise DataFormatError(path, 2, f"an OXTS data file holds one line of 30 values; found "
                              f"{rows.shape[0]} lines")
    _check_oxts_truth(path, rows[0])
    check_bounds(path, rows, [2], MAX_POSITION, OXTS_FIELDS, unit="m")
    check_bounds(path, rows, range(11, 17), MAX_ACC, OXTS_FIELDS, unit="m/s^2")
    check_bounds(path, rows, range(17, 23), MAX_GYRO, OXTS_FIELDS, unit="rad/s")
    return rows[0]


def _kitti_keep(t: np.ndarray, ts_path: str) -> np.ndarray:
    """:func:`monotonic_keep` of the timestamps, with one warning naming the first dropped line
    and the counts."""
    keep = monotonic_keep(t)
    dropped = np.nonzero(~keep)[0]
    if dropped.size:
        back = int(np.count_nonzero(np.diff(t) < 0))
        warnings.warn(
            f"{ts_path}, line {dropped[0] + 1}: {dropped.size} sample(s) dropped whose timestamp "
            f"is not later than the latest kept one ({back} backward step(s), "
            f"{int(np.count_nonzero(np.diff(t) == 0))} duplicate timestamp(s))",
            stacklevel=3,
        )
    return keep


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
      ConfigError: for an unknown id (a ``ValueError`` naming ``data.splits``).
      ValueError: for "03", whose raw drive has no extract release.
      DataFormatError: naming the extract folder looked for when it is missing; when only the
        10 Hz ``*_sync`` drive is there, the message says that PI features need the 100 Hz
        extract.
    """
    from pidio_jax.errors import ConfigError

    try:
        seq = f"{int(seq):02d}"
    except (TypeError, ValueError):
        seq = None if seq is None else str(seq)
    if seq not in KITTI_ODOMETRY_TO_RAW:
        raise ConfigError(f"config field data.splits: {seq!r} is not a KITTI odometry sequence "
                          "(expected 00-10)")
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
#: The columns of an OxIOD ``imuN.csv``.
OXIOD_IMU_FIELDS = _OXIOD_IMU_FIELDS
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


#: Median gyro-vs-Vicon rate residual (rad/s) above which the alignment warns (real handheld
#: recordings: 0.5-0.6 rad/s unaligned, 0.06-0.1 rad/s aligned).
OXIOD_RESIDUAL_WARN = 0.2
#: Lags searched by :func:`estimate_vicon_alignment`, in samples either side (100 ms at 100 Hz;
#: the offsets measured on real files are up to about 40 ms).
OXIOD_MAX_LAG = 10
_MIN_SPREAD = 0.05  # rad/s: rms Vicon rate along its 2nd principal axis needed for a fit


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the True runs of a (N,) bool array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


def _line_ranges(runs: list[tuple[int, int]], limit: int = 5) -> str:
    """'lines 13-15, 40' (1-based) for 0-based [start, stop) row ranges."""
    parts = [f"{a + 1}" if b - a == 1 else f"{a + 1}-{b}" for a, b in runs[:limit]]
    more = f" and {len(runs) - limit} more" if len(runs) > limit else ""
    return ("line " if len(runs) == 1 and runs[0][1] - runs[0][0] == 1 else "lines ") + (
        ", ".join(parts) + more)


def _vicon_zero_rows(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: vi rows with a zero quaternion, or an all-zero translation away from the
    origin (see :func:`vicon_dropouts`)."""
    trans = vi[:, 2:5]
    bad = np.linalg.norm(vi[:, 5:9], axis=-1) < _MIN_QUAT_NORM
    for a, b in _runs(np.all(trans == 0.0, axis=-1)):
        # a run of exact zeros is a dropout when the pose jumps there: the rows around it are
        # more than 1 cm from the origin (a recording may start at the origin)
        around = [trans[i] for i in (a - 1, b) if 0 <= i < len(trans)]
        if around and all(np.linalg.norm(x) > 0.01 for x in around):
            bad[a:b] = True
    return bad


def _vicon_repeated_rows(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: vi rows whose pose (translation and quaternion) equals the previous row's."""
    pose = vi[:, 2:9]
    rep = np.zeros(len(vi), bool)
    rep[1:] = np.all(pose[1:] == pose[:-1], axis=-1)
    return rep


def vicon_dropouts(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of an OxIOD vi table (N, 9) that are Vicon tracking losses.

    A dropout row has a quaternion of norm below 1e-3 (Vicon writes zeros), an all-zero
    translation with the rows around it more than 1 cm from the origin, or a pose (translation
    and quaternion, 7 values) exactly equal to the previous row's (Vicon repeats its last pose
    while it has lost the object; a tracked object's pose changes in the printed digits every
    frame).
    """
    return _vicon_zero_rows(vi) | _vicon_repeated_rows(vi)


def bridgeable_dropouts(
    vi: np.ndarray, *, max_bridge_s: float = 0.2, rate_hz: float = 100.0
) -> list[tuple[int, int]]:
    """The Vicon dropouts of an OxIOD vi table (N, 9) that can be bridged by interpolation.

    A dropout (a run of rows flagged by :func:`vicon_dropouts`) is bridged when all its rows
    repeat the last tracked pose (no zero pose among them), it lasts at most ``max_bridge_s``
    seconds (``rows / rate_hz``) and a tracked row follows it (the row before it is the last
    tracked pose).

    Returns:
      [start, stop) 0-based row ranges.
    """
    zero, drop = _vicon_zero_rows(vi), vicon_dropouts(vi)
    most = int(math.floor(max_bridge_s * rate_hz + 1e-9))
    return [(a, b) for a, b in _runs(drop)
            if a > 0 and b < len(vi) and b - a <= most and not zero[a:b].any()]


def bridge_poses(
    rot: np.ndarray, pos: np.ndarray, runs: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate poses over the rows ``[a, b)`` of each run from the tracked rows a-1 and b.

    Row ``r`` gets ``u = (r - a + 1) / (b - a + 1)``, the rotation ``R_{a-1} Exp(u Log(R_{a-1}^T
    R_b))`` (slerp) and the position ``p_{a-1} + u (p_b - p_{a-1})``.

    Args:
      rot: (N, 3, 3) world-from-object rotations; pos: (N, 3) m.
      runs: [start, stop) row ranges with ``start >= 1`` and ``stop < N``.

    Returns:
      (rot, pos) copies with the runs' rows replaced.
    """
    rot, pos = np.array(rot, np.float64), np.array(pos, np.float64)
    for a, b in runs:
        u = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
        rel = lie.so3_log_f64(rot[a - 1].T @ rot[b])
        rot[a:b] = rot[a - 1] @ lie.so3_exp_f64(u[:, None] * rel[None])
        pos[a:b] = pos[a - 1] + u[:, None] * (pos[b] - pos[a - 1])
    return rot, pos


def _wahba(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimising sum |a_k - R b_k|^2 for (K, 3) vectors (Kabsch, SVD)."""
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def estimate_vicon_alignment(
    gyro: np.ndarray,
    rot_vicon: np.ndarray,
    good: np.ndarray | None = None,
    *,
    rate_hz: float = 100.0,
    max_lag: int = OXIOD_MAX_LAG,
) -> dict:
    """Constant IMU-to-Vicon-object rotation and time offset, from the angular rates.

    Model: the Vicon pose of IMU sample k is row ``k + lag`` and the IMU frame is rotated from
    the Vicon object frame by a constant ``R_vi``: ``R_wi(k) = R_wv(k + lag) R_vi``, so the gyro
    reads ``gyro_k = R_vi^T w_v(k + lag)`` with ``w_v(j) = so3_log(R_wv(j-1)^T R_wv(j+1)) *
    rate_hz / 2`` the object-frame rate implied by the Vicon orientations (central difference).
    For every lag in ``[-max_lag, max_lag]`` the least-squares rotation (Wahba's problem, solved
    by SVD) is fitted to the rate pairs; the lag with the smallest mean squared residual wins.

    Args:
      gyro: (N, 3) rad/s.
      rot_vicon: (M, 3, 3) world-from-object Vicon rotations, one per IMU period.
      good: optional (M,) bool, False for Vicon dropout rows (excluded from the fit).
      rate_hz: sample rate of both streams, Hz.
      max_lag: lags searched either side, samples.

    Returns:
      dict with ``rot_vicon_imu`` (3, 3) ndarray R_vi, ``angle_deg`` (its rotation angle),
      ``lag_samples`` (int), ``time_offset_s`` (lag / rate_hz: the Vicon rows are late by this),
      ``rate_residual_rad_s`` (median |gyro - R_vi^T w_v| at the chosen lag, rad/s),
      ``rate_residual_unaligned_rad_s`` (same with R_vi = I and lag 0), ``pairs`` (rate pairs
      used) and ``aligned`` (False when the Vicon rates do not span two axes, in which case
      R_vi = I, lag 0 and ``reason`` says why).
    """
    gyro = np.asarray(gyro, np.float64)
    m = rot_vicon.shape[0]
    good = np.ones(m, bool) if good is None else np.asarray(good, bool)
    w_v = np.zeros((m, 3))
    ok = np.zeros(m, bool)
    if m >= 3:
        rel = np.einsum("nji,njk->nik", rot_vicon[:-2], rot_vicon[2:])
        w_v[1:-1] = lie.so3_log_f64(rel) * (rate_hz / 2.0)
        ok[1:-1] = good[:-2] & good[1:-1] & good[2:]
    n = gyro.shape[0]

    def pairs(lag):
        k = np.arange(max(0, -lag), min(n, m - lag))
        k = k[ok[k + lag]]
        return gyro[k], w_v[k + lag]

    g0, v0 = pairs(0)
    unaligned = float(np.median(np.linalg.norm(g0 - v0, axis=-1))) if len(g0) else float("nan")
    out = {"rot_vicon_imu": np.eye(3), "angle_deg": 0.0, "lag_samples": 0, "time_offset_s": 0.0,
           "rate_residual_rad_s": unaligned, "rate_residual_unaligned_rad_s": unaligned,
           "pairs": int(len(g0)), "aligned": False}
    spread = np.sqrt(np.linalg.eigvalsh(v0.T @ v0 / max(len(v0), 1))) if len(v0) else np.zeros(3)
    if len(v0) < 10 or spread[1] < _MIN_SPREAD:
        out["reason"] = (f"the Vicon rotation rates do not span two axes (rms {spread[1]:.3g} "
                         f"rad/s along the second; {_MIN_SPREAD} needed) over {len(v0)} pairs")
        return out
    best = None
    for lag in range(-max_lag, max_lag + 1):
        g, v = pairs(lag)
        if len(g) < 10:
            continue
        r_iv = _wahba(g, v)
        res = np.linalg.norm(g - v @ r_iv.T, axis=-1)
        mse = float(np.mean(res**2))
        if best is None or mse < best[0]:
            best = (mse, lag, r_iv, float(np.median(res)), len(g))
    _, lag, r_iv, med, count = best
    r_vi = r_iv.T
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r_vi) - 1.0) / 2.0))))
    out.update(rot_vicon_imu=r_vi, angle_deg=angle, lag_samples=int(lag),
               time_offset_s=lag / rate_hz, rate_residual_rad_s=med, pairs=int(count),
               aligned=True)
    return out


def _read_oxiod_tables(imu_path: str, vi_path: str) -> tuple[np.ndarray, np.ndarray]:
    """The parsed, bounds-checked imu (N, 16) and vi (N, 9) tables, cut to a common length."""
    imu = parse_numeric_table(imu_path, 16, ",", _OXIOD_IMU_FIELDS)
    vi = parse_numeric_table(vi_path, 9, ",", _OXIOD_VI_FIELDS)
    check_bounds(imu_path, imu, range(4, 7), MAX_GYRO, _OXIOD_IMU_FIELDS, unit="rad/s")
    check_bounds(imu_path, imu, range(7, 13), MAX_ACC / STANDARD_GRAVITY, _OXIOD_IMU_FIELDS,
                 unit="g")
    check_bounds(vi_path, vi, range(2, 5), MAX_POSITION, _OXIOD_VI_FIELDS, unit="m", norm=True)
    with np.errstate(over="ignore"):  # a huge quaternion has norm inf: rejected below
        qnorm = np.linalg.norm(vi[:, 5:9], axis=-1)
    bad = np.nonzero(~np.isfinite(qnorm))[0]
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
            stacklevel=3,
        )
    return imu[:n], vi[:n]


def _vicon_truth(
    vi_path: str, vi: np.ndarray, name: str, max_bridge_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vicon rotations (N, 3, 3) and positions (N, 3), dropouts bridged where they can be.

    Returns:
      (rot_v, pos_v, good, tracked): ``good`` (N,) marks the rows usable as truth (tracked or
      bridged), ``tracked`` the rows Vicon tracked (not a dropout).
    """
    drop = vicon_dropouts(vi)
    runs = bridgeable_dropouts(vi, max_bridge_s=max_bridge_s) if max_bridge_s > 0 else []
    quat = vi[:, 5:9].copy()
    quat[drop] = [0.0, 0.0, 0.0, 1.0]  # placeholders keep the arrays dense (bridged or unused)
    rot_v, pos_v = bridge_poses(lie.quat_xyzw_to_matrix_f64(quat), vi[:, 2:5], runs)
    good = ~drop
    for a, b in runs:
        good[a:b] = True
    if runs:
        frames = sum(b - a for a, b in runs)
        longest = max(b - a for a, b in runs)
        warnings.warn(
            f"{vi_path}, {_line_ranges(runs)}: {frames} repeated Vicon pose(s) in {len(runs)} "
            f"dropout(s) of at most {max_bridge_s:g} s bridged by interpolating the pose "
            f"(slerp rotation, linear position); longest {longest / 100.0:.2f} s",
            stacklevel=3,
        )
    if not good.all():
        warnings.warn(
            f"{vi_path}, {_line_ranges(_runs(~good))}: Vicon dropout (zero pose, or repeated "
            f"pose over {max_bridge_s:g} s), {int((~good).sum())} line(s) removed; {name} is "
            "split there",
            stacklevel=3,
        )
    return rot_v, pos_v, good, ~drop


def _oxiod_alignment(imu_path, vi_path, gyro, rot_v, tracked, align) -> dict:
    """The Vicon-to-IMU alignment estimate (see :func:`estimate_vicon_alignment`), fitted on the
    tracked rows only, with the warning when it cannot be fitted."""
    if not align:
        return {"aligned": False, "reason": "turned off (align=False)"}
    est = estimate_vicon_alignment(gyro, rot_v, tracked)
    if not est["aligned"]:
        warnings.warn(f"{vi_path}: Vicon-to-IMU alignment skipped: {est['reason']}",
                      stacklevel=3)
    elif est["rate_residual_rad_s"] > OXIOD_RESIDUAL_WARN:
        warnings.warn(
            f"{imu_path} / {vi_path}: after the Vicon-to-IMU alignment (rotation "
            f"{est['angle_deg']:.1f} deg, offset {est['time_offset_s'] * 1e3:.0f} ms) the median "
            f"gyro-vs-Vicon rate residual is {est['rate_residual_rad_s']:.3f} rad/s (over "
            f"{OXIOD_RESIDUAL_WARN}); the truth may not match the IMU",
            stacklevel=3,
        )
    return est


def _imu_frame_truth(est, rot_v, pos_v, good):
    """The Vicon truth on the IMU's rows and in its frame: for IMU row k, ``rot = R_wv(k + lag)
    R_vi`` and ``pos = p(k + lag)``.

    Returns:
      (rot (N, 3, 3), pos (N, 3), valid (N,) bool: the Vicon row is inside the file and usable,
      j (N,) the Vicon row used, clipped to the file).
    """
    n = rot_v.shape[0]
    lag = int(est.get("lag_samples", 0))
    r_vi = np.asarray(est.get("rot_vicon_imu", np.eye(3)))
    j = np.arange(n) + lag
    valid = (j >= 0) & (j < n)
    valid[valid] &= good[j[valid]]
    j = np.clip(j, 0, n - 1)
    return rot_v[j] @ r_vi, pos_v[j], valid, j


def read_oxiod_recording(
    imu_path: str,
    vi_path: str,
    *,
    name: str | None = None,
    domain: str = "handheld",
    align: bool = True,
    max_bridge_s: float = 0.2,
) -> list[ImuSequence]:
    """Read one OxIOD synchronised pair ``syn/imu<j>.csv`` + ``syn/vi<j>.csv``, repaired.

    imu (16 columns, no header): time, attitude roll pitch yaw, rotation rate xyz (rad/s),
    gravity xyz (g), user acceleration xyz (g), magnetic field xyz (uT).
    vi (9 columns): time, header (Vicon frame counter), translation xyz (m), rotation
    quaternion x y z w.

    The syn timestamps are unreliable, so the IMU time base is ``t = k / 100`` s for row k. If
    the two files differ in length the common prefix is used (warning naming both files).

    Repairs (each with one warning naming the file and lines):

    * Vicon dropouts (:func:`vicon_dropouts`): a run of repeated poses of at most
      ``max_bridge_s`` seconds (:func:`bridgeable_dropouts`) is bridged by slerp and linear
      interpolation (:func:`bridge_poses`); zero poses and longer dropouts are removed and split
      the recording into parts ``<name>_part<k>`` (parts under 2 samples are dropped).
    * ``align=True`` (default): the constant rotation between the phone's IMU frame and the
      Vicon object frame and the time offset between the streams are estimated from the angular
      rates of the tracked rows (:func:`estimate_vicon_alignment`), and the truth is expressed
      in the IMU frame on the IMU's time base: for IMU row k, ``rot = R_wv(k + lag) R_vi`` and
      ``pos = p(k + lag)`` (the Vicon object origin; no lever arm). IMU rows whose Vicon row is
      outside the file or removed are dropped. The estimate, the residual and the mean
      world-frame specific force are in ``meta["vicon_alignment"]``; a median rate residual
      over ``OXIOD_RESIDUAL_WARN`` rad/s, or too little rotation to fit, warns.
      ``align=False`` keeps the Vicon frame and rows as they are (``rot = R_wv(k)``).

    Args:
      imu_path, vi_path: the two files.
      name: sequence name (default: ``imu_path`` without its extension).
      domain: the OxIOD domain (``meta["domain"]``).
      align: estimate and remove the Vicon-to-IMU rotation and time offset.
      max_bridge_s: longest Vicon dropout bridged, seconds (0 bridges none).

    Raises:
      DataFormatError: naming the file and line for a malformed value (NaN/inf included), a
        value outside the physical bounds (:func:`check_bounds`), an infinite-norm quaternion,
        or when no usable sample is left.

    Returns:
      list of ImuSequence (one per part) with gyro = rotation rate,
      acc = :func:`oxiod_specific_force`, rot world-from-IMU (world z up), pos (m), vel None;
      ``meta["vi_lines"]`` holds the first and last 1-based vi line of each part.
    """
    imu, vi = _read_oxiod_tables(imu_path, vi_path)
    k = np.arange(imu.shape[0])
    name = name or os.path.splitext(imu_path)[0]
    rot_v, pos_v, good, tracked = _vicon_truth(vi_path, vi, name, max_bridge_s)
    gyro = imu[:, 4:7].copy()
    acc = oxiod_specific_force(imu[:, 7:10], imu[:, 10:13])
    est = _oxiod_alignment(imu_path, vi_path, gyro, rot_v, tracked, align)
    rot, pos, valid, j = _imu_frame_truth(est, rot_v, pos_v, good)
    meta_align = {key: (v.tolist() if isinstance(v, np.ndarray) else v) for key, v in est.items()}
    if valid.any():
        f_world = np.einsum("nij,nj->ni", rot[valid], acc[valid]).mean(0)
        meta_align["mean_world_specific_force"] = f_world.tolist()
    runs = [(a, b) for a, b in _runs(valid) if b - a >= 2]
    if not runs:
        raise DataFormatError(vi_path, None, "no usable sample left (Vicon dropouts)")
    meta = {"domain": domain, "source": "oxiod", "rate_hz": 100.0,
            "units": {u: v for u, v in UNITS.items() if u != "vel"},  # vel is None
            "files": [imu_path, vi_path], "vicon_alignment": meta_align}
    return [
        ImuSequence(
            name=name if len(runs) == 1 else f"{name}_part{p}",
            t=k[a:b] / 100.0, gyro=gyro[a:b], acc=acc[a:b], rot=rot[a:b],
            pos=pos[a:b].copy(), vel=None,
            meta={**meta, "units": dict(meta["units"]),
                  "vi_lines": (int(j[a]) + 1, int(j[b - 1]) + 1),
                  "vicon_bridged": int(np.count_nonzero(~tracked[j[a:b]]))},
        )
        for p, (a, b) in enumerate(runs)
    ]


def read_oxiod_sequence(
    imu_path: str,
    vi_path: str,
    *,
    name: str | None = None,
    domain: str = "handheld",
    align: bool = True,
    max_bridge_s: float = 0.2,
) -> ImuSequence:
    """:func:`read_oxiod_recording` for a recording that stays in one piece.

    Raises:
      DataFormatError: naming the vi file when Vicon dropouts split the recording into several
        parts (use :func:`read_oxiod_recording` or :func:`load_oxiod` to get the parts).
    """
    parts = read_oxiod_recording(imu_path, vi_path, name=name, domain=domain, align=align,
                                 max_bridge_s=max_bridge_s)
    if len(parts) > 1:
        raise DataFormatError(
            vi_path, parts[0].meta["vi_lines"][1] + 1,
            f"Vicon dropouts split this recording into {len(parts)} parts; read it with "
            "read_oxiod_recording",
        )
    return parts[0]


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


def load_oxiod(
    root: str, items, domain: str = "handheld", *, align: bool = True,
    max_bridge_s: float = 0.2,
) -> list[ImuSequence]:
    """Read the given (data folder, sequence number) pairs of an OxIOD domain.

    Each recording is read by :func:`read_oxiod_recording` (Vicon dropouts up to
    ``max_bridge_s`` seconds are bridged, longer ones split it into parts; ``align`` turns the
    Vicon-to-IMU alignment on or off).

    Raises:
      DataFormatError: naming a missing folder or file.
    """
    out = []
    for folder, j in items:
        syn = os.path.join(root, domain, folder, "syn")
        if not os.path.isdir(syn):
            raise DataFormatError(syn, None, "OxIOD syn folder not found")
        out += read_oxiod_recording(
            os.path.join(syn, f"imu{j}.csv"),
            os.path.join(syn, f"vi{j}.csv"),
            name=f"{domain}/{folder}/imu{j}",
            domain=domain,
            align=align,
            max_bridge_s=max_bridge_s,
        )
    return out


# --------------------------------------------------------------------------------------------
# EuRoC MAV (ASL format)
# --------------------------------------------------------------------------------------------
_EUROC_IMU_FIELDS = ("timestamp", "w_RS_S_x", "w_RS_S_y", "w_RS_S_z", "a_RS_S_x", "a_RS_S_y",
                     "a_RS_S_z")
_EUROC_GT_FIELDS = ("timestamp", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x",
                    "q_RS_y", "q_RS_z", "v_RS_R_x", "v_RS_R_y", "v_RS_R_z", "b_w_RS_S_x",
                    "b_w_RS_S_y", "b_w_RS_S_z", "b_a_RS_S_x", "b_a_RS_S_y", "b_a_RS_S_z")
#: Largest ground-truth step (s) the EuRoC reader interpolates across (the truth is 200 Hz).
EUROC_MAX_TRUTH_GAP = 0.05


def parse_asl_csv(path: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """Parse an ASL ``data.csv``: ``#``-comment header line(s), then comma-separated rows whose
    first value is an integer nanosecond timestamp; read one line at a time
    (:func:`iter_lines`: bounded line length and file size).

    Args:
      path: file path.
      names: the column names (their number is the required column count; used in messages).

    Returns:
      (timestamps (N,) int64 ns, values (N, len(names) - 1) float64, header line count); data
      row i is line ``i + header + 1`` of the file.

    Raises:
      DataFormatError: naming the file and 1-based line for a wrong column count (a short
        last line without a final newline is reported as truncated), a timestamp that is not an
        integer, a non-number, NaN or inf, a line over :data:`MAX_LINE_CHARS`, a file over
        :data:`MAX_FILE_BYTES`; or an empty file.
    """
    ncols = len(names)
    ts, vals = RowBuffer(1, np.int64), RowBuffer(ncols - 1)
    head = 0
    blank = None  # first of the blank lines since the last data row (fine only at the end)
    for ln, line, newline in iter_lines(path):
        if not vals.n and (line.lstrip().startswith("#") or not line.strip()):
            head += 1
            continue
        if not line.strip():
            blank = ln if blank is None else blank
            continue
        if blank is not None:
            raise DataFormatError(path, blank, f"expected {ncols} values, found 1")
        parts = [p.strip() for p in line.strip().split(",")]
        if len(parts) != ncols:
            if not newline and len(parts) < ncols:
                raise DataFormatError(path, ln, f"truncated last line: {len(parts)} of {ncols} "
                                      "values")
            raise DataFormatError(path, ln, f"expected {ncols} values, found {len(parts)}")
        try:
            stamp = int(parts[0])
        except ValueError:
            raise DataFormatError(
                path, ln, f"timestamp {parts[0]!r} is not an integer (nanoseconds)") from None
        if not -(2**63) <= stamp < 2**63:
            raise DataFormatError(path, ln, f"timestamp {parts[0]!r} does not fit 64 bits")
        try:
            v = [float(p) for p in parts[1:]]
        except ValueError:
            bad = next(p for p in parts[1:] if not _is_float(p))
            raise DataFormatError(path, ln, f"not a number: {bad!r}") from None
        if not all(math.isfinite(x) for x in v):
            j = next(j for j, x in enumerate(v) if not math.isfinite(x))
            raise DataFormatError(path, ln, f"NaN or infinite value {v[j]!r} in column {j + 2} "
                                  f"({names[j + 1]})")
        ts.append(stamp)
        vals.append(v)
    if not vals.n:
        raise DataFormatError(path, None, "no data rows")
    return ts.array()[:, 0], vals.array(), head


def _check_euroc_bounds(imu_path, imu, head, gt_path, gt, ghead) -> None:
    """Physical bounds (:func:`check_bounds`) of the EuRoC IMU rates and accelerations and the
    ground-truth positions."""
    kw = {"column_offset": 1}
    check_bounds(imu_path, imu, range(0, 3), MAX_GYRO, _EUROC_IMU_FIELDS, unit="rad/s",
                 first_line=head + 1, **kw)
    check_bounds(imu_path, imu, range(3, 6), MAX_ACC, _EUROC_IMU_FIELDS, unit="m/s^2",
                 first_line=head + 1, **kw)
    check_bounds(gt_path, gt, range(0, 3), MAX_POSITION, _EUROC_GT_FIELDS, unit="m", norm=True,
                 first_line=ghead + 1, **kw)


def read_euroc_sequence(seq_dir: str, *, name: str | None = None) -> ImuSequence:
    """Read one EuRoC MAV sequence in the ASL format, truth interpolated to the IMU instants.

    Layout: ``<seq_dir>/mav0/imu0/data.csv`` (header line, then ``timestamp [ns], w_RS_S_x
    w_RS_S_y w_RS_S_z [rad/s], a_RS_S_x a_RS_S_y a_RS_S_z [m/s^2]`` at 200 Hz) and
    ``<seq_dir>/mav0/state_groundtruth_estimate0/data.csv`` (``timestamp [ns], p_RS_R xyz [m],
    q_RS w x y z, v_RS_R xyz [m/s], b_w_RS_S xyz [rad/s], b_a_RS_S xyz [m/s^2]``); S is the IMU
    (body) frame, R the gravity-aligned world frame (z up).

    IMU timestamps that are not later than the latest kept one are dropped (warning naming the
    file, first line and count). IMU samples outside the ground-truth time span are dropped
    (``meta["dropped_outside_truth"]`` = (before, after)); inside it the truth is interpolated
    to each IMU timestamp: linearly for position, velocity and biases, by slerp
    (``R_j Exp(u Log(R_j^T R_{j+1}))``) for the rotation.

    Returns:
      ImuSequence with t (N,) s from the first kept IMU sample (``meta["t0_ns"]`` its
      timestamp), gyro (N, 3) rad/s, acc (N, 3) m/s^2, rot (N, 3, 3) world-from-IMU, pos (N, 3)
      m, vel (N, 3) m/s, ``meta["gyro_bias"]`` (N, 3) rad/s and ``meta["acc_bias"]`` (N, 3)
      m/s^2 (the ground-truth biases at the IMU instants), ``meta["domain"] == "mav"``.

    Raises:
      DataFormatError: naming the file and line for a malformed row (see
        :func:`parse_asl_csv`), a value outside the physical bounds (:func:`check_bounds`:
        rates, accelerations, positions), a missing folder or file, ground-truth timestamps
        that do not increase, a ground-truth gap over ``EUROC_MAX_TRUTH_GAP`` s (interpolating
        across it would invent poses), an unnormalisable quaternion, or no IMU sample inside
        the truth.
    """
    if not os.path.isdir(seq_dir):
        raise DataFormatError(seq_dir, None, "EuRoC sequence folder not found")
    imu_path = os.path.join(seq_dir, "mav0", "imu0", "data.csv")
    gt_path = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0", "data.csv")
    ts, imu, head = parse_asl_csv(imu_path, _EUROC_IMU_FIELDS)
    tg, gt, ghead = parse_asl_csv(gt_path, _EUROC_GT_FIELDS)
    _check_euroc_bounds(imu_path, imu, head, gt_path, gt, ghead)
    keep = monotonic_keep(ts)
    if not keep.all():
        first = int(np.nonzero(~keep)[0][0])
        warnings.warn(
            f"{imu_path}, line {first + head + 1}: {int((~keep).sum())} sample(s) dropped whose "
            "timestamp is not later than the latest kept one",
            stacklevel=2,
        )
    dg = np.diff(tg)
    if (dg <= 0).any():
        i = int(np.nonzero(dg <= 0)[0][0]) + 1
        raise DataFormatError(gt_path, i + ghead + 1,
                              f"timestamp {tg[i]} is not later than the previous {tg[i - 1]}")
    if (dg > EUROC_MAX_TRUTH_GAP * 1e9).any():
        i = int(np.nonzero(dg > EUROC_MAX_TRUTH_GAP * 1e9)[0][0])
        raise DataFormatError(
            gt_path, i + ghead + 2,
            f"ground-truth gap of {dg[i] * 1e-9:.3f} s before this line (over "
            f"{EUROC_MAX_TRUTH_GAP} s); interpolating across it would invent poses")
    qn = np.linalg.norm(gt[:, 3:7], axis=-1)
    if (qn < _MIN_QUAT_NORM).any():
        i = int(np.nonzero(qn < _MIN_QUAT_NORM)[0][0])
        raise DataFormatError(gt_path, i + ghead + 1,
                              f"quaternion q_RS (w x y z) {tuple(gt[i, 3:7].tolist())} has norm "
                              f"{qn[i]:.3g} and cannot be normalised")
    inside = keep & (ts >= tg[0]) & (ts <= tg[-1])
    idx = np.nonzero(inside)[0]
    if idx.size < 2:
        raise DataFormatError(imu_path, None, f"fewer than 2 IMU samples inside the ground-truth "
                              f"time span of {gt_path}")
    before = int(np.count_nonzero(keep[: idx[0]]))
    after = int(np.count_nonzero(keep[idx[-1] + 1:]))
    t_ns = ts[idx]
    j = np.clip(np.searchsorted(tg, t_ns, side="right") - 1, 0, tg.size - 2)
    u = ((t_ns - tg[j]).astype(np.float64) / (tg[j + 1] - tg[j]).astype(np.float64))[:, None]
    lin = gt[j] + u * (gt[j + 1] - gt[j])
    quat_xyzw = gt[:, [4, 5, 6, 3]]
    rot_g = lie.quat_xyzw_to_matrix_f64(quat_xyzw)
    rel = np.einsum("nji,njk->nik", rot_g[j], rot_g[j + 1])
    rot = rot_g[j] @ lie.so3_exp_f64(u * lie.so3_log_f64(rel))
    v = imu[idx]
    return ImuSequence(
        name=name or os.path.basename(os.path.normpath(seq_dir)),
        t=(t_ns - t_ns[0]).astype(np.float64) * 1e-9,
        gyro=v[:, 0:3].copy(),
        acc=v[:, 3:6].copy(),
        rot=rot,
        pos=lin[:, 0:3].copy(),
        vel=lin[:, 7:10].copy(),
        meta={
            "domain": "mav",
            "source": "euroc",
            "rate_hz": 200.0,
            "units": dict(UNITS),
            "files": [imu_path, gt_path],
            "t0_ns": int(t_ns[0]),
            "gyro_bias": lin[:, 10:13].copy(),
            "acc_bias": lin[:, 13:16].copy(),
            "dropped_outside_truth": (before, after),
            "first_line": int(idx[0] + head + 1),
        },
    )


def find_euroc_sequence(root: str, seq: str) -> str:
    """The folder of EuRoC sequence ``seq`` (e.g. "MH_01") under ``root``.

    Accepted: ``<root>/<seq>``, ``<root>/<seq>_<difficulty>`` (e.g. ``MH_01_easy``, as the
    ASL zips unpack) and the same one level deeper (``<root>/machine_hall/MH_01_easy``).

    Raises:
      DataFormatError: naming the paths looked for when none (or more than one) is there.
    """
    pats = [os.path.join(root, seq), os.path.join(root, f"{seq}_*"),
            os.path.join(root, "*", seq), os.path.join(root, "*", f"{seq}_*")]
    found = sorted({p for pat in pats for p in glob.glob(pat) if os.path.isdir(p)})
    if len(found) != 1:
        what = "not found" if not found else f"is ambiguous ({', '.join(found)})"
        raise DataFormatError(os.path.join(root, seq), None,
                              f"EuRoC sequence folder {what}; looked for {', '.join(pats)}")
    return found[0]


def load_euroc(root: str, ids) -> list[ImuSequence]:
    """Read the EuRoC sequences ``ids`` (e.g. ["MH_04", "V1_03"]) under ``root``, named by id."""
    return [read_euroc_sequence(find_euroc_sequence(root, i), name=i) for i in ids]
