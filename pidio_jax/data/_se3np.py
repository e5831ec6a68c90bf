"""Float64 numpy SO(3)/SE(3) helpers used by the data pipeline.

These mirror the conventions of :mod:`pidio_jax.lie` (see docs/CONTRACTS.md): rotation
matrices are world-from-body, se(3) vectors are ordered ``xi = [rho, phi]`` with
``se3_exp(xi) = [[so3_exp(phi), J_l(phi) rho], [0, 1]]``. They exist so that data generation,
label computation and caching run in float64 numpy without depending on JAX. All functions
accept arbitrary leading batch dimensions.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-2  # below this angle (rad) Taylor series are used (truncation error < 1e-17)


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of ``v``: (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def vee(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: (..., 3, 3) -> (..., 3) (antisymmetric part)."""
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )


def _coeffs(theta: np.ndarray):
    """Series-safe coefficients of exp, J_l, N and J_l^{-1} as functions of |phi| = theta.

    Returns (a, b, c, d, e, f) with
      exp(phi^)  = I + a phi^ + b phi^2,  a = sin t / t,          b = (1 - cos t) / t^2
      J_l(phi)   = I + b phi^ + c phi^2,  c = (t - sin t) / t^3
      N(phi)     = I/2 + c phi^ + d phi^2, d = (t^2/2 + cos t - 1) / t^4
      where N(phi) = sum_n phi^n / (n+2)!  (the double integral of exp, Lambda of the paper)
      J_l^{-1}   = I - phi^/2 + e phi^2,  e = (1 - t sin t / (2 (1 - cos t))) / t^2
      f = theta^2 (returned for convenience)
    """
    t = np.asarray(theta, dtype=np.float64)
    t2 = t * t
    small = t < _SMALL
    if small.all():  # fast path (e.g. 1 kHz sub-steps): Taylor series only
        t4 = t2 * t2
        return (
            1 - t2 / 6 + t4 / 120,
            0.5 - t2 / 24 + t4 / 720,
            1 / 6 - t2 / 120 + t4 / 5040,
            1 / 24 - t2 / 720 + t4 / 40320,
            1 / 12 + t2 / 720 + t4 / 30240,
            t2,
        )
    ts = np.where(small, 1.0, t)
    ts2 = ts * ts
    a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(ts)) / ts2)
    c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / (ts2 * ts))
    d = np.where(
        small, 1 / 24 - t2 / 720 + t2 * t2 / 40320, (ts2 / 2 + np.cos(ts) - 1) / (ts2 * ts2)
    )
    e = np.where(
        small,
        1 / 12 + t2 / 720 + t2 * t2 / 30240,
        (1 - ts * np.sin(ts) / (2 * (1 - np.cos(ts)))) / ts2,
    )
    return a, b, c, d, e, t2


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) rad -> rotation matrix (..., 3, 3)."""
    phi = np.asarray(phi, dtype=np.float64)
    a, b, *_ = _coeffs(np.linalg.norm(phi, axis=-1))
    k = hat(phi)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(phi) = sum_n phi^n/(n+1)! (the Gamma of accurate preintegration)."""
    phi = np.asarray(phi, dtype=np.float64)
    _, b, c, *_ = _coeffs(np.linalg.norm(phi, axis=-1))
    k = hat(phi)
    return np.eye(3) + b[..., None, None] * k + c[..., None, None] * (k @ k)


