"""SO(3) and SE(3) maps with accurate, NaN-safe small-angle handling.

Every function takes arrays with any leading batch dimensions and works in float32 and
float64. The rotation coefficients

.. math::

    A = \\frac{\\sin\\theta}{\\theta}, \\quad
    B = \\frac{1 - \\cos\\theta}{\\theta^2}, \\quad
    C = \\frac{\\theta - \\sin\\theta}{\\theta^3}, \\quad
    D = \\frac{\\theta^2/2 + \\cos\\theta - 1}{\\theta^4}

give :math:`\\mathrm{Exp}(\\Theta) = I + A K + B K^2`, the left Jacobian
:math:`J_l(\\Theta) = \\Gamma(\\Theta) = I + B K + C K^2` and the second-order corrective term of
the accurate preintegration :math:`\\Lambda(\\Theta) = \\tfrac12 I + C K + D K^2`, with
:math:`K = \\Theta^\\wedge` and :math:`\\theta = |\\Theta|`.

Accuracy. The closed forms of C and D cancel catastrophically: their relative rounding error
grows like :math:`6\\epsilon/\\theta^2` and :math:`24\\epsilon/\\theta^2`, independently of the
dtype, so a switch at the usual :math:`\\theta \\approx \\sqrt{\\epsilon}` would leave C and D
wrong in most digits for :math:`\\theta \\sim 10^{-2}`, the size of one 100 Hz IMU sample.
Below ``SERIES_THRESHOLD`` (:math:`\\theta < 2`, where the closed forms lose at most a few
ulps) all four coefficients are evaluated from their Taylor series in :math:`\\theta^2`; the
number of terms is dtype-aware (float32: 8, float64: 14) and reaches the dtype's epsilon at the
threshold, so values and first derivatives are continuous across it to rounding. Above it the
closed forms share one evaluation of :math:`\\sin(\\theta/2)` and :math:`\\cos(\\theta/2)`
(:math:`\\sin\\theta = 2sc`, :math:`1 - \\cos\\theta = 2s^2`, which removes the cancellation in
B).

NaN safety ("safe where", as in jaxlie): the untaken branch of every ``jnp.where`` is evaluated
on a harmless argument so reverse-mode gradients stay finite at exactly zero rotation.

Conventions (see docs/maths.md): rotation matrices are world-from-body, se(3) vectors are
ordered ``xi = [rho, phi]``, relative poses are ``T_a^-1 T_b``.

Float64 numpy callers (data generation, labels, readers, metrics) use these same functions
through :func:`numpy64`, which evaluates them jitted with x64 enabled on fixed-size blocks, so
there is one implementation for the float32 model code and the float64 data code.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "SERIES_THRESHOLD",
    "RotationCoefficients",
    "hat",
    "vee",
    "rotation_coefficients",
    "coefficients_from_sq",
    "so3_log_components",
    "so3_exp",
    "so3_log",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "so3_lambda",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "se3_from_rt",
    "relative_pose",
    "euler_zyx_to_matrix",
    "quat_xyzw_to_matrix",
    "matrix_to_quat_xyzw",
    "numpy64",
    "hat_f64",
    "so3_exp_f64",
    "so3_log_f64",
    "so3_left_jacobian_f64",
    "so3_lambda_f64",
    "se3_exp_f64",
    "se3_log_f64",
    "se3_inverse_f64",
    "relative_pose_f64",
    "euler_zyx_to_matrix_f64",
    "quat_xyzw_to_matrix_f64",
    "matrix_to_quat_xyzw_f64",
]

#: Rotation angle (rad) below which the Taylor series of A, B, C, D are used.
SERIES_THRESHOLD = 2.0


def _num_terms(dtype) -> int:
    """Series terms needed to reach the dtype's epsilon at ``SERIES_THRESHOLD``."""
    return 8 if jnp.finfo(dtype).bits <= 32 else 14


