"""The learned IMU calibration of the end-to-end PI-Net, as a training extension.

With ``model.pi_layer=True`` the model computes its PI features from raw windows through a
learnable calibration (:class:`pidio_jax.layers.PIFeatures`). This module trains it inside the
ordinary loop (:func:`pidio_jax.training.train_and_evaluate`) through the loop's extension
point, :class:`pidio_jax.training.TrainingExtension`:

- its parameters get their own optimizer (``optim.calib_lr``, ``optim.calib_weight_decay``:
  :func:`pidio_jax.layers.calibration_optimizer`), or with ``optim.calib_optimizer=
  "gauss_newton"`` the gradient step preconditioned by the inverse Gauss-Newton matrix of the
  consistency terms (:func:`calibration_curvature`, damped by ``optim.calib_gn_damping``);
- consistency terms tie the layer's preintegrated rotation (``optim.calib_rotation_weight``,
  :func:`pidio_jax.losses.rotation_consistency`) and its velocity and position changes
  (``optim.calib_velocity_weight``, :func:`pidio_jax.losses.velocity_consistency` against the
  windows' ``label_pi``) to the truth's;
- ``optim.calib_sequence_biases`` learns one gyro and one accelerometer bias offset per
  training recording, used by those terms only, checkpointed as ``sequence_biases``.

Importing this module registers :func:`extension_for` with the loop
(:func:`pidio_jax.training.register_extension`), so a config with ``model.pi_layer=True``
trains with it.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import logging
from flax import nnx

from pidio_jax import layers, losses, training

#: Training windows the calibration's Gauss-Newton matrix is computed over (a fixed subset).
GN_WINDOWS = 2048


def make_optimizer(optim_cfg, total_steps: int, *, calibration: bool = False,
                   preconditioner=None) -> tuple[optax.GradientTransformation, optax.Schedule]:
    """:func:`pidio_jax.training.make_optimizer`, with a learned calibration's own optimizer.

    With ``calibration`` (a model holding a learnable ``PIFeatures`` calibration), its
    parameters get their own constant-rate Adam (``optim.calib_lr``) with decoupled decay
    towards the identity (``optim.calib_weight_decay``), :func:`pidio_jax.layers.
    calibration_optimizer`; clipping and the schedule apply to the other parameters. A
    ``preconditioner`` (the inverse of :func:`calibration_curvature`) replaces the
    calibration's Adam by the preconditioned gradient step.

    Returns:
      (the optax transformation, its learning-rate schedule of the step).
    """
    tx, sched = training.make_optimizer(optim_cfg, total_steps)
    if calibration:
        tx = _calibration_tx(tx, optim_cfg, preconditioner)
    return tx, sched


def _calibration_tx(tx, optim_cfg, preconditioner):
    return layers.calibration_optimizer(
        tx, lr=float(optim_cfg.calib_lr), weight_decay=float(optim_cfg.calib_weight_decay),
        b1=float(optim_cfg.b1), b2=float(optim_cfg.b2), preconditioner=preconditioner)


def _offset_samples(x, offsets, seq, seq_w):
    """Raw window samples (B, N, 7) minus their recording's centred bias offsets (gyro, acc)."""
    b = jnp.concatenate([offsets["gyro_sequence_bias"], offsets["acc_sequence_bias"]], -1)
    b = b - seq_w @ b  # (K, 6): the shared bias stays the layer's own
    return x.at[..., :6].add(-b[seq][:, None, :])


