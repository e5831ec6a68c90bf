"""pidio_jax.lie against mpmath, scipy.linalg.expm/logm and finite differences."""

import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pidio_jax import lie

THETAS = np.concatenate([np.logspace(-9, np.log10(np.pi), 300), [1.999999, 2.0, 2.000001]])


def _mp_coefficients(theta):
    mp.mp.dps = 90  # D at theta = 1e-9 cancels ~38 digits; keep ~50 more.
    t = mp.mpf(theta)
    s, c = mp.sin(t), mp.cos(t)
    return [s / t, (1 - c) / t**2, (t - s) / t**3, (t**2 / 2 + c - 1) / t**4]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_coefficients_match_mpmath_to_few_ulps(dtype, request):
    if dtype == np.float64:
        request.getfixturevalue("x64")
    theta = THETAS.astype(dtype)
    phi = np.stack([theta, np.zeros_like(theta), np.zeros_like(theta)], -1)
    got = jax.jit(lie.rotation_coefficients)(jnp.asarray(phi))
    ref = np.array([[float(v) for v in _mp_coefficients(float(t))] for t in theta])
    eps = np.finfo(dtype).eps
    for i, name in enumerate("ABCD"):
        value = np.asarray(got[i], np.float64)
        assert value.dtype == np.float64 and got[i].dtype == dtype
        ulps = np.abs(value - ref[:, i]) / np.abs(ref[:, i]) / eps
        assert ulps.max() < 4.0, (name, ulps.max(), theta[ulps.argmax()])


def _weighted(m):
    return jnp.sum(m * jnp.arange(9.0, dtype=m.dtype).reshape(3, 3))


#: The functions whose gradients at zero rotation are checked, each a scalar of phi.
_AT_ZERO = {
    "exp": lambda p: _weighted(lie.so3_exp(p)),
    "gamma": lambda p: _weighted(lie.so3_left_jacobian(p)),
    "lambda": lambda p: _weighted(lie.so3_lambda(p)),
    "log_exp": lambda p: jnp.sum(lie.so3_log(lie.so3_exp(p))),
    "jl_inv": lambda p: _weighted(lie.so3_left_jacobian_inv(p)),
}


@jax.jit
def _limits_at_zero(zero, zero6):
    """The limits and the gradients of test_limits_at_zero_and_finite_gradients, one program
    per dtype."""
    values = (lie.so3_left_jacobian(zero), lie.so3_lambda(zero), lie.so3_exp(zero))
    grads = {name: jax.grad(f)(zero) for name, f in _AT_ZERO.items()}
    grads["se3"] = jax.grad(lambda x: jnp.sum(lie.se3_log(lie.se3_exp(x)) ** 2))(zero6)
    return values, grads


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_limits_at_zero_and_finite_gradients(dtype, request):
    """At zero rotation Gamma = I, Lambda = I / 2 and Exp = I exactly, the gradients of exp,
    Gamma, Lambda, Log(Exp), J_l^-1 and SE(3) Log(Exp) are finite, and d Exp/d phi is the
    generator; in both dtypes (their series thresholds differ), all in one jitted program per
    dtype."""
    if dtype == np.float64:
        request.getfixturevalue("x64")
    (gamma, lam, exp), grads = _limits_at_zero(jnp.zeros(3, dtype), jnp.zeros(6, dtype))
    assert gamma.dtype == dtype and grads["se3"].dtype == dtype
    np.testing.assert_array_equal(gamma, np.eye(3))  # Gamma -> I
    np.testing.assert_array_equal(lam, 0.5 * np.eye(3))  # Lambda -> I / 2
    np.testing.assert_array_equal(exp, np.eye(3))
    for name, g in grads.items():
        assert np.all(np.isfinite(np.asarray(g))), name
    # d Exp(phi)/d phi at 0 is the generator: d/dphi_k sum(W * hat(phi)) with W = arange.
    w = np.arange(9.0).reshape(3, 3)
    expected = [np.sum(w * _hat(np.eye(3)[k])) for k in range(3)]
    np.testing.assert_allclose(grads["exp"], expected, rtol=1e-6)


