"""A recording as a plain IMU CSV ``NAME.csv`` with its truth ``NAME.tum`` beside it.

``NAME.csv``: ``t,wx,wy,wz,ax,ay,az`` a line (:mod:`pidio_jax.data.plain_csv`: time s, angular
rate rad/s, specific force m/s^2 with gravity included).

``NAME.tum``: the TUM RGB-D trajectory format, ``t x y z qx qy qz qw`` a line (time s on the
CSV's clock, the world-from-body pose: position m and orientation quaternion), separated by
spaces (commas are accepted too); blank lines and lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import math
import os

import numpy as np

from pidio_jax.data.parsing import (
    MAX_POSITION,
    MAX_SPAN_S,
    MAX_TIME_S,
    MIN_QUAT_NORM,
    UNIT_QUAT_TOLERANCE,
    RowBuffer,
    count_lines,
    is_float,
    iter_lines,
    require_regular,
)
from pidio_jax.data.plain_csv import read_plain_csv, write_plain_csv
from pidio_jax.data.types import DataFormatError

TUM_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def tum_path_for(csv_path: str | os.PathLike) -> str:
    """The truth file of an IMU CSV: ``NAME.tum`` beside ``NAME.csv``."""
    return os.path.splitext(os.fspath(csv_path))[0] + ".tum"


def read_tum(path: str | os.PathLike, *, unit_quaternion: bool = False,
             increasing: bool = True, allow_empty: bool = False):
    """Reads a TUM trajectory file: ``t x y z qx qy qz qw`` a line, separated by spaces or
    commas; blank lines and lines starting with ``#`` are skipped.

    Args:
      path: the file.
      unit_quaternion: each quaternion must have a norm within
        :data:`~pidio_jax.data.parsing.UNIT_QUAT_TOLERANCE` of one (a trajectory this package
        wrote); else a norm of at least :data:`~pidio_jax.data.parsing.MIN_QUAT_NORM` (truth).
      increasing: the timestamps must increase.
      allow_empty: a file without poses gives empty arrays instead of an error.

    Returns:
      ``(t (M,) s, pos (M, 3) m, quat_xyzw (M, 4))`` float64, world-from-body (views of one
      (M, 8) table).

    Raises:
      DataFormatError: naming the file and line: missing file, no poses (unless
        ``allow_empty``), a line without 8 numbers, NaN or inf, a time or position outside the
        physical bounds of every reader (:func:`_outside`), a timestamp that does not
        increase, a quaternion of (near) zero norm or, with ``unit_quaternion``, not unit.
    """
    path = os.fspath(path)
    require_regular(path)
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "no such file")
    data, lines = _rows(path)
    if not lines.size and not allow_empty:
        raise DataFormatError(path, None, f"no poses (want lines {' '.join(TUM_COLUMNS)})")
    for k, j in _outside(data):
        raise DataFormatError(path, int(lines[k]), f"{TUM_COLUMNS[j]} = {float(data[k, j])!r} "
                              "is outside the physical bounds (|t| <= "
                              f"{MAX_TIME_S:g} s, t - t[0] <= {MAX_SPAN_S:g} s, |(x, y, z)| <= "
                              f"{MAX_POSITION:g} m)")
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0) if increasing else ()
    if len(bad):
        k = int(bad[0])
        raise DataFormatError(path, int(lines[k + 1]), f"timestamp {float(data[k + 1, 0])!r} s "
                              f"does not increase (previous {float(data[k, 0])!r} s)")
    qn = np.linalg.norm(data[:, 4:8], axis=-1)
    if unit_quaternion:
        off = np.flatnonzero(np.abs(qn - 1.0) > UNIT_QUAT_TOLERANCE)
        if off.size:
            k = int(off[0])
            raise DataFormatError(path, int(lines[k]), f"quaternion (qx qy qz qw) has norm "
                                  f"{qn[k]:.6g}, not 1")
    elif (qn < MIN_QUAT_NORM).any():
        k = int(np.flatnonzero(qn < MIN_QUAT_NORM)[0])
        raise DataFormatError(path, int(lines[k]), f"quaternion has norm {qn[k]:.3g} and cannot "
                              "be normalised")
    return data[:, 0], data[:, 1:4], data[:, 4:8]  # views of the rows: no second copy


def _outside(data: np.ndarray) -> list[tuple[int, int]]:
    """[(row, column)] of the first value of (M, 8) TUM rows outside the physical bounds of
    every reader (:data:`~pidio_jax.data.parsing.MAX_TIME_S`, ``MAX_SPAN_S``,
    ``MAX_POSITION``; the column of a position is its largest coordinate), or []."""
    if not data.shape[0]:
        return []
    t = data[:, 0]
    with np.errstate(over="ignore"):
        pos = np.linalg.norm(data[:, 1:4], axis=-1)
    bad = (np.abs(t) > MAX_TIME_S) | (np.abs(t - t[0]) > MAX_SPAN_S) | (pos > MAX_POSITION)
    if not bad.any():
        return []
    k = int(np.flatnonzero(bad)[0])
    j = 0 if not pos[k] > MAX_POSITION else 1 + int(np.argmax(np.abs(data[k, 1:4])))
    return [(k, j)]


def _rows(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(M, 8) float64 rows of a TUM file and (M,) their 1-based line numbers, read one line at
    a time into buffers sized once from the file's line count
    (:func:`~pidio_jax.data.parsing.iter_lines`: the file-size and line-length limits of every
    text reader; bounded memory: the rows' arrays and nothing per line)."""
    cap = count_lines(path)
    rows = RowBuffer(len(TUM_COLUMNS), capacity=cap)
    lines = RowBuffer(1, np.int64, capacity=cap)
    want = " ".join(TUM_COLUMNS)
    for lineno, text, _ in iter_lines(path):
        text = text.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.replace(",", " ").split()
        if len(fields) != len(TUM_COLUMNS):
            raise DataFormatError(path, lineno, f"{len(fields)} fields, want "
                                  f"{len(TUM_COLUMNS)} (expected 8 numbers: {want})")
        try:
            values = [float(x) for x in fields]
        except ValueError:
            bad = next(x for x in fields if not is_float(x))
            raise DataFormatError(path, lineno, f"{bad!r} is not a number (want "
                                  f"{want})") from None
        if not all(math.isfinite(v) for v in values):
            raise DataFormatError(path, lineno, f"value is not finite: {text[:80]!r} holds "
                                  "a non-finite number")
        rows.append(values)
        lines.append(lineno)
    return rows.array(copy=False), lines.array(copy=False)[:, 0]


