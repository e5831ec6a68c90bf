"""Reader of a plain IMU CSV: ``t,wx,wy,wz,ax,ay,az`` a line.

Columns: time (s), body angular rate (rad/s) and body specific force (m/s^2, gravity
included, as every reader of :mod:`pidio_jax.data` gives it). Separators: commas (spaces
around them are allowed). The first line may be a header (a line whose fields are not all
numbers); blank lines and lines starting with ``#`` are skipped. There is no ground truth.

The file is read one line at a time (:func:`pidio_jax.data.parsing.iter_lines`: lines up to
:data:`~pidio_jax.data.parsing.MAX_LINE_CHARS` characters, files up to
:data:`~pidio_jax.data.parsing.MAX_FILE_BYTES` bytes), and the values are held in the
physical bounds of every reader: ``|w| <= MAX_GYRO`` rad/s and ``|a| <= MAX_ACC`` m/s^2 per
axis (:data:`pidio_jax.data.parsing.MAX_GYRO`, :data:`~pidio_jax.data.parsing.MAX_ACC`), times
within :data:`~pidio_jax.data.parsing.MAX_TIME_S` and a span of
:data:`~pidio_jax.data.parsing.MAX_SPAN_S` (:func:`~pidio_jax.data.parsing.check_times`).

:func:`read_plain_csv_parts` splits a recording at its time gaps, as the other readers split
theirs: an interval between two samples longer than ``max_gap_s`` (``data.max_bridge_s`` of the
model that reads it) and than twice the median interval starts a new part, with one warning
naming the file, the gaps' count and the first gap's line and length.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from pidio_jax.data.types import DataFormatError

COLUMNS = ("t", "wx", "wy", "wz", "ax", "ay", "az")


def read_plain_csv(path: str | os.PathLike, *, gyro_scale: float = 1.0,
                   acc_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reads a plain IMU CSV as one recording (its gaps are kept; see
    :func:`read_plain_csv_parts`).

    Args:
      path: the file.
      gyro_scale, acc_scale: the factors from the file's units to rad/s and m/s^2; the
        physical bounds apply to the values times these (the values are returned as read).

    Returns:
      ``(t (M,) s, gyro (M, 3), acc (M, 3))`` float64, in the file's units (rad/s and m/s^2
      at the default scales).

    Raises:
      DataFormatError: the file is missing, empty or too large, a line is too long or does not
        have 7 numbers, a value is not finite or is outside its physical bound (naming the
        column), or a timestamp does not increase (naming the file and the line).
    """
    t, gyro, acc, _ = _read(str(path), (gyro_scale, acc_scale))
    return t, gyro, acc


def read_plain_csv_parts(path: str | os.PathLike, max_gap_s: float, *,
                         gyro_scale: float = 1.0, acc_scale: float = 1.0
                         ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Reads a plain IMU CSV split at its time gaps (module docstring).

    Args:
      path: the file.
      max_gap_s: the longest interval (s) between two samples kept inside one part (the model's
        ``data.max_bridge_s``); intervals up to twice the median one are never gaps.
      gyro_scale, acc_scale: as :func:`read_plain_csv`.

    Returns:
      ``[(t (M_k,) s, gyro (M_k, 3), acc (M_k, 3)), ...]`` float64, in time order, in the
      file's units.

    Raises:
      DataFormatError: as :func:`read_plain_csv`.
    """
    path = str(path)
    t, gyro, acc, linenos = _read(path, (gyro_scale, acc_scale))
    if t.size < 2:
        return [(t, gyro, acc)]
    dt = np.diff(t)
    limit = max(float(max_gap_s), 2.0 * float(np.median(dt)))
    gaps = np.flatnonzero(dt > limit)
    if not gaps.size:
        return [(t, gyro, acc)]
    k = int(gaps[0])
    warnings.warn(
        f"{path}, line {linenos[k + 1]}: {gaps.size} time gap(s) over {limit:g} s (the first "
        f"{float(dt[k]):.6g} s, after t={float(t[k])!r} s); the recording is split there into "
        f"{gaps.size + 1} parts", stacklevel=2)
    cuts = [0, *(int(g) + 1 for g in gaps), t.size]
    return [(t[a:b], gyro[a:b], acc[a:b]) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _read(path: str, scales=(1.0, 1.0)):
    """``(t, gyro, acc, line numbers (M,))`` of a plain CSV (see :func:`read_plain_csv`); the
    bounds apply to gyro and acc times ``scales``."""
    from pidio_jax.data import parsing

    parsing.require_regular(path)
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "no such file")
    cap = parsing.count_lines(path)  # sized once: bounded memory
    data = parsing.RowBuffer(len(COLUMNS), capacity=cap)
    linenos, header = parsing.RowBuffer(1, np.int64, capacity=cap), False
    for lineno, text, _ in parsing.iter_lines(path):
        text = text.strip()
        if not text or text.startswith("#"):
            continue
        fields = [x.strip() for x in text.split(",")]
        try:
            values = [float(x) for x in fields]
        except ValueError:
            if not data.n and not header:  # a header
                header = True
                continue
            raise DataFormatError(path, lineno, f"not a number in {text[:80]!r} (want "
                                  f"{','.join(COLUMNS)})") from None
        if len(values) != len(COLUMNS):
            raise DataFormatError(path, lineno, f"{len(values)} fields, want "
                                  f"{len(COLUMNS)} ({','.join(COLUMNS)})")
        if not all(np.isfinite(values)):
            raise DataFormatError(path, lineno, f"value is not finite: {text[:80]!r}")
        data.append(values)
        linenos.append(lineno)
    if not data.n:
        raise DataFormatError(path, None, f"no samples (want lines {','.join(COLUMNS)})")
    data = data.array(copy=False)
    linenos = linenos.array(copy=False)[:, 0]
    for cols, limit, unit, scale in ((range(1, 4), parsing.MAX_GYRO, "rad/s", scales[0]),
                                     (range(4, 7), parsing.MAX_ACC, "m/s^2", scales[1])):
        parsing.check_bounds(path, data, cols, limit, COLUMNS, unit=unit, scale=scale,
                             line_numbers=linenos)
    parsing.check_times(path, data[:, 0], numbers=linenos)
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad.size:
        k = int(bad[0])
        now, before = float(data[k + 1, 0]), float(data[k, 0])
        raise DataFormatError(path, int(linenos[k + 1]), f"timestamp {now!r} s does not "
                              f"increase (previous {before!r} s)")
    return data[:, 0], data[:, 1:4], data[:, 4:7], linenos


def write_plain_csv(path: str | os.PathLike, t, gyro, acc, *, header: bool = True) -> None:
    """Writes ``t (M,) s, gyro (M, 3) rad/s, acc (M, 3) m/s^2`` as a plain IMU CSV ('%.17g',
    so that :func:`read_plain_csv` gives the same float64 values back)."""
    data = np.column_stack([np.asarray(t, np.float64), np.asarray(gyro, np.float64),
                            np.asarray(acc, np.float64)])
    np.savetxt(path, data, fmt="%.17g", delimiter=",",
               header=",".join(COLUMNS) if header else "", comments="")
