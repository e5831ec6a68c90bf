"""Helpers shared by test modules (``from helpers import ...``; never import one test module
from another)."""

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
