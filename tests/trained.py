"""Session-scoped workdirs of small trained models, each trained once per test session (the
``pytest -n`` workers share it: :func:`once_per_session`) and reused by every test that only
reads a trained workdir (predict, export, evaluate, the documentation's pages); a test that
writes into one copies it first (:func:`copy_workdir`).

The fixtures are registered in ``tests/conftest.py`` (``from trained import ...``)."""

import fcntl
import os
import pickle
import shutil

import pytest
from helpers import tiny_config

from pidio_jax import training


def shared_root(tmp_path_factory):
    """The base temporary folder, or under ``pytest -n`` its parent, which every worker of the
    session shares."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


def shared_folder(tmp_path_factory, name: str) -> str:
    """The folder ``name`` in :func:`shared_root`, made if missing."""
    path = shared_root(tmp_path_factory) / name
    path.mkdir(exist_ok=True)
    return str(path)


def once_per_session(tmp_path_factory, name: str, make):
    """``make(folder)``'s value, made once for the whole session: in the base temporary folder
    (under ``pytest -n``, its parent, which all workers share) the first worker to get here
    makes it in ``<name>/`` holding a file lock, the others wait for the lock and unpickle the
    value it left. ``make`` must be deterministic (every worker would make the same) and its
    value picklable; the folder is read-only to the tests.

    Returns:
      ``make``'s value.
    """
    root = shared_root(tmp_path_factory)
    folder, done = root / name, root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if done.exists():
            with open(done, "rb") as f:
                return pickle.load(f)
        shutil.rmtree(folder, ignore_errors=True)  # a worker that failed half-way
        folder.mkdir()
        value = make(folder)
        with open(f"{done}.tmp", "wb") as f:
            pickle.dump(value, f)
        os.replace(f"{done}.tmp", done)
        return value


def copy_workdir(src, dst) -> str:
    """A copy of the trained workdir ``src`` at ``dst`` (a path that does not exist yet), to
    write into without touching the shared one; returns ``dst`` as a string."""
    shutil.copytree(src, dst)
    return str(dst)


@pytest.fixture(scope="session")
def trained_accurate(tmp_path_factory, data_cache):
    """The PI-Net of :func:`helpers.tiny_config` (accurate features) trained to its end (2
    epochs of 4 steps, checkpoints at steps 4 and 8): (workdir, the run's output). Read-only."""
    def make(folder):
        workdir = str(folder)
        return workdir, training.train_and_evaluate(tiny_config(cache_dir=data_cache), workdir)

    return once_per_session(tmp_path_factory, "trained_accurate", make)


#: The recordings of :func:`trained_recordings`' folder, (layout, name): one per layout the
#: recordings source reads (ROS 1 bag; ROS 2 sqlite3 and mcap bags with their definitions and
#: as Humble writes them, without: :func:`helpers.write_old`; CSV + TUM; EuRoC folder). The
#: EuRoC folder is the last by name: the default test recording.
RECORDING_LAYOUTS = (("ros1", "a_ros1"), ("sqlite3", "b_ros2"), ("mcap", "c_mcap"),
                     ("csv_tum", "d_csv"), ("humble_sqlite3", "e_humble_db3"),
                     ("humble_mcap", "f_humble_mcap"), ("euroc", "g_euroc"))


def recordings_train_config(root: str):
    """The config of :func:`trained_recordings`: ``recordings.py:accurate,quick`` on ``root``,
    hidden 8, 16 training windows in batches of 8, one epoch (2 steps); no data cache."""
    from experiments.configs import recordings as recordings_config

    c = recordings_config.get_config("accurate,quick")
    c.data.root, c.data.cache_dir = root, ""
    c.model.hidden, c.model.fc_features = 8, (8,)
    c.batch_size, c.max_train_windows, c.max_val_windows = 8, 16, 8
    c.num_epochs, c.log_every_steps = 1, 1
    return c


@pytest.fixture(scope="session")
def trained_recordings(tmp_path_factory):
    """A folder of 25 s handheld recordings at 100 Hz, one per :data:`RECORDING_LAYOUTS` (seed
    10 + its index, truth at the IMU instants), and the model of
    :func:`recordings_train_config` trained on it and evaluated on its test split, as
    ``experiments.train --evaluate`` does. Returns a dict: ``root``, ``workdir``, ``seqs``
    ({name: the written ImuSequence}), ``paths`` ({name: the recording's path}), ``results``
    (evaluate's). Read-only: a test that writes copies the folder or the workdir first."""
    import recording_fixtures as rf
    from helpers import write_old

    from pidio_jax import evaluation
    from pidio_jax.data import synthetic

    def make(base):
        root = base / "recs"
        root.mkdir()
        seqs, paths = {}, {}
        for i, (layout, name) in enumerate(RECORDING_LAYOUTS):
            seqs[name] = synthetic.simulate_sequence("handheld", 25.0, rate_hz=100, seed=10 + i)
            if layout.startswith("humble_"):
                paths[name] = write_old(layout[len("humble_"):], str(root / name), seqs[name])
            else:
                paths[name] = rf.write_seq(layout, str(root / name), seqs[name])
        workdir = str(base / "w")
        training.train_and_evaluate(recordings_train_config(str(root)), workdir)
        results = evaluation.evaluate(workdir)
        return {"root": str(root), "workdir": workdir, "seqs": seqs, "paths": paths,
                "results": results}

    return once_per_session(tmp_path_factory, "trained_recordings", make)
