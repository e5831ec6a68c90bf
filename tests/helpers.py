"""Helpers shared by test modules (``from helpers import ...``; never import one test module
from another)."""

import contextlib

import jax.numpy as jnp
import numpy as np
from flax import nnx

from experiments.configs import synthetic_driving
from pidio_jax import calibration, fileio, steps, training

# preintegration helpers


def hat(v):
    """The 3x3 skew-symmetric matrix of ``v`` (shape (3,)): ``hat(v) @ u == cross(v, u)``."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def random_window(rng, n, rate_scale, acc_scale=10.0):
    """``n`` random IMU samples: gyro (n, 3) of magnitude 0.5-1 x ``rate_scale`` rad/s in random
    directions, specific force (n, 3) m/s^2 of scale ``acc_scale`` about gravity, and a random,
    variable dt (n,) s around 100 Hz."""
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    gyro = direction * rate_scale * rng.uniform(0.5, 1.0, size=(n, 1))
    acc = rng.normal(size=(n, 3)) * acc_scale + np.array([0, 0, 9.81])
    dt = rng.uniform(0.005, 0.015, size=n)
    return gyro, acc, dt


# training helpers

#: The command-line flags of a tiny synthetic-driving run (seconds on 2 cores).
TINY_FLAGS = (
    "--config=experiments/configs/synthetic_driving.py:accurate,quick",
    "--config.data.size=small",
    "--config.data.window=40",
    "--config.model.hidden=16",
    "--config.model.fc_features=(16,)",
    "--config.max_train_windows=64",
    "--config.max_val_windows=16",
    "--config.batch_size=16",
)



def tiny_config(mode="accurate", cache_dir=""):
    """Smaller than ``quick``: 64 windows, hidden 16, 2 epochs of 4 steps."""
    c = synthetic_driving.get_config(f"{mode},quick")
    c.data.size = "small"
    c.data.cache_dir = cache_dir
    c.model.hidden = 16
    c.model.fc_features = (16,)
    c.batch_size = 16
    c.max_train_windows = 64
    c.max_val_windows = 16
    c.num_epochs = 2
    c.log_every_steps = 2
    return c


def handheld_config(cache_dir=""):
    """:func:`tiny_config` on the small handheld domain (finite metrics on every test
    sequence)."""
    from experiments.configs import synthetic_handheld

    cfg = synthetic_handheld.get_config("accurate,quick")
    ref = tiny_config(cache_dir=cache_dir)
    for k in ("model", "batch_size", "max_train_windows", "max_val_windows", "num_epochs",
              "log_every_steps"):
        cfg[k] = ref[k]
    cfg.data.size, cfg.data.cache_dir = "small", cache_dir
    return cfg


def stopped_and_resumed(config, workdir: str, stop_after: int = 6) -> dict:
    """Trains ``config`` into ``workdir`` up to ``stop_after`` steps ("killed"), then reruns the
    same command to the end; returns the resumed run's output."""
    cfg = config.copy_and_resolve_references()
    cfg.stop_after_steps = stop_after
    training.train_and_evaluate(cfg, workdir, extension=calibration.extension_for(cfg))
    cfg.stop_after_steps = -1
    return training.train_and_evaluate(cfg, workdir, extension=calibration.extension_for(cfg))


# predict helpers

#: Window and chunk of :func:`tiny_predictor`'s models: many windows in a short recording.
WINDOW, CHUNK = 40, 4
#: (mode, pi_layer) of the three kinds of model: IO-Net, PI-Net, end-to-end PI-Net.
KINDS = {"raw": ("raw", False), "accurate": ("accurate", False), "e2e": ("forster", True)}


