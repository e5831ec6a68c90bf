"""What a run trained and tests on: the workdir's ``data_manifest.json``.

A training run records, when it starts, every sequence of its train, val and test splits
(:func:`describe`); evaluating the workdir, resuming its training and ``experiments.reproduce``
compare the data as it is now with that record (:func:`check`) before anything is written, so a
recording that changed, vanished or moved into another split is one line naming it
(:class:`pidio_jax.errors.DataChangedError`, exit status 2) instead of a result on other data.

Each entry of a split (``{"splits": {"train": [...], "val": [...], "test": [...]}}``) holds:

- ``name``: the sequence's name (a recording's part ``<stem>_part<k>``, a validation tail's name);
- ``source``: the config's ``data.source``; ``format``: the reader's format (``ros1``,
  ``sqlite3``, ``mcap``, ``csv_tum``, ``euroc``, ...) or the sequence's ``meta["source"]``;
- ``path``: its first file relative to ``data.root`` (None for generated data), and for
  generated data ``generator``: ``{"source", "seed", "size"}`` (the key that makes it);
- ``samples``: the number of IMU samples;
- ``sha256``: the content digest, :func:`digest`: SHA-256 of the bytes of ``t`` (N,),
  ``gyro`` (N, 3), ``acc`` (N, 3), ``pos`` (N, 3) and ``rot`` (N, 3, 3), in that order, each as
  little-endian float64 in C order (the arrays the model and the metrics read; the float64
  sequences of :class:`pidio_jax.data.ImuSequence`).

A workdir written before the manifest existed gets one on first use, from the data as it is
then (said in a log line). Changed data is used on purpose with ``accept=True`` (the commands'
``--accept_changed_data``): the differences are logged, kept in the manifest's ``accepted``
list (training) or in ``results.json`` (``data_changed``, evaluation).
"""

from __future__ import annotations

import hashlib
import os
import time

import numpy as np
from absl import logging

from pidio_jax import fileio
from pidio_jax.errors import DataChangedError, WorkdirError

MANIFEST_FILE = "data_manifest.json"
VERSION = 1
#: The arrays of a sequence the digest covers, in order.
DIGEST_ARRAYS = ("t", "gyro", "acc", "pos", "rot")
SPLITS = ("train", "val", "test")
ACCEPT_FLAG = "--accept_changed_data"


def digest(seq, arrays: tuple[str, ...] = DIGEST_ARRAYS) -> str:
    """Hex SHA-256 of ``seq``'s ``arrays`` (default :data:`DIGEST_ARRAYS`), in that order, each
    little-endian float64, C order."""
    h = hashlib.sha256()
    for name in arrays:
        h.update(np.ascontiguousarray(getattr(seq, name), dtype="<f8").tobytes())
    return h.hexdigest()


def _entry(seq, data_cfg) -> dict:
    meta = seq.meta or {}
    files = list(meta.get("files") or [])
    root = str(data_cfg.get("root", "") or "")
    entry = {"name": seq.name, "source": str(data_cfg.source),
             "format": str(meta.get("format") or meta.get("source") or data_cfg.source),
             "path": None, "samples": len(seq), "sha256": digest(seq)}
    if files:
        path = os.path.abspath(str(files[0]))
        entry["path"] = os.path.relpath(path, os.path.abspath(root)) if root else path
    else:
        entry["generator"] = {"source": str(data_cfg.source), "seed": data_cfg.get("seed"),
                              "size": data_cfg.get("size")}
    return entry


def describe(splits: dict, data_cfg) -> dict:
    """The manifest of the :func:`pidio_jax.data.load_splits` result ``splits``."""
    return {"version": VERSION, "root": str(data_cfg.get("root", "") or ""),
            "digest": "sha256 of " + ", ".join(DIGEST_ARRAYS) + " as little-endian float64",
            "splits": {s: [_entry(q, data_cfg) for q in splits.get(s) or []] for s in SPLITS}}


def read(workdir: str) -> dict | None:
    """The manifest saved in ``workdir``, or None without one (WorkdirError if damaged)."""
    path = os.path.join(workdir, MANIFEST_FILE)
    if not os.path.lexists(path):
        return None
    d = fileio.read_json(path)
    if not isinstance(d, dict) or not isinstance(d.get("splits"), dict):
        raise WorkdirError(f"{path}: not a data manifest (expected an object with 'splits')")
    return d


