"""What the experiments' mains share: flag parsing with clear errors, quiet logs, exit codes.

``cli.run(main)`` replaces ``absl.app.run(main)``:

- ``--help`` (``-h``, ``--helpshort``, ``--helpfull``) prints the module doc, the config modes,
  variants and domains, and the flags, and exits 0;
- a config field given twice (``--config.x=a --config.x=b``) takes the last value, whatever
  its type (:func:`last_overrides`); a ``--workdir`` that is empty, a file or under a file is
  one line ``error: ...`` (exit 2) before anything runs;
- a user error (unknown config field, a config file that does not load, a bad flag value,
  :class:`pidio_jax.errors.UserError`, :class:`pidio_jax.data.DataFormatError`, a full disk, a
  denied permission or a read-only file system, out of device memory) prints one line
  ``error: ...`` and exits 2; Ctrl-C prints ``error: interrupted; rerun the same command to
  resume: <command>`` and exits 130; a diverging run
  (:class:`pidio_jax.errors.DivergenceError`) prints one line and exits 1; a ``--workdir`` the
  failed command created and left without a checkpoint is removed; anything else is a bug and
  keeps its traceback (see docs/errors.md);
- glibc's allocator keeps freed memory for reuse (:func:`pidio_jax.hostmem.tune_malloc`; off
  with ``PIDIO_JAX_TUNE_MALLOC=0``), so a CPU train step does not page-fault its buffers anew
  on every step;
- log records of other libraries below WARNING (Orbax, JAX's backend probing) and their known
  harmless warnings are hidden, so a normal run prints only our own progress lines; Python
  warnings (the readers' repairs) print as ``warning: <message>``, without their source line.
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import importlib.util
import logging as std_logging
import os
import shlex
import signal
import sys
import warnings

from absl import app, flags
from absl import logging as absl_logging

from experiments.configs import common
from pidio_jax import fileio, hostmem
from pidio_jax import workdir as wd
from pidio_jax.data import DataFormatError
from pidio_jax.errors import DivergenceError, UserError, WorkdirError
from pidio_jax.workdir import is_disk_full

FLAGS = flags.FLAGS
HELP_FLAGS = ("--help", "-h", "-help", "--helpshort", "--helpfull", "-?")

#: Names users type for config fields, and the field they mean.
SYNONYMS = {
    "learning_rate": "optim.lr", "lr": "optim.lr", "epochs": "num_epochs",
    "hidden_size": "model.hidden", "hidden": "model.hidden", "dropout": "model.dropout",
    "batch": "batch_size", "root": "data.root", "data_root": "data.root",
    "window": "data.window", "chunk": "data.chunk", "method": "mode",
}

_OWN = (os.path.dirname(os.path.dirname(os.path.abspath(__file__))),)
_NOISE = ("Unable to initialize backend", "Given directory is read only",
          "An NVIDIA GPU may be present", "Platform 'tpu'",
          "Failed to read Metadata file", "Metadata file does not exist", "No space left on device")


class _QuietFilter(std_logging.Filter):
    """Keeps our own records, and other libraries' warnings that are not known noise."""

    def filter(self, record: std_logging.LogRecord) -> bool:
        path = os.path.abspath(record.pathname or "")
        if path.startswith(_OWN) and "site-packages" not in path:
            return True
        if record.levelno < std_logging.WARNING:
            return False
        msg = record.getMessage()
        return not any(n in msg for n in _NOISE)


flags.DEFINE_bool("verbose", False, "Also print diagnostics (DEBUG records) on the console; the "
                  "workdir's log.txt always holds them.")

#: The workdir's log file: every record of the command, with absl's prefix (level, time,
#: thread, file:line), including the diagnostics (DEBUG records) that the console leaves out.
LOG_FILE = wd.LOG_FILE


