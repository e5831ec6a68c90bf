"""The training workdir: its files, its lock, its config and metrics.

Checkpoints (their format, writing and reading) belong to :mod:`pidio_jax.checkpoint`.

Layout of a workdir (written by :func:`pidio_jax.training.train_and_evaluate`):

- ``config.json``: the resolved config, written atomically, and only after a fresh start or a
  successful restore; a run that fails before training leaves the workdir as it found it.
  A rerun whose config differs outside :data:`RUN_CONTROL_FIELDS` is refused
  (:class:`ConfigMismatchError`) unless ``config.allow_config_change=True``; then the old
  config is kept as ``config.<n>.json``.
- ``checkpoints/<step>/``: Orbax checkpoints, one per epoch. Kept: the latest, the one before
  it (a fallback when the newest is damaged) and the best by (finite) validation loss.
- ``normalization.json``: input/output statistics and the loss Σ in readable form.
- ``metrics.jsonl`` (one JSON object a line) and ``tensorboard/`` (tensorboardX events).
- ``.lock``: held by the run in progress (see :class:`WorkdirLock`).
- ``damaged_checkpoints/<step>``: checkpoints that failed to restore when a run resumed,
  moved out of Orbax's way (kept for inspection, never deleted).

No file or folder of a workdir is followed as a symbolic link: a link planted at one of the
names above is refused with a :class:`pidio_jax.errors.WorkdirError` naming it (reading or
writing a folder, appending, locking) or replaced by the new file (atomic writes).

Damaged files give a :class:`pidio_jax.errors.WorkdirError` that names the file (and line), and
damaged checkpoints are skipped with a warning in favour of the newest one that restores.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import gc
import json
import math
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import ml_collections
from absl import logging

from pidio_jax import fileio, schema
from pidio_jax.errors import ConfigError, WorkdirError

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
NORM_FILE = "normalization.json"
CHECKPOINT_DIR = "checkpoints"
LOCK_FILE = ".lock"
DAMAGED_DIR = "damaged_checkpoints"
TENSORBOARD_DIR = "tensorboard"
#: The log of the command-line runs (``experiments.cli``), every record with its prefix.
LOG_FILE = "log.txt"
#: Files :func:`remove_fresh_workdir` may remove from a workdir that a failed command created
#: itself and that holds no checkpoint (nothing there to resume).
_FRESH_WORKDIR_FILES = (CONFIG_FILE, METRICS_FILE, NORM_FILE, LOCK_FILE, LOG_FILE,
                        "evaluation_meta.json", "data_manifest.json")
_FRESH_WORKDIR_DIRS = (TENSORBOARD_DIR, CHECKPOINT_DIR)

#: Config fields that may change between a run and its resumption without an error.
RUN_CONTROL_FIELDS = ("num_epochs", "stop_after_steps", "log_every_steps", "allow_config_change")

#: Config fields that name paths of the current environment (the data cache): what a saved
#: config records is not compared with the new one (a workdir moved to another machine resumes).
ENVIRONMENT_FIELDS = ("data.cache_dir",)


class ConfigMismatchError(WorkdirError):
    """The workdir holds a run with a different config."""


# ----------------------------------------------------------------------------------- config


def config_to_dict(config) -> dict:
    """Plain JSON-able dict of a ConfigDict (tuples become lists)."""
    return fileio.jsonable(config)


def _strip_run_control(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in RUN_CONTROL_FIELDS}




def _registered_sources() -> None:
    """Registers the data sources a saved config may name, whose fields and values for older
    configs the schema reads from the registry (:mod:`pidio_jax.data.sources`)."""
    from pidio_jax.data import sources  # noqa: F401


def _with_added_fields(d: dict) -> dict:
    """A copy of the config dict ``d`` read as the current schema (:func:`pidio_jax.schema.
    upgrade`; applied to both sides of the comparison)."""
    _registered_sources()
    return schema.upgrade(d)


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: {a!r} -> {b!r}"]


def has_checkpoints(workdir: str) -> bool:
    folder = os.path.join(workdir, CHECKPOINT_DIR)
    return os.path.isdir(folder) and any(n.isdigit() for n in os.listdir(folder))


def load_config_dict(workdir: str) -> dict | None:
    """The saved config of ``workdir`` as a dict; None for a workdir without one and without
    checkpoints. A missing config beside checkpoints, or a damaged one, is a WorkdirError."""
    path = os.path.join(workdir, CONFIG_FILE)
    if not os.path.exists(path):
        if has_checkpoints(workdir):
            raise WorkdirError(
                f"{path} is missing but {os.path.join(workdir, CHECKPOINT_DIR)} holds "
                "checkpoints: the config of that run is unknown. Restore config.json (from a "
                "backup, or write the config you trained with), or use a new --workdir."
            )
        return None
    d = fileio.read_json(path)
    if not isinstance(d, dict) or "mode" not in d or "data" not in d:
        raise WorkdirError(f"{path}: not a pidio_jax config (expected an object with 'mode', "
                           f"'data', ...; got {type(d).__name__})")
    return d


def load_config(workdir: str) -> ml_collections.ConfigDict:
    """The resolved config saved in ``workdir`` (WorkdirError if there is none), with the
    :data:`pidio_jax.schema.ADDED_FIELDS` a config saved before them lacks set to their defaults."""
    d = load_config_dict(workdir)
    if d is None:
        raise WorkdirError(f"{workdir} is not a training workdir (no {CONFIG_FILE}); train into "
                           "it first with python -m experiments.train")
    return ml_collections.ConfigDict(_with_added_fields(d))


def load_valid_config(workdir: str) -> ml_collections.ConfigDict:
    """:func:`load_config`, validated with the schema a training run is
    (:func:`pidio_jax.schema.validate`): what evaluating, predicting, exporting and
    ``init_from`` read.

    Raises:
      WorkdirError: no config, or a damaged one.
      ConfigError: ``<workdir>/config.json: config field X=V: must be <rule>`` for the first
        field that breaks its rule (an edited config.json).
    """
    from pidio_jax.errors import ConfigError

    config = load_config(workdir)  # the sources are registered
    try:
        schema.validate(config)
    except ConfigError as e:
        raise ConfigError(f"{os.path.join(workdir, CONFIG_FILE)}: {e}") from None
    return config


def saved_data_block(workdir: str) -> dict | None:
    """The ``data`` block of ``workdir``'s saved config, or None when there is no workdir, no
    config or a damaged one (the full checks of a run name what is wrong). Reads one file."""
    try:
        saved = load_config_dict(workdir) if os.path.isdir(workdir) else None
    except (ConfigError, WorkdirError, OSError, ValueError):
        return None
    return saved["data"] if saved and isinstance(saved["data"], dict) else None


def check_saved_config(workdir: str) -> None:
    """Validates ``workdir``'s saved config as :func:`load_valid_config` does, when it has one
    (what a rerun of training on it checks before comparing configs).

    Raises:
      ConfigError, WorkdirError: as :func:`load_valid_config`.
    """
    if load_config_dict(workdir) is not None:
        load_valid_config(workdir)


class ConfigPlan:
    """What saving the config will do, decided before anything is written.

    ``plan = plan_config(config, workdir)`` checks the new config against the saved one and
    raises :class:`ConfigMismatchError` if they differ without ``allow_config_change``;
    ``plan.commit()`` (after a successful restore or a fresh start) writes it.
    """

    def __init__(self, workdir: str, new: dict, old: dict | None, diffs: list[str]):
        self.workdir, self.new, self.old, self.diffs = workdir, new, old, diffs
        #: Callables run by :meth:`commit` after the config is written (the data record).
        self.after: list[Callable[[], Any]] = []

    @property
    def changed(self) -> bool:
        return bool(self.diffs)

    def commit(self) -> None:
        path = os.path.join(self.workdir, CONFIG_FILE)
        if self.old != self.new:
            self._write_config(path)
        for fn in self.after:
            fn()

    def _write_config(self, path: str) -> None:
        if self.diffs:
            n = 1
            while os.path.exists(os.path.join(self.workdir, f"config.{n}.json")):
                n += 1
            fileio.write_json(os.path.join(self.workdir, f"config.{n}.json"), self.old)
            logging.warning("config changed (%s); old config kept as config.%d.json",
                            "; ".join(self.diffs), n)
        fileio.write_json(path, self.new)


def plan_config(
    config,
    workdir: str,
    *,
    allow_fresh: bool = False,
    flag_hint: str = "--config.allow_config_change=True",
) -> ConfigPlan:
    """Checks ``config`` against ``workdir``'s saved config (see :class:`ConfigPlan`).

    Args:
      config: the new config.
      workdir: the workdir (may lack a config).
      allow_fresh: a differing config is accepted (with a warning) because there is nothing to
        resume, e.g. a workdir whose run failed before its first checkpoint.
      flag_hint: how the user allows a config change (named in the error).
    """
    new = config_to_dict(config)
    old = load_config_dict(workdir)
    if old is None:
        return ConfigPlan(workdir, new, None, [])
    diffs = _diff(_strip_run_control(_with_added_fields(old)),
                  _strip_run_control(_with_added_fields(new)))
    diffs = [d for d in diffs if d.split(":", 1)[0] not in ENVIRONMENT_FIELDS]
    if diffs and allow_fresh:
        logging.warning("%s has no checkpoint; starting afresh with the new config (%s)",
                        workdir, "; ".join(diffs[:5]))
    elif diffs and not new.get("allow_config_change", False):
        raise ConfigMismatchError(
            f"{os.path.join(workdir, CONFIG_FILE)} holds a different config; refusing to resume "
            f"or overwrite. Differences (old -> new): {'; '.join(diffs[:20])}. Use a new "
            f"--workdir, or pass {flag_hint} to resume from the existing checkpoints with the "
            "new config (the old config is kept as config.<n>.json)."
        )
    return ConfigPlan(workdir, new, old, diffs)


# ------------------------------------------------------------------------------------- lock


class WorkdirLock:
    """Exclusive lock of a workdir for one run (``with WorkdirLock(workdir): ...``).

    The lock is an ``fcntl.flock`` on ``workdir/.lock``, which holds the owner's pid, host and
    command line (:data:`LOCK_INFO`). The kernel drops the lock when its process dies (kill -9
    included), so a ``.lock`` left behind by a killed run is stale: the next run takes it over
    with a warning naming the recorded owner. A second run while the first is alive raises
    :class:`WorkdirError` naming the workdir and the running process. The file is removed on
    release.

    ``.lock`` is opened with ``O_NOFOLLOW``: a symbolic link there, a hard link (a file with
    more than one name) or anything but a regular file is refused with a WorkdirError, so the
    lock never truncates or writes another file. Only the fields of :data:`LOCK_INFO` are ever
    shown from a lock file, never its raw bytes.
    """

    def __init__(self, workdir: str):
        self.workdir = workdir
        self.path = os.path.join(workdir, LOCK_FILE)
        self._fd: int | None = None

    def _open(self) -> int:
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
        flags |= getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as e:
            if e.errno == errno.ELOOP or os.path.islink(self.path):
                raise WorkdirError(
                    f"{self.path} is a symbolic link; refusing to use it as the lock of "
                    f"{self.workdir} (remove it, or use another --workdir)") from None
            raise WorkdirError(f"cannot lock {self.workdir}: cannot open {self.path} "
                               f"({e.strerror or e})") from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            what = "not a regular file" if not stat.S_ISREG(st.st_mode) else (
                f"a file with {st.st_nlink} names (a hard link)")
            raise WorkdirError(f"{self.path} is {what}; refusing to use it as the lock of "
                               f"{self.workdir} (remove it, or use another --workdir)")
        os.set_blocking(fd, True)
        return fd

    def acquire(self) -> None:
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = lock_owner(_read_fd(fd)) or "unknown process"
                os.close(fd)
                raise WorkdirError(
                    f"{self.workdir} is in use by another run ({owner}); wait for it to finish, "
                    "stop it, or use another --workdir"
                ) from None
            # The file may have been removed by its previous owner between open and flock.
            try:
                same = os.path.samestat(os.fstat(fd), os.lstat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        stale = _read_fd(fd)
        if stale.strip():
            logging.warning("taking over the stale lock %s of a run that is gone (%s)",
                            self.path, lock_owner(stale) or "owner not recorded")
        info = (f"pid {os.getpid()} on {socket.gethostname()} since "
                f"{time.strftime('%Y-%m-%d %H:%M:%S')}: {' '.join(sys.argv)}")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, info.encode(), 0)
        except OSError as e:
            os.close(fd)
            raise WorkdirError(f"cannot lock {self.workdir}: cannot write {self.path} "
                               f"({e.strerror or e})") from None
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            if os.path.samestat(os.fstat(self._fd), os.lstat(self.path)):
                os.remove(self.path)
        os.close(self._fd)  # closing drops the flock
        self._fd = None

    def __enter__(self) -> WorkdirLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


#: What a lock file holds: ``pid <pid> on <host> since <YYYY-mm-dd HH:MM:SS>: <command line>``.
LOCK_INFO = re.compile(
    r"pid (?P<pid>\d{1,10}) on (?P<host>[^\s\x00-\x1f\x7f]{1,255}) since "
    r"(?P<since>\d{4}-\d\d-\d\d \d\d:\d\d:\d\d): (?P<command>[^\x00-\x1f\x7f]{0,4000})\Z"
)


def lock_owner(text: str) -> str | None:
    """``"pid N on HOST since DATE: COMMAND"`` parsed from a lock file's text (re-formatted
    from its fields, the command cut to 300 characters), or None when the text is not what
    :class:`WorkdirLock` writes."""
    m = LOCK_INFO.match(text.strip("\n"))
    if m is None:
        return None
    command = m["command"] if len(m["command"]) <= 300 else m["command"][:297] + "..."
    return f"pid {m['pid']} on {m['host']} since {m['since']}: {command}"


def _read_fd(fd: int) -> str:
    try:
        return os.pread(fd, 4096, 0).decode(errors="replace")
    except OSError:
        return ""


# ------------------------------------------------------------------------ errors and stderr


@contextlib.contextmanager
def quiet_stderr_on_error(close: Callable[[], Any] | None = None, settle_s: float = 0.5):
    """Holds back what is written to stderr (fd 2) inside the block; on success it is passed
    on; on an exception ``close`` is called and, after ``settle_s`` and a garbage collection,
    the held text is dropped: a failed Orbax read or write makes tensorstore's threads and
    asyncio print hundreds of "Event loop is closed" / "Task exception was never retrieved"
    tracebacks as its pending futures complete, none of which says more than the exception
    itself (which propagates)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as buf:
        os.dup2(buf.fileno(), 2)
        failed = False
        try:
            yield
        except BaseException:
            failed = True
            if close is not None:
                with contextlib.suppress(Exception):
                    close()
            time.sleep(settle_s)
            gc.collect()
            raise
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if not failed:
                buf.seek(0)
                held = buf.read()
                if held:
                    os.write(2, held)


