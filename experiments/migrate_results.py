"""Rewrites the committed ``results/**/config.json`` files as the current schema reads them.

    python -m experiments.migrate_results            # rewrite the files that lack a field
    python -m experiments.migrate_results --check    # exit 1 naming the files that lack one

A workdir's ``config.json`` saved before a config field existed lacks it;
:func:`pidio_jax.schema.upgrade` reads it with the field's value for older workdirs (the value
that reproduces what the run did). This writes that reading back, so that every committed
config holds every field; the values, and so every number derived from the runs, are unchanged.
Rerunning it changes nothing.
"""

from __future__ import annotations

import glob
import os
import sys

from absl import app, flags

from pidio_jax import fileio, schema
from pidio_jax.data import sources  # noqa: F401  (the schema reads the sources' values)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

FLAGS = flags.FLAGS


def _define_flags() -> None:
    """The command's flags (defined when it runs, so that importing this module defines none)."""
    flags.DEFINE_string("root", os.path.join(ROOT, "results"), "Folder searched for config.json.")
    flags.DEFINE_bool("check", False, "Only list the files that lack a field; exit 1 if any.")



def stale(root: str) -> list[str]:
    """The ``config.json`` files under ``root`` that :func:`pidio_jax.schema.upgrade` changes."""
    out = []
    for path in sorted(glob.glob(os.path.join(root, "**", "config.json"), recursive=True)):
        d = fileio.read_json(path)
        if schema.upgrade(d) != d:
            out.append(path)
    return out


def main(argv) -> None:
    del argv
    paths = stale(FLAGS.root)
    for path in paths:
        if not FLAGS.check:
            fileio.write_json(path, schema.upgrade(fileio.read_json(path)))
        print(("lacks a field: " if FLAGS.check else "rewrote ") + os.path.relpath(path, ROOT))
    if FLAGS.check and paths:
        sys.exit(1)
    print(f"{len(paths)} of the config.json files under {os.path.relpath(FLAGS.root, ROOT)} "
          f"{'lack a field' if FLAGS.check else 'rewritten'}")


if __name__ == "__main__":
    _define_flags()
    app.run(main)
