"""Strict parsing of the datasets' text tables and the physical bounds of their values.

Shared by the readers of the real datasets (:mod:`pidio_jax.data.kitti`,
:mod:`pidio_jax.data.oxiod`, :mod:`pidio_jax.data.euroc`). Every problem raises
:class:`~pidio_jax.data.types.DataFormatError` naming the file and (where one applies) the
1-based line: a missing file, a wrong column count, a truncated last line, a non-number,
NaN/inf, a value outside the physical bounds (:data:`MAX_ACC`, :data:`MAX_GYRO`,
:data:`MAX_POSITION`).
"""

from __future__ import annotations

import math
import os

import numpy as np

from pidio_jax.data.types import DataFormatError


def read_lines(path: str) -> tuple[list[str], bool]:
    """The lines of a text file (UTF-8, undecodable bytes replaced).

    Returns:
      (lines without their newline, whether the file ends with a newline); the empty piece after
      a final newline is not a line.

    Raises:
      DataFormatError: naming the path when it is not a file.
    """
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
    lines, ends_nl = read_lines(path)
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
            bad = next(p for p in parts if not is_float(p))
            raise DataFormatError(path, i + 1, f"not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in vals):
            j = next(j for j, v in enumerate(vals) if not math.isfinite(v))
            what = f"column {j + 1}" + (f" ({names[j]})" if names else "")
            raise DataFormatError(path, i + 1, f"NaN or infinite value {vals[j]!r} in {what}")
        rows[i] = vals
    return rows


def is_float(s: str) -> bool:
    """Whether ``float(s)`` parses (the messages name the first value that does not)."""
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
#: Smallest norm of a quaternion the readers normalise (the datasets' quaternions are unit to
#: the printed precision; a norm near 0 is a tracking loss, not a rotation).
MIN_QUAT_NORM = 1e-3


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

