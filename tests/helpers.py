"""Helpers shared by test modules (never import one test module from another)."""

import jax.numpy as jnp
import numpy as np
from flax import nnx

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
    """A synthetic_driving quick config trained in seconds: 64 windows, hidden 16, 2 epochs."""
    from experiments.configs import synthetic_driving

    c = synthetic_driving.get_config(f"{mode},quick")
    c.data.size = "small"
    c.data.cache_dir = cache_dir
    c.model.hidden = 16
    c.model.fc_features = (16,)
    c.model.pi_layer = pi_layer
    c.batch_size = 16
    c.max_train_windows = 64
    c.max_val_windows = 16
    c.num_epochs = 2
    c.log_every_steps = 2
    return c