def tiny_predictor(mode, pi_layer=False, seed=0):
    """An untrained :class:`pidio_jax.predictor.Predictor` (hidden 8) with random
    normalisation and, end to end, a calibration away from the identity; 100 Hz."""
    from pidio_jax import models
    from pidio_jax.predictor import Predictor

    model = models.IONet(mode, window=WINDOW, chunk=CHUNK, hidden=8, fc_features=(8,),
                         pi_layer=pi_layer, rngs=nnx.Rngs(params=seed))
    rng = np.random.default_rng(seed)
    c = models.in_features(mode)
    model.set_normalization(rng.normal(0, 0.1, c), rng.uniform(0.5, 2, c),
                            rng.normal(0, 0.01, 6), rng.uniform(0.01, 0.1, 6))
    if pi_layer:
        model.pi.gyro_bias[...] = jnp.asarray(rng.normal(0, 0.01, 3), jnp.float32)
        model.pi.acc_matrix[...] = jnp.asarray(np.eye(3) + rng.normal(0, 0.02, (3, 3)),
                                               jnp.float32)
    return Predictor(model=model, info={}, rate_hz=100.0)


def tiny_train_config(mode="accurate", cache_dir="", pi_layer=False):
    """:func:`tiny_config`, optionally an end-to-end PI-Net (``model.pi_layer``)."""
    c = tiny_config(mode, cache_dir)
    c.model.pi_layer = pi_layer
    return c


# workdir helpers


def tiny_model_config(mode="raw", pi_layer=False):
    """A config of a very small model (window 40, chunk 10, hidden 8) on the synthetic driving
    domain, for workdirs written without training (:func:`write_workdir`)."""
    c = tiny_config("accurate" if mode == "raw" else mode)
    c.mode = mode
    c.data.window, c.data.chunk = WINDOW, 10
    c.model.hidden, c.model.fc_features = 8, (8,)
    c.model.pi_layer = pi_layer
    return c


def write_workdir(workdir, config, val_losses, norm=None):
    """A workdir as training leaves it, written without training: ``config.json``,
    ``normalization.json`` and one checkpoint per ``(step, val_loss)`` of ``val_losses``,
    written with the project's checkpoint writer (:func:`pidio_jax.checkpoint.
    checkpoint_manager`, :func:`pidio_jax.checkpoint.checkpoint_tree`).

    Each step's parameters are the untrained model of ``config`` with seed ``config.seed +
    step`` (so every step's weights differ); ``norm`` is the normalisation ``{name: array}``
    (:data:`pidio_jax.models.NORM_KEYS`; default zero means and unit spreads).

    Returns:
      {step: the step's parameters as a pure dict of numpy arrays}.
    """
    import os

    import jax
    import orbax.checkpoint as ocp

    from pidio_jax import checkpoint as ckpt
    from pidio_jax import models
    from pidio_jax import workdir as wd

    c = models.in_features(config.mode)
    norm = norm if norm is not None else {"input_mean": np.zeros(c), "input_std": np.ones(c),
                                          "output_mean": np.zeros(6), "output_std": np.ones(6)}
    os.makedirs(workdir, exist_ok=True)
    fileio.write_json(os.path.join(workdir, wd.CONFIG_FILE), wd.config_to_dict(config))
    fileio.write_json(os.path.join(workdir, wd.NORM_FILE),
                      {**norm, "sigma": np.eye(6), "mode": config.mode})
    mngr = ckpt.checkpoint_manager(workdir)
    out = {}
    for epoch, (step, val_loss) in enumerate(val_losses):
        cfg = config.copy_and_resolve_references()
        cfg.seed = int(config.seed) + int(step)
        params = nnx.state(ckpt.build_model(cfg), nnx.Param)
        opt_state = steps.make_optimizer(cfg.optim, 10)[0].init({"model": params})
        tree = ckpt.checkpoint_tree(params, opt_state, norm, np.eye(6), step, epoch,
                                    jax.random.key(0))
        mngr.save(step, args=ocp.args.StandardSave(tree), metrics={"val_loss": val_loss},
                  force=True)
        mngr.wait_until_finished()
        out[step] = jax.tree.map(np.asarray, nnx.to_pure_dict(params))
    mngr.close()
    return out


# command-line helpers

#: The libraries the experiments' mains import (none of them defines a flag but
#: ``experiments.cli``'s own), imported once by :func:`run_mains` before it forks.
MAIN_IMPORTS = (
    "experiments.cli", "experiments.configs.common", "experiments.evaluating",
    "experiments.reporting", "experiments.data_tables", "ml_collections.config_flags",
    "pidio_jax.training", "pidio_jax.evaluation", "pidio_jax.evaluation_io",
    "pidio_jax.predictor", "pidio_jax.calibration", "pidio_jax.distributed",
    "pidio_jax.pretrained", "pidio_jax.data.inputs",
)

