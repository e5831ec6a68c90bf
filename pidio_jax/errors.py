"""Exceptions for mistakes a user can fix (bad config, missing data, a busy workdir).

The experiments' mains (``experiments/train.py``, ``evaluate.py``, ``reproduce.py``) report these
as one line, ``error: <message>``, and exit with status 2; any other exception is a bug and keeps
its traceback. :class:`pidio_jax.data.DataFormatError` (a bad data file, with its path and line)
is reported the same way.
"""


class UserError(Exception):
    """A problem the user can fix; the message says what and how."""


class ConfigError(UserError, ValueError):
    """The config does not load or does not validate (unknown field, bad value)."""


class DataRootError(UserError, FileNotFoundError):
    """A real dataset's root folder is not set or does not exist."""


class WorkdirError(UserError):
    """The workdir cannot be used as asked (held by another run, damaged files, config differs)."""


class DivergenceError(RuntimeError):
    """Training produced a non-finite loss or gradient (a diverging run, not a bug in the code)."""


class DataChangedError(UserError):
    """The data of a workdir's run changed since it trained (a recording changed, vanished or
    moved between splits; :mod:`pidio_jax.data.manifest`)."""
