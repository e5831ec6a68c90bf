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

    base = tmp_path_factory.mktemp("trained_recordings")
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