_FORKING_RUNNER = r"""
import json, os, runpy, signal, sys, time
spec = json.loads(sys.argv[1])
for m in spec["imports"]:
    __import__(m)
import jax._src.xla_bridge as xb
assert not xb._backends, "a backend started before the fork"
sys.stdout.flush()
sys.stderr.flush()
pids = {}
for name, argv in spec["cases"].items():
    pid = os.fork()
    if pid == 0:  # the command: `python -m argv[0] argv[1:]`, from here on
        for fd, ext in ((1, ".out"), (2, ".err")):
            f = os.open(os.path.join(spec["folder"], name + ext),
                        os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        sys.argv = ["-m", *argv[1:]]
        runpy.run_module(argv[0], run_name="__main__", alter_sys=True)
        sys.exit(0)
    pids[pid] = name
codes, deadline = {}, time.monotonic() + spec["timeout"]
while pids:
    pid, status = os.waitpid(-1, os.WNOHANG)
    if pid:
        codes[pids.pop(pid)] = os.waitstatus_to_exitcode(status)
    elif time.monotonic() > deadline:
        for pid, name in pids.items():
            os.kill(pid, signal.SIGKILL)  # our own children, by their pids
            codes[name] = "timed out"
        break
    else:
        time.sleep(0.01)
print(json.dumps(codes))
"""


def run_mains(cases: dict, folder, *, env=None, timeout: float = 300,
              imports=MAIN_IMPORTS) -> dict:
    """Runs each command of ``cases`` ({name: (module, *args)}) as ``python -m module args``
    does, each in a process of its own (its own exit status, stdout and stderr), all at once;
    returns {name: (exit status, stdout, stderr)}.

    The processes are forked from one interpreter that imported ``imports`` (the libraries,
    not the mains) once, so each command pays for its own main's module, flags and work but
    not for importing JAX again; the main runs as ``__main__`` (:func:`runpy.run_module`), as
    under ``python -m``. Outputs go to ``<folder>/<name>.out`` / ``.err``; cwd is the repo.
    """
    import json
    import os
    import subprocess
    import sys

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    folder = str(folder)
    os.makedirs(folder, exist_ok=True)
    spec = {"cases": {k: [str(a) for a in v] for k, v in cases.items()}, "folder": folder,
            "timeout": timeout, "imports": list(imports)}
    p = subprocess.run([sys.executable, "-c", _FORKING_RUNNER, json.dumps(spec)], cwd=repo,
                       env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                       timeout=timeout + 60)
    assert p.returncode == 0, p.stderr[-3000:]
    codes = json.loads(p.stdout.strip().splitlines()[-1])
    out = {}
    for name in cases:
        assert isinstance(codes[name], int), (name, codes[name])
        with open(os.path.join(folder, name + ".out"), errors="replace") as f_out, \
                open(os.path.join(folder, name + ".err"), errors="replace") as f_err:
            out[name] = (codes[name], f_out.read(), f_err.read())
    return out


# ROS 2 bags as the distributions before Jazzy write them (no message definitions): a bag
# written by rosbags' Writer turned into the older layouts

#: The metadata keys each version added after version 4 (rosbags' reader documents them).
_ADDED_IN = {5: ("files",), 6: ("custom_data",), 8: ("ros_distro",)}


def old_metadata(bag: str, version: int) -> None:
    """``metadata.yaml`` of version ``version`` (4 ... 8): the keys added later removed, the QoS
    profiles as a YAML string (before version 9) and no ``type_description_hash``."""
    import os

    import yaml

    path = os.path.join(bag, "metadata.yaml")
    with open(path) as f:
        doc = yaml.safe_load(f)
    info = doc["rosbag2_bagfile_information"]
    info["version"] = version
    for since, keys in _ADDED_IN.items():
        if version < since:
            for k in keys:
                info.pop(k, None)
    for topic in info["topics_with_message_count"]:
        meta = topic["topic_metadata"]
        meta.pop("type_description_hash", None)
        meta["offered_qos_profiles"] = ""
    with open(path, "w") as f:
        yaml.safe_dump(doc, f)


