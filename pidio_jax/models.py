"""IO-Net / PI-Net: the bidirectional LSTM of the paper (the only module with network weights).

One architecture, three input modes (Sec. IV-A of the paper):

- ``"raw"`` (IO-Net): inputs (B, window, 6) raw IMU samples [gyro rad/s, acc m/s^2]; the LSTM
  runs over all ``window`` (200) samples and the output for odometry step i is read at the
  boundaries of its ``chunk``-sample (10) slice.
- ``"forster"`` / ``"accurate"`` (PI-Net): inputs (B, window // chunk, 9) PI features
  [Log(dR), dv, dp]; the LSTM runs over the 20 feature vectors, one per step.

Read-out for the bidirectional LSTM in raw mode. Step i covers samples ``10i .. 10i+9``. We feed
the head with the concatenation of

- the forward state after sample ``10i + 9`` (it has consumed samples ``0 .. 10i+9``), and
- the backward state after sample ``10i`` (it has consumed samples ``199 .. 10i``),

i.e. each direction is read at the moment it has just consumed the whole chunk. Reading both
directions at ``10i + 9`` (the naive "concatenated outputs at the chunk end") would give a
backward state that has not yet seen 9 of the chunk's 10 samples. With this choice the raw
read-out is exactly the PI one with chunk = 1 samples: in PI mode step i reads the forward
state after feature i and the backward state after feature i, both of which have consumed
the step's own measurements.

Normalisation. ``input_mean``/``input_std`` (per channel) and ``output_mean``/``output_std``
(per se(3) component) are computed from the training set by the trainer and stored in the model
as :class:`Normalization` variables: not ``nnx.Param``, so the optimizer never touches them, but
part of the model state, so they are saved in every checkpoint. The head predicts a
standardised ξ and the model returns ``output_mean + output_std * head``, which puts the
initial predictions on the scale of the labels (metres and radians per 0.1 s).

References:
  Chen et al., "IONet: Learning to cure the curse of drift in inertial odometry", AAAI 2018.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

MODES = ("raw", "forster", "accurate")
_IN_FEATURES = {"raw": 6, "forster": 9, "accurate": 9}


class Normalization(nnx.Variable):
    """Non-trainable statistics (input/output standardisation) saved with the model."""


def in_features(mode: str) -> int:
    """Channels per time step of the model input for ``mode``."""
    if mode not in _IN_FEATURES:
        raise ValueError(f"unknown input mode {mode!r}; expected one of {MODES}")
    return _IN_FEATURES[mode]


class LearnedCarry(nnx.Module):
    """Learned initial LSTM carry (cell state c0 and hidden state h0) for one direction."""

    def __init__(self, hidden: int, *, rngs: nnx.Rngs):
        init = nnx.initializers.normal(0.1)
        self.c0 = nnx.Param(init(rngs.params(), (hidden,), jnp.float32))
        self.h0 = nnx.Param(init(rngs.params(), (hidden,), jnp.float32))

    def __call__(self, batch: int) -> tuple[jax.Array, jax.Array]:
        """Carry (c, h), each (batch, hidden), in the order of ``nnx.OptimizedLSTMCell``."""
        c = jnp.broadcast_to(self.c0[...], (batch,) + self.c0.shape)
        h = jnp.broadcast_to(self.h0[...], (batch,) + self.h0.shape)
        return c, h


class IONet(nnx.Module):
    """Bidirectional LSTM regressing se(3) odometry steps from an IMU window.

    Args:
      mode: "raw" | "forster" | "accurate".
      window: IMU samples per window (200).
      chunk: IMU samples per odometry step (10).
      hidden: LSTM hidden size per direction (128).
      dropout: dropout rate between the LSTM outputs and the FC head (0.25).
      fc_features: widths of the hidden FC layers of the head (the last layer outputs 6).
      unroll: ``jax.lax.scan`` unroll factor of the LSTM (speed only).
      rngs: ``nnx.Rngs`` with a ``params`` stream.

    Call: ``model(x, *, deterministic=True, rngs=None)`` with x (B, window, 6) in raw mode or
    (B, window // chunk, 9) in PI mode; ``rngs`` (a PRNG key or ``nnx.Rngs`` with a dropout
    stream) is needed when ``deterministic=False``. Returns ξ (B, window // chunk, 6) ordered
    [rho (m), phi (rad)].
    """

    def __init__(
        self,
        mode: str,
        *,
        window: int = 200,
        chunk: int = 10,
        hidden: int = 128,
        dropout: float = 0.25,
        fc_features: tuple[int, ...] = (128,),
        unroll: int = 1,
        rngs: nnx.Rngs,
    ):
        if window % chunk:
            raise ValueError(f"window={window} is not a multiple of chunk={chunk}")
        self.mode = mode
        self.window = window
        self.chunk = chunk
        self.steps = window // chunk
        self.hidden = hidden
        nin = in_features(mode)
        self.seq_len = window if mode == "raw" else self.steps

        self.input_mean = Normalization(jnp.zeros((nin,), jnp.float32))
        self.input_std = Normalization(jnp.ones((nin,), jnp.float32))
        self.output_mean = Normalization(jnp.zeros((6,), jnp.float32))
        self.output_std = Normalization(jnp.ones((6,), jnp.float32))

        def rnn():
            return nnx.RNN(
                nnx.OptimizedLSTMCell(nin, hidden, rngs=rngs), unroll=unroll, rngs=False
            )

        self.lstm = nnx.Bidirectional(rnn(), rnn(), merge_fn=lambda f, b: (f, b), rngs=False)
        self.carry_fwd = LearnedCarry(hidden, rngs=rngs)
        self.carry_bwd = LearnedCarry(hidden, rngs=rngs)
        self.dropout = nnx.Dropout(dropout)
        layers = []
        width = 2 * hidden
        for f in fc_features:
            layers.append(nnx.Linear(width, f, rngs=rngs))
            width = f
        self.fc = nnx.List(layers)
        self.out = nnx.Linear(
            width, 6, kernel_init=nnx.initializers.lecun_normal(), rngs=rngs
        )

    def set_normalization(self, input_mean, input_std, output_mean, output_std) -> None:
        """Store the training-set statistics (numpy or jax arrays, shapes (C,), (C,), (6,),
        (6,))."""
        for var, value in (
            (self.input_mean, input_mean),
            (self.input_std, input_std),
            (self.output_mean, output_mean),
            (self.output_std, output_std),
        ):
            value = jnp.asarray(value, jnp.float32)
            if value.shape != var.shape:
                raise ValueError(f"normalisation shape {value.shape}, want {var.shape}")
            var[...] = value

    def features(self, x: jax.Array) -> jax.Array:
        """LSTM features per odometry step: (B, steps, 2 * hidden)."""
        expected = (self.seq_len, in_features(self.mode))
        if x.ndim != 3 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"mode {self.mode!r} expects input (B, {expected[0]}, {expected[1]}); "
                f"got {tuple(x.shape)}"
            )
        x = (x - self.input_mean[...]) / self.input_std[...]
        b = x.shape[0]
        fwd, bwd = self.lstm(x, initial_carry=(self.carry_fwd(b), self.carry_bwd(b)))
        if self.mode == "raw":
            # forward after the chunk's last sample, backward after its first (module doc).
            fwd = fwd[:, self.chunk - 1 :: self.chunk]
            bwd = bwd[:, :: self.chunk]
        return jnp.concatenate([fwd, bwd], axis=-1)

    def __call__(
        self,
        x: jax.Array,
        *,
        deterministic: bool = True,
        rngs: nnx.Rngs | jax.Array | None = None,
    ) -> jax.Array:
        h = self.features(x)
        h = self.dropout(h, deterministic=deterministic, rngs=rngs)
        for layer in self.fc:
            h = nnx.relu(layer(h))
        z = self.out(h)
        return self.output_mean[...] + self.output_std[...] * z


def create_model(mode: str, model_cfg, *, window: int, chunk: int, seed: int) -> IONet:
    """Builds an :class:`IONet` from a config's ``model`` block (fields hidden, dropout,
    fc_features, unroll; their defaults live in ``experiments/configs/common.py``)."""
    return IONet(
        mode,
        window=window,
        chunk=chunk,
        hidden=int(model_cfg["hidden"]),
        dropout=float(model_cfg["dropout"]),
        fc_features=tuple(int(f) for f in model_cfg["fc_features"]),
        unroll=int(model_cfg["unroll"]),
        rngs=nnx.Rngs(params=seed),
    )


#: Keys of :func:`normalization_stats`, in the order of :meth:`IONet.set_normalization`.
NORM_KEYS = ("input_mean", "input_std", "output_mean", "output_std")


def normalization_stats(inputs: np.ndarray, label_log: np.ndarray) -> dict:
    """Per-channel mean/std of the inputs and per-component mean/std of the se(3) labels.

    Args:
      inputs: (W, T, C) training inputs.
      label_log: (W, S, 6) se(3) logs of the training labels.

    Returns:
      dict of float64 arrays ``input_mean``/``input_std`` (C,) and ``output_mean``/
      ``output_std`` (6,); stds are floored at 1e-6.
    """
    x = inputs.reshape(-1, inputs.shape[-1]).astype(np.float64)
    y = label_log.reshape(-1, 6).astype(np.float64)
    return {
        "input_mean": x.mean(0),
        "input_std": np.maximum(x.std(0), 1e-6),
        "output_mean": y.mean(0),
        "output_std": np.maximum(y.std(0), 1e-6),
    }
