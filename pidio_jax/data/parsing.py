"""Strict parsing of the datasets' text tables and the physical bounds of their values.

Shared by the readers of the real datasets (:mod:`pidio_jax.data.kitti`,
:mod:`pidio_jax.data.oxiod`, :mod:`pidio_jax.data.euroc`). Every problem raises
:class:`~pidio_jax.data.types.DataFormatError` naming the file and (where one applies) the
1-based line: a missing file, a wrong column count, a truncated last line, a non-number,
NaN/inf, a value outside the physical bounds (:data:`MAX_ACC`, :data:`MAX_GYRO`,
:data:`MAX_POSITION`), a line longer than :data:`MAX_LINE_CHARS` or a file larger than
:data:`MAX_FILE_BYTES` (files are read one line at a time, :func:`iter_lines`, so neither is
ever held whole).
"""

from __future__ import annotations

import math
import os
import stat

import numpy as np

from pidio_jax.data.types import DataFormatError

#: Longest line (characters, its newline excluded) a reader accepts: a text line of any of
#: the formats holds at most a few hundred; a longer one (a binary file, a file without line
#: breaks) is a format error, found before more of it is read.
MAX_LINE_CHARS = 64 * 1024
#: Largest file (bytes) a reader accepts: 1 GiB, about 17 h of a 100 Hz plain CSV written with
#: full float64 precision; no recording of the supported formats comes near it.
MAX_FILE_BYTES = 1 << 30