def write_tum(path: str | os.PathLike, t, pos, quat_xyzw) -> None:
    """Writes ``t (M,) s, pos (M, 3) m, quat_xyzw (M, 4)`` as a TUM file ('%.17g', so that
    :func:`read_tum` gives the same float64 values back)."""
    data = np.column_stack([np.asarray(t, np.float64), np.asarray(pos, np.float64),
                            np.asarray(quat_xyzw, np.float64)])
    np.savetxt(path, data, fmt="%.17g", delimiter=" ", header=" ".join(TUM_COLUMNS))


def write_csv_tum(csv_path: str | os.PathLike, t, gyro, acc, truth_t, pos, quat_xyzw) -> str:
    """Writes a recording as ``NAME.csv`` + ``NAME.tum``.

    Args:
      csv_path: ``NAME.csv``; the truth goes to ``NAME.tum`` beside it.
      t: (N,) IMU times, s.
      gyro, acc: (N, 3) rad/s and m/s^2.
      truth_t: (M,) truth times, s (same clock).
      pos: (M, 3) world-frame positions, m.
      quat_xyzw: (M, 4) world-from-body orientations.

    Returns:
      the path of the TUM file.
    """
    write_plain_csv(csv_path, t, gyro, acc)
    tum = tum_path_for(csv_path)
    write_tum(tum, truth_t, pos, quat_xyzw)
    return tum


def read_csv_tum(csv_path: str | os.PathLike, tum_path: str | os.PathLike | None = None, *,
                 gyro_scale: float = 1.0, acc_scale: float = 1.0):
    """Reads ``NAME.csv`` and its truth ``NAME.tum``.

    Args:
      csv_path: the IMU CSV.
      tum_path: the truth (default: :func:`tum_path_for`).
      gyro_scale, acc_scale: the CSV's unit factors, for its bounds (:func:`read_plain_csv`).

    Returns:
      ``(t (N,) s, gyro (N, 3) rad/s, acc (N, 3) m/s^2, truth_t (M,) s, pos (M, 3) m,
      quat_xyzw (M, 4))`` float64.

    Raises:
      DataFormatError: the CSV has no TUM file beside it (naming the CSV and the file looked
        for), or either file is malformed (:func:`read_plain_csv`, :func:`read_tum`).
    """
    csv_path = os.fspath(csv_path)
    tum = tum_path_for(csv_path) if tum_path is None else os.fspath(tum_path)
    require_regular(csv_path)
    require_regular(tum)
    if not os.path.isfile(csv_path):
        raise DataFormatError(csv_path, None, "no such file")
    if not os.path.isfile(tum):
        raise DataFormatError(csv_path, None, f"no truth file {tum} beside it (TUM format "
                              f"'{' '.join(TUM_COLUMNS)}', same clock as the CSV)")
    t, gyro, acc = read_plain_csv(csv_path, gyro_scale=gyro_scale, acc_scale=acc_scale)
    tt, pos, quat = read_tum(tum)
    return t, gyro, acc, tt, pos, quat