class _ConsoleFormatter(std_logging.Formatter):
    """The message alone for information, ``warning: message`` / ``error: message`` above it;
    the workdir's log file keeps absl's full prefix."""

    def format(self, record: std_logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.levelno >= std_logging.WARNING:
            msg = f"{std_logging.getLevelName(record.levelno).lower()}: {msg}"
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        return msg


class _LevelFilter(std_logging.Filter):
    """Drops records below INFO (diagnostics) unless ``--verbose``."""

    def filter(self, record: std_logging.LogRecord) -> bool:
        verbose = FLAGS.is_parsed() and "verbose" in FLAGS and FLAGS.verbose
        return verbose or record.levelno >= std_logging.INFO


class WorkdirLog(std_logging.Handler):
    """Appends every record, absl-formatted, to ``<workdir>/log.txt``.

    Records are held in memory until the workdir exists (a run creates it after its checks),
    so a command that fails before that writes nothing. The file is opened with
    :func:`pidio_jax.fileio.open_append` (a planted symbolic link is refused); a log file that
    cannot be written is given up with one warning, never failing the run.
    """

    MAX_PENDING = 10_000

    def __init__(self, workdir: str):
        super().__init__(level=std_logging.DEBUG)
        self.path = os.path.join(workdir, LOG_FILE)
        self._pending: list[str] = []
        self._file = None
        self._dead = False
        self.setFormatter(absl_logging.PythonFormatter())

    def emit(self, record: std_logging.LogRecord) -> None:
        if self._dead:
            return
        try:
            text = self.format(record) + "\n"
        except Exception:  # noqa: BLE001 - a record that cannot be formatted is dropped
            return
        if self._file is None:
            if not os.path.isdir(os.path.dirname(self.path) or "."):
                if len(self._pending) < self.MAX_PENDING:
                    self._pending.append(text)
                return
            try:
                self._file = fileio.open_append(self.path)
            except (OSError, WorkdirError) as e:
                self._dead = True
                print(f"warning: not writing the log file {self.path}: {e}", file=sys.stderr)
                return
            self._file.write("".join(self._pending))
            self._pending = []
        try:
            self._file.write(text)
            self._file.flush()
        except OSError:
            self._dead = True

    def close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
        super().close()


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` of the mains: a warning (a reader's repair of a data file, a
    recording unlike the training data) becomes an absl WARNING record of its message alone,
    printed ``warning: <message>`` and kept in the workdir's log file, without Python's
    ``file:line: Category`` prefix and source line (the message names the data file and line
    itself). Categories other than ``UserWarning`` and its subclasses keep their name."""
    text = str(message)
    if not issubclass(category, UserWarning):
        text = f"{category.__name__}: {text}"
    absl_logging.warning("%s", text)


def quiet_logs() -> None:
    """Console logs for people: :class:`_QuietFilter` and :class:`_LevelFilter` on the absl
    handler and the root logger's handlers, messages without absl's prefix
    (:class:`_ConsoleFormatter`); absl's verbosity at DEBUG so that the workdir's log file
    (:class:`WorkdirLog`) receives the diagnostics too; Python warnings through
    :func:`show_warning`."""
    warnings.showwarning = show_warning
    absl = absl_logging.get_absl_handler()
    handlers = [absl, *std_logging.getLogger().handlers]
    for h in handlers:
        if isinstance(h, WorkdirLog):
            continue
        if not any(isinstance(f, _QuietFilter) for f in h.filters):
            h.addFilter(_QuietFilter())
        if not any(isinstance(f, _LevelFilter) for f in h.filters):
            h.addFilter(_LevelFilter())
    absl.setFormatter(_ConsoleFormatter())
    absl_logging.set_verbosity(absl_logging.DEBUG)


def log_to_workdir(workdir: str) -> WorkdirLog:
    """Adds a :class:`WorkdirLog` for ``workdir`` to absl's logger (once per workdir)."""
    logger = absl_logging.get_absl_logger()
    path = os.path.join(workdir, LOG_FILE)
    for h in logger.handlers:
        if isinstance(h, WorkdirLog) and h.path == path:
            return h
    handler = WorkdirLog(workdir)
    handler.addFilter(_QuietFilter())
    logger.addHandler(handler)
    return handler


def fail(message: str, code: int = 2, *, at_once: bool = False) -> None:
    """Prints ``error: message`` as one line to stderr and exits with ``code``.

    Args:
      message: the report (made one line).
      code: the exit status.
      at_once: end the process without the interpreter's teardown (after the log files and
        the standard streams are flushed). For Ctrl-C: XLA's threads may still be running the
        work the interrupt cut short, and tearing the interpreter down under them can crash
        the process (SIGSEGV) after the report.
    """
    text = " ".join(str(message).split())
    print(f"error: {text}", file=sys.stderr, flush=True)
    # Background threads of a failed library call (tensorstore) may still print as the
    # interpreter exits; the line above is the report.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    if at_once:
        std_logging.shutdown()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os._exit(code)
    sys.exit(code)


def help_text() -> str:
    """The module doc of the running main, the config choices and its flags."""
    main = sys.modules.get("__main__")
    doc = (getattr(main, "__doc__", None) or "").strip()
    choices = (
        f"Config arg `<mode>[,<variant>]`: modes {' | '.join(common.MODES)}; variants "
        f"{', '.join(common.VARIANTS)} (none: the config defaults, 100 epochs). Domains: "
        f"{', '.join(common.DOMAINS)} (experiments/configs/<domain>.py). Any config field can "
        "be set with --config.<field>=<value>, e.g. --config.optim.lr=3e-4."
    )
    return f"{doc}\n\n{choices}\n\nFlags:\n{FLAGS.main_module_help()}\n"


def _config_paths(config) -> list[str]:
    out = []
    for k, v in config.items():
        if hasattr(v, "items"):
            out += [f"{k}.{p}" for p in _config_paths(v)]
        else:
            out.append(k)
    return out


def suggest(name: str, paths: list[str]) -> list[str]:
    """Fields of ``paths`` a user may have meant by ``name``."""
    out = [SYNONYMS[name]] if SYNONYMS.get(name) in paths else []
    leaf = name.rsplit(".", 1)[-1]
    out += [p for p in paths if p.rsplit(".", 1)[-1] == leaf]
    out += difflib.get_close_matches(name, paths, n=3, cutoff=0.6)
    leaves = {p.rsplit(".", 1)[-1]: p for p in paths}
    out += [leaves[m] for m in difflib.get_close_matches(leaf, list(leaves), n=3, cutoff=0.6)]
    return list(dict.fromkeys(p for p in out if p != name))[:3]


def _load_config_file(spec: str):
    path, _, arg = spec.partition(":")
    module_spec = importlib.util.spec_from_file_location("_pidio_config", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module.get_config(arg or None)


def _unknown_fields(argv, config_flag: str, config=None):
    """The ``--config.<path>`` arguments whose path is not a field, with suggestions."""
    spec = next((a.split("=", 1)[1] for a in argv if a.startswith(f"--{config_flag}=")), None)
    try:
        if config is None:
            config = FLAGS[config_flag].value
        if spec is not None:
            config = _load_config_file(spec)
        paths = _config_paths(config)
    except Exception:  # the config itself does not load: reported by the caller
        return None
    prefix = f"--{config_flag}."
    bad = []
    for a in argv:
        if a.startswith(prefix):
            name = a[len(prefix):].split("=", 1)[0]
            if name not in paths and not any(p.startswith(name + ".") for p in paths):
                bad.append((name, suggest(name, paths)))
    return bad


def _config_load_error(value) -> str | None:
    """The reason a config file flag failed to load, or None when it loaded."""
    if value is None or hasattr(type(value), "items"):
        return None
    try:
        value.mode  # noqa: B018 - ml_collections' error object raises its load error here
    except Exception as e:
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        return lines[-1] if lines else str(e)
    return None


def _illegal_value_message(e: Exception) -> str:
    text = str(e)
    if "Error whilst parsing config file" in text:
        head = text.split(":", 1)[0]
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        return f"{head}: {lines[-1]}"
    return text


def _fail_unknown(bad) -> None:
    parts = []
    for name, near in bad:
        hint = f"; did you mean {' or '.join(near)}?" if near else ""
        parts.append(f"the config has no field {name!r}{hint}")
    fail("; ".join(parts) + " (--help lists the config fields' syntax)")


def define_config_dict(name: str, config, help_string: str) -> None:
    """``config_flags.DEFINE_config_dict`` for a main: it parses ``--name.<field>`` overrides of
    ``sys.argv`` when called, so an unknown field is reported here, as one line."""
    from ml_collections import config_flags

    try:
        config_flags.DEFINE_config_dict(name, config, help_string)
    except (AttributeError, KeyError):
        bad = _unknown_fields(sys.argv, name, config)
        if not bad:
            raise
        _fail_unknown(bad)


def last_overrides(argv: list[str], config_flag: str, flag_values=FLAGS) -> list[str]:
    """``argv`` with only the last of the ``--<config_flag>.<field>`` overrides of each field.

    absl accumulates a flag given twice when it is a multi-value flag (the tuple fields of
    ``ml_collections`` config flags), so ``--config.model.fc_features=(16,)
    --config.model.fc_features=(8,)`` would set ``(16, 8)``; with the earlier ones dropped,
    the last value wins for every type, as it does for scalars. Both ``--f=v`` and ``--f v``
    (for a non-boolean field) are understood, and ``--no<config_flag>.<field>`` counts as the
    boolean field.

    Args:
      argv: the command line (``argv[0]`` the program).
      config_flag: the config flag's name.
      flag_values: the ``absl.flags.FlagValues`` the config flag is defined in.
    """
    prefix = f"{config_flag}."
    tokens: list[tuple[str | None, list[str]]] = []  # (field or None, its tokens)
    i = 0
    while i < len(argv):
        arg = argv[i]
        name = None
        if i > 0 and arg.startswith("-") and arg != "--":
            bare = arg.lstrip("-").split("=", 1)[0]
            field = bare[2:] if bare.startswith("no" + prefix) else bare
            if field.startswith(prefix):
                name = field
        if arg == "--":
            tokens += [(None, [a]) for a in argv[i:]]
            break
        if name is None:
            tokens.append((None, [arg]))
            i += 1
            continue
        group = [arg]
        takes_value = ("=" not in arg and name in flag_values and not flag_values[name].boolean
                       and i + 1 < len(argv))
        if takes_value:
            group.append(argv[i + 1])
        tokens.append((name, group))
        i += len(group)
    last = {name: k for k, (name, _) in enumerate(tokens) if name is not None}
    return [t for k, (name, group) in enumerate(tokens) if name is None or last[name] == k
            for t in group]


def make_parser(config_flag: str | None = "config"):
    """An absl ``flags_parser`` reporting config and flag mistakes through :func:`fail`; a
    config field given more than once takes its last value (:func:`last_overrides`)."""

    def parse(argv):
        if config_flag:
            argv = last_overrides(argv, config_flag)
        if any(a.split("=", 1)[0] in HELP_FLAGS for a in argv[1:]):
            try:
                FLAGS([argv[0]])
            except flags.Error:
                pass
            print(help_text())
            sys.exit(0)
        try:
            rest = FLAGS(argv)
        except flags.IllegalFlagValueError as e:
            fail(_illegal_value_message(e))
        except flags.Error as e:
            fail(f"{e} (see --help)")
        except (AttributeError, KeyError):
            bad = _unknown_fields(argv, config_flag) if config_flag else None
            if not bad:
                raise
            _fail_unknown(bad)
        if config_flag:
            spec = next((a.split("=", 1)[1] for a in argv if a.startswith(f"--{config_flag}=")),
                        "")
            reason = _config_load_error(FLAGS[config_flag].value)
            if reason:
                fail(f"cannot load the config file {spec.split(':')[0]!r}: {reason}")
        return rest

    return parse


def cpu_name() -> str:
    """The processor's model name (``/proc/cpuinfo``; ``platform`` elsewhere), for tables."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            return next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


#: errnos of an ``OSError`` the user causes and can fix (permissions, a read-only file system,
#: a quota): reported as one line naming the file.
USER_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS, errno.EDQUOT)

def _chain(e: BaseException):
    """``e`` and the exceptions it was raised from or during, outermost first."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def resume_command() -> str:
    """The command line of this process as a user typed it (``python -m <module> <args>``)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    head = ["python", "-m", spec.name] if spec is not None and spec.name else [sys.argv[0]]
    return shlex.join([*head, *sys.argv[1:]])


def _batch_size(config_flag: str | None):
    try:
        return int(FLAGS[config_flag].value.batch_size) if config_flag else None
    except Exception:  # no config flag, or no batch_size in it
        return None


def failure(e: BaseException, config_flag: str | None = "config") -> tuple[int, str] | None:
    """(exit status, one-line message) of an exception a user caused, or None for a bug.

    Args:
      e: the exception that ended the main.
      config_flag: the name of the main's config flag (for the batch size of an out-of-memory
        error), or None.
    """
    if isinstance(e, KeyboardInterrupt):
        return 130, f"interrupted; rerun the same command to resume: {resume_command()}"
    if isinstance(e, (UserError, DataFormatError)):
        return 2, str(e)
    if isinstance(e, DivergenceError):
        return 1, str(e)
    if not isinstance(e, Exception):
        return None
    if is_disk_full(e):
        where = next((x.filename for x in _chain(e)
                      if isinstance(x, OSError) and x.filename), None)
        return 2, "no space left on device" + (f" (writing {where})" if where else "")
    for x in _chain(e):
        if isinstance(x, OSError) and x.errno in USER_ERRNOS:
            where = x.filename or "a file"
            return 2, (f"{os.strerror(x.errno).lower()}: {where} (check its permissions and "
                       "its file system, or choose another --workdir or $PIDIO_CACHE)")
    text = str(e)
    if "RESOURCE_EXHAUSTED" in text:
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")[:200]
        bs = _batch_size(config_flag)
        hint = (f" with batch_size={bs}; lower it, e.g. --config.batch_size={max(1, bs // 2)}"
                if bs else "; lower the batch size")
        return 2, f"out of device memory{hint} ({first})"
    return None


def workdir_error(value: str | None) -> str | None:
    """Why a ``--workdir`` value cannot be a workdir: empty, an existing file (anything but a
    folder), or under a file; None when it can (or when the flag is not given)."""
    if value is None:
        return None
    if not value.strip():
        return "--workdir is empty; give a folder"
    path = os.path.abspath(value)
    if os.path.lexists(path) and not os.path.isdir(path):
        return f"--workdir={value}: exists and is not a folder"
    up = os.path.dirname(path)
    while not os.path.lexists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        return f"--workdir={value}: {up} is not a folder, so no workdir can be made under it"
    return None


def _workdir_flag() -> str | None:
    try:
        value = FLAGS["workdir"].value
    except KeyError:
        return None
    return os.path.abspath(value) if value else None




def run(main, *, config_flag: str | None = "config") -> None:
    """``absl.app.run(main)`` with the error handling and quiet logs of this module.

    A user error (see :func:`failure`: a :class:`pidio_jax.errors.UserError`, a bad data file,
    a full disk, a denied permission or read-only file system, out of device memory) ends with
    one line ``error: ...`` and exit status 2; Ctrl-C with ``error: interrupted; rerun the same
    command to resume: <command>`` and status 130; a diverging run with one line and status 1.
    A ``--workdir`` that did not exist before the command and holds no checkpoint after such a
    failure is removed (:func:`pidio_jax.workdir.remove_fresh_workdir`). Anything else is a bug
    and keeps its traceback.
    """

    def wrapped(argv):
        quiet_logs()
        hostmem.tune_malloc()  # the CPU train step's buffers stay with the process
        bad_workdir = workdir_error(FLAGS["workdir"].value if "workdir" in FLAGS else None)
        if bad_workdir:
            fail(bad_workdir)
        workdir = _workdir_flag()
        if workdir:
            log_to_workdir(workdir)
        fresh = workdir is not None and not os.path.lexists(workdir)
        try:
            main(argv)
        except BaseException as e:  # noqa: BLE001 - sorted into user errors and bugs below
            if isinstance(e, KeyboardInterrupt):  # another Ctrl-C would cut the cleanup and
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # the interpreter's exit short
            outcome = failure(e, config_flag)
            if outcome is None:
                raise
            if fresh:
                with contextlib.suppress(OSError):
                    wd.remove_fresh_workdir(workdir)
            fail(outcome[1], outcome[0], at_once=isinstance(e, KeyboardInterrupt))

    app.run(wrapped, flags_parser=make_parser(config_flag))


def present_overrides(config_flag: str = "config") -> dict:
    """{field path: value} of the ``--config.<field>=value`` flags given on the command line."""
    prefix = f"{config_flag}."
    return {name[len(prefix):]: FLAGS[name].value for name in FLAGS
            if name.startswith(prefix) and FLAGS[name].present}
