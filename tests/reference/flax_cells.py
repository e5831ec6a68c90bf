"""The bi-LSTM read-out of :class:`pidio_jax.models.IONet` computed with the flax cells."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def features_nnx(model, x: jax.Array) -> jax.Array:
    """:meth:`IONet.features` computed with the flax cells (``nnx.RNN`` scans).

    The reference implementation of the paper's read-out, slower than the fused kernel.

    Args:
      model: a :class:`pidio_jax.models.IONet`.
      x: (B, steps * chunk, 6) raw or (B, steps, 9) PI-feature input, as :meth:`IONet.features`.

    Returns:
      (B, steps, 2 * hidden) features, [forward, backward].
    """
    x = (x - model.input_mean[...]) / model.input_std[...]
    b = x.shape[0]
    fwd, bwd = model.lstm(x, initial_carry=(model.carry_fwd(b), model.carry_bwd(b)))
    if model.mode == "raw":
        # forward after the chunk's last sample, backward after its first (models' doc).
        fwd = fwd[:, model.chunk - 1 :: model.chunk]
        bwd = bwd[:, :: model.chunk]
    return jnp.concatenate([fwd, bwd], axis=-1)
