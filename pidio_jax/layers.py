"""Flax NNX layer around :func:`pidio_jax.pi_features`, with optional learnable calibration.

The layer makes the preintegration a differentiable building block of other JAX models: its
input is raw IMU samples and its output the paper's PI features. With ``calibrate=True`` it
learns the usual IMU intrinsics, applied before the preintegration:

.. math::

    \\omega = M_g (\\tilde\\omega - b_g), \\qquad a = M_a (\\tilde a - b_a)

with biases :math:`b_g` (rad/s), :math:`b_a` (m/s^2) initialised to zero and 3x3
scale/misalignment matrices :math:`M_g, M_a` initialised to the identity, so an untrained
layer is exactly ``pi_features``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from pidio_jax import preintegration

__all__ = ["PIFeatures"]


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