def _series(offset: int, sign_start: float, n: int) -> np.ndarray:
    """Coefficients c_k of sum_k c_k x^k (x = theta^2) for sum_k (-1)^k theta^2k/(2k+offset)!."""
    return np.array(
        [sign_start * (-1.0) ** k / math.factorial(2 * k + offset) for k in range(n)],
        dtype=np.float64,
    )


def _horner(coeffs: np.ndarray, x: jax.Array) -> jax.Array:
    """Evaluates sum_k coeffs[k] x^k by Horner's rule in the dtype of ``x``."""
    acc = jnp.full_like(x, coeffs[-1])
    for c in coeffs[-2::-1]:
        acc = acc * x + jnp.asarray(c, x.dtype)
    return acc


class RotationCoefficients(NamedTuple):
    """The scalar coefficients A, B, C, D of a rotation vector, each of shape (...)."""

    a: jax.Array
    b: jax.Array
    c: jax.Array
    d: jax.Array


def rotation_coefficients(phi: jax.typing.ArrayLike) -> RotationCoefficients:
    """A, B, C, D (see the module docstring) of rotation vectors, accurate to a few ulps.

    Args:
      phi: (..., 3) rotation vectors (rad).

    Returns:
      RotationCoefficients of shape (...) each, in the dtype of ``phi``.
    """
    phi = jnp.asarray(phi)
    if not jnp.issubdtype(phi.dtype, jnp.floating):
        phi = phi.astype(jnp.float32)
    return coefficients_from_sq(jnp.sum(phi * phi, axis=-1))


def coefficients_from_sq(theta_sq: jax.Array) -> RotationCoefficients:
    """A, B, C, D as functions of theta^2 (shape (...)), the form the fast kernels use.

    The closed-form branch (with its sin and cos) is skipped by a ``lax.cond`` when every angle
    is below the threshold, as for IMU samples; otherwise both branches are selected per element.
    """
    n = _num_terms(theta_sq.dtype)
    use_series = theta_sq < SERIES_THRESHOLD**2

    # Series branch, in x = theta^2: smooth everywhere, exact derivative at 0.
    series = RotationCoefficients(*(_horner(_series(k, 1.0, n), theta_sq) for k in (1, 2, 3, 4)))

    def with_closed_form(x):
        # Closed form on a safe argument (never sqrt(0) or 1/0 in the untaken branch).
        safe_sq = jnp.where(use_series, jnp.asarray(4.0 * SERIES_THRESHOLD**2, x.dtype), x)
        theta = jnp.sqrt(safe_sq)
        s = jnp.sin(0.5 * theta)
        c = jnp.cos(0.5 * theta)
        sin_t = 2.0 * s * c
        one_minus_cos = 2.0 * s * s
        inv_sq = 1.0 / safe_sq
        closed = (
            sin_t / theta,
            one_minus_cos * inv_sq,
            (theta - sin_t) * inv_sq / theta,
            (0.5 * safe_sq - one_minus_cos) * inv_sq * inv_sq,
        )
        picked = (jnp.where(use_series, a, b) for a, b in zip(series, closed, strict=True))
        return RotationCoefficients(*picked)

    if theta_sq.ndim == 0:
        return with_closed_form(theta_sq)
    return jax.lax.cond(jnp.all(use_series), lambda x: series, with_closed_form, theta_sq)


def hat(v: jax.typing.ArrayLike) -> jax.Array:
    """Skew-symmetric matrix of (..., 3) vectors: hat(v) @ w == cross(v, w). Returns (..., 3, 3)."""
    v = jnp.asarray(v)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([zero, -z, y], axis=-1),
            jnp.stack([z, zero, -x], axis=-1),
            jnp.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def vee(m: jax.typing.ArrayLike) -> jax.Array:
    """Inverse of :func:`hat` for (..., 3, 3) matrices (uses the antisymmetric part)."""
    m = jnp.asarray(m)
    return 0.5 * jnp.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def _poly_matrix(k: jax.Array, c0, c1: jax.Array, c2: jax.Array) -> jax.Array:
    """c0 I + c1 K + c2 K^2 for K (..., 3, 3) and scalars (...)."""
    eye = jnp.eye(3, dtype=k.dtype)
    return c0 * eye + c1[..., None, None] * k + c2[..., None, None] * (k @ k)