def _one_line(e: BaseException) -> str:
    text = f"{type(e).__name__}: {e}".strip().splitlines()
    first = text[0] if text else type(e).__name__
    return first[:300]


def is_disk_full(e: BaseException | None) -> bool:
    """True when ``e`` or an exception it was raised from/with is a 'no space left' error."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno == errno.ENOSPC:
            return True
        if "No space left on device" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


def disk_full_message(e: BaseException, workdir: str) -> str:
    """The one-line report of a full disk (``e`` satisfies :func:`is_disk_full`) met while a run
    used ``workdir``: ``no space left on device (writing <file>)`` naming the file being written
    where an ``OSError`` of ``e``'s chain names one (the data cache, a checkpoint), otherwise
    ``no space left on device while writing to <workdir>``."""
    seen = set()
    x = e
    while x is not None and id(x) not in seen:
        seen.add(id(x))
        if isinstance(x, OSError) and x.filename:
            return f"no space left on device (writing {x.filename})"
        x = x.__cause__ or x.__context__
    return f"no space left on device while writing to {os.path.abspath(workdir)}"


# ---------------------------------------------------------------------------------- metrics


def _import_summary_writer():
    """tensorboardX.SummaryWriter, also where an installed but broken torch (a missing shared
    library raises OSError, which tensorboardX's optional ``import torch`` does not catch) would
    make the import fail: then torch is hidden while tensorboardX is imported (scalars need no
    torch) and the module table is restored afterwards."""
    try:
        from tensorboardX import SummaryWriter

        return SummaryWriter
    except OSError as err:
        logging.warning("tensorboardX import failed (%s); retrying without torch", err)
    for name in [m for m in sys.modules if m == "tensorboardX" or m.startswith("tensorboardX.")]:
        del sys.modules[name]
    had = "torch" in sys.modules
    saved = sys.modules.get("torch")
    sys.modules["torch"] = None  # makes ``import torch`` raise ImportError
    try:
        from tensorboardX import SummaryWriter
    finally:
        if had:
            sys.modules["torch"] = saved
        else:
            del sys.modules["torch"]
    return SummaryWriter


def read_metrics(path: str, *, repair: bool = False) -> list[dict]:
    """The records of a ``metrics.jsonl``.

    A torn last line (a kill during a write) is dropped with a warning (and, with ``repair``,
    removed from the file); a damaged line elsewhere raises WorkdirError naming file and line.
    A symbolic link at ``path`` is refused (WorkdirError) before anything is read.
    """
    if not os.path.lexists(path):
        return []
    with fileio.open_read(path) as f:
        lines = f.read().decode(errors="replace").split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    records = []
    for i, ln in enumerate(lines, start=1):
        if not ln.strip():
            continue
        try:
            rec = json.loads(ln)
            if not isinstance(rec, dict):
                raise ValueError("not an object")
            records.append(rec)
        except ValueError as e:
            if i == len(lines):
                logging.warning("%s, line %d: dropping a torn last line (%s)", path, i, e)
                if repair:
                    _rewrite_lines(path, records)
                break
            raise WorkdirError(f"{path}, line {i}: damaged record ({e})") from None
    return records


def _rewrite_lines(path: str, records: list[dict]) -> None:
    """Replaces ``path`` atomically with ``records``, one JSON object a line."""
    with fileio.atomic_open(path, "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")


class MetricWriter:
    """Scalars to metrics.jsonl and TensorBoard (tensorboardX).

    Opening it for a run resumed at ``resume_step`` drops the records written after that step
    (they are recomputed) and a torn last line. ``extra`` fields go into every record. A
    ``metrics.jsonl`` or ``tensorboard/`` that is a symbolic link is refused (WorkdirError
    naming it) before anything is read or written; records are appended with
    ``O_NOFOLLOW | O_APPEND`` (:func:`pidio_jax.fileio.open_append`).
    """

    def __init__(self, workdir: str, resume_step: int, **extra):
        self.path = os.path.join(workdir, METRICS_FILE)
        self.extra = extra
        fileio.refuse_symlink(self.path)
        records = read_metrics(self.path)
        keep = [r for r in records if r.get("step", 0) <= resume_step]
        if os.path.exists(self.path) and len(keep) != _count_lines(self.path):
            _rewrite_lines(self.path, keep)
        tb_dir = fileio.ensure_dir(os.path.join(workdir, TENSORBOARD_DIR))
        self._file = fileio.open_append(self.path)
        try:
            SummaryWriter = _import_summary_writer()
            self._tb = SummaryWriter(tb_dir)
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            logging.warning("tensorboardX not installed; no TensorBoard events")
            self._tb = None

    def write(self, step: int, split: str, values: dict, **extra) -> None:
        record = {"step": int(step), "split": split, **self.extra, **extra}
        record.update({k: float(v) for k, v in values.items()})
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(f"{split}/{k}", float(v), int(step))

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._file.close()
        if self._tb is not None:
            with contextlib.suppress(Exception):
                self._tb.close()


def early_stopping_state(records: list[dict], step: int) -> tuple[float, int, int]:
    """(best validation loss, its epoch, epochs since it) of the epoch records up to ``step``.

    ``records`` are the rows of ``metrics.jsonl``; an epoch improves on the best when its
    validation loss is strictly lower. With no epoch yet: (inf, -1, 0).
    """
    best, best_epoch, since = math.inf, -1, 0
    for r in records:
        if r.get("split") == "epoch" and r.get("step", 0) <= step and "val_loss" in r:
            if r["val_loss"] < best:
                best, best_epoch, since = r["val_loss"], int(r.get("epoch", -1)), 0
            else:
                since += 1
    return best, best_epoch, since



def training_time(workdir: str) -> tuple[float, int]:
    """(seconds, epochs) of a workdir's training, summed over every invocation that trained it
    (the ``epoch_time_s`` of the epoch records of its metrics.jsonl)."""
    epochs = [r for r in read_metrics(os.path.join(workdir, METRICS_FILE))
              if r.get("split") == "epoch"]
    return float(sum(r.get("epoch_time_s", 0.0) for r in epochs)), len(epochs)


class NullWriter:
    """The :class:`MetricWriter` of processes other than the primary one: writes nothing."""

    def write(self, step: int, split: str, values: dict, **extra) -> None:
        del step, split, values, extra

    def close(self) -> None:
        pass


def _count_lines(path: str) -> int:
    with fileio.open_read(path) as f:
        return sum(1 for ln in f if ln.strip())


def remove_fresh_workdir(workdir: str) -> bool:
    """Removes ``workdir`` if it holds only what a run writes before its first checkpoint
    (a config, empty metrics, a lock, TensorBoard events); True if it was removed. Anything
    else in it (a checkpoint, a file of the user's) keeps it."""
    if os.path.islink(workdir) or not os.path.isdir(workdir):
        return False
    names = set(os.listdir(workdir))
    if names - set(_FRESH_WORKDIR_FILES) - set(_FRESH_WORKDIR_DIRS):
        return False
    ckpts = os.path.join(workdir, CHECKPOINT_DIR)
    if os.path.isdir(ckpts) and os.listdir(ckpts):
        return False
    lock = os.path.join(workdir, LOCK_FILE)
    if os.path.lexists(lock):  # another run may have started in it meanwhile
        try:
            fd = os.open(lock, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        finally:
            os.close(fd)
    for name in names:
        path = os.path.join(workdir, name)
        if name in _FRESH_WORKDIR_DIRS and not os.path.islink(path) and os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                os.remove(path)
    try:
        os.rmdir(workdir)
    except OSError:
        return False
    return True