def _hat(v):
    """numpy's skew-symmetric matrices of (..., 3) vectors, the reference for lie.hat."""
    v = np.asarray(v, np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def _mp_derivatives(theta):
    """d{A,B,C,D}/d theta by mpmath's numerical differentiation at 60 digits."""
    mp.mp.dps = 60
    fs = [
        lambda t: mp.sin(t) / t,
        lambda t: (1 - mp.cos(t)) / t**2,
        lambda t: (t - mp.sin(t)) / t**3,
        lambda t: (t**2 / 2 + mp.cos(t) - 1) / t**4,
    ]
    return [float(mp.diff(f, mp.mpf(theta))) for f in fs]


@pytest.mark.parametrize("dtype,rtol", [(np.float32, 3e-5), (np.float64, 1e-12)])
def test_values_and_gradients_continuous_across_threshold(dtype, rtol, request):
    if dtype == np.float64:
        request.getfixturevalue("x64")
    t0 = lie.SERIES_THRESHOLD
    thetas = np.array([t0 * (1 - 1e-6), t0 * (1 - 1e-7), t0, t0 * (1 + 1e-7), t0 * (1 + 1e-6),
                       0.5, 1.5, 2.5, 3.0], dtype)

    def coeff(theta, i):
        return lie.rotation_coefficients(jnp.stack([theta, 0 * theta, 0 * theta]))[i]

    grads = jax.jit(lambda th: [jax.vmap(jax.grad(lambda t, i=i: coeff(t, i)))(th)
                                for i in range(4)])(jnp.asarray(thetas))  # one program
    for i, grad in enumerate(grads):
        ref = np.array([_mp_derivatives(float(t))[i] for t in thetas])
        # The closed-form derivatives cancel mildly near the threshold (a factor < 20).
        np.testing.assert_allclose(np.asarray(grad, np.float64), ref, rtol=rtol, atol=0)


def _expm_se3(xi):
    m = np.zeros((4, 4))
    m[:3, :3] = _hat(xi[3:])
    m[:3, 3] = xi[:3]
    return sla.expm(m)


@jax.jit
def _exp_log(phi, r, xi, t):
    """so3/se3 exp and log, and se3_inverse, in one program (float64 under x64)."""
    return lie.so3_exp(phi), lie.so3_log(r), lie.se3_exp(xi), lie.se3_log(t), lie.se3_inverse(t)


def test_exp_and_log_against_scipy(x64):
    """so3_exp, so3_log, se3_exp, se3_log and se3_inverse (jitted, float64) against
    scipy.linalg.expm / logm of numpy's generators, angles from 1e-8 to 3.1 rad."""
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(64, 3))
    phi *= rng.uniform(1e-8, 3.1, size=(64, 1)) / np.linalg.norm(phi, axis=-1, keepdims=True)
    ref = np.stack([sla.expm(_hat(p)) for p in phi])
    xi = np.concatenate([rng.normal(size=(64, 3)) * 5, phi], -1)
    t_ref = np.stack([_expm_se3(x) for x in xi])
    exp, log, t_exp, xi_log, inv = _exp_log(phi, ref, xi, t_ref)
    assert exp.dtype == jnp.float64
    np.testing.assert_allclose(exp, ref, atol=1e-14)
    np.testing.assert_allclose(log, phi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t_exp, t_ref, atol=1e-12)
    np.testing.assert_allclose(xi_log, xi, rtol=1e-8, atol=1e-10)
    log_ref = np.stack([np.real(sla.logm(t)) for t in t_ref[:8]])
    np.testing.assert_allclose(xi_log[:8, :3], log_ref[:, :3, 3], atol=1e-8)
    inv = np.asarray(inv)
    np.testing.assert_allclose(inv @ t_ref, np.broadcast_to(np.eye(4), inv.shape), atol=1e-12)


_log_exp = jax.jit(lambda phi: lie.so3_log(lie.so3_exp(phi)))