def so3_exp(phi: jax.typing.ArrayLike) -> jax.Array:
    """Rotation matrices Exp(phi) = I + A K + B K^2 of (..., 3) rotation vectors (rad)."""
    phi = jnp.asarray(phi)
    co = rotation_coefficients(phi)
    return _poly_matrix(hat(phi), 1.0, co.a, co.b)


def so3_left_jacobian(phi: jax.typing.ArrayLike) -> jax.Array:
    """Left Jacobian J_l(phi) = Gamma(phi) = I + B K + C K^2, shape (..., 3, 3)."""
    phi = jnp.asarray(phi)
    co = rotation_coefficients(phi)
    return _poly_matrix(hat(phi), 1.0, co.b, co.c)


def so3_lambda(phi: jax.typing.ArrayLike) -> jax.Array:
    """Lambda(phi) = 1/2 I + C K + D K^2 (the accurate preintegration's position term)."""
    phi = jnp.asarray(phi)
    co = rotation_coefficients(phi)
    return _poly_matrix(hat(phi), 0.5, co.c, co.d)


# Coefficients e_n of E(theta) = (1 - (theta/2) cot(theta/2)) / theta^2 = sum_n e_n theta^(2n),
# from x cot x = sum_n (-1)^n 2^(2n) B_2n x^(2n) / (2n)! with the Bernoulli numbers B_2n.
_BERNOULLI = [1 / 6, -1 / 30, 1 / 42, -1 / 30, 5 / 66, -691 / 2730, 7 / 6, -3617 / 510]
_E_SERIES = np.array(
    [
        -((-1) ** n) * 2 ** (2 * n) * _BERNOULLI[n - 1] / math.factorial(2 * n) / 4**n
        for n in range(1, len(_BERNOULLI) + 1)
    ]
)
_E_THRESHOLD = 0.5  # rad; closed form loses ~12/theta^2 ulps, series ratio (0.5/2pi)^2 per term.


def so3_left_jacobian_inv(phi: jax.typing.ArrayLike) -> jax.Array:
    """Inverse left Jacobian I - K/2 + E K^2, E = (1 - (theta/2)cot(theta/2))/theta^2.

    Valid for |phi| < 2 pi. Shape (..., 3) -> (..., 3, 3).
    """
    phi = jnp.asarray(phi)
    theta_sq = jnp.sum(phi * phi, axis=-1)
    use_series = theta_sq < _E_THRESHOLD**2
    e_s = _horner(_E_SERIES, theta_sq)
    safe_sq = jnp.where(use_series, jnp.asarray(1.0, phi.dtype), theta_sq)
    half = 0.5 * jnp.sqrt(safe_sq)
    e_c = (1.0 - half * jnp.cos(half) / jnp.sin(half)) / safe_sq
    e = jnp.where(use_series, e_s, e_c)
    return _poly_matrix(hat(phi), 1.0, jnp.full_like(e, -0.5), e)


def so3_log(r: jax.typing.ArrayLike) -> jax.Array:
    """Rotation vectors (rad, |phi| <= pi) of (..., 3, 3) rotation matrices.

    Uses theta = atan2(|w|, (tr R - 1)/2) with w = vee(R); small angles use the series of
    theta / sin(theta) in sin^2, and angles near pi recover the axis from the symmetric part.
    Gradients are finite at the identity.
    """
    r = jnp.asarray(r)
    comps = [[r[..., i, j] for j in range(3)] for i in range(3)]
    return jnp.stack(so3_log_components(comps), axis=-1)


