"""Writing files into a workdir without following links someone else planted there.

Every file the project writes into a workdir goes through these helpers:

- :func:`atomic_write_bytes`, :func:`atomic_write_text` and :func:`atomic_open` (for writers
  that stream: ``fig.savefig(f)``, ``np.savetxt(f, ...)``) write a temporary file in the target's
  folder, ``fsync`` it and ``os.replace`` it over the target. A crash or a full disk leaves the
  old file or the new one, never part of one; a symbolic link planted at the target is replaced
  by the new file, never written through. The new file gets the mode a plain ``open(path, "w")``
  would create, ``0o666 & ~umask`` (``mkstemp``'s 0600 is not kept).
- :func:`open_append` (``metrics.jsonl``) opens with ``O_NOFOLLOW | O_APPEND`` and refuses a
  symbolic link or anything but a regular file with a :class:`pidio_jax.errors.WorkdirError`.
- :func:`ensure_dir` creates a folder the project owns inside a workdir (``trajectories/``,
  ``plots/``, ``tensorboard/``, ``checkpoints/``) and refuses one that is a symbolic link;
  :func:`refuse_symlink` refuses a link at a path the project reads or writes.
- :func:`open_read` opens a file a workdir holds (``config.json``, ``metrics.jsonl``) for
  reading with ``O_NOFOLLOW``: a symbolic link there is refused before anything is read.
- :func:`output_file` checks a file path the user names for an output (``--out``): an existing
  folder, or a path under a file, is refused with a :class:`pidio_jax.errors.UserError` naming
  the flag.
- :func:`write_json` / :func:`read_json` write a strict-JSON file atomically and read one back
  with a one-line error naming the file and line.
- :func:`check_replace` checks a command's output file (``predict``, ``export``) against the
  rule that a command replaces only what it wrote: a path inside a folder it must keep (a
  recordings folder, the recording it reads), under a workdir's folders or at a workdir's own
  names, or an existing file whose first line is not the command's header (a recording's
  truth, a user's table, a symbolic link, a workdir's ``config.json``) is refused with a
  :class:`pidio_jax.errors.UserError` naming the path and why, before anything is written.

An ``OSError`` raised while writing (a full disk, a read-only file system, a denied permission)
names the target path in its ``filename``, not the temporary file's.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

from pidio_jax.errors import UserError, WorkdirError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_open",
    "open_append",
    "ensure_dir",
    "refuse_symlink",
    "open_read",
    "output_file",
    "named_error",
    "check_replace",
    "workdir_of",
    "default_mode",
    "environment_cache_dir",
]

TMP_PREFIX = ".tmp_"


def _umask() -> int:
    """The process's umask (read from /proc where it can be, without changing it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode() -> int:
    """The permission bits of a file created by ``open(path, "w")``: ``0o666 & ~umask``."""
    return 0o666 & ~_umask()


def _named(e: OSError, path: str | os.PathLike) -> OSError:
    """``e`` as the same OSError subclass with ``filename`` the target ``path``."""
    if e.errno is None:
        return e
    out = OSError(e.errno, e.strerror or os.strerror(e.errno), os.fspath(path))
    out.__cause__ = e
    return out


def named_error(e: OSError, path: str | os.PathLike) -> OSError:
    """``e`` as an OSError of the same errno whose ``filename`` is ``path`` (the file being
    written, not a temporary file or a file descriptor)."""
    return _named(e, path)


def refuse_symlink(path: str | os.PathLike) -> None:
    """Raises WorkdirError if ``path`` is a symbolic link (a missing path is fine)."""
    if os.path.islink(path):
        raise WorkdirError(
            f"{os.fspath(path)} is a symbolic link (to {os.readlink(path)!r}); refusing to "
            "write through it: remove it, or use another --workdir"
        )


