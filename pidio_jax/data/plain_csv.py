"""Reader of a plain IMU CSV: ``t,wx,wy,wz,ax,ay,az`` a line.

Columns: time (s), body angular rate (rad/s) and body specific force (m/s^2, gravity
included, as every reader of :mod:`pidio_jax.data` gives it). Separators: commas (spaces
around them are allowed). The first line may be a header (a line whose fields are not all
numbers); blank lines and lines starting with ``#`` are skipped. There is no ground truth.
"""

from __future__ import annotations

import os

import numpy as np

from pidio_jax.data.types import DataFormatError

COLUMNS = ("t", "wx", "wy", "wz", "ax", "ay", "az")


def read_plain_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reads a plain IMU CSV.

    Args:
      path: the file.

    Returns:
      ``(t (M,) s, gyro (M, 3) rad/s, acc (M, 3) m/s^2)`` float64.

    Raises:
      DataFormatError: the file is missing or empty, a line does not have 7 numbers, a value
        is not finite, or a timestamp does not increase (naming the file and the line).
    """
    path = str(path)
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "no such file")
    rows, lines = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, text in enumerate(f, 1):
            text = text.strip()
            if not text or text.startswith("#"):
                continue
            fields = [x.strip() for x in text.split(",")]
            try:
                values = [float(x) for x in fields]
            except ValueError:
                if not rows and not lines:  # a header
                    lines.append(None)
                    continue
                raise DataFormatError(path, lineno, f"not a number in {text[:80]!r} (want "
                                      f"{','.join(COLUMNS)})") from None
            if len(values) != len(COLUMNS):
                raise DataFormatError(path, lineno, f"{len(values)} fields, want "
                                      f"{len(COLUMNS)} ({','.join(COLUMNS)})")
            if not all(np.isfinite(values)):
                raise DataFormatError(path, lineno, f"value is not finite: {text[:80]!r}")
            rows.append(values)
            lines.append(lineno)
    if not rows:
        raise DataFormatError(path, None, f"no samples (want lines {','.join(COLUMNS)})")
    data = np.asarray(rows, np.float64)
    linenos = [n for n in lines if n is not None]
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad.size:
        k = int(bad[0])
        now, before = float(data[k + 1, 0]), float(data[k, 0])
        raise DataFormatError(path, linenos[k + 1], f"timestamp {now!r} s does not increase "
                              f"(previous {before!r} s)")
    return data[:, 0], data[:, 1:4], data[:, 4:7]


def write_plain_csv(path: str | os.PathLike, t, gyro, acc, *, header: bool = True) -> None:
    """Writes ``t (M,) s, gyro (M, 3) rad/s, acc (M, 3) m/s^2`` as a plain IMU CSV ('%.17g',
    so that :func:`read_plain_csv` gives the same float64 values back)."""
    data = np.column_stack([np.asarray(t, np.float64), np.asarray(gyro, np.float64),
                            np.asarray(acc, np.float64)])
    np.savetxt(path, data, fmt="%.17g", delimiter=",",
               header=",".join(COLUMNS) if header else "", comments="")
