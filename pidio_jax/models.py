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

End-to-end PI-Net (``pi_layer=True``, modes ``"forster"`` / ``"accurate"``): the model holds a
:class:`pidio_jax.layers.PIFeatures` layer with a learnable IMU calibration and takes raw
windows with their sample intervals, (B, window, 7) [gyro rad/s, acc m/s^2, dt s]; the PI
features are computed inside the model (so inside the jitted train step) and the calibration
trains with the LSTM. Untrained, the layer is the identity calibration and the model equals the
fixed-feature PI-Net of the same seed.

Normalisation. ``input_mean``/``input_std`` (per channel) and ``output_mean``/``output_std``
(per se(3) component) are computed from the training set by the trainer and stored in the model
as :class:`Normalization` variables: not ``nnx.Param``, so the optimizer never touches them, but
part of the model state, so they are saved in every checkpoint. The head predicts a
standardised ξ and the model returns ``output_mean + output_std * head``, which puts the
initial predictions on the scale of the labels (metres and radians per 0.1 s).

Uncertainty (``uncertainty="diagonal"``). A second linear layer on the last hidden FC layer,
``self.log_sigma`` (absent with ``"none"``, so that model's parameter tree, initialisation and
outputs are unchanged), gives each se(3) step six log standard deviations, ordered as ξ
``[rho (m), phi (rad)]``: ``log σ`` of the step's error twist in m and rad per step (per 0.1 s),
a diagonal covariance ``Σ = diag(σ²)``. It is standardised like ξ, ``u = log(output_std) +
head``, and clamped smoothly into [:data:`LOG_SIGMA_MIN`, :data:`LOG_SIGMA_MAX`] = [-10, 3]
(σ from 4.5e-5 to 20 m or rad per step), ``log σ = lo + softplus(u - lo) - softplus(u - hi)``:
within 0.05 of ``u`` for ``u`` in [-7, 0], strictly bounded, differentiable everywhere. The layer
starts with zero weights, so an untrained (or freshly added) head predicts the labels' own
standard deviations.

Implementation. :meth:`IONet.features` runs :func:`bilstm_readout`, a fused kernel (both
directions in one ``lax.scan``, hand-written VJP; see the comment above it) on the weights held
by ``self.lstm``, an ``nnx.Bidirectional`` of ``nnx.RNN(nnx.OptimizedLSTMCell)`` kept as the
parameter container: the parameter tree, its initialisation and so checkpoints are those of the
flax-cell model (the tests compare the kernel with the flax cells run on them).

References:
  Chen et al., "IONet: Learning to cure the curse of drift in inertial odometry", AAAI 2018.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from pidio_jax.layers import PIFeatures
from pidio_jax.schema import MODES, UNCERTAINTIES

_IN_FEATURES = {"raw": 6, "forster": 9, "accurate": 9}
#: Channels of the end-to-end PI-Net's input (``pi_layer=True``): [gyro xyz, acc xyz, dt].
RAW_DT_FEATURES = 7
#: The range of the covariance head's log standard deviations (log of m or rad per step).
LOG_SIGMA_MIN, LOG_SIGMA_MAX = -10.0, 3.0


def clamp_log_sigma(u: jax.Array) -> jax.Array:
    """Smooth clamp of log standard deviations into (:data:`LOG_SIGMA_MIN`,
    :data:`LOG_SIGMA_MAX`): ``lo + softplus(u - lo) - softplus(u - hi)``, element-wise (about
    ``u`` inside the range, strictly bounded, derivative in (0, 1))."""
    lo, hi = LOG_SIGMA_MIN, LOG_SIGMA_MAX
    return lo + jax.nn.softplus(u - lo) - jax.nn.softplus(u - hi)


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


# ------------------------------------------------------------------- the fused bi-LSTM kernel
#
# Both directions run in one scan with their states stacked on a leading direction axis (size
# 2): one batched (2, B, C + H) x (2, C + H, 4H) matmul per step on [x_t, h_{t-1}]. The
# backward pass is hand-written (``jax.custom_vjp``). On CPU the train step is bound by memory
# traffic as much as by FLOPs, so the forward pass keeps only c_t and h_t of every step (2H
# floats) and the backward scan recomputes the gates from them (one extra matmul per step),
# and accumulates the kernel gradient in its carry instead of storing dz of every step.