def ensure_dir(path: str | os.PathLike) -> str:
    """Creates the folder ``path`` (and missing parents) and returns it.

    Raises:
      WorkdirError: ``path`` is a symbolic link (files written into it would land elsewhere) or
        exists and is not a folder.
    """
    refuse_symlink(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise WorkdirError(f"{os.fspath(path)} exists and is not a folder")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise _named(e, path) from e
    return os.fspath(path)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", *,
                encoding: str | None = "utf-8") -> Iterator[IO]:
    """A file object whose contents replace ``path`` when the block ends without an exception.

    Args:
      path: the target file; its folder must exist. A symbolic link at ``path`` is replaced
        (the link's target is not touched).
      mode: "w" (text) or "wb" (bytes).
      encoding: of text mode.

    Yields:
      the open temporary file (in the target's folder, named ``.tmp_*``). On an exception in the
      block it is removed and ``path`` is left as it was.

    Raises:
      OSError: creating, writing or renaming failed; ``filename`` is ``path``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    name = os.path.basename(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{name}.", dir=folder)
    except OSError as e:
        raise _named(e, path) from e
    try:
        f = os.fdopen(fd, mode, **({"encoding": encoding} if mode == "w" else {}))
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    try:
        with f:
            yield f
            try:
                f.flush()
                os.fchmod(f.fileno(), default_mode())
                os.fsync(f.fileno())
            except OSError as e:
                raise _named(e, path) from e
        try:
            os.replace(tmp, path)
        except OSError as e:
            raise _named(e, path) from e
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if isinstance(e, OSError) and e.filename in (None, tmp):
            raise _named(e, path) from e
        raise
    with contextlib.suppress(OSError):  # the rename itself durable where the platform allows
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Replaces ``path`` with ``data`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> None:
    """Replaces ``path`` with ``text`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)


def open_append(path: str | os.PathLike, *, encoding: str = "utf-8") -> IO:
    """``open(path, "a")`` that never follows a symbolic link.

    Returns:
      a text file open for appending (created with :func:`default_mode`).

    Raises:
      WorkdirError: ``path`` is a symbolic link or not a regular file.
      OSError: the file cannot be opened; ``filename`` is ``path``.
    """
    flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
    flags |= getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as e:
        if e.errno == errno.ELOOP:
            refuse_symlink(path)
        raise _named(e, path) from e
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise WorkdirError(f"{os.fspath(path)} is not a regular file; refusing to append to it")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "a", encoding=encoding)


def open_read(path: str | os.PathLike, mode: str = "rb", *, encoding: str = "utf-8") -> IO:
    """``open(path, mode)`` for reading that never follows a symbolic link.

    Args:
      path: a file a workdir holds.
      mode: "rb" or "r" (text, ``encoding``).

    Raises:
      WorkdirError: ``path`` is a symbolic link or not a regular file (naming it).
      OSError: the file cannot be opened (``FileNotFoundError`` for a missing one).
    """
    if mode not in ("r", "rb"):
        raise ValueError(f"mode must be 'r' or 'rb', got {mode!r}")
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if e.errno == errno.ELOOP and os.path.islink(path):
            raise WorkdirError(
                f"{os.fspath(path)} is a symbolic link (to {os.readlink(path)!r}); refusing to "
                "read through it: remove it, or use another --workdir") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise WorkdirError(f"{os.fspath(path)} is not a regular file; refusing to read it")
    os.set_blocking(fd, True)
    return os.fdopen(fd, mode, **({"encoding": encoding} if mode == "r" else {}))


def output_file(path: str | os.PathLike, flag: str = "--out") -> str:
    """Checks an output file path the user gave, before anything is computed or written.

    A symbolic link at ``path`` is fine: the atomic writers replace it, never write through it.
    Missing parent folders are fine too (the writer creates them when it writes); nothing is
    created here, so a command that fails later leaves no new folder.

    Args:
      path: the file to be written.
      flag: how the user gave it (named in the error).

    Returns:
      ``path`` as a string.

    Raises:
      UserError: ``path`` is empty, an existing folder, or under something that is not a
        folder (a file).
    """
    path = os.fspath(path)
    if not path:
        raise UserError(f"{flag} is empty; give a file name")
    if os.path.isdir(path) and not os.path.islink(path):
        raise UserError(f"{flag}={path}: is a folder; give a file name")
    up = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise UserError(f"{flag}={path}: {up} is not a folder, so nothing can be written under "
                        "it")
    return path


#: A folder holding this file is a workdir (:mod:`pidio_jax.workdir`).
WORKDIR_CONFIG = "config.json"
#: The names of the files a workdir's runs write at its top level: an output of another
#: command is never given one of them there (nor ``config.<n>.json``, a kept config).
WORKDIR_NAMES = (WORKDIR_CONFIG, "metrics.jsonl", "normalization.json", "log.txt", ".lock",
                 "results.json", "results.md", "evaluation_meta.json", "data_manifest.json")
#: Bytes of an existing file read to find its header line.
HEADER_BYTES = 4096


def _landing(path: str) -> str:
    """Where a write of ``path`` lands: its folder resolved (links followed), its own name
    kept (:func:`atomic_open` replaces a link there, never follows it)."""
    path = os.path.abspath(path)
    return os.path.join(os.path.realpath(os.path.dirname(path)), os.path.basename(path))


def _inside(path: str, folder: str) -> bool:
    return path != folder and os.path.commonpath([path, folder]) == folder


def workdir_of(path: str | os.PathLike) -> str | None:
    """The workdir a file ``path`` would be written in: the nearest folder above it (links
    resolved) that holds :data:`WORKDIR_CONFIG`, or None."""
    up = os.path.dirname(_landing(os.fspath(path)))
    while True:
        if os.path.isfile(os.path.join(up, WORKDIR_CONFIG)):
            return up
        parent = os.path.dirname(up)
        if parent == up:
            return None
        up = parent


def _first_line(path: str) -> bytes:
    with open_read(path) as f:
        return f.read(HEADER_BYTES).split(b"\n", 1)[0]


def check_replace(path: str | os.PathLike, *, mark: bytes, writer: str,
                  keep: tuple[tuple[str, str], ...] | list = (), flag: str = "--out"
                  ) -> bytes | None:
    """Checks that writing the output file ``path`` replaces nothing ``writer`` did not write.

    Refused, in this order: what :func:`output_file` refuses; a path that is a file of
    ``keep`` or inside a folder of ``keep`` (links resolved; an existing file that is the same
    file, a hard link, too); inside a workdir (:func:`workdir_of`), a path in one of its
    folders (``checkpoints/``, ``trajectories/``, ...) or at one of its own names
    (:data:`WORKDIR_NAMES`, ``config.<n>.json``); an existing path that is a symbolic link,
    not a regular file, or a file whose first line does not start with ``mark`` (the
    writer's header line). Nothing is created or changed.

    Args:
      path: the file to be written.
      mark: the start of the first line of every file ``writer`` writes.
      writer: the command, for messages ("predict").
      keep: ``(path, what)`` pairs: files and folders never written, ``what`` naming each for
        the message ("the --input", "the recordings folder data.root of --workdir").
      flag: how the user gave ``path`` (named in the messages).

    Returns:
      the first line of the writer's earlier output at ``path``, or None when nothing is there.

    Raises:
      UserError: naming ``path`` and why it is refused.
    """
    path = output_file(path, flag)
    at = _landing(path)
    there = os.path.lexists(path)
    for kept, what in keep:
        if not kept:
            continue
        real = os.path.realpath(kept)
        same = at == real or (there and os.path.exists(real) and not os.path.islink(path)
                              and os.path.samefile(path, real))
        if same or _inside(at, real):
            where = "" if same else "inside "
            raise UserError(f"{flag}={path} is {where}{what} ({kept}); refusing to write there: "
                            f"choose another {flag}")
    work = workdir_of(path)
    if work is not None:
        rel = os.path.relpath(at, work)
        name = os.path.basename(at)
        if os.sep in rel:
            raise UserError(f"{flag}={path} is inside the folder {rel.split(os.sep)[0]}/ of the "
                            f"workdir {work}; refusing to write there: choose another {flag}")
        kept_config = name.startswith("config.") and name.endswith(".json")
        if name in WORKDIR_NAMES or kept_config:
            raise UserError(f"{flag}={path} is the workdir {work}'s own {name}; refusing to "
                            f"write it: choose another {flag}")
    if not there:
        return None
    if os.path.islink(path):
        raise UserError(f"{flag}={path} is a symbolic link (to {os.readlink(path)!r}), not a "
                        f"file {writer} wrote; refusing to replace it: remove it or choose "
                        f"another {flag}")
    if not stat.S_ISREG(os.lstat(path).st_mode):
        raise UserError(f"{flag}={path} exists and is not a regular file; refusing to replace "
                        "it")
    try:
        first = _first_line(path)
    except (OSError, WorkdirError) as e:
        raise UserError(f"{flag}={path} exists and cannot be read ({e}); refusing to replace "
                        "it") from None
    if not first.startswith(mark):
        raise UserError(f"{flag}={path} exists and is not a file {writer} wrote (its first "
                        f"line does not start with {mark.decode()!r}); refusing to replace it: "
                        f"remove it or choose another {flag}")
    return first


def environment_cache_dir() -> str:
    """The data cache folder of the current environment: ``$PIDIO_CACHE`` (empty: no cache),
    default ``~/.cache/pidio_jax``. What a saved config records is never used in its place."""
    return os.environ.get(
        "PIDIO_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "pidio_jax"))


# ------------------------------------------------------------------------------------- JSON


def jsonable(obj: Any) -> Any:
    """Plain-JSON form of ``obj``: ConfigDicts, numpy scalars and arrays become Python values,
    tuples become lists, NaN and infinities become None (strict JSON); other objects raise
    ``TypeError`` (no silent ``str()``)."""
    if hasattr(obj, "to_dict") and callable(obj.to_dict):  # an ml_collections.ConfigDict
        obj = obj.to_dict()
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"cannot write a {type(obj).__name__} to JSON: {obj!r}")


def write_json(path: str, obj: Any) -> None:
    """Writes ``jsonable(obj)`` to ``path`` atomically (:func:`atomic_open`: a
    temp file in the same folder, then ``os.replace``): a crash leaves either the old file or
    the new one, never half of one, and a symbolic link at ``path`` is replaced, not followed."""
    text = json.dumps(jsonable(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write_text(path, text)


def read_json(path: str) -> Any:
    """``json.load`` of ``path``; a damaged file raises WorkdirError naming file and line, and
    so does a symbolic link there (:func:`open_read`: never followed)."""
    try:
        with open_read(path, "r") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise WorkdirError(f"{path}: not a text file ({e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise WorkdirError(f"{path}, line {e.lineno}: damaged JSON ({e.msg})") from None
