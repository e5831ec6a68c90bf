"""Reader of KITTI raw: the unsynced 100 Hz OXTS extract of a drive, and the odometry sequences
00-10 mapped onto the extracts.

Every format problem raises :class:`~pidio_jax.data.types.DataFormatError` naming the file and
(where one applies) the 1-based line (the strict parsing and the physical bounds of
:mod:`pidio_jax.data.parsing`, a latitude or longitude off the planet, a number of OXTS data
files different from the number of timestamps, a 10 Hz synced drive where the 100 Hz extract
is needed). Timestamps that go backwards or repeat are repaired with a warning (samples
dropped), gaps split the drive. See ``docs/datasets_defects.md``.
"""

from __future__ import annotations

import datetime
import math
import os
import re
import types
import warnings

import numpy as np

from pidio_jax import lie
from pidio_jax.constants import UNITS
from pidio_jax.data.parsing import (
    MAX_ACC,
    MAX_GYRO,
    MAX_POSITION,
    check_bounds,
    monotonic_keep,
    parse_numeric_table,
    read_lines,
)
from pidio_jax.data.sensors import DRIVING_NOISE
from pidio_jax.data.splits import KITTI_ODOMETRY_IDS, KITTI_TEST
from pidio_jax.data.types import DataFormatError, ImuSequence
from pidio_jax.registry import Rate, Source

EARTH_RADIUS = 6378137.0  # m, as the KITTI devkit

# KITTI odometry sequence -> (date, drive, first frame, last frame) from the odometry devkit
# readme. Frames are indices of the 10 Hz *synced* raw drive (inclusive range).
KITTI_ODOMETRY_TO_RAW = types.MappingProxyType({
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
})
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
    lines, ends_nl = read_lines(path)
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
# The kitti data source (pidio_jax.data.sources)
# --------------------------------------------------------------------------------------------
def data_block(c) -> None:
    """The kitti fields of a data config ``c``: every odometry sequence with a 100 Hz extract
    (not 03) trains but the paper's test sequences 05, 07, 10."""
    ids = [i for i in KITTI_ODOMETRY_IDS if i not in KITTI_NO_EXTRACT]
    c.splits.train = tuple(i for i in ids if i not in KITTI_TEST)
    c.splits.test = tuple(KITTI_TEST)


def load(data_cfg, ids) -> dict[str, list[ImuSequence]]:
    """The odometry sequences ``ids[split]`` ("00" ... "10") of each split under
    ``data_cfg.root`` (:func:`load_kitti_odometry_sequence`, split at gaps over
    ``data_cfg.gap_threshold`` s), as {"train": [...], "test": [...], "val": [...]}."""

    def pick(seqs):
        out = []
        for i in seqs:
            out += load_kitti_odometry_sequence(data_cfg.root, i,
                                                gap_threshold=data_cfg.gap_threshold)
        return out

    return {split: pick(ids[split]) for split in ("train", "test", "val")}


#: The kitti source (:class:`pidio_jax.registry.Source`).
SOURCE = Source(
    "kitti", "KITTI raw: the 100 Hz OXTS of the unsynced extracts of odometry sequences 00-10",
    "driving", DRIVING_NOISE, data_block, load, root_env="KITTI_RAW_ROOT",
    root_what="KITTI raw root (the folder holding the <date> folders)", rate=Rate.fixed(100))