def _cell(z: jax.Array, c: jax.Array):
    """LSTM update from pre-activations z (..., 4H), gate order [i, f, g, o], and cell c (..., H).

    Returns (c', h', (i, f, g, o)) with the activated gates, each (..., H)."""
    n = c.shape[-1]
    i = jax.nn.sigmoid(z[..., :n])
    f = jax.nn.sigmoid(z[..., n : 2 * n])
    g = jnp.tanh(z[..., 2 * n : 3 * n])
    o = jax.nn.sigmoid(z[..., 3 * n :])
    c = f * c + i * g
    h = o * jnp.tanh(c)
    return c, h, (i, f, g, o)


def _barrier(x):
    """``lax.optimization_barrier`` on a step's carry: with ``unroll`` > 1 it keeps XLA from
    fusing (and so recomputing) the elementwise chains of consecutive steps into each other."""
    return jax.lax.optimization_barrier(x)


def _preact(x_t, h, w, b):
    """z = [x_t, h] W + b: (2, B, C), (2, B, H), (2, C + H, 4H), (2, 4H) -> (2, B, 4H)."""
    u = jnp.concatenate([x_t, h], axis=-1)
    return jnp.einsum("dbk,dkg->dbg", u, w) + b[:, None, :], u


def _scan_forward(xs, w, b, c0, h0, unroll: int):
    """The recurrence over all T steps (shapes in :func:`_recurrence`). Returns the cell and
    hidden states (T, 2, B, H) of every step."""

    def step(carry, x_t):
        c, h = carry
        c, h, _ = _cell(_preact(x_t, h, w, b)[0], c)
        c, h = _barrier((c, h))
        return (c, h), (c, h)

    _, (cells, hids) = jax.lax.scan(step, (c0, h0), xs, unroll=unroll)
    return cells, hids


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def _recurrence(xs, w, b, c0, h0, every, unroll):
    """Bidirectional LSTM recurrence read out after every ``every``-th step.

    Args:
      xs: (T, 2, B, C) inputs of both directions, each in its own time order (direction 1
        runs over the reversed sequence).
      w: (2, C + H, 4H) input and recurrent kernels stacked ([x_t, h_{t-1}] W), b: (2, 4H).
      c0, h0: (2, B, H) initial cell and hidden states.
      every: read-out period; unroll: ``lax.scan`` unroll factor.

    Returns:
      hs: (T // every, 2, B, H), the hidden state after steps every - 1, 2 every - 1, ...
    """
    hids = _scan_forward(xs, w, b, c0, h0, unroll)[1]
    return hids[every - 1 :: every]


def _recurrence_fwd(xs, w, b, c0, h0, every, unroll):
    cells, hids = _scan_forward(xs, w, b, c0, h0, unroll)
    return hids[every - 1 :: every], (xs, w, b, c0, h0, cells, hids)


