"""Atomic, self-validating .npz cache files.

A cache file stores its key (a hash of whatever produced it) and a completeness marker. A file
that cannot be opened, lacks an array, has the wrong key, or fails a caller-supplied check is
reported as a miss (and the caller rebuilds it); it is never silently used. Files are written to
a temporary name in the same folder and moved into place with :func:`os.replace`, so a crash
mid-write leaves no partial file under the final name; a temporary file that a killed writer
left behind is removed once it is a day old, when the folder is next used.

A file's name hashes the settings and inputs it depends on; the key stored inside also covers
the code that computed it (:func:`stamped_key`: the package version and the code of the modules
that shape the arrays), so after a change to that code the file is rebuilt in place.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import logging
import os
import tempfile
import time
import zipfile
from collections.abc import Callable, Mapping

import numpy as np

from pidio_jax import version

log = logging.getLogger(__name__)

_MARK = "__complete__"
_KEY = "__key__"
_TMP_PREFIX = ".tmp_"
#: Age (s) after which a temporary cache file is an orphan of a killed writer and is removed.
ORPHAN_AGE_S = 86400.0
_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # .../pidio_jax


def config_hash(obj) -> str:
    """Stable 16-hex-digit hash of a JSON-serialisable object (dict keys sorted)."""
    text = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def array_digest(arrays) -> str:
    """Hash of the bytes, dtypes and shapes of a sequence of numpy arrays."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _module_path(name: str, root: str) -> str | None:
    """The source file of module ``name`` ("pidio_jax.x.y") under the package folder ``root``,
    or None when it is not a module file there (a name defined in a package's __init__)."""
    parts = name.split(".")[1:]
    base = os.path.join(root, *parts)
    if os.path.isfile(base + ".py"):
        return base + ".py"
    if parts and os.path.isfile(os.path.join(base, "__init__.py")):
        return os.path.join(base, "__init__.py")
    return None


def _module_code(path: str) -> tuple[str, tuple[str, ...]]:
    """(the code of a source file without comments and docstrings, as an AST dump; the
    ``pidio_jax`` modules it imports, at any depth of the file). Memoised per file state."""
    st = os.stat(path)
    return _parse_module(path, st.st_mtime_ns, st.st_size)


@functools.cache
def _parse_module(path: str, mtime_ns: int, size: int) -> tuple[str, tuple[str, ...]]:
    """:func:`_module_code` of ``path`` in the state ``mtime_ns``, ``size`` (the memo's key)."""
    with open(path, "rb") as f:
        tree = ast.parse(f.read(), filename=path)
    imports = []
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            body[0] = ast.Pass()  # a docstring does not change what the code computes
        if isinstance(node, ast.Import):
            imports += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            imports.append(node.module)
            imports += [f"{node.module}.{a.name}" for a in node.names]
    own = tuple(m for m in imports if m == "pidio_jax" or m.startswith("pidio_jax."))
    return ast.dump(tree), own


def code_digest(modules, *, root: str = _PACKAGE_DIR) -> str:
    """16-hex-digit hash of the code of ``pidio_jax`` modules and of every ``pidio_jax`` module
    they import, directly or through each other (package ``__init__`` files are followed only
    when named).

    The code is hashed as its syntax tree without comments and docstrings, so an edit of the
    documentation keeps the digest while any change to what the code computes changes it.

    Args:
      modules: dotted names, e.g. ``("pidio_jax.data.windows", "pidio_jax.preintegration")``.
      root: the package folder (default: this installed ``pidio_jax``).
    """
    todo = [str(m) for m in modules]
    seen: dict[str, str] = {}
    named = set(todo)
    while todo:
        name = todo.pop()
        path = _module_path(name, root)
        if name in seen or path is None:
            continue
        if path.endswith("__init__.py") and name not in named:
            continue
        code, imports = _module_code(path)
        seen[name] = code
        todo += [m for m in imports if m not in seen]
    h = hashlib.sha256()
    for name in sorted(seen):
        h.update(f"{name}\n{seen[name]}\n".encode())
    return h.hexdigest()[:16]


def stamped_key(key: str, modules) -> str:
    """The key stored in a cache file: ``key`` (the hash in its name), the package version and
    the :func:`code_digest` of ``modules``."""
    return config_hash({"key": key, "version": version.__version__, "code": code_digest(modules)})


def remove_orphans(folder: str, max_age_s: float = ORPHAN_AGE_S) -> list[str]:
    """Remove the temporary files (``.tmp_*.npz``) older than ``max_age_s`` seconds in
    ``folder``: what a writer killed before its rename left. Younger ones may belong to a
    writer still running and are kept.

    Returns:
      The paths removed.
    """
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    now = time.time()
    for name in names:
        if not (name.startswith(_TMP_PREFIX) and name.endswith(".npz")):
            continue
        path = os.path.join(folder, name)
        try:
            if now - os.lstat(path).st_mtime > max_age_s:
                os.remove(path)
                removed.append(path)
        except OSError:
            continue
    if removed:
        log.warning("removed %d orphan temporary cache file(s) over %.0f h old in %s",
                    len(removed), max_age_s / 3600, folder)
    return removed


def save_npz_atomic(path: str, key: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` plus key and completeness marker to ``path`` atomically.

    Raises:
      UserError: the cache folder cannot be created because a file is in its way (naming the
        folder, ``$PIDIO_CACHE`` and ``data.cache_dir``).
      OSError: writing failed (a full disk, a denied folder); its ``filename`` is ``path``,
        and no temporary file is left.
    """
    from pidio_jax import fileio
    from pidio_jax.errors import UserError

    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as e:
        raise UserError(
            f"the data cache folder {folder} cannot be created ({e.strerror}: a file is in its "
            "way); set $PIDIO_CACHE (or data.cache_dir) to a folder, or to '' for no cache"
        ) from None
    except OSError as e:
        raise fileio.named_error(e, folder) from e
    remove_orphans(folder)
    try:
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=".npz", dir=folder)
    except OSError as e:
        raise fileio.named_error(e, path) from e
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays, **{_KEY: np.array(key), _MARK: np.array(True)})
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.remove(tmp)
        if isinstance(e, OSError):
            raise fileio.named_error(e, path) from e
        raise


def load_npz_checked(
    path: str,
    key: str,
    required: tuple[str, ...],
    check: Callable[[dict], bool] | None = None,
) -> dict | None:
    """Load a cache file written by :func:`save_npz_atomic`, or None if absent or invalid.

    Args:
      path: cache file path.
      key: expected key; a different stored key is a miss.
      required: array names that must be present.
      check: optional extra validation of the loaded dict (e.g. shape consistency).

    Returns:
      Dict of fully loaded arrays, or None (a warning is logged when a file existed but was
      rejected, and the file is removed). Orphan temporary files of the folder are removed
      (:func:`remove_orphans`).
    """
    remove_orphans(os.path.dirname(os.path.abspath(path)))
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if _MARK not in names or _KEY not in names:
                raise ValueError("missing completeness marker")
            if str(z[_KEY]) != key:
                raise ValueError("key mismatch: written for other settings or by other code")
            missing = [n for n in required if n not in names]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            out = {n: z[n] for n in names if n not in (_MARK, _KEY)}
        if check is not None and not check(out):
            raise ValueError("content check failed")
        return out
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        log.warning("cache file %s is invalid (%s); rebuilding", path, e)
        try:
            os.remove(path)
        except OSError:
            pass
        return None