def old_sqlite(bag: str, tables: str) -> None:
    """The ``.db3`` rewritten with the tables of ``"foxy"`` (``topics`` with QoS profiles and
    ``messages``, no ``schema`` table) or ``"humble"`` (also ``schema`` version 3 and
    ``metadata``): no ``type_description_hash`` column, no ``message_definitions``."""
    import os
    import sqlite3

    (name,) = [f for f in os.listdir(bag) if f.endswith(".db3")]
    path = os.path.join(bag, name)
    src = sqlite3.connect(path)
    topics = src.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
    messages = src.execute("SELECT id, topic_id, timestamp, data FROM messages").fetchall()
    src.close()
    os.remove(path)
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT "
               "NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL)")
    db.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
               "timestamp INTEGER NOT NULL, data BLOB NOT NULL)")
    if tables == "humble":
        db.execute("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT "
                   "NULL)")
        db.execute("INSERT INTO schema VALUES (3, 'humble')")
        db.execute("CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT "
                   "NULL, metadata TEXT NOT NULL)")
    db.executemany("INSERT INTO topics VALUES (?, ?, ?, ?, '')", topics)
    db.executemany("INSERT INTO messages VALUES (?, ?, ?, ?)", messages)
    db.commit()
    db.close()
    assert not sqlite_tables(path) & {"message_definitions"}


def sqlite_tables(path: str) -> set:
    """The names of the tables of the sqlite3 database at ``path``."""
    import sqlite3

    db = sqlite3.connect(path)
    try:
        return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    finally:
        db.close()


@contextlib.contextmanager
def mcap_schemas(kind: str):
    """rosbags' mcap writer writing channels with no schema (``"none"``: schema id 0, no schema
    records) or with schemas of empty data (``"empty"``), as the early mcap plugin did."""
    from unittest import mock

    from rosbags.rosbag2 import storage_mcap as m

    def schema_empty(bio, schema):
        m_write_schema(bio, schema._replace(data=""))

    def channel_schemaless(bio, channel, schemas):
        rec = m.BytesIO()
        m.write_uint16(rec, channel.id)
        m.write_uint16(rec, 0)
        m.write_string(rec, channel.topic)
        m.write_string(rec, channel.message_encoding)
        m.write_uint32(rec, len(channel.metadata))
        rec.write(channel.metadata)
        m.write_record(bio, 0x04, rec)

    m_write_schema = m.write_schema
    if kind == "empty":
        with mock.patch.object(m, "write_schema", schema_empty):
            yield
    else:
        assert kind == "none"
        with (mock.patch.object(m, "write_schema", lambda bio, schema: None),
              mock.patch.object(m, "write_channel", channel_schemaless)):
            yield


def mcap_schema_records(bag: str) -> list[str]:
    """The data of every schema record of the bag's mcap file, as rosbags' mcap storage reads
    them (in the summary, or scanning the chunks where the summary has none)."""
    import os
    import pathlib

    from rosbags.rosbag2.storage_mcap import McapReader

    (name,) = [f for f in os.listdir(bag) if f.endswith(".mcap")]
    reader = McapReader(pathlib.Path(bag, name))
    reader.open()
    try:
        return [s.data for s in reader.schemas.values()]
    finally:
        reader.close()


def write_old(fmt: str, base, seq, *, version: int = 5, tables: str = "humble",
              schemas: str = "none", **kw) -> str:
    """The sequence as a ROS 2 bag (``fmt`` "sqlite3" or "mcap") of the older layout."""
    import recording_fixtures as rf

    if fmt == "mcap":
        with mcap_schemas(schemas):
            path = rf.write_seq(fmt, base, seq, **kw)
    else:
        path = rf.write_seq(fmt, base, seq, **kw)
        old_sqlite(path, tables)
    old_metadata(path, version)
    return path