def _recurrence_bwd(every, unroll, res, dhs):
    xs, w, b, c0, h0, cells, hids = res
    t = xs.shape[0]
    nin = xs.shape[-1]
    c_prev = jnp.concatenate([c0[None], cells[:-1]])
    h_prev = jnp.concatenate([h0[None], hids[:-1]])
    idx = jnp.arange(t)

    def step(carry, inp):
        dh, dc, dw, db = carry
        x_t, cp, hp, s = inp
        out = jax.lax.dynamic_index_in_dim(dhs, s // every, keepdims=False)
        dh = dh + jnp.where(s % every == every - 1, out, 0.0)
        z, u = _preact(x_t, hp, w, b)
        c, _, (i, f, g, o) = _cell(z, cp)
        tc = jnp.tanh(c)
        dc = dc + dh * o * (1.0 - tc * tc)
        dz = jnp.concatenate(
            [
                dc * g * i * (1.0 - i),
                dc * cp * f * (1.0 - f),
                dc * i * (1.0 - g * g),
                dh * tc * o * (1.0 - o),
            ],
            axis=-1,
        )
        dc = dc * f
        dw = dw + jnp.einsum("dbk,dbg->dkg", u, dz)
        db = db + jnp.sum(dz, axis=1)
        du = jnp.einsum("dbg,dkg->dbk", dz, w)
        dh, dc = _barrier((du[..., nin:], dc))
        return (dh, dc, dw, db), du[..., :nin]

    zero = jnp.zeros_like(c0)
    init = (zero, zero, jnp.zeros_like(w), jnp.zeros_like(b))
    (dh0, dc0, dw, db), dxs = jax.lax.scan(
        step, init, (xs, c_prev, h_prev, idx), reverse=True, unroll=unroll
    )
    return dxs, dw, db, dc0, dh0


_recurrence.defvjp(_recurrence_fwd, _recurrence_bwd)


def bilstm_readout(x, w_i, w_h, b, c0, h0, *, every: int = 1, unroll: int = 1):
    """Bidirectional LSTM states at the read-out points of the module docstring.

    Args:
      x: (B, T, C) normalised inputs, T a multiple of ``every``.
      w_i: (2, C, 4H) input kernels, w_h: (2, H, 4H) recurrent kernels, b: (2, 4H) biases,
        c0, h0: (2, H) learned initial states; index 0 forward, 1 backward, gates [i, f, g, o].
      every: samples per output step (``chunk`` in raw mode, 1 in PI mode).
      unroll: scan unroll factor over the T / every output steps.

    Returns:
      (fwd, bwd), each (B, T // every, H): step s reads the forward state after sample
      ``every * s + every - 1`` and the backward state after sample ``every * s`` (having
      consumed samples T-1 .. every * s).
    """
    bsz, t, nin = x.shape
    hid = w_h.shape[1]
    xt = jnp.stack([x, x[:, ::-1]])  # (2, B, T, C), direction 1 in reversed time
    xs = jnp.transpose(xt, (2, 0, 1, 3))  # (T, 2, B, C)
    w = jnp.concatenate([w_i, w_h], axis=1)
    c = jnp.broadcast_to(c0[:, None, :], (2, bsz, hid))
    h = jnp.broadcast_to(h0[:, None, :], (2, bsz, hid))
    hs = _recurrence(xs, w, b, c, h, every, unroll)  # (T // every, 2, B, H)
    return jnp.transpose(hs[:, 0], (1, 0, 2)), jnp.transpose(hs[::-1, 1], (1, 0, 2))


def dropout(x: jax.Array, rate: float, key: jax.Array) -> jax.Array:
    """Inverted dropout: each element kept with probability ``1 - rate`` and scaled by its
    inverse, else zeroed; x any shape, ``key`` a PRNG key.

    The keep decisions come from the two 16-bit halves of 32-bit threefry words: half the
    random bits of ``jax.random.bernoulli``, which on CPU costs ~7 ns an element (as much as
    an eighth of a PI-Net train step). ``rate`` is therefore quantised to 1/65536 (the paper's
    0.25 is exact); the scale is the inverse of the quantised keep probability, so the mean is
    preserved exactly.
    """
    if rate <= 0.0:
        return x
    if rate >= 1.0:
        return jnp.zeros_like(x)
    threshold = round((1.0 - rate) * 65536)
    n = x.size
    words = jax.random.bits(key, ((n + 1) // 2,), jnp.uint32)
    halves = jnp.concatenate([words & 0xFFFF, words >> 16])[:n].reshape(x.shape)
    keep = halves < threshold
    return jnp.where(keep, x * (65536.0 / threshold), jnp.zeros((), x.dtype))


class IONet(nnx.Module):
    """Bidirectional LSTM regressing se(3) odometry steps from an IMU window.

    Args:
      mode: "raw" | "forster" | "accurate".
      window: IMU samples per window (200).
      chunk: IMU samples per odometry step (10).
      hidden: LSTM hidden size per direction (128).
      dropout: dropout rate between the LSTM outputs and the FC head (0.25).
      fc_features: widths of the hidden FC layers of the head (the last layer outputs 6).
      unroll: ``jax.lax.scan`` unroll factor of the fused LSTM (speed only).
      pi_layer: PI modes only: compute the PI features inside the model with a learnable
        calibration (``self.pi``, a :class:`pidio_jax.layers.PIFeatures`); the input is then
        (B, window, 7) raw samples and intervals (module docstring).
      uncertainty: "none" | "diagonal": the covariance head ``self.log_sigma`` (module
        docstring).
      rngs: ``nnx.Rngs`` with a ``params`` stream.

    Call: ``model(x, *, deterministic=True, rngs=None, log_sigma=False)`` with x (B, window, 6)
    in raw mode, (B, window // chunk, 9) in PI mode or (B, window, 7) with ``pi_layer``;
    ``rngs`` (a PRNG key or ``nnx.Rngs`` with a dropout stream) is needed when
    ``deterministic=False``. Returns ξ (B, window // chunk, 6) ordered [rho (m), phi (rad)],
    or with ``log_sigma=True`` (``uncertainty="diagonal"`` only) the pair (ξ, log σ), log σ
    (B, window // chunk, 6) in the same order (log m, log rad per step).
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
        pi_layer: bool = False,
        uncertainty: str = "none",
        rngs: nnx.Rngs,
    ):
        if window % chunk:
            raise ValueError(f"window={window} is not a multiple of chunk={chunk}")
        if pi_layer and mode == "raw":
            raise ValueError("pi_layer=True needs a PI mode ('forster' or 'accurate'); IO-Net "
                             "(mode 'raw') has no preintegration")
        if uncertainty not in UNCERTAINTIES:
            raise ValueError(f"uncertainty={uncertainty!r}: expected one of {UNCERTAINTIES}")
        self.mode = mode
        self.uncertainty = uncertainty
        self.window = window
        self.chunk = chunk
        self.steps = window // chunk
        self.hidden = hidden
        nin = in_features(mode)
        self.seq_len = window if mode == "raw" else self.steps
        self.unroll = unroll
        self.pi_layer = bool(pi_layer)
        self.pi = (PIFeatures(chunk=chunk, method=mode, calibrate=True) if pi_layer
                   else None)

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
        self.dropout = nnx.Dropout(dropout)  # holds the rate; masks come from dropout() below
        layers = []
        width = 2 * hidden
        for f in fc_features:
            layers.append(nnx.Linear(width, f, rngs=rngs))
            width = f
        self.fc = nnx.List(layers)
        self.out = nnx.Linear(
            width, 6, kernel_init=nnx.initializers.lecun_normal(), rngs=rngs
        )
        # made last and only with the head: the other parameters draw the same keys either way
        self.log_sigma = (nnx.Linear(width, 6, kernel_init=nnx.initializers.zeros_init(),
                                     rngs=rngs) if uncertainty == "diagonal" else None)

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

    def lstm_weights(self) -> dict:
        """The bi-LSTM weights stacked per direction (index 0 forward, 1 backward).

        Returns dict of ``w_i`` (2, C, 4H), ``w_h`` (2, H, 4H), ``b`` (2, 4H), ``c0``/``h0``
        (2, H); gate order [i, f, g, o] along 4H, as ``nnx.OptimizedLSTMCell``.
        """
        cells = (self.lstm.forward_rnn.cell, self.lstm.backward_rnn.cell)
        carries = (self.carry_fwd, self.carry_bwd)
        return {
            "w_i": jnp.stack([c.dense_i.kernel[...] for c in cells]),
            "w_h": jnp.stack([c.dense_h.kernel[...] for c in cells]),
            "b": jnp.stack([c.dense_h.bias[...] for c in cells]),
            "c0": jnp.stack([k.c0[...] for k in carries]),
            "h0": jnp.stack([k.h0[...] for k in carries]),
        }

    def features(self, x: jax.Array) -> jax.Array:
        """LSTM features per odometry step: (B, steps, 2 * hidden), [forward, backward].

        Computed by :func:`bilstm_readout` (fused directions, custom VJP); equal to running
        ``self.lstm`` (the ``nnx.Bidirectional`` that holds the weights) and reading it out as
        in the module docstring, to float32 rounding.
        """
        expected = (self.seq_len, in_features(self.mode))
        if x.ndim != 3 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"mode {self.mode!r} expects input (B, {expected[0]}, {expected[1]}); "
                f"got {tuple(x.shape)}"
            )
        x = (x - self.input_mean[...]) / self.input_std[...]
        every = self.chunk if self.mode == "raw" else 1
        w = self.lstm_weights()
        hf, hb = bilstm_readout(x, **w, every=every, unroll=self.unroll)
        return jnp.concatenate([hf, hb], axis=-1)

    def input_shape(self) -> tuple[int, int]:
        """(time steps, channels) of one window of the model's input."""
        if self.pi_layer:
            return self.window, RAW_DT_FEATURES
        return self.seq_len, in_features(self.mode)

    def pi_features(self, x: jax.Array) -> jax.Array:
        """The model's PI features of raw windows (B, window, 7) [gyro, acc, dt]: (B, steps, 9)
        through the learned calibration (``pi_layer=True`` only)."""
        if self.pi is None:
            raise ValueError("pi_features needs a model built with pi_layer=True")
        expected = (self.window, RAW_DT_FEATURES)
        if x.ndim != 3 or tuple(x.shape[1:]) != expected:
            raise ValueError(f"the end-to-end PI-Net expects input (B, {expected[0]}, "
                             f"{expected[1]}) [gyro, acc, dt]; got {tuple(x.shape)}")
        return self.pi(x[..., 0:3], x[..., 3:6], x[..., 6])

    def __call__(
        self,
        x: jax.Array,
        *,
        deterministic: bool = True,
        rngs: nnx.Rngs | jax.Array | None = None,
        log_sigma: bool = False,
    ):
        if self.pi is not None:
            x = self.pi_features(x)
        return self.head(self.features(x), deterministic=deterministic, rngs=rngs,
                         log_sigma=log_sigma)

    def head(
        self,
        h: jax.Array,
        *,
        deterministic: bool = True,
        rngs: nnx.Rngs | jax.Array | None = None,
        log_sigma: bool = False,
    ):
        """Dropout, FC head and output de-standardisation: features (B, steps, 2 * hidden) ->
        ξ (B, steps, 6) [rho (m), phi (rad)]; with ``log_sigma`` (``uncertainty="diagonal"``)
        the pair (ξ, log σ), log σ (B, steps, 6) clamped (:func:`clamp_log_sigma`)."""
        if log_sigma and self.log_sigma is None:
            raise ValueError("log_sigma=True needs a model with the covariance head "
                             "(uncertainty='diagonal'); this one has uncertainty='none'")
        if not deterministic and self.dropout.rate > 0.0:
            if rngs is None:
                raise ValueError("deterministic=False needs rngs (a PRNG key or nnx.Rngs with "
                                 "a dropout stream)")
            key = rngs.dropout() if isinstance(rngs, nnx.Rngs) else rngs
            h = dropout(h, self.dropout.rate, key)
        for layer in self.fc:
            h = nnx.relu(layer(h))
        z = self.out(h)
        xi = self.output_mean[...] + self.output_std[...] * z
        if not log_sigma:
            return xi
        u = jnp.log(self.output_std[...]) + self.log_sigma(h)
        return xi, clamp_log_sigma(u)


def create_model(mode: str, model_cfg, *, window: int, chunk: int, seed: int) -> IONet:
    """Builds an :class:`IONet` from a config's ``model`` block (fields hidden, dropout,
    fc_features, unroll, pi_layer, uncertainty; their defaults: :mod:`pidio_jax.schema`)."""
    return IONet(
        mode,
        window=window,
        chunk=chunk,
        hidden=int(model_cfg["hidden"]),
        dropout=float(model_cfg["dropout"]),
        fc_features=tuple(int(f) for f in model_cfg["fc_features"]),
        unroll=int(model_cfg["unroll"]),
        pi_layer=bool(model_cfg["pi_layer"]),
        uncertainty=str(model_cfg.get("uncertainty", "none")),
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
