"""Geodesic SE(3) loss of the paper (eq. 6), element-wise core plus a reducer.

For one odometry step with predicted twist :math:`\\xi_i \\in se(3)` and ground-truth relative
pose :math:`\\Delta T^*_{i,i+1} \\in SE(3)`,

.. math::

    \\Phi_i = \\mathrm{Log}\\big(\\Delta T^{*\\,-1}_{i,i+1}\\, \\mathrm{Exp}(\\xi_i)\\big), \\qquad
    L = \\frac{1}{B} \\sum_{b=1}^{B} \\sum_{i=1}^{S} \\Phi_{b,i}^\\top \\Sigma^{-1} \\Phi_{b,i},

with the true SE(3) logarithm (translation part :math:`J_l(\\phi)^{-1} t`, the ":math:`V^{-1}`"
term, not so(3) x R^3) from :mod:`pidio_jax.lie`, and :math:`\\Sigma` the empirical covariance
of the training labels (``pidio_jax.data.label_covariance``). Twists are ordered
``[rho (translation part), phi (rotation vector)]`` as everywhere in the library.

With a predicted diagonal covariance ``Σ_i = diag(σ_i²)`` (the covariance head of
:class:`pidio_jax.models.IONet`) the loss is instead the Gaussian negative log-likelihood of the
error twist without its constant (:func:`gaussian_nll`),

.. math::

    \\ell_i = \\tfrac12 \\Phi_i^\\top \\Sigma_i^{-1} \\Phi_i + \\tfrac12 \\log\\det\\Sigma_i
        = \\sum_{k=1}^{6}\\Big(\\frac{\\Phi_{i,k}^2}{2\\sigma_{i,k}^2} + \\log\\sigma_{i,k}\\Big),

that is ``-log N(Φ_i; 0, Σ_i) - 3 log 2π``, reduced as :func:`geodesic_loss` by
:func:`nll_loss`.

As in optax, :func:`se3_geodesic_error`, :func:`mahalanobis` and :func:`gaussian_nll` are
element-wise (they broadcast over leading dimensions and never reduce); :func:`geodesic_loss`
and :func:`nll_loss` are the reducers.

References:
  Khorrambakht et al., "Deep Inertial Odometry with Accurate IMU Preintegration", eq. (6).
  Peretroukhin and Kelly, "DPC-Net: Deep Pose Correction for Visual Localization", 2018.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pidio_jax.lie import se3_exp, se3_inverse, se3_log, so3_exp, so3_log

__all__ = ["se3_geodesic_error", "mahalanobis", "geodesic_loss", "gaussian_nll", "nll_loss",
           "rotation_consistency", "velocity_consistency", "regularized_covariance"]


def se3_geodesic_error(xi: jax.typing.ArrayLike, target: jax.typing.ArrayLike) -> jax.Array:
    """Geodesic error twist Phi = Log(target^-1 Exp(xi)), element-wise.

    Args:
      xi: (..., 6) predicted twists ``[rho (m), phi (rad)]``.
      target: (..., 4, 4) ground-truth relative poses (rigid transforms, translation in m);
        leading dimensions broadcast against those of ``xi``.

    Returns:
      (..., 6) error twists ``[rho (m), phi (rad)]`` in the dtype of the inputs; zero where
      ``Exp(xi) == target``. Finite in value and reverse-mode gradient at the identity.
    """
    xi = jnp.asarray(xi)
    target = jnp.asarray(target, xi.dtype)
    return se3_log(se3_inverse(target) @ se3_exp(xi))


def mahalanobis(phi: jax.typing.ArrayLike, sigma_inv: jax.typing.ArrayLike) -> jax.Array:
    """Squared Mahalanobis norm Phi^T Sigma^-1 Phi, element-wise.

    Args:
      phi: (..., 6) error twists.
      sigma_inv: (6, 6) symmetric positive-definite inverse covariance (information matrix),
        in the units of ``phi`` (m^-2 for the rho block, rad^-2 for the phi block).

    Returns:
      (...) non-negative squared norms, in the dtype of ``phi``.
    """
    phi = jnp.asarray(phi)
    sigma_inv = jnp.asarray(sigma_inv, phi.dtype)
    return jnp.einsum("...i,ij,...j->...", phi, sigma_inv, phi)


def geodesic_loss(
    xi: jax.typing.ArrayLike, target: jax.typing.ArrayLike, sigma_inv: jax.typing.ArrayLike
) -> jax.Array:
    """The paper's training loss: mean over the batch of the sum over steps of Phi^T Sigma^-1 Phi.

    Args:
      xi: (B, S, 6) predicted twists ``[rho, phi]`` per window and odometry step.
      target: (B, S, 4, 4) ground-truth relative poses ``T*_i^-1 T*_{i+1}``.
      sigma_inv: (6, 6) inverse of the label covariance.

    Returns:
      Scalar loss (sum over the S steps, mean over the B windows).

    Raises:
      ValueError: if the shapes are not (B, S, 6), (B, S, 4, 4) and (6, 6).
    """
    xi = jnp.asarray(xi)
    target = jnp.asarray(target)
    sigma_inv = jnp.asarray(sigma_inv)
    if xi.ndim != 3 or xi.shape[-1] != 6:
        raise ValueError(f"xi must have shape (B, S, 6), got {xi.shape}")
    if target.shape != xi.shape[:2] + (4, 4):
        raise ValueError(f"target must have shape {xi.shape[:2] + (4, 4)}, got {target.shape}")
    if sigma_inv.shape != (6, 6):
        raise ValueError(f"sigma_inv must have shape (6, 6), got {sigma_inv.shape}")
    per_step = mahalanobis(se3_geodesic_error(xi, target), sigma_inv)  # (B, S)
    return jnp.mean(jnp.sum(per_step, axis=-1))


def gaussian_nll(phi: jax.typing.ArrayLike, log_sigma: jax.typing.ArrayLike) -> jax.Array:
    """½ Φᵀ Σ⁻¹ Φ + ½ log det Σ with Σ = diag(exp(2 log σ)), element-wise.

    Args:
      phi: (..., 6) error twists ``[rho (m), phi (rad)]``.
      log_sigma: (..., 6) log standard deviations of the same components (log m, log rad);
        leading dimensions broadcast against those of ``phi``.

    Returns:
      (...) the negative log-density of ``phi`` under N(0, Σ) less its constant 3 log 2π, in
      the dtype of ``phi``.
    """
    phi = jnp.asarray(phi)
    log_sigma = jnp.asarray(log_sigma, phi.dtype)
    return jnp.sum(0.5 * jnp.square(phi * jnp.exp(-log_sigma)) + log_sigma, axis=-1)


def nll_loss(xi: jax.typing.ArrayLike, log_sigma: jax.typing.ArrayLike,
             target: jax.typing.ArrayLike) -> jax.Array:
    """The likelihood loss: mean over the batch of the sum over steps of :func:`gaussian_nll`
    of the geodesic error.

    Args:
      xi: (B, S, 6) predicted twists ``[rho, phi]``.
      log_sigma: (B, S, 6) their predicted log standard deviations.
      target: (B, S, 4, 4) ground-truth relative poses.

    Returns:
      Scalar loss.

    Raises:
      ValueError: if the shapes are not (B, S, 6), (B, S, 6) and (B, S, 4, 4).
    """
    xi, log_sigma, target = (jnp.asarray(a) for a in (xi, log_sigma, target))
    if xi.ndim != 3 or xi.shape[-1] != 6 or log_sigma.shape != xi.shape:
        raise ValueError(f"xi and log_sigma must have one shape (B, S, 6), got {xi.shape} and "
                         f"{log_sigma.shape}")
    if target.shape != xi.shape[:2] + (4, 4):
        raise ValueError(f"target must have shape {xi.shape[:2] + (4, 4)}, got {target.shape}")
    per_step = gaussian_nll(se3_geodesic_error(xi, target), log_sigma)  # (B, S)
    return jnp.mean(jnp.sum(per_step, axis=-1))


def rotation_consistency(
    phi: jax.typing.ArrayLike, target: jax.typing.ArrayLike, sigma_inv: jax.typing.ArrayLike
) -> jax.Array:
    """Mahalanobis distance of preintegrated rotations from the labels' rotations.

    ``r = Log(Exp(phi)^T R*)`` per odometry step, with ``R*`` the rotation block of the label
    ``T*_i^-1 T*_{i+1}`` over the same interval, weighted by the rotation block of the loss
    metric, ``r^T (Sigma^-1)_{phi phi} r`` (the geodesic loss of a residual with no translation
    part): summed over steps, averaged over windows, as :func:`geodesic_loss`.

    The rotation of a chunk follows from the gyroscope alone (no gravity, no initial velocity),
    so this term identifies a learned gyro calibration, which the odometry loss alone does not:
    a network behind the layer absorbs a bias or scale of its input features.

    Args:
      phi: (B, S, 3) rotation part ``Log dR`` of the PI features (rad).
      target: (B, S, 4, 4) ground-truth relative poses.
      sigma_inv: (6, 6) inverse label covariance (rotation in rows and columns 3:6).

    Returns:
      Scalar.
    """
    phi, target, sigma_inv = (jnp.asarray(a) for a in (phi, target, sigma_inv))
    if phi.ndim != 3 or phi.shape[-1] != 3 or target.shape != phi.shape[:2] + (4, 4):
        raise ValueError(f"phi must be (B, S, 3) and target (B, S, 4, 4); got {phi.shape} and "
                         f"{target.shape}")
    rot = jnp.swapaxes(so3_exp(phi), -1, -2) @ target[..., :3, :3]
    r = so3_log(rot)
    per_step = mahalanobis(r, sigma_inv[3:, 3:])
    return jnp.mean(jnp.sum(per_step, axis=-1))


def velocity_consistency(
    dvdp: jax.typing.ArrayLike, target: jax.typing.ArrayLike, metric: jax.typing.ArrayLike
) -> jax.Array:
    """Mahalanobis distance of preintegrated velocity and position changes from their targets.

    ``r = [dv, dp] - [dv*, dp*]`` per odometry step, with the targets of
    :func:`pidio_jax.data.windows.preintegration_targets` (the truth's velocity change and
    displacement in the step's first body frame, initial velocity and gravity removed), weighted
    ``r^T M r``: summed over steps, averaged over windows, as :func:`geodesic_loss`.

    ``dv`` and ``dp`` depend on the gyro and the accelerometer, but the pose labels fix neither
    alone (they also need the initial velocity and gravity in the body frame); with the targets,
    this term identifies a learned accelerometer calibration as :func:`rotation_consistency` does
    the gyro's.

    Args:
      dvdp: (B, S, 6) velocity and position parts ``[dv (m/s), dp (m)]`` of the PI features.
      target: (B, S, 6) targets ``[dv*, dp*]``.
      metric: (6, 6) symmetric positive definite weight ``M`` (the training loop uses the
        inverse of the targets' regularised covariance, :func:`regularized_covariance`).

    Returns:
      Scalar.
    """
    dvdp, target, metric = (jnp.asarray(a) for a in (dvdp, target, metric))
    if dvdp.ndim != 3 or dvdp.shape[-1] != 6 or target.shape != dvdp.shape or metric.shape != (
            6, 6):
        raise ValueError(f"dvdp and target must be (B, S, 6) and metric (6, 6); got {dvdp.shape},"
                         f" {target.shape} and {metric.shape}")
    per_step = mahalanobis(dvdp - target, metric)
    return jnp.mean(jnp.sum(per_step, axis=-1))


def regularized_covariance(sigma: np.ndarray, floor: float) -> np.ndarray:
    """Σ of the loss: the empirical label covariance (6, 6) with a per-block variance floor.

    The empirical covariance of synthetic (and KITTI) labels is close to singular: lateral and
    vertical translation and pitch/roll per 0.1 s step vary by 1e-4 m / 1e-4 rad while forward
    translation varies by ~0.5 m and yaw by ~1e-2 rad (condition number ~1e7). With Σ⁻¹ as is,
    the loss is dominated by components whose label variance is below what the IMU can resolve,
    and the forward distance and heading, which decide the trajectory error, get almost no
    weight. We add ``floor * tr(Σ_block) / 3`` to the diagonal of the translation block and of
    the rotation block (each block in its own unit), i.e. no component gets a variance below a
    fraction ``floor`` of its block's mean variance. ``floor = 0`` keeps Σ (plus a 1e-9 guard
    against exact singularity).

    Args:
      sigma: (6, 6) covariance of the label logs [rho (m), phi (rad)].
      floor: the config's ``sigma_floor`` (>= 0).

    Returns:
      (6, 6) float64 Σ.
    """
    sigma = np.asarray(sigma, np.float64)
    reg = 1e-9 * np.trace(sigma) / 6 * np.eye(6)
    if floor > 0:
        d = np.zeros(6)
        d[:3] = floor * np.trace(sigma[:3, :3]) / 3
        d[3:] = floor * np.trace(sigma[3:, 3:]) / 3
        reg = reg + np.diag(d)
    return sigma + reg