def write(workdir: str, manifest: dict) -> str:
    """Writes ``manifest`` to ``workdir/data_manifest.json`` atomically; returns the path."""
    path = os.path.join(workdir, MANIFEST_FILE)
    fileio.write_json(path, manifest)
    return path


def differences(saved: dict, current: dict) -> list[str]:
    """What differs between two manifests, one phrase per sequence (empty: the same data)."""
    out = []
    for split in SPLITS:
        old = {e["name"]: e for e in saved["splits"].get(split) or [] if isinstance(e, dict)}
        new = {e["name"]: e for e in current["splits"].get(split) or []}
        for name, e in old.items():
            where = f" ({e['path']})" if e.get("path") else ""
            if name not in new:
                out.append(f"{split} recording {name!r}{where} is missing")
            elif (e.get("samples"), e.get("sha256")) != (new[name]["samples"],
                                                          new[name]["sha256"]):
                out.append(f"{split} recording {name!r}{where} changed ({e.get('samples')} -> "
                           f"{new[name]['samples']} samples, sha256 {str(e.get('sha256'))[:12]}"
                           f" -> {new[name]['sha256'][:12]})")
        for name, e in new.items():
            if name not in old:
                where = f" ({e['path']})" if e.get("path") else ""
                out.append(f"{split} recording {name!r}{where} was not in it")
    return out


def check(workdir: str, current: dict, *, accept: bool = False, record: bool = True,
          what: str = "evaluate") -> list[str]:
    """Compares the data as it is now (``current``, :func:`describe`) with what ``workdir``
    trained on; returns the differences accepted (empty when the data is the same).

    A workdir without a manifest gets ``current`` written as its manifest (with ``record``),
    said in a log line.

    Args:
      what: the command, for the message (``evaluate``, ``resume training``).

    Raises:
      DataChangedError: the data differs and ``accept`` is False; one line naming the first
        differences and the flag; nothing is written.
    """
    saved = read(workdir)
    if saved is None:
        if record:
            path = write(workdir, current)
            logging.info("%s had no record of its data; recorded the data as it is now in %s",
                         workdir, path)
        return []
    diffs = differences(saved, current)
    if not diffs:
        return []
    head = (f"the data of {workdir} is not what it trained on ({MANIFEST_FILE}): "
            + "; ".join(diffs[:5]) + (f"; and {len(diffs) - 5} more" if len(diffs) > 5 else ""))
    if not accept:
        raise DataChangedError(f"{head}. Refusing to {what}; nothing was written. Restore the "
                               f"data, or pass {ACCEPT_FLAG} to use it as it is")
    logging.warning("%s; using it as it is (%s)", head, ACCEPT_FLAG)
    return diffs


def accept_in_training(workdir: str, diffs: list[str]) -> None:
    """Keeps the differences a resumed training accepted in the manifest's ``accepted``
    list (with the time)."""
    saved = read(workdir) or {"splits": {}}
    saved.setdefault("accepted", []).append(
        {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "differences": diffs})
    write(workdir, saved)


def for_training(workdir: str, current: dict, *, resuming: bool, accept: bool = False):
    """Checks the data of a training run against ``workdir``'s manifest; returns what writes
    the record once the run starts (called with the config, after the restore).

    A fresh run (nothing to resume) records ``current``; a resumed run's data must be what the
    workdir trained on (:func:`check`; with ``accept`` the differences are kept in the
    manifest's ``accepted`` list); a resumed workdir without a manifest records ``current``.

    Raises:
      DataChangedError: a resumed run's data changed and ``accept`` is False.
    """
    if not resuming or read(workdir) is None:
        def record() -> None:
            path = write(workdir, current)
            if resuming:
                logging.info("%s had no record of its data; recorded the data as it is now in "
                             "%s", workdir, path)
        return record
    diffs = check(workdir, current, accept=accept, record=False, what="resume training")
    return (lambda: accept_in_training(workdir, diffs)) if diffs else (lambda: None)