def calibration_curvature(
    graphdef, params, other, x, *, sigma_inv, rotation_weight: float = 0.0,
    velocity_weight: float = 0.0, velocity_metric=None, seq=None, sequence_weights=None,
    batch: int | None = None,
) -> np.ndarray:
    """Gauss-Newton matrix of the calibration's consistency terms, at ``params``.

    The train loss's consistency terms are ``mean_w sum_s r^T W r`` with ``r`` the rotation
    residual (:func:`pidio_jax.losses.rotation_consistency`, weight ``rotation_weight`` times the
    rotation block of ``sigma_inv``) and the velocity/position residual (:func:`pidio_jax.
    losses.velocity_consistency`, ``velocity_weight`` times ``velocity_metric``). Their
    Gauss-Newton matrix ``H = 2 mean_w sum_s J^T W J`` over the windows ``x`` (``J`` the
    Jacobian of the residual by the calibration; for the rotation that of ``Log dR``, exact at
    zero residual) is the curvature the calibration's least-squares problem has; its inverse
    makes the calibration's gradient step a Gauss-Newton step (``optim.calib_optimizer=
    "gauss_newton"``). Adam instead moves every parameter at about its learning rate, which
    is slow along the valley where a bias trades against a scale-misalignment (gravity seen at
    a similar attitude in most windows).

    Args:
      graphdef, params, other: the split end-to-end model; ``params`` as the train step's
        (with per-recording offsets, the pair (model params, offsets)).
      x: (W, window, 7) raw training windows.
      seq, sequence_weights: the windows' recording (W,) and the recordings' weights (K,), with
        per-recording offsets.
      batch: windows per Jacobian evaluation (default: 32768 // P, at least 8, at most 256,
        so that the P forward passes of ``jax.jacfwd`` fit in memory with many recordings).

    Returns:
      (P, P) float64, P the calibration's scalars in ``ravel_pytree`` order of the
      calibration leaves (:func:`pidio_jax.layers.calibration_labels`) of ``params``.
    """
    from jax.flatten_util import ravel_pytree

    leaves, treedef = jax.tree.flatten(params)
    labels = treedef.flatten_up_to(layers.calibration_labels(params))
    idx = [i for i, lab in enumerate(labels) if lab == "calibration"]
    flat0, unravel = ravel_pytree([leaves[i] for i in idx])
    whiten = []
    if rotation_weight:
        whiten.append((slice(0, 3), np.linalg.cholesky(
            rotation_weight * np.asarray(sigma_inv, np.float64)[3:, 3:])))
    if velocity_weight:
        whiten.append((slice(3, 9), np.linalg.cholesky(
            velocity_weight * np.asarray(velocity_metric, np.float64))))
    if not whiten:
        raise ValueError("calibration_curvature needs a consistency term (a weight > 0)")
    seq_w = None if sequence_weights is None else jnp.asarray(sequence_weights, jnp.float32)

    def residual(flat, xb, sb):
        out = list(leaves)
        for i, v in zip(idx, unravel(flat), strict=True):
            out[i] = v
        p = treedef.unflatten(out)
        if seq_w is not None:
            p, offsets = p
            xb = _offset_samples(xb, offsets, sb, seq_w)
        f = nnx.merge(graphdef, p, other).pi_features(xb)
        return jnp.concatenate([f[..., s] @ jnp.asarray(w, f.dtype) for s, w in whiten],
                               -1).reshape(-1)

    if batch is None:
        batch = int(np.clip(32768 // flat0.size, 8, 256))
    jac = jax.jit(jax.jacfwd(residual))
    h = np.zeros((flat0.size, flat0.size))
    n = x.shape[0]
    for a in range(0, n, batch):
        sb = None if seq is None else jnp.asarray(seq[a : a + batch])
        j = np.asarray(jac(flat0, jnp.asarray(x[a : a + batch]), sb), np.float64)
        h += j.T @ j
    return 2.0 * h / max(n, 1)


class CalibrationExtension(training.TrainingExtension):
    """Trains the learned calibration of an end-to-end PI-Net (see the module docstring).

    Per-window training arrays: ``label_pi`` (W, S, 6) with a velocity term, ``seq`` (W,)
    int32 (the window's recording) with per-recording offsets. With offsets the trained tree
    is the pair (model params, {"gyro_sequence_bias": (K, 3), "acc_sequence_bias": (K, 3)}).
    """

    def __init__(self, config):
        optim = config.optim
        self.rotation_weight = float(optim.calib_rotation_weight)
        self.velocity_weight = float(optim.calib_velocity_weight)
        self.sequence_biases = bool(optim.calib_sequence_biases)
        self.gauss_newton = optim.calib_optimizer == "gauss_newton"
        self.optim = optim
        self.num_sequences = 0
        self.sequence_weights = None
        self.velocity_metric = None
        self.preconditioner = None

    @property
    def consistency(self) -> bool:
        return bool(self.rotation_weight or self.velocity_weight)

    def train_arrays(self, config, windows, index):
        out = {}
        if self.velocity_weight > 0:
            out["label_pi"] = np.ascontiguousarray(windows.label_pi[index], np.float32)
        if self.sequence_biases:
            out["seq"] = np.asarray(windows.seq_index[index], np.int32)
            self.num_sequences = len(windows.sequence_names)
        return out

    def setup(self, context):
        extras, floor = context.arrays["extras"], float(context.config.sigma_floor)
        self.sigma_inv = jnp.asarray(context.sigma_inv, jnp.float32)
        if self.velocity_weight:
            # the targets' covariance, regularised as the loss's (a floor per block: dv, dp)
            pi_cov = np.cov(extras["label_pi"].reshape(-1, 6).astype(np.float64), rowvar=False)
            self.velocity_metric = np.linalg.inv(losses.regularized_covariance(pi_cov, floor))
        if self.sequence_biases:
            seq = extras["seq"]
            self.sequence_weights = (np.bincount(seq, minlength=self.num_sequences)
                                     / len(seq))
        if self.gauss_newton:
            self.preconditioner = self._preconditioner(context)

    def _preconditioner(self, context) -> np.ndarray:
        t0 = time.time()
        x_train = context.arrays["x_train"]
        sel = training._subset(x_train.shape[0], GN_WINDOWS, int(context.config.seed) + 2)
        seq = context.arrays["extras"].get("seq")
        h = calibration_curvature(
            context.graphdef, self.trainable(context.params), context.other, x_train[sel],
            sigma_inv=context.sigma_inv, rotation_weight=self.rotation_weight,
            velocity_weight=self.velocity_weight, velocity_metric=self.velocity_metric,
            sequence_weights=self.sequence_weights, seq=None if seq is None else seq[sel])
        damping = float(self.optim.calib_gn_damping) * np.trace(h) / h.shape[0]
        ev = np.linalg.eigvalsh(h)
        logging.debug("calibration Gauss-Newton matrix over %d windows: %d parameters, eigenvalues "
                     "%.3g .. %.3g, damping %.3g (%.1fs)", sel.size, h.shape[0], ev[0], ev[-1],
                     damping, time.time() - t0)
        return np.linalg.inv(h + damping * np.eye(h.shape[0]))

    def trainable(self, params):
        if not self.sequence_biases:
            return params
        k = self.num_sequences
        return (params, {name: jnp.zeros((k, 3), jnp.float32)
                         for name in layers.SEQUENCE_BIAS_PARAMS})

    def model_params(self, trainable):
        return trainable[0] if self.sequence_biases else trainable

    def optimizer(self, tx):
        return _calibration_tx(tx, self.optim, self.preconditioner)

    def train_forward(self, model, trainable, x, y, extras, key):
        if not self.consistency:
            return model(x, deterministic=False, rngs=key), ()
        feats = model.pi_features(x)
        # with the Gauss-Newton preconditioner the calibration is fit by the consistency terms
        # alone (their curvature is what it inverts); the LSTM learns on the current features
        odometry_feats = jax.lax.stop_gradient(feats) if self.gauss_newton else feats
        xi = model.head(model.features(odometry_feats), deterministic=False, rngs=key)
        if self.sequence_biases:
            seq_w = jnp.asarray(self.sequence_weights, jnp.float32)
            feats = model.pi_features(_offset_samples(x, trainable[1], extras["seq"], seq_w))
        terms = []
        if self.rotation_weight:
            terms.append(self.rotation_weight * losses.rotation_consistency(
                feats[..., :3], y, self.sigma_inv))
        if self.velocity_weight:
            terms.append(self.velocity_weight * losses.velocity_consistency(
                feats[..., 3:], extras["label_pi"],
                jnp.asarray(self.velocity_metric, jnp.float32)))
        return xi, terms

    def checkpoint_state(self, trainable):
        return {"sequence_biases": trainable[1]} if self.sequence_biases else {}

    def restore(self, params, restored):
        return (params, restored["sequence_biases"]) if self.sequence_biases else params

    def results(self, trainable):
        return {"sequence_biases": trainable[1] if self.sequence_biases else None}


def extension_for(config) -> CalibrationExtension | None:
    """The calibration extension of an end-to-end PI-Net config (``model.pi_layer=True``),
    else None."""
    return CalibrationExtension(config) if bool(config.model.get("pi_layer", False)) else None


training.register_extension(extension_for)