def special_kind(path: str | os.PathLike) -> str | None:
    """What the file at ``path`` is when it is a special file ("a FIFO (named pipe)", "a
    socket", "a device"), from ``os.stat`` (links followed) without opening it; None for a
    regular file, a folder or nothing there."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a special file"


def require_regular(path: str | os.PathLike) -> None:
    """Refuses a special file (:func:`special_kind`) before anything opens it: reading a FIFO
    or a device can wait forever.

    Raises:
      DataFormatError: naming the file and what it is.
    """
    kind = special_kind(path)
    if kind is not None:
        raise DataFormatError(path, None, f"{kind}, not a regular file: refused before opening "
                              "it (reading it could wait forever)")


def iter_lines(path: str):
    """The lines of a text file, read one at a time with bounded memory.

    Args:
      path: the file (UTF-8; undecodable bytes are replaced; universal newlines).

    Yields:
      ``(lineno, text, ends_with_newline)``: the 1-based line number, the line without its
      newline, and whether a newline ended it (only the file's last line may lack one).

    Raises:
      DataFormatError: the file is missing, a special file (:func:`require_regular`), larger
        than :data:`MAX_FILE_BYTES`, or holds a line longer than :data:`MAX_LINE_CHARS` (naming
        the file and the line).
    """
    require_regular(path)
    if not os.path.isfile(path):
        raise DataFormatError(path, None, "file not found")
    with open(path, encoding="utf-8", errors="replace") as f:
        _check_size(path, os.fstat(f.fileno()).st_size)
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


def read_lines(path: str) -> tuple[list[str], bool]:
    """All lines of a small file (:func:`iter_lines`) and whether the last one ended with a
    newline."""
    lines, ends_with_newline = [], False
    for _, text, newline in iter_lines(path):
        lines.append(text)
        ends_with_newline = newline
    return lines, ends_with_newline


def _check_size(path: str, size: int) -> None:
    if size > MAX_FILE_BYTES:
        raise DataFormatError(path, None, f"file is {size} bytes, larger than any recording "
                              f"({MAX_FILE_BYTES} bytes at most)")


def count_lines(path: str) -> int:
    """The number of lines of a file (newlines, plus a last line without one), counted in
    1 MiB binary blocks (bounded memory): an upper bound on its rows, to size a
    :class:`RowBuffer` once.

    Raises:
      DataFormatError: the file is a special file (:func:`require_regular`) or larger than
        :data:`MAX_FILE_BYTES` (before reading it).
    """
    require_regular(path)
    if not os.path.isfile(path):
        return 0  # the reader names the missing file
    n, last = 0, b"\n"
    with open(path, "rb") as f:
        _check_size(path, os.fstat(f.fileno()).st_size)
        while block := f.read(1 << 20):
            n += block.count(b"\n")
            last = block[-1:]
    return n + (last != b"\n")


class RowBuffer:
    """A growing (n, ncols) table of ``dtype`` (a doubling buffer: rows are held as packed
    numbers, never as Python objects). With ``capacity`` (the rows there can be at most,
    :func:`count_lines`) it is allocated once."""

    def __init__(self, ncols: int, dtype=np.float64, capacity: int = 256):
        self.buf = np.empty((max(int(capacity), 1), ncols), dtype)
        self.n = 0

    def append(self, values) -> None:
        if self.n == self.buf.shape[0]:
            grown = np.empty((2 * self.n, self.buf.shape[1]), self.buf.dtype)
            grown[: self.n] = self.buf
            self.buf = grown
        self.buf[self.n] = values
        self.n += 1

    def array(self, copy: bool = True) -> np.ndarray:
        """The rows (a view of the buffer without ``copy``)."""
        return self.buf[: self.n].copy() if copy else self.buf[: self.n]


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
            bad = next(p for p in parts if not is_float(p))
            raise DataFormatError(path, lineno, f"not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in vals):
            j = next(j for j, v in enumerate(vals) if not math.isfinite(v))
            what = f"column {j + 1}" + (f" ({names[j]})" if names else "")
            raise DataFormatError(path, lineno, f"NaN or infinite value {vals[j]!r} in {what}")
        rows.append(vals)
    if not rows.n:
        raise DataFormatError(path, None, "file is empty")
    return rows.array()


def is_float(s: str) -> bool:
    """Whether ``float(s)`` parses (the messages name the first value that does not)."""
    try:
        float(s)
        return True
    except ValueError:
        return False


#: Physical bounds of the values every reader accepts (ROS 1 and ROS 2 bags, CSV + TUM,
#: EuRoC, KITTI, OxIOD, the plain CSV; a value outside is a format error naming the file, the
#: line or message, the field and the value): specific force (m/s^2, per axis: about 100 g,
#: over the full scale of MEMS accelerometers, +-16 g to +-32 g, and of tactical-grade IMUs,
#: +-40 g, with margin), angular rate (rad/s, per axis: about 5700 deg/s, over the largest MEMS
#: full scale, +-4000 deg/s = 70 rad/s, with margin), position norm (m; the Earth's radius is
#: 6.4e6 m).
MAX_ACC = 1000.0
MAX_GYRO = 100.0
MAX_POSITION = 1e7
#: Largest magnitude of a timestamp, s: past the year 2096 on the Unix clock (int64
#: nanoseconds hold 9.2e9 s).
MAX_TIME_S = 4.0e9
#: Longest time span of one recording's IMU or truth stream, s (11.6 days; a file of
#: :data:`MAX_FILE_BYTES` holds about 17 h of a 100 Hz CSV): a later time is a stray stamp.
MAX_SPAN_S = 1.0e6
#: Smallest norm of a quaternion the readers normalise (the datasets' quaternions are unit to
#: the printed precision; a norm near 0 is a tracking loss, not a rotation).
MIN_QUAT_NORM = 1e-3
#: Largest distance from 1 of the norm of a quaternion a trajectory file must hold as a unit
#: one (the trajectories this package writes print 10 digits).
UNIT_QUAT_TOLERANCE = 1e-3
#: Largest relative difference between two IMU rates that are the same rate (a recording's
#: measured rate and the configured or trained one, or the recordings of one run).
RATE_TOLERANCE = 0.01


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
    scale: float = 1.0,
    line_numbers: np.ndarray | None = None,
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
      scale: the factor from the file's unit to ``unit`` (``data.gyro_scale``, ...): the
        bound applies to the value times ``scale``.
      line_numbers: (N,) the file line of each row, where rows are not consecutive lines
        (comments or blank lines between them); replaces ``first_line``.
    """
    cols = list(columns)
    x = np.abs(values[:, cols]) * scale
    if norm:
        with np.errstate(over="ignore"):
            x = np.linalg.norm(x, axis=-1)[:, None]
    over = np.nonzero((x > limit).any(-1))[0]
    if not over.size:
        return
    i = int(over[0])
    line = int(line_numbers[i]) if line_numbers is not None else first_line + i
    if norm:
        c0, c1 = cols[0] + column_offset, cols[-1] + column_offset
        raise DataFormatError(
            path, line,
            f"position ({' '.join(names[c0:c1 + 1])}, columns {c0 + 1}-{c1 + 1}) has norm "
            f"{float(x[i, 0]):.6g} {unit}, over the physical bound {limit:g} {unit}")
    c = cols[int(np.argmax(x[i] > limit))]
    name = names[c + column_offset]
    raise DataFormatError(
        path, line,
        f"{name} (column {c + column_offset + 1}) = {scaled_value(values[i, c], scale, unit)} "
        f"is outside the physical bound |{name}| <= {limit:g} {unit}")


def scaled_value(value: float, scale: float, unit: str) -> str:
    """A file's value as a bound's message gives it: ``"3.2 rad/s"``, or with a unit factor
    ``"200.0 (x 0.0174533 = 3.49066 rad/s)"``."""
    if scale == 1.0:
        return f"{float(value)!r} {unit}"
    return f"{float(value)!r} (x {scale:g} = {float(value) * scale:.6g} {unit})"


#: Largest step back of a recording's clock, in its median sample intervals, taken as a local
#: reordering of the samples (a bag's messages written slightly out of order: sorted and
#: counted); a larger one is the clock jumping back and an error (:func:`check_clock`), never
#: a sort, which would leave the rest of the recording off its truth.
MAX_REORDER_STEPS = 5


def check_clock(path: str, t_ns: np.ndarray, *, stream: str = "", item: str = "message",
                first: int = 1) -> int:
    """The number of samples out of time order of a stream, refusing a clock jump back.

    Args:
      path: the file, for the message.
      t_ns: (N,) int64 times, ns, in the stream's order.
      stream: names the stream in the file (a bag's ``topic /imu``), for the message.
      item: what a sample is called in the message (``message``, ``line``).
      first: the number of sample 0 in the message (1-based message or file line).

    Returns:
      the count of samples earlier than an earlier sample (0 when the times never go back).

    Raises:
      DataFormatError: one line naming the sample, its time and the earlier time, when a time
        is more than :data:`MAX_REORDER_STEPS` median sample intervals (of the forward steps)
        before an earlier one.
    """
    t = np.asarray(t_ns, np.int64)
    if t.size < 2:
        return 0
    steps = np.diff(t)
    if (steps >= 0).all():
        return 0
    forward = steps[steps > 0]
    med = float(np.median(forward)) if forward.size else 0.0
    latest = np.maximum.accumulate(t)[:-1]
    back = latest - t[1:]
    jump = np.flatnonzero(back > MAX_REORDER_STEPS * med)
    if jump.size:
        k = int(jump[0]) + 1
        j = int(np.flatnonzero(t[:k] == latest[k - 1])[0])
        head = f"{stream}, " if stream else ""
        raise DataFormatError(
            path, None, f"{head}{item} {k + first}: time {t[k] * 1e-9:.9f} s is "
            f"{back[k - 1] * 1e-9:.6g} s before the time {t[j] * 1e-9:.9f} s of {item} "
            f"{j + first}: the clock jumps back by more than {MAX_REORDER_STEPS} sample "
            f"intervals ({med * 1e-9:.6g} s each); not sorted (fix the clock, or cut the "
            "recording there)")
    return int(np.count_nonzero(back > 0))


def check_rows(path: str, values: np.ndarray, limit: float, names: tuple[str, ...], *,
               unit: str, numbers=None, item: str = "line", norm: bool = False,
               stream: str = "", hint: str = "") -> None:
    """Raise :class:`DataFormatError` for the first row of ``values`` outside a physical bound
    (a stream's fields read row by row: a bag's messages, a TUM file's lines).

    Args:
      path: the file, for the message.
      values: (N, C) the checked fields, named ``names`` (C).
      limit: bound on each value's magnitude (or, with ``norm``, on each row's norm), in
        ``unit``.
      numbers: (N,) the 1-based line or message number of each row (default 1 .. N).
      item: what a row is called (``line``: the number is the error's file line; ``message``);
        stream: names the stream in the file (a bag's ``topic /imu``); hint: added to the
        message (the likely cause).
    """
    v = np.asarray(values, np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.linalg.norm(v, axis=-1)[:, None] if norm else np.abs(v)
    over = np.flatnonzero(~(x <= limit).all(-1))
    if not over.size:
        return
    i = int(over[0])
    n = i + 1 if numbers is None else int(np.asarray(numbers)[i])
    head = (f"{stream}, " if stream else "") + ("" if item == "line" else f"{item} {n}: ")
    if norm:
        msg = (f"{head}position ({', '.join(names)}) has norm {float(x[i, 0]):.6g} "
               f"{unit}, over the physical bound {limit:g} {unit}")
    else:
        c = int(np.argmax(~(x[i] <= limit)))
        msg = (f"{head}{names[c]} = {float(v[i, c])!r} {unit} is outside the physical bound "
               f"|{names[c]}| <= {limit:g} {unit}")
    raise DataFormatError(path, n if item == "line" else None, msg + hint)


def check_times(path: str, t_s: np.ndarray, *, numbers=None, item: str = "line",
                stream: str = "", name: str = "t") -> None:
    """Raise :class:`DataFormatError` for the first timestamp (s) over :data:`MAX_TIME_S` in
    magnitude, or more than :data:`MAX_SPAN_S` after the stream's first (a stray stamp)."""
    t = np.asarray(t_s, np.float64)
    check_rows(path, t[:, None], MAX_TIME_S, (name,), unit="s", numbers=numbers, item=item,
               stream=stream)
    if t.size:
        check_rows(path, (t - t[0])[:, None], MAX_SPAN_S, (f"{name} - {name}[0]",), unit="s",
                   numbers=numbers, item=item, stream=stream)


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

