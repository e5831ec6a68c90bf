"""Session-scoped workdirs of small trained models, each trained once per test worker and
reused by every test that only reads a trained workdir (predict, export, evaluate, the
documentation's pages); a test that writes into one copies it first (:func:`copy_workdir`).

The fixtures are registered in ``tests/conftest.py`` (``from trained import ...``)."""

import shutil

import pytest
from helpers import tiny_config

from pidio_jax import training


def copy_workdir(src, dst) -> str:
    """A copy of the trained workdir ``src`` at ``dst`` (a path that does not exist yet), to
    write into without touching the shared one; returns ``dst`` as a string."""
    shutil.copytree(src, dst)
    return str(dst)


@pytest.fixture(scope="session")
def trained_accurate(tmp_path_factory, data_cache):
    """The PI-Net of :func:`helpers.tiny_config` (accurate features) trained to its end (2
    epochs of 4 steps, checkpoints at steps 4 and 8): (workdir, the run's output). Read-only."""
    workdir = str(tmp_path_factory.mktemp("trained_accurate"))
    out = training.train_and_evaluate(tiny_config(cache_dir=data_cache), workdir)
    return workdir, out