def so3_left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse left Jacobian (..., 3) -> (..., 3, 3); valid for |phi| < 2 pi."""
    phi = np.asarray(phi, dtype=np.float64)
    *_, e, _ = _coeffs(np.linalg.norm(phi, axis=-1))
    k = hat(phi)
    return np.eye(3) - 0.5 * k + e[..., None, None] * (k @ k)


def so3_double_integral(phi: np.ndarray) -> np.ndarray:
    """N(phi) = sum_n phi^n/(n+2)!, so that int_0^dt int_0^s exp(u w^) du ds = dt^2 N(w dt).

    This is the Lambda coefficient of accurate preintegration (-> I/2 as phi -> 0).
    """
    phi = np.asarray(phi, dtype=np.float64)
    _, _, c, d, *_ = _coeffs(np.linalg.norm(phi, axis=-1))
    k = hat(phi)
    return 0.5 * np.eye(3) + c[..., None, None] * k + d[..., None, None] * (k @ k)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (..., 3) arrays (faster than np.cross for large batches)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def apply_series(phi: np.ndarray, x: np.ndarray, kind: str) -> np.ndarray:
    """Apply ``J_l(phi)``, ``J_l(phi)^-1`` or ``N(phi)`` to vectors x (..., 3) without matrices.

    Uses M x = c0 x + c1 (phi x x) + c2 phi x (phi x x) with the series-safe coefficients.

    Args:
      phi: (..., 3) rotation vectors.
      x: (..., 3) vectors.
      kind: "jl" (left Jacobian), "jl_inv" (its inverse) or "n" (double integral N).
    """
    phi = np.asarray(phi, np.float64)
    _, b, c, d, e, _ = _coeffs(np.linalg.norm(phi, axis=-1))
    c0, c1, c2 = {"jl": (1.0, b, c), "jl_inv": (1.0, -0.5, e), "n": (0.5, c, d)}[kind]
    px = cross(phi, x)
    ppx = cross(phi, px)
    return c0 * x + np.asarray(c1)[..., None] * px + np.asarray(c2)[..., None] * ppx


def so3_log(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> rotation vector (..., 3) with |phi| in [0, pi].

    Uses the antisymmetric part for angles below 3 rad and the symmetric part near pi, so it
    is accurate over the whole range.
    """
    r = np.asarray(r, dtype=np.float64)
    tr = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(tr)
    w = vee(r)  # = sin(theta) * axis
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    scale = np.where(small, 1 + theta**2 / 6 + 7 * theta**4 / 360, safe / np.sin(safe))
    out = w * scale[..., None]
    near_pi = theta > 3.0
    if np.any(near_pi):
        rp = r[near_pi]
        tp = theta[near_pi]
        # R + R^T = 2 cos t I + 2 (1 - cos t) u u^T
        sym = (rp + np.swapaxes(rp, -1, -2)) / 2 - np.cos(tp)[:, None, None] * np.eye(3)
        diag = np.diagonal(sym, axis1=-2, axis2=-1)
        i = np.argmax(diag, axis=-1)
        col = np.take_along_axis(sym, i[:, None, None].repeat(3, axis=1), axis=2)[..., 0]
        u = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sign = np.sign(np.sum(u * w[near_pi], axis=-1))
        sign = np.where(sign == 0, 1.0, sign)
        out[near_pi] = u * (sign * tp)[:, None]
    return out


def se3_from_rt(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Homogeneous (..., 4, 4) matrices from rotations (..., 3, 3) and translations (..., 3)."""
    rot = np.asarray(rot, dtype=np.float64)
    out = np.zeros(rot.shape[:-2] + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out


def se3_inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of homogeneous transforms (..., 4, 4)."""
    r = t[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    return se3_from_rt(rt, -np.einsum("...ij,...j->...i", rt, t[..., :3, 3]))


def relative_pose(rot_a, pos_a, rot_b, pos_b) -> np.ndarray:
    """T_a^{-1} T_b as (..., 4, 4) from world-from-body rotations and positions."""
    rat = np.swapaxes(rot_a, -1, -2)
    return se3_from_rt(rat @ rot_b, np.einsum("...ij,...j->...i", rat, pos_b - pos_a))


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """se(3) vector (..., 6) ordered [rho, phi] -> (..., 4, 4)."""
    xi = np.asarray(xi, dtype=np.float64)
    rho, phi = xi[..., :3], xi[..., 3:]
    return se3_from_rt(so3_exp(phi), np.einsum("...ij,...j->...i", so3_left_jacobian(phi), rho))


def se3_log(t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> se(3) vector (..., 6) ordered [rho, phi], rho = J_l(phi)^{-1} p."""
    t = np.asarray(t, dtype=np.float64)
    phi = so3_log(t[..., :3, :3])
    rho = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(phi), t[..., :3, 3])
    return np.concatenate([rho, phi], axis=-1)


def euler_zyx_to_matrix(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for arrays of angles (rad): (...) -> (..., 3, 3)."""
    roll, pitch, yaw = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) ordered (x, y, z, w) -> rotation matrices (..., 3, 3).

    The quaternion is normalised first.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
