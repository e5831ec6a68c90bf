"""Covariance propagation of the preintegration against an independent float64 reference (a
numpy loop with hand-built Jacobians, complex-step derivatives), autodiff, and under jit, vmap
and grad."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from helpers import hat, random_window

import pidio_jax as pj
from tests.reference import preintegrate_covariance_autodiff

#: Compiler options of this module's own jitted test programs: XLA's fusion and LLVM's
#: optimisation off, which cuts their compile time to a third or less (measured 27 against 8
#: CPU-s for the accurate gradient program) and changes only how fast they run, not what they
#: compute (the same operations, one kernel each; the same tolerances hold). The library's
#: eager calls here run as users run them.
TEST_JIT = dict(compiler_options={"xla_backend_optimization_level": 0,
                                   "xla_disable_hlo_passes": "fusion,cpu-instruction-fusion"})

# --------------------------------------------------------------------------------------------
# Covariance against an independent float64 reference


def _expm_series(m, terms=30):
    """exp(m) by its Taylor series (|m| << 1 here): a polynomial, so complex steps are exact."""
    out = term = np.eye(m.shape[0], dtype=m.dtype)
    for k in range(1, terms):
        term = term @ m / k
        out = out + term
    return out


def _np_step(r, v, p, w, a, h, method):
    """One preintegration step in plain numpy (complex-safe): Forster's equations, or the exact
    5x5 exponential of [[w^, a, 0], [0, 0, 1], [0, 0, 0]] h for the accurate method."""
    if method == "forster":
        return r @ _expm_series(hat(w * h)), v + r @ a * h, p + v * h + 0.5 * r @ a * h * h
    gen = np.zeros((5, 5), dtype=np.result_type(w, a, complex))
    gen[:3, :3], gen[:3, 3], gen[3, 4] = hat(w), a, 1.0
    e = _expm_series(gen * h)
    return r @ e[:3, :3], v + r @ e[:3, 3], p + v * h + r @ e[:3, 4]


def _np_step_jacobians(r, v, p, w, a, h, method):
    """A (9x9) and B (9x6) of one step by complex-step differentiation (exact to rounding) of
    the error [vee(R'^T R'~) (first order of Log), v'~ - v', p'~ - p'] with respect to the state
    perturbation (R Exp(d_rot), v + d_vel, p + d_pos) and the noise (w - n_g, a - n_a)."""
    step = 1e-30
    jac = np.zeros((9, 15))
    for j in range(15):
        z = np.zeros(15, complex)
        z[j] = 1j * step
        rp, vp, pp = _np_step(r @ _expm_series(hat(z[:3])), v + z[3:6], p + z[6:9],
                              w - z[9:12], a - z[12:15], h, method)
        rn = _np_step(r, v, p, w, a, h, method)[0]
        m = rn.T @ rp
        err = np.concatenate([[m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]],
                              vp, pp])  # the real parts drop out: only Im is used
        jac[:, j] = err.imag / step / np.r_[2, 2, 2, np.ones(6)]
    return jac[:, :9], jac[:, 9:]


def _forster_jacobians_by_hand(r, w, a, h):
    """A, B of Forster et al. (TRO 2017, eqs. 59-63) for the (rot, vel, pos) error, with the
    noise entering as w - n_g, a - n_a (the sign of B does not change B Q B^T)."""
    th = w * h
    t = np.linalg.norm(th)
    k = hat(th)
    jr = np.eye(3) - (1 - np.cos(t)) / t**2 * k + (t - np.sin(t)) / t**3 * k @ k
    ax = hat(a)
    z, i3 = np.zeros((3, 3)), np.eye(3)
    a_mat = np.block([[sla.expm(k).T, z, z], [-r @ ax * h, i3, z],
                      [-0.5 * r @ ax * h * h, i3 * h, i3]])
    b_mat = -np.block([[jr * h, z], [z, r * h], [z, 0.5 * r * h * h]])
    return a_mat, b_mat


def _np_covariance(gyro, acc, dt, qg, qa, method):
    """Sigma_{k+1} = A_k Sigma_k A_k^T + B_k diag(qg, qa) / dt_k B_k^T, Sigma_0 = 0 (float64)."""
    r, v, p = np.eye(3), np.zeros(3), np.zeros(3)
    cov = np.zeros((9, 9))
    q = np.concatenate([np.broadcast_to(qg, 3), np.broadcast_to(qa, 3)])
    for w, a, h in zip(gyro, acc, dt, strict=True):
        a_mat, b_mat = _np_step_jacobians(r, v, p, w, a, h, method)
        if method == "forster":  # the hand-written matrices agree with the differentiated ones
            a_hand, b_hand = _forster_jacobians_by_hand(r, w, a, h)
            np.testing.assert_allclose(a_mat, a_hand, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(b_mat, b_hand, rtol=1e-12, atol=1e-14)
        cov = a_mat @ cov @ a_mat.T + (b_mat * (q / h)) @ b_mat.T
        r, v, p = (x.real for x in _np_step(r, v, p, w, a, h, method))
    return cov


def _cov_rel(cov, ref):
    """Largest entry error in units of sqrt(ref_ii ref_jj) (scale-free for every block)."""
    s = np.sqrt(np.diag(ref))
    return np.abs((np.asarray(cov) - ref) / np.outer(s, s)).max()


@pytest.mark.parametrize("method", ["forster", pytest.param("accurate", marks=pytest.mark.slow)])
def test_covariance_matches_float64_reference(method, x64):
    rng = np.random.default_rng(31)
    gyro, acc, dt = random_window(rng, 20, 2.0)
    qg, qa = np.array([1e-4, 2e-4, 0.5e-4]), np.array([4e-3, 1e-3, 2e-3])  # per axis, per Hz
    _, cov = pj.preintegrate_covariance(gyro, acc, dt, gyro_noise_density=qg,
                                        acc_noise_density=qa, method=method)
    assert cov.dtype == jnp.float64
    ref = _np_covariance(gyro, acc, dt, qg, qa, method)
    assert _cov_rel(cov, ref) < 1e-9
    # the comparison resolves an 8% error of the noise densities by far
    assert _cov_rel(cov, _np_covariance(gyro, acc, dt, 1.08 * qg, 1.08 * qa, method)) > 0.05
    assert _cov_rel(cov, _np_covariance(gyro, acc, dt, qg, 1.08 * qa, method)) > 0.01


# --------------------------------------------------------------------------------------------
# Closed-form covariance Jacobians against the autodiff linearisation


def _cov_window(rng, batch, n, rate):
    gyro = rng.normal(size=batch + (n, 3)) * rate
    acc = rng.normal(size=batch + (n, 3)) * 5.0 + np.array([0, 0, 9.81])
    dt = rng.uniform(0.005, 0.015, size=batch + (n,))
    return gyro, acc, dt


#: Per-sample rotation rates (rad/s) of the rows of the closed-form test's batch: exactly zero
#: (the series branches at theta = 0, zero gyro bias), small, moderate, and large (angles up to
#: ~6 rad a sample, beyond the series threshold of 2 rad).
_RATES = (0.0, 1e-2, 3.0, 300.0)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["forster", "accurate"])
def test_covariance_closed_form_equals_autodiff(method, x64):
    """The closed-form covariance equals the autodiff linearisation (tests/reference) to 1e-12
    in units of sqrt(ref_ii ref_jj), for one (4, 3) batch of 25-sample windows: each row of 3
    windows has one rate of :data:`_RATES`, per-window acc biases (3, 3) broadcast over the
    rows and a gyro bias on the rows with a rotation. The rows below the series threshold also
    match entry-wise (1e-12) with the preintegration itself; the covariance is exactly
    symmetric. One batch is one compiled program per method for the library and one for the
    reference (a window's rate does not change the program), both jitted here (with
    :data:`TEST_JIT`; the library's eager path is the float64 reference test's)."""
    rng = np.random.default_rng(41)
    gyro, acc, dt = _cov_window(rng, (len(_RATES), 3), 25, 1.0)
    gyro *= np.array(_RATES)[:, None, None, None]
    kw = dict(gyro_noise_density=np.array([1e-4, 2e-4, 3e-4]), acc_noise_density=2e-3,
              method=method, acc_bias=rng.normal(size=(3, 3)) * 0.1,
              gyro_bias=np.array([0.01, -0.02, 0.03]) * (np.array(_RATES) > 0)[:, None, None])
    method_kw = dict(method=kw.pop("method"))
    pim, cov = jax.jit(functools.partial(pj.preintegrate_covariance, **method_kw),
                       **TEST_JIT)(gyro, acc, dt, **kw)
    pim_ref, cov_ref = jax.jit(functools.partial(preintegrate_covariance_autodiff, **method_kw),
                               **TEST_JIT)(gyro, acc, dt, **kw)
    assert cov.shape == (len(_RATES), 3, 9, 9) and cov.dtype == jnp.float64
    assert np.all(np.linalg.norm(gyro[0], axis=-1) == 0.0)  # exactly zero rotation
    assert np.max(np.linalg.norm(gyro[-1] * dt[-1][..., None], axis=-1)) > 4.0  # > 2 rad
    s = np.sqrt(np.diagonal(cov_ref, axis1=-2, axis2=-1))
    assert np.abs((cov - cov_ref) / (s[..., :, None] * s[..., None, :])).max() < 1e-12
    np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
    small = slice(0, len(_RATES) - 1)
    np.testing.assert_allclose(cov[small], cov_ref[small], rtol=1e-12,
                               atol=1e-12 * np.abs(cov_ref[small]).max())
    for x, y in zip(pim, pim_ref, strict=True):
        np.testing.assert_allclose(x[small], y[small], rtol=1e-12, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["forster", "accurate"])
def test_covariance_float32_jit_vmap_grad(method):
    """Float32 in, float32 out (the batched path's dtypes by jax.eval_shape, which traces
    without compiling, and the mapped path's from its run); under jit(vmap) over single
    windows the float32 covariance equals the float64 batch's (1e-5): jit, vmap and the
    one-window path (the batched function mapped over windows of batch shape ()) in one
    program, against the batched path, in float32 against float64 (so the float32 path is
    also accurate to 1e-5); the float64 gradient of a log-variance loss through the whole
    propagation is finite and its directional derivative equals central differences (1e-4).
    The float64 batch is the gradient program's own forward pass (its aux output), so the test
    compiles two programs: an eager float32 batch as the reference would be a third. The cost
    is XLA compiling them (measured: the same with 4 samples a window as with 20), not the
    window's length."""
    rng = np.random.default_rng(47)
    gyro, acc, dt = (x.astype(np.float32) for x in _cov_window(rng, (3,), 20, 1.0))
    fn = functools.partial(pj.preintegrate_covariance, gyro_noise_density=1e-4,
                           acc_noise_density=1e-3, method=method)
    pim_shape, cov_shape = jax.eval_shape(fn, gyro, acc, dt)
    assert cov_shape.dtype == jnp.float32 and pim_shape.delta_rot.dtype == jnp.float32
    assert cov_shape.shape == (3, 9, 9)
    pim_vmap, cov_vmap = jax.jit(jax.vmap(fn), **TEST_JIT)(gyro, acc, dt)
    assert cov_vmap.shape == (3, 9, 9) and cov_vmap.dtype == jnp.float32
    assert pim_vmap.delta_rot.dtype == jnp.float32
    with jax.enable_x64(True):  # float64 gradient: directional derivative vs central differences
        def loss(g):
            pim, c = pj.preintegrate_covariance(g, acc.astype(np.float64),
                                                dt.astype(np.float64), gyro_noise_density=1e-4,
                                                acc_noise_density=1e-3, method=method)
            return jnp.sum(jnp.log(jnp.diagonal(c, axis1=-2, axis2=-1))), (pim.delta_pos, c)

        g64 = gyro.astype(np.float64)
        loss_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True), **TEST_JIT)
        (_, (pos, cov)), grad = loss_and_grad(g64)
        assert cov.dtype == jnp.float64
        np.testing.assert_allclose(cov_vmap, cov, rtol=1e-5, atol=1e-6 * np.abs(cov).max())
        np.testing.assert_allclose(pim_vmap.delta_pos, pos, rtol=1e-5, atol=1e-6)
        assert np.all(np.isfinite(grad))
        d = rng.normal(size=g64.shape)
        eps = 1e-6
        fd = (loss_and_grad(g64 + eps * d)[0][0] - loss_and_grad(g64 - eps * d)[0][0]) / (
            2 * eps)
        np.testing.assert_allclose(np.sum(grad * d), fd, rtol=1e-4)
