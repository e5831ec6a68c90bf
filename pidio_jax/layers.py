"""Flax NNX layer around :func:`pidio_jax.pi_features`, with optional learnable calibration.

The layer makes the preintegration a differentiable building block of other JAX models: its
input is raw IMU samples and its output the paper's PI features. With ``calibrate=True`` it
learns the usual IMU intrinsics, applied before the preintegration:

.. math::

    \\omega = M_g (\\tilde\\omega - b_g), \\qquad a = M_a (\\tilde a - b_a)

with biases :math:`b_g` (rad/s), :math:`b_a` (m/s^2) initialised to zero and 3x3
scale/misalignment matrices :math:`M_g, M_a` initialised to the identity, so an untrained
layer is exactly ``pi_features``.

Training the calibration. Its parameters want their own (smaller) learning rate and, optionally,
a pull towards the identity calibration: :func:`calibration_optimizer` routes them to their own
Adam with decoupled decay towards ``M = I``, ``b = 0`` (:func:`decay_to_identity`) and every
other parameter to the model's optimizer, by the parameter names of
:data:`CALIBRATION_PARAMS` (:func:`calibration_labels`). Any model that holds a
``PIFeatures(calibrate=True)`` can use them::

    tx = calibration_optimizer(optax.adam(1e-3), lr=1e-4, weight_decay=0.0)
    opt = nnx.Optimizer(model, tx, wrt=nnx.Param)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from pidio_jax import preintegration
from pidio_jax.schema import CALIB_LR, CALIB_WEIGHT_DECAY

__all__ = [
    "CALIBRATION_PARAMS", "SEQUENCE_BIAS_PARAMS", "CALIB_LR", "CALIB_WEIGHT_DECAY", "PIFeatures",
    "calibration_labels", "calibration_optimizer", "decay_to_identity", "precondition",
]

#: Names of the calibration parameters of :class:`PIFeatures` (``calibrate=True``): biases (3,)
#: in rad/s and m/s^2, scale-misalignment matrices (3, 3).
CALIBRATION_PARAMS = ("gyro_bias", "acc_bias", "gyro_matrix", "acc_matrix")
#: Names of the per-recording bias offsets (K, 3) an end-to-end training may learn beside the
#: shared calibration (``optim.calib_sequence_biases``); optimised as calibration.
SEQUENCE_BIAS_PARAMS = ("gyro_sequence_bias", "acc_sequence_bias")


class PIFeatures(nnx.Module):
    """PI features of raw IMU windows as a layer: (..., N, 3) x 2 -> (..., N // chunk, 9).

    Args:
      chunk: samples per feature vector (10 in the paper).
      method: "accurate" or "forster".
      calibrate: if True, hold learnable ``gyro_bias`` (3,), ``acc_bias`` (3,),
        ``gyro_matrix`` (3, 3) and ``acc_matrix`` (3, 3) as ``nnx.Param``.
      param_dtype: dtype of the calibration parameters.

    Example::

        layer = PIFeatures(chunk=10, method="accurate", calibrate=True)
        feats = layer(gyro, acc, dt)     # (B, 20, 9) for (B, 200, 3) inputs
    """

    def __init__(self, *, chunk: int = 10, method: str = "accurate", calibrate: bool = False,
                 param_dtype=jnp.float32):
        if method not in preintegration.METHODS:
            raise ValueError(
                f"unknown preintegration method {method!r}; expected one of "
                f"{preintegration.METHODS}")
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be a positive integer; got {chunk!r}")
        self.chunk = chunk
        self.method = method
        self.calibrate = calibrate
        if calibrate:
            self.gyro_bias = nnx.Param(jnp.zeros((3,), param_dtype))
            self.acc_bias = nnx.Param(jnp.zeros((3,), param_dtype))
            self.gyro_matrix = nnx.Param(jnp.eye(3, dtype=param_dtype))
            self.acc_matrix = nnx.Param(jnp.eye(3, dtype=param_dtype))

    def corrected(self, gyro: jax.Array, acc: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Calibrated samples M_g (gyro - b_g), M_a (acc - b_a), each (..., N, 3)."""
        if not self.calibrate:
            return gyro, acc
        gyro = (gyro - self.gyro_bias[...]) @ self.gyro_matrix[...].T
        acc = (acc - self.acc_bias[...]) @ self.acc_matrix[...].T
        return gyro, acc

    def __call__(self, gyro: jax.typing.ArrayLike, acc: jax.typing.ArrayLike,
                 dt: jax.typing.ArrayLike) -> jax.Array:
        """Args: gyro (..., N, 3) rad/s, acc (..., N, 3) m/s^2, dt scalar or (..., N) s.

        Returns: (..., N // chunk, 9) features [Log dR, dv, dp].
        """
        gyro, acc = self.corrected(jnp.asarray(gyro), jnp.asarray(acc))
        return preintegration.pi_features(gyro, acc, dt, chunk=self.chunk, method=self.method)


def _leaf_name(path) -> str | None:
    """Name of the parameter a pytree path leads to (the last dict key or attribute that is not
    a Variable's ``value``)."""
    for k in reversed(path):
        name = getattr(k, "key", getattr(k, "name", None))
        if isinstance(name, str) and name != "value":
            return name
    return None


def calibration_labels(params):
    """Label tree of ``params``: "calibration" for the :data:`CALIBRATION_PARAMS` and
    :data:`SEQUENCE_BIAS_PARAMS` leaves, "model" for every other leaf (the ``labels`` of
    :func:`optax.multi_transform`). Leaves are matched by their name alone, so a parameter of
    another module named like one of these would be trained as calibration: keep those names
    for :class:`PIFeatures` and the offsets."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: ("calibration" if _leaf_name(path) in CALIBRATION_PARAMS
                         + SEQUENCE_BIAS_PARAMS else "model"),
        params)


def _identity_like(p: jax.Array) -> jax.Array:
    """The identity calibration value of a parameter: I for a (3, 3) matrix, 0 for a bias."""
    if p.shape[-2:] == (3, 3):
        return jnp.broadcast_to(jnp.eye(3, dtype=p.dtype), p.shape)
    return jnp.zeros_like(p)


def decay_to_identity(weight_decay: float) -> optax.GradientTransformation:
    """Adds ``weight_decay * (p - identity)`` to the updates (as :func:`optax.add_decayed_weights`
    does with ``p``): placed before the learning-rate scaling it is AdamW's decoupled decay,
    towards ``M = I`` for (3, 3) matrices and ``b = 0`` for biases."""

    def init(params):
        del params
        return optax.EmptyState()

    def update(updates, state, params=None):
        if params is None:
            raise ValueError("decay_to_identity needs the parameters (tx.update(g, s, params))")
        if weight_decay == 0.0:
            return updates, state
        return jax.tree.map(lambda u, p: u + weight_decay * (p - _identity_like(p)),
                            updates, params), state

    return optax.GradientTransformation(init, update)


def precondition(matrix) -> optax.GradientTransformation:
    """``u -> P u`` on the updates flattened in ``jax.flatten_util.ravel_pytree`` order (inside
    :func:`optax.multi_transform`: the order of the partition's leaves in the parameter tree).

    Args:
      matrix: (P, P) preconditioner, P the number of scalars in the updates (e.g. the inverse of
        :func:`pidio_jax.calibration.calibration_curvature`, which flattens in the same order).
    """
    from jax.flatten_util import ravel_pytree

    p = jnp.asarray(matrix, jnp.float32)

    def init(params):
        del params
        return optax.EmptyState()

    def update(updates, state, params=None):
        del params
        flat, unravel = ravel_pytree(updates)
        if flat.shape[0] != p.shape[0]:
            raise ValueError(f"preconditioner is {p.shape} for {flat.shape[0]} update scalars")
        return unravel(p @ flat), state

    return optax.GradientTransformation(init, update)


def calibration_optimizer(
    model_tx: optax.GradientTransformation, *, lr: float = CALIB_LR,
    weight_decay: float = CALIB_WEIGHT_DECAY, b1: float = 0.9, b2: float = 0.999,
    preconditioner=None,
) -> optax.GradientTransformation:
    """``model_tx`` for the model's parameters, Adam(``lr``, ``b1``, ``b2``) with decoupled decay
    towards the identity (:func:`decay_to_identity`) for the calibration's; with a
    ``preconditioner`` (P, P) instead of Adam the preconditioned gradient step ``-lr P g``
    (:func:`precondition`; with ``P`` the inverse Gauss-Newton matrix of a least-squares term,
    ``lr`` is the fraction of its Gauss-Newton step taken per update).

    Args:
      model_tx: the optimizer of every parameter that is not a calibration parameter.
      lr: constant learning rate of the calibration.
      weight_decay: decay rate towards the identity calibration (per unit learning rate, as in
        AdamW: each step moves ``p`` by ``-lr * weight_decay * (p - identity)`` besides Adam's).
      b1, b2: Adam's moment decay rates for the calibration.
    """
    first = (optax.scale_by_adam(b1=b1, b2=b2) if preconditioner is None
             else precondition(preconditioner))
    calib_tx = optax.chain(first, decay_to_identity(weight_decay), optax.scale(-lr))
    return optax.multi_transform({"model": model_tx, "calibration": calib_tx},
                                 calibration_labels)