def so3_log_components(r) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`so3_log` on a rotation given as nested lists ``r[i][j]`` of same-shape arrays.

    This component ("structure of arrays") form lets XLA vectorise over the batch instead of
    over 3x3 minor dimensions; :func:`so3_log` is a thin wrapper around it.
    """
    w = (0.5 * (r[2][1] - r[1][2]), 0.5 * (r[0][2] - r[2][0]), 0.5 * (r[1][0] - r[0][1]))
    cos_t = jnp.clip(0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0), -1.0, 1.0)
    sin_sq = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]

    # Regular branch: phi = theta / sin(theta) * w.
    small = sin_sq < 1e-4
    near_pi = cos_t < -0.9
    safe_sin_sq = jnp.where(small, jnp.ones_like(sin_sq), sin_sq)
    sin_t = jnp.sqrt(safe_sin_sq)
    factor_regular = jnp.arctan2(sin_t, cos_t) / sin_t
    # theta/sin(theta) = asin(s)/s = 1 + s^2/6 + 3 s^4/40 + 5 s^6/112 for cos > 0.
    factor_small = 1.0 + sin_sq * (1.0 / 6.0 + sin_sq * (3.0 / 40.0 + sin_sq * (5.0 / 112.0)))
    factor = jnp.where(small, factor_small, factor_regular)

    # Near pi: (R + R^T)/2 - cos I = (1 - cos) n n^T; take the column of the largest diagonal.
    sym = [[0.5 * (r[i][j] + r[j][i]) - (cos_t if i == j else 0.0) for j in range(3)]
           for i in range(3)]
    best0 = (sym[0][0] >= sym[1][1]) & (sym[0][0] >= sym[2][2])
    best1 = ~best0 & (sym[1][1] >= sym[2][2])
    v = [jnp.where(best0, sym[i][0], jnp.where(best1, sym[i][1], sym[i][2])) for i in range(3)]
    v_sq = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    inv_norm = jax.lax.rsqrt(jnp.where(near_pi, v_sq, jnp.ones_like(v_sq)))
    sign = jnp.where(v[0] * w[0] + v[1] * w[1] + v[2] * w[2] < 0, -1.0, 1.0).astype(cos_t.dtype)
    theta_pi = jnp.arctan2(jnp.sqrt(jnp.where(near_pi, sin_sq, 1.0)), cos_t)
    scale_pi = sign * theta_pi * inv_norm
    return tuple(jnp.where(near_pi, scale_pi * v[i], factor * w[i]) for i in range(3))


def se3_from_rt(rot: jax.typing.ArrayLike, trans: jax.typing.ArrayLike) -> jax.Array:
    """Homogeneous (..., 4, 4) matrices from rotations (..., 3, 3) and translations (..., 3)."""
    rot = jnp.asarray(rot)
    trans = jnp.asarray(trans, rot.dtype)
    top = jnp.concatenate([rot, trans[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], rot.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def se3_exp(xi: jax.typing.ArrayLike) -> jax.Array:
    """SE(3) exponential of (..., 6) twists xi = [rho, phi]; returns (..., 4, 4).

    .. math:: \\mathrm{Exp}(\\xi) = [[\\mathrm{Exp}(\\phi), J_l(\\phi) \\rho], [0, 1]]
    """
    xi = jnp.asarray(xi)
    rho, phi = xi[..., :3], xi[..., 3:]
    co = rotation_coefficients(phi)
    k = hat(phi)
    rot = _poly_matrix(k, 1.0, co.a, co.b)
    jac = _poly_matrix(k, 1.0, co.b, co.c)
    return se3_from_rt(rot, jnp.einsum("...ij,...j->...i", jac, rho))


def se3_log(t: jax.typing.ArrayLike) -> jax.Array:
    """SE(3) logarithm of (..., 4, 4) matrices: xi = [J_l(phi)^-1 t, phi], shape (..., 6)."""
    t = jnp.asarray(t)
    phi = so3_log(t[..., :3, :3])
    rho = jnp.einsum("...ij,...j->...i", so3_left_jacobian_inv(phi), t[..., :3, 3])
    return jnp.concatenate([rho, phi], axis=-1)


def se3_inverse(t: jax.typing.ArrayLike) -> jax.Array:
    """Inverse of (..., 4, 4) rigid transforms: [[R^T, -R^T t], [0, 1]]."""
    t = jnp.asarray(t)
    rot_t = jnp.swapaxes(t[..., :3, :3], -1, -2)
    return se3_from_rt(rot_t, -jnp.einsum("...ij,...j->...i", rot_t, t[..., :3, 3]))


def relative_pose(
    rot_a: jax.typing.ArrayLike,
    pos_a: jax.typing.ArrayLike,
    rot_b: jax.typing.ArrayLike,
    pos_b: jax.typing.ArrayLike,
) -> jax.Array:
    """T_a^-1 T_b as (..., 4, 4) from world-from-body rotations (..., 3, 3) and positions (..., 3).

    Computed as ``[[R_a^T R_b, R_a^T (p_b - p_a)], [0, 1]]``: the position difference is taken
    before rotating, so kilometre-scale positions do not cost digits.
    """
    rot_a = jnp.asarray(rot_a)
    rat = jnp.swapaxes(rot_a, -1, -2)
    dp = jnp.asarray(pos_b, rot_a.dtype) - jnp.asarray(pos_a, rot_a.dtype)
    rot = rat @ jnp.asarray(rot_b, rot_a.dtype)
    return se3_from_rt(rot, jnp.einsum("...ij,...j->...i", rat, dp))


def euler_zyx_to_matrix(roll, pitch, yaw) -> jax.Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for same-shape angle arrays (rad): (...) -> (..., 3, 3)."""
    roll, pitch, yaw = (jnp.asarray(a) for a in (roll, pitch, yaw))
    cr, sr = jnp.cos(roll), jnp.sin(roll)
    cp, sp = jnp.cos(pitch), jnp.sin(pitch)
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack(
        [
            jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            jnp.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def quat_xyzw_to_matrix(q: jax.typing.ArrayLike) -> jax.Array:
    """Quaternions (..., 4) ordered (x, y, z, w) -> rotation matrices (..., 3, 3).

    The quaternion is normalised first.
    """
    q = jnp.asarray(q)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat_xyzw(rot: jax.typing.ArrayLike) -> jax.Array:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) ordered (x, y, z, w).

    Hamilton convention, the inverse of :func:`quat_xyzw_to_matrix`; the sign is chosen so
    that w >= 0. Shepperd's method: of the four ways to recover the quaternion from the
    trace and the diagonal, the one dividing by the largest component is used, so the result is
    accurate to rounding for every rotation (also near 180 degrees, where w -> 0).
    """
    r = jnp.asarray(rot)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    d21, s21 = r[..., 2, 1] - r[..., 1, 2], r[..., 2, 1] + r[..., 1, 2]
    d02, s02 = r[..., 0, 2] - r[..., 2, 0], r[..., 0, 2] + r[..., 2, 0]
    d10, s10 = r[..., 1, 0] - r[..., 0, 1], r[..., 1, 0] + r[..., 0, 1]
    # 4 q_k^2 for k = w, x, y, z; each candidate is (x, y, z, w) scaled by 4 q_k
    sq = jnp.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                    1 - m00 - m11 + m22], -1)
    k = jnp.argmax(sq, axis=-1)
    big = 2.0 * jnp.sqrt(jnp.maximum(jnp.max(sq, axis=-1), 1e-30))  # 4 |q_k| >= 2
    cands = jnp.stack(
        [
            jnp.stack([d21, d02, d10, big * big / 4], -1),
            jnp.stack([big * big / 4, s10, s02, d21], -1),
            jnp.stack([s10, big * big / 4, s21, d02], -1),
            jnp.stack([s02, s21, big * big / 4, d10], -1),
        ],
        -2,
    )
    q = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :] / big[..., None]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., 3:] < 0, -q, q)


#: Batch elements per jitted call of a :func:`numpy64` function; smaller batches are padded to
#: the smallest of ``_NUMPY64_SIZES`` that holds them, so each function compiles for at most
#: three shapes (an XLA compile of a function of this module costs ~0.1-1 s).
_NUMPY64_SIZES = (1024, 8192, 65536)


def numpy64(*core_ndims: int) -> Callable[[Callable], Callable]:
    """Decorator: a float64 numpy entry point of a ``jax.numpy`` function (of this module).

    ``numpy64(1)(so3_exp)(phi)`` equals ``so3_exp(phi)`` evaluated in float64 (to rounding) and
    returns a float64 ``np.ndarray`` (a tuple of them when the function returns a tuple).

    The arguments are cast to float64 and their leading (batch) dimensions broadcast and
    flattened; the function, jitted once, runs with x64 enabled locally on blocks of 65536 batch
    elements (the last one padded by repeating its final element; smaller batches are padded
    to 1024 or 8192). A process thus compiles each function for at most three block sizes,
    whatever the input lengths, and the per-call overhead (~0.1 ms) is paid per block, not per
    element: call it on whole arrays, never per sample in a Python loop.

    Args:
      *core_ndims: the number of trailing (per-element) dimensions of each positional
        argument, e.g. ``numpy64(2)`` for (..., 3, 3) rotations, ``numpy64(1, 1)`` for two
        (..., 3) vectors, ``numpy64(0, 0, 0)`` for three (...) angle arrays. The function must
        map each batch element independently (no reduction over the batch).
    """

    def decorate(fn: Callable) -> Callable:
        jitted = jax.jit(fn)

        @functools.wraps(fn)
        def run(*args):
            if len(args) != len(core_ndims):
                raise TypeError(f"{fn.__name__} takes {len(core_ndims)} arguments, got {len(args)}")
            args = [np.asarray(a, np.float64) for a in args]
            split = [a.ndim - c for a, c in zip(args, core_ndims, strict=True)]
            batch = np.broadcast_shapes(*(a.shape[:k] for a, k in zip(args, split, strict=True)))
            n = math.prod(batch)
            flat = [
                np.broadcast_to(a, batch + a.shape[k:]).reshape((n,) + a.shape[k:])
                for a, k in zip(args, split, strict=True)
            ]
            size = next((k for k in _NUMPY64_SIZES if n <= k), _NUMPY64_SIZES[-1])
            blocks = []
            with jax.enable_x64(True):
                for lo in range(0, max(n, 1), size):
                    hi = min(lo + size, n)
                    part = []
                    for x in flat:
                        x = x[lo:hi] if n else np.zeros((1,) + x.shape[1:])
                        if x.shape[0] < size:
                            x = np.concatenate([x, np.repeat(x[-1:], size - x.shape[0], 0)])
                        part.append(jnp.asarray(x))
                    keep = hi - lo
                    blocks.append(
                        jax.tree_util.tree_map(lambda y, k=keep: np.asarray(y)[:k], jitted(*part))
                    )
            return jax.tree_util.tree_map(
                lambda *ys: np.concatenate(ys).reshape(batch + ys[0].shape[1:]), *blocks
            )

        return run

    return decorate


# Float64 numpy entry points (numpy arrays in, float64 numpy arrays out) of the maps above, for
# the data pipeline, the readers and the metrics; each compiles on first use.
hat_f64 = numpy64(1)(hat)
so3_exp_f64 = numpy64(1)(so3_exp)
so3_log_f64 = numpy64(2)(so3_log)
so3_left_jacobian_f64 = numpy64(1)(so3_left_jacobian)
so3_lambda_f64 = numpy64(1)(so3_lambda)
se3_exp_f64 = numpy64(1)(se3_exp)
se3_log_f64 = numpy64(2)(se3_log)
se3_inverse_f64 = numpy64(2)(se3_inverse)
relative_pose_f64 = numpy64(2, 1, 2, 1)(relative_pose)
euler_zyx_to_matrix_f64 = numpy64(0, 0, 0)(euler_zyx_to_matrix)
quat_xyzw_to_matrix_f64 = numpy64(1)(quat_xyzw_to_matrix)
matrix_to_quat_xyzw_f64 = numpy64(2)(matrix_to_quat_xyzw)