def test_log_near_pi(x64):
    """Log(Exp(phi)) = phi for 32 axes at pi - 1e-3, pi - 1e-6 and pi - 1e-9 (one program)."""
    rng = np.random.default_rng(1)
    axis = rng.normal(size=(32, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    for angle in [np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9]:
        phi = axis * angle
        np.testing.assert_allclose(_log_exp(phi), phi, atol=1e-6)


@jax.jit
def _round_trip(phi, xi):
    r = lie.so3_exp(phi)
    return r, lie.so3_log(r), lie.se3_log(lie.se3_exp(xi))


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(
    shape=st.sampled_from([(), (1,), (3, 1, 2, 1)]),
    scale=st.sampled_from([1e-7, 1e-3, 0.5, 2.5]),
    seed=st.integers(0, 2**16),
)
def test_batch_shapes_and_round_trip(shape, scale, seed):
    """so3_exp keeps batch shapes and float32 and is orthonormal, and so3 and se3 Log(Exp) are
    the identity, for three batch shapes (one jitted program each) and four scales."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=shape + (3,))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    phi = (direction * scale * rng.uniform(0.5, 1.0, size=shape + (1,))).astype(np.float32)
    xi = np.concatenate([rng.normal(size=shape + (3,)).astype(np.float32), phi], -1)
    r, log, xi_log = _round_trip(phi, xi)
    assert r.shape == shape + (3, 3) and r.dtype == jnp.float32
    flat = np.asarray(r).reshape(-1, 3, 3)
    np.testing.assert_allclose(flat @ np.swapaxes(flat, -1, -2),
                               np.broadcast_to(np.eye(3), flat.shape), atol=2e-6)
    np.testing.assert_allclose(log, phi, atol=5e-6 * max(1.0, scale))
    np.testing.assert_allclose(xi_log, xi, atol=2e-5)


def _random_poses(rng, n, pos_scale=1.0):
    t = np.zeros((n, 4, 4))
    t[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    t[:, :3, 3] = rng.normal(size=(n, 3)) * pos_scale
    t[:, 3, 3] = 1.0
    return t


def test_relative_pose_is_body_frame_delta():
    """relative_pose(T_a, T_b) = T_a^-1 T_b (np.linalg.inv), also for km-scale positions."""
    rng = np.random.default_rng(2)
    ta, tb = _random_poses(rng, 50, 1e3), _random_poses(rng, 50, 1e3)
    tb[:, :3, 3] = ta[:, :3, 3] + rng.normal(size=(50, 3))  # nearby: the cancelling case
    want = np.linalg.inv(ta) @ tb
    got = lie.relative_pose_f64(ta[:, :3, :3], ta[:, :3, 3], tb[:, :3, :3], tb[:, :3, 3])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_euler_and_quaternion_match_scipy():
    rng = np.random.default_rng(3)
    roll, pitch, yaw = rng.uniform(-np.pi, np.pi, (3, 40)) * np.array([[1.0], [0.5], [1.0]])
    # R = Rz(yaw) Ry(pitch) Rx(roll): scipy's intrinsic "ZYX" sequence.
    want = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], -1)).as_matrix()
    np.testing.assert_allclose(lie.euler_zyx_to_matrix_f64(roll, pitch, yaw), want, atol=1e-14)
    q = rng.normal(size=(40, 4)) * 3.0  # not normalised; (x, y, z, w) as scipy's from_quat
    want = Rotation.from_quat(q).as_matrix()
    np.testing.assert_allclose(lie.quat_xyzw_to_matrix_f64(q), want, atol=1e-14)


def test_numpy64_blocks_shapes_and_dtypes():
    """numpy64 entry points equal an independent float64 numpy reference over several blocks
    (65536 elements each, the last one padded), keep batch shapes, and return float64."""
    rng = np.random.default_rng(4)
    t = _random_poses(rng, 65536 + 1000, 10.0)
    got = lie.se3_inverse_f64(t)
    assert got.dtype == np.float64 and got.shape == t.shape
    np.testing.assert_allclose(got, np.linalg.inv(t), rtol=0, atol=1e-13)
    # batch shapes, broadcasting between arguments, an empty batch, and a tuple output
    phi = rng.normal(size=(2, 5, 3))
    ref = np.stack([sla.expm(m) for m in np.asarray(lie.hat_f64(phi)).reshape(-1, 3, 3)])
    np.testing.assert_allclose(lie.so3_exp_f64(phi), ref.reshape(2, 5, 3, 3), atol=1e-14)
    assert lie.so3_exp_f64(phi[0, 0]).shape == (3, 3)
    assert lie.so3_exp_f64(np.zeros((0, 3))).shape == (0, 3, 3)
    rot = lie.so3_exp_f64(phi)
    rel = lie.relative_pose_f64(rot[:, :1], np.zeros(3), rot, phi)  # (2,1,..) with (2,5,..)
    np.testing.assert_allclose(rel[:, :, :3, :3], np.swapaxes(rot[:, :1], -1, -2) @ rot,
                               atol=1e-15)
    both = lie.numpy64(1)(lambda p: (lie.so3_exp(p), lie.so3_log(lie.so3_exp(p))))(phi[0])
    assert isinstance(both, tuple) and both[1].dtype == np.float64
    np.testing.assert_allclose(both[1], phi[0], atol=1e-12)
    # x64 was enabled only inside the call
    assert jnp.asarray(1.0).dtype == jnp.float32
