"""Atomic, self-validating .npz cache files.

A cache file stores its key (a hash of whatever produced it) and a completeness marker. A file
that cannot be opened, lacks an array, has the wrong key, or fails a caller-supplied check is
reported as a miss (and the caller rebuilds it); it is never silently used. Files are written to
a temporary name in the same folder and moved into place with :func:`os.replace`, so a crash
mid-write leaves no partial file under the final name.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping

import numpy as np

log = logging.getLogger(__name__)

_MARK = "__complete__"
_KEY = "__key__"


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


def save_npz_atomic(path: str, key: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` plus key and completeness marker to ``path`` atomically."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".npz", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays, **{_KEY: np.array(key), _MARK: np.array(True)})
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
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
      rejected, and the file is removed).
    """
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if _MARK not in names or _KEY not in names:
                raise ValueError("missing completeness marker")
            if str(z[_KEY]) != key:
                raise ValueError("key mismatch")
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
