"""The learned IMU calibration of the end-to-end PI-Net, as a training extension.

With ``model.pi_layer=True`` the model computes its PI features from raw windows through a
learnable calibration (:class:`pidio_jax.layers.PIFeatures`). This module trains it inside the
ordinary loop as an extension (:class:`pidio_jax.steps.Extension`), passed explicitly:
``training.train_and_evaluate(config, workdir, extension=calibration.extension_for(config))``.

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

:func:`calibration_report` is what the evaluation reports of a trained calibration (against
the device errors planted in synthetic data).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import logging
from flax import nnx

from pidio_jax import data, layers, losses, steps
from pidio_jax.layers import CALIBRATION_PARAMS

#: Training windows the calibration's Gauss-Newton matrix is computed over (a fixed subset).
GN_WINDOWS = 2048


def make_optimizer(optim_cfg, total_steps: int, *, calibration: bool = False,
                   preconditioner=None) -> tuple[optax.GradientTransformation, optax.Schedule]:
    """:func:`pidio_jax.steps.make_optimizer`, with a learned calibration's own optimizer.

    With ``calibration`` (a model holding a learnable ``PIFeatures`` calibration), its
    parameters get their own constant-rate Adam (``optim.calib_lr``) with decoupled decay
    towards the identity (``optim.calib_weight_decay``), :func:`pidio_jax.layers.
    calibration_optimizer`; clipping and the schedule apply to the other parameters. A
    ``preconditioner`` (the inverse of :func:`calibration_curvature`) replaces the
    calibration's Adam by the preconditioned gradient step.

    Returns:
      (the optax transformation, its learning-rate schedule of the step).
    """
    tx, sched = steps.make_optimizer(optim_cfg, total_steps)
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
      graphdef, params, other: the split end-to-end model; ``params`` as the train state's,
        ``{"model": model params}``, with per-recording offsets also ``"sequence_biases"``.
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
            xb = _offset_samples(xb, p["sequence_biases"], sb, seq_w)
        p = p["model"]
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


class CalibrationExtension:
    """Trains the learned calibration of an end-to-end PI-Net (see the module docstring), an
    :class:`pidio_jax.steps.Extension`.

    Training arrays: per chunk ``label_pi`` (U, 6) with a velocity term, per window ``seq``
    (W',) int32 (the window's recording) with per-recording offsets. With offsets its own trained
    state is ``{"sequence_biases": {"gyro_sequence_bias": (K, 3), "acc_sequence_bias": (K, 3)}}``.
    """

    def __init__(self, config):
        optim = config.optim
        self.rotation_weight = float(optim.calib_rotation_weight)
        self.velocity_weight = float(optim.calib_velocity_weight)
        self.sequence_biases = bool(optim.calib_sequence_biases)
        self.gauss_newton = optim.calib_optimizer == "gauss_newton"
        self.optim = optim
        self.sequence_weights = None
        self.velocity_metric = None
        self.preconditioner = None

    @property
    def consistency(self) -> bool:
        return bool(self.rotation_weight or self.velocity_weight)

    def setup(self, context):
        w, index = context.arrays["train"], context.arrays["train_index"]
        window_arrays, chunk_arrays, own = {}, {}, {}
        floor = float(context.config.sigma_floor)
        self.sigma_inv = jnp.asarray(context.sigma_inv, jnp.float32)
        if self.velocity_weight:
            chunk_arrays["label_pi"] = w.label_pi
            # the targets' covariance over the training windows' steps (each chunk weighted by
            # the windows that hold it), regularised as the loss's (a floor per block: dv, dp)
            _, m2, n = data.weighted_moments(w.label_pi, data.chunk_weights(w, index))
            pi_cov = m2 / (n - 1)
            self.velocity_metric = np.linalg.inv(losses.regularized_covariance(pi_cov, floor))
        if self.sequence_biases:
            seq = window_arrays["seq"] = np.asarray(w.seq_index[index], np.int32)
            k = len(w.sequence_names)
            self.sequence_weights = np.bincount(seq, minlength=k) / len(seq)
            own["sequence_biases"] = {name: jnp.zeros((k, 3), jnp.float32)
                                      for name in layers.SEQUENCE_BIAS_PARAMS}
        if self.gauss_newton:
            self.preconditioner = self._preconditioner(context, {"model": context.params, **own},
                                                       window_arrays.get("seq"))
        return own, window_arrays, chunk_arrays

    def _preconditioner(self, context, params, seq) -> np.ndarray:
        t0 = time.time()
        w, index = context.arrays["train"], context.arrays["train_index"]
        sel = data.subset(index.size, GN_WINDOWS, int(context.config.seed) + 2)
        h = calibration_curvature(
            context.graphdef, params, context.other,
            w.inputs(context.config.mode, pi_layer=True, index=index[sel]),
            sigma_inv=context.sigma_inv, rotation_weight=self.rotation_weight,
            velocity_weight=self.velocity_weight, velocity_metric=self.velocity_metric,
            sequence_weights=self.sequence_weights, seq=None if seq is None else seq[sel])
        damping = float(self.optim.calib_gn_damping) * np.trace(h) / h.shape[0]
        ev = np.linalg.eigvalsh(h)
        logging.debug("calibration Gauss-Newton matrix over %d windows: %d parameters, eigenvalues "
                     "%.3g .. %.3g, damping %.3g (%.1fs)", sel.size, h.shape[0], ev[0], ev[-1],
                     damping, time.time() - t0)
        return np.linalg.inv(h + damping * np.eye(h.shape[0]))

    def optimizer(self, tx):
        return _calibration_tx(tx, self.optim, self.preconditioner)

    def forward(self, model, params, batch, key):
        x, y, extras = batch
        with_sigma = model.uncertainty == "diagonal"
        if not self.consistency:
            return model(x, deterministic=False, rngs=key, log_sigma=with_sigma), ()
        feats = model.pi_features(x)
        # with the Gauss-Newton preconditioner the calibration is fit by the consistency terms
        # alone (their curvature is what it inverts); the LSTM learns on the current features
        odometry_feats = jax.lax.stop_gradient(feats) if self.gauss_newton else feats
        xi = model.head(model.features(odometry_feats), deterministic=False, rngs=key,
                        log_sigma=with_sigma)
        if self.sequence_biases:
            seq_w = jnp.asarray(self.sequence_weights, jnp.float32)
            feats = model.pi_features(_offset_samples(x, params["sequence_biases"],
                                                      extras["seq"], seq_w))
        terms = []
        if self.rotation_weight:
            terms.append(self.rotation_weight * losses.rotation_consistency(
                feats[..., :3], y, self.sigma_inv))
        if self.velocity_weight:
            terms.append(self.velocity_weight * losses.velocity_consistency(
                feats[..., 3:], extras["label_pi"],
                jnp.asarray(self.velocity_metric, jnp.float32)))
        return xi, terms

    def results(self, params):
        return {"sequence_biases": params.get("sequence_biases")}


def extension_for(config) -> CalibrationExtension | None:
    """The calibration extension of an end-to-end PI-Net config (``model.pi_layer=True``),
    else None (the loop needs no extension)."""
    return CalibrationExtension(config) if bool(config.model.get("pi_layer", False)) else None


# ------------------------------------------------------------------------------ the report


def calibration_errors(matrix, device) -> dict:
    """How far a learned (3, 3) calibration matrix ``M`` is from undoing a device's ``T``:
    ``{"fro": ||M T - I||_F, "scale": max |diag(M T - I)| (fraction), "misalignment_deg":
    max |off-diagonal of M T - I| in degrees}`` (to first order the residual scale-factor
    error and axis misalignment)."""
    err = np.asarray(matrix, np.float64) @ np.asarray(device, np.float64) - np.eye(3)
    off = err - np.diag(np.diag(err))
    return {"fro": float(np.linalg.norm(err)), "scale": float(np.abs(np.diag(err)).max()),
            "misalignment_deg": float(np.degrees(np.abs(off).max()))}


def calibration_report(layer, config, *, train=None) -> dict:
    """The learned IMU calibration of an end-to-end PI-Net and, for synthetic data with planted
    device intrinsics (``data.intrinsics="device"``), how well it undoes them.

    Args:
      layer: the model's :class:`pidio_jax.layers.PIFeatures` (``calibrate=True``).
      config: the run's config (its ``data`` block says which device was planted).
      train: optionally the training sequences (synthetic, planted device): then the report
        also holds the shared bias the data determine, ``"data_bias"``: the device's bias plus
        the mean over the training samples of the per-sequence turn-on bias and random walk
        (``meta["gyro_bias"]``, ``meta["acc_bias"]``), which a calibration shared by every
        sequence cannot tell apart from the device's, and the learned biases' distance from it
        (``residual["gyro_bias_err_data"]``, ``["acc_bias_err_data"]``).

    Returns:
      a dict, as lists of floats: ``"learned"``: ``gyro_bias`` (3,) rad/s, ``acc_bias`` (3,)
      m/s^2, ``gyro_matrix``, ``acc_matrix`` (3, 3); ``"distance"``:
      ``gyro_matrix_minus_I_fro``, ``acc_matrix_minus_I_fro``, ``gyro_bias_norm``,
      ``acc_bias_norm``; ``"planted"``: None or ``"calibration"`` (the calibration that undoes
      the device exactly, M = T^-1, and its b) and ``"residual"``: ``gyro_matrix_fro`` /
      ``acc_matrix_fro`` (||M_learned T - I||_F), ``*_scale_err`` and ``*_misalignment_deg``
      (the largest diagonal and off-diagonal entry of M T - I, :func:`calibration_errors`),
      ``*_bias_err`` (||b_learned - b||).
    """
    from pidio_jax.data import sensors

    learned = {k: np.asarray(getattr(layer, k)[...], np.float64) for k in CALIBRATION_PARAMS}
    eye = np.eye(3)
    distance = {
        "gyro_matrix_minus_I_fro": float(np.linalg.norm(learned["gyro_matrix"] - eye)),
        "acc_matrix_minus_I_fro": float(np.linalg.norm(learned["acc_matrix"] - eye)),
        "gyro_bias_norm": float(np.linalg.norm(learned["gyro_bias"])),
        "acc_bias_norm": float(np.linalg.norm(learned["acc_bias"])),
    }
    planted = None
    device = (sensors.resolve_intrinsics(config.data.domain, config.data.intrinsics)
              if config.data.source.startswith("synthetic") else None)
    if device is not None:
        exact = device.calibration()
        t_g, t_a = device.matrices()
        planted = {
            "calibration": {k: np.asarray(v).tolist() for k, v in exact.items()},
            "residual": {
                "gyro_matrix_fro": float(np.linalg.norm(learned["gyro_matrix"] @ t_g - eye)),
                "acc_matrix_fro": float(np.linalg.norm(learned["acc_matrix"] @ t_a - eye)),
                "gyro_bias_err": float(np.linalg.norm(learned["gyro_bias"] - exact["gyro_bias"])),
                "acc_bias_err": float(np.linalg.norm(learned["acc_bias"] - exact["acc_bias"])),
            },
            "device_matrix_minus_I_fro": {"gyro": float(np.linalg.norm(t_g - eye)),
                                          "acc": float(np.linalg.norm(t_a - eye))},
        }
        for s, t in (("gyro", t_g), ("acc", t_a)):
            e = calibration_errors(learned[f"{s}_matrix"], t)
            planted["residual"][f"{s}_scale_err"] = e["scale"]
            planted["residual"][f"{s}_misalignment_deg"] = e["misalignment_deg"]
        if train:
            shared = {f"{s}_bias": np.asarray(exact[f"{s}_bias"], np.float64) + np.concatenate(
                [q.meta[f"{s}_bias"] for q in train]).mean(axis=0) for s in ("gyro", "acc")}
            planted["data_bias"] = {k: v.tolist() for k, v in shared.items()}
            for s in ("gyro", "acc"):
                planted["residual"][f"{s}_bias_err_data"] = float(
                    np.linalg.norm(learned[f"{s}_bias"] - shared[f"{s}_bias"]))
    return {"learned": {k: v.tolist() for k, v in learned.items()}, "distance": distance,
            "planted": planted}


def calibration_markdown(report: dict) -> str:
    """The results.md section of :func:`calibration_report`."""
    d = report["distance"]
    lines = ["", "### Learned IMU calibration", "",
             "| | gyro | acc |", "|---|---|---|",
             f"| bias | {_vec(report['learned']['gyro_bias'])} rad/s | "
             f"{_vec(report['learned']['acc_bias'])} m/s^2 |",
             f"| ‖b‖ | {d['gyro_bias_norm']:.3g} | {d['acc_bias_norm']:.3g} |",
             f"| ‖M − I‖_F | {d['gyro_matrix_minus_I_fro']:.3g} | "
             f"{d['acc_matrix_minus_I_fro']:.3g} |"]
    p = report["planted"]
    if p is not None:
        r = p["residual"]
        lines += [f"| planted device: ‖T − I‖_F | {p['device_matrix_minus_I_fro']['gyro']:.3g} | "
                  f"{p['device_matrix_minus_I_fro']['acc']:.3g} |",
                  f"| planted bias | {_vec(p['calibration']['gyro_bias'])} | "
                  f"{_vec(p['calibration']['acc_bias'])} |",
                  f"| residual ‖M T − I‖_F | {r['gyro_matrix_fro']:.3g} | "
                  f"{r['acc_matrix_fro']:.3g} |",
                  f"| residual ‖b − b_planted‖ | {r['gyro_bias_err']:.3g} | "
                  f"{r['acc_bias_err']:.3g} |"]
        if "gyro_scale_err" in r:
            lines += [f"| residual scale error (max, %) | {100 * r['gyro_scale_err']:.3g} | "
                      f"{100 * r['acc_scale_err']:.3g} |",
                      f"| residual misalignment (max, deg) | {r['gyro_misalignment_deg']:.3g} | "
                      f"{r['acc_misalignment_deg']:.3g} |"]
        if "data_bias" in p:
            lines += [f"| shared bias of the data (device + mean turn-on) | "
                      f"{_vec(p['data_bias']['gyro_bias'])} | {_vec(p['data_bias']['acc_bias'])} |",
                      f"| residual ‖b − b_data‖ | {r['gyro_bias_err_data']:.3g} | "
                      f"{r['acc_bias_err_data']:.3g} |"]
    return "\n".join(lines) + "\n"


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
