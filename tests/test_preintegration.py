"""Preintegration against the exact 5x5 matrix exponential, numpy loops and Monte Carlo."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from helpers import hat, random_window

import pidio_jax as pj
from pidio_jax import lie


def exact_reference(gyro, acc, dt):
    """Product of expm(A dt_k), A = [[w^, a, 0], [0, 0, 1], [0, 0, 0]]: the exact solution for
    rate and specific force constant in the body frame over each interval."""
    x = np.eye(5)
    for w, a, h in zip(gyro, acc, dt, strict=True):
        gen = np.zeros((5, 5))
        gen[:3, :3] = hat(w)
        gen[:3, 3] = a
        gen[3, 4] = 1.0
        x = x @ sla.expm(gen * h)
    return x[:3, :3], x[:3, 3], x[:3, 4], x[3, 4]


def forster_numpy(gyro, acc, dt):
    """Forster's discrete equations as a plain numpy loop (expm for Exp)."""
    r, v, p, t = np.eye(3), np.zeros(3), np.zeros(3), 0.0
    for w, a, h in zip(gyro, acc, dt, strict=True):
        p = p + v * h + 0.5 * r @ a * h * h
        v = v + r @ a * h
        r = r @ sla.expm(hat(w * h))
        t += h
    return r, v, p, t


#: Each distinct program is compiled once per module: the tests call these module-level jitted
#: functions with shared shapes and static arguments (a fresh ``jax.jit`` or an eager call of a
#: scan re-traces and re-compiles on every call).
_jit_pre = jax.jit(pj.preintegrate, static_argnames=("method", "cumulative", "algorithm"))
_jit_pi = jax.jit(pj.pi_features, static_argnames=("method", "chunk", "algorithm"))
_jit_vmap_pi = jax.jit(lambda g, a, h, method: jax.vmap(
    functools.partial(pj.pi_features, method=method))(g, a, h), static_argnames="method")
_jit_cov = jax.jit(pj.preintegrate_covariance, static_argnames="method")
_jit_bias_jac = jax.jit(pj.bias_jacobians, static_argnames="method")
_jit_bias_correct = jax.jit(pj.bias_correct)
_jit_predict = jax.jit(lambda state, g, a, h: pj.predict(state, pj.preintegrate(g, a, h)))
#: Log(R_a^T R_b), the rotation error of the covariance and bias tests.
_jit_rot_err = jax.jit(lambda a, b: lie.so3_log(jnp.swapaxes(a, -1, -2) @ b))


def _rel(a, b):
    return np.max(np.abs(np.asarray(a, np.float64) - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("rate,use_jit", [(r, True) for r in (1e-8, 1e-4, 1e-2, 1.0, 10.0)]
                         + [pytest.param(r, False, marks=pytest.mark.slow) for r in (1e-8, 10.0)])
def test_accurate_is_exact_float64(rate, use_jit, x64):
    """The accurate preintegration equals the product of 5x5 matrix exponentials to 1e-10 over
    rates from 1e-8 to 10 rad/s (one compiled program for all five); eagerly at the two ends
    of the range, which is the same computation without jit (the eager path differs only in
    being traced op by op)."""
    rng = np.random.default_rng(int(rate * 1e8) % 1000)
    gyro, acc, dt = random_window(rng, 200, rate)
    r, v, p, t = exact_reference(gyro, acc, dt)
    out = (_jit_pre if use_jit else pj.preintegrate)(gyro, acc, dt, method="accurate")
    assert out.delta_vel.dtype == jnp.float64
    for got, ref in [(out.delta_rot, r), (out.delta_vel, v), (out.delta_pos, p)]:
        assert _rel(got, ref) < 1e-10
    np.testing.assert_allclose(out.delta_t, t, rtol=1e-14)


@pytest.mark.parametrize("rate", [1e-8, 1e-2, 1.0, 10.0])
def test_accurate_is_exact_float32(rate):
    rng = np.random.default_rng(7)
    gyro, acc, dt = random_window(rng, 200, rate)
    r, v, p, _ = exact_reference(gyro, acc, dt)
    out = _jit_pre(gyro.astype(np.float32), acc.astype(np.float32), dt.astype(np.float32))
    assert out.delta_vel.dtype == jnp.float32
    # Inputs are rounded to float32 first (relative 6e-8); 200 compositions accumulate ~1e-6.
    for got, ref in [(out.delta_rot, r), (out.delta_vel, v), (out.delta_pos, p)]:
        assert _rel(got, ref) < 1e-5


@pytest.mark.slow
def test_forster_error_is_first_order_in_theta(x64):
    """Forster's error against the exact solution shrinks in proportion to theta = |w| dt."""
    rng = np.random.default_rng(3)
    errors = []
    rates = [10.0, 1.0, 0.1, 0.01]
    base_dir = rng.normal(size=(200, 3))
    acc = rng.normal(size=(200, 3)) * 3 + np.array([0, 0, 9.81])
    dt = np.full(200, 0.01)
    for rate in rates:
        gyro = base_dir / np.linalg.norm(base_dir, axis=-1, keepdims=True) * rate
        r, v, p, _ = exact_reference(gyro, acc, dt)
        fst = _jit_pre(gyro, acc, dt, method="forster")  # one program for the four rates
        np.testing.assert_allclose(fst.delta_rot, r, atol=1e-12)  # same rotation part
        errors.append(np.linalg.norm(np.asarray(fst.delta_vel) - v) / np.linalg.norm(v))
        # the plain numpy loop of Forster's equations agrees with ours to rounding
        rn, vn, pn, _ = forster_numpy(gyro, acc, dt)
        assert _rel(fst.delta_vel, vn) < 1e-12 and _rel(fst.delta_pos, pn) < 1e-12
    slopes = np.diff(np.log10(errors)) / np.diff(np.log10(rates))
    assert errors[0] > 1e-3  # it does differ at 10 rad/s
    np.testing.assert_allclose(slopes[1:], 1.0, atol=0.05)  # first order at small theta


@pytest.mark.slow
@pytest.mark.parametrize("method", ["accurate", "forster"])
def test_scan_associative_and_numpy_loop_agree(method, x64):
    """The sequential scan, the associative scan and the numpy loop (exact expm products, or
    Forster's equations) agree, in total and cumulatively: every prefix of the two cumulative
    outputs agree, and the prefix at a sample inside the second block equals the numpy loop on
    that prefix. 23 samples (two full 10-sample blocks and a padded ragged one) exercise the
    padding and the scan over blocks as any longer ragged length does, and share the compiled
    programs of test_short_and_ragged_lengths."""
    rng = np.random.default_rng(11)
    n = 23
    gyro, acc, dt = random_window(rng, n, 2.0)
    loop = exact_reference if method == "accurate" else forster_numpy
    seq = _jit_pre(gyro, acc, dt, method=method, algorithm="scan")
    par = _jit_pre(gyro, acc, dt, method=method, algorithm="associative")
    ref = loop(gyro, acc, dt)
    for a, b, c in zip(seq, par, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a, c, rtol=1e-10, atol=1e-12)
    cum_s = _jit_pre(gyro, acc, dt, method=method, cumulative=True)
    cum_p = _jit_pre(gyro, acc, dt, method=method, cumulative=True, algorithm="associative")
    assert cum_s.delta_rot.shape == (n, 3, 3) and cum_s.delta_t.shape == (n,)
    k = 13
    part = loop(gyro[: k + 1], acc[: k + 1], dt[: k + 1])
    for a, b, c, total in zip(cum_s, cum_p, part, seq, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-13)  # every prefix
        np.testing.assert_allclose(a[k], c, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(a[-1], total, rtol=1e-12, atol=1e-13)


@pytest.mark.slow
def test_two_halves_compose_to_whole(x64):
    """compose(first half, second half) equals the whole window. The halves are 100 samples
    each (one compiled program for both) but hold different data (rates, forces and dt), so
    an exchanged or commuted composition, or a wrong delta_t, still fails."""
    rng = np.random.default_rng(5)
    gyro, acc, dt = random_window(rng, 200, 3.0)
    whole = _jit_pre(gyro, acc, dt)
    first = _jit_pre(gyro[:100], acc[:100], dt[:100])
    second = _jit_pre(gyro[100:], acc[100:], dt[100:])
    for a, b in zip(pj.compose(first, second), whole, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("shape,method", [((3, 1, 2), "accurate"), ((1,), "forster")])
def test_batching_equals_python_loop(shape, method):
    """Batched preintegrate and pi_features (a multi-axis batch with a size-1 axis, and a
    single-window batch) equal the one-window calls window by window, the flattened batch,
    vmap and the associative algorithm (1e-5, float32). Each case compiles its own programs
    (every batch shape is one), so two cases cover both methods and both kinds of batch."""
    rng = np.random.default_rng(len(shape))
    gyro = rng.normal(size=shape + (40, 3)).astype(np.float32)
    acc = (rng.normal(size=shape + (40, 3)) * 3).astype(np.float32)
    dt = rng.uniform(0.008, 0.012, size=shape + (40,)).astype(np.float32)
    out = _jit_pre(gyro, acc, dt, method=method)
    feats = _jit_pi(gyro, acc, dt, chunk=10, method=method)
    vfeats = _jit_pi(gyro.reshape(-1, 40, 3), acc.reshape(-1, 40, 3), dt.reshape(-1, 40),
                     method=method)
    assert out.delta_rot.shape == shape + (3, 3) and feats.shape == shape + (4, 9)
    flat_g, flat_a, flat_d = gyro.reshape(-1, 40, 3), acc.reshape(-1, 40, 3), dt.reshape(-1, 40)
    for i in range(flat_g.shape[0]):
        single = _jit_pre(flat_g[i], flat_a[i], flat_d[i], method=method)
        for a, b in zip(out, single, strict=True):
            np.testing.assert_allclose(np.asarray(a).reshape((-1,) + b.shape)[i], b,
                                       rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(feats).reshape(-1, 4, 9)[i], vfeats[i],
                                   rtol=1e-5, atol=1e-6)
    # vmap over the batch is the same as broadcasting
    vm = _jit_vmap_pi(flat_g, flat_a, flat_d, method=method)
    np.testing.assert_allclose(vm, vfeats, rtol=1e-5, atol=1e-6)
    par = _jit_pi(gyro, acc, dt, chunk=10, method=method, algorithm="associative")
    np.testing.assert_allclose(par, feats, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_pi_features_definition(x64):
    """Each feature row is [Log dR, dv, dp] of the chunk's own preintegration."""
    rng = np.random.default_rng(2)
    gyro, acc, dt = random_window(rng, 60, 1.5)
    for method in ("accurate", "forster"):
        feats = np.asarray(_jit_pi(gyro, acc, dt, chunk=10, method=method))
        assert feats.shape == (6, 9)
        for c in range(6):
            sl = slice(10 * c, 10 * c + 10)
            ref = exact_reference(gyro[sl], acc[sl], dt[sl]) if method == "accurate" \
                else forster_numpy(gyro[sl], acc[sl], dt[sl])
            np.testing.assert_allclose(feats[c, :3], np.real(_vee(sla.logm(ref[0]))), atol=1e-10)
            np.testing.assert_allclose(feats[c, 3:6], ref[1], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(feats[c, 6:], ref[2], rtol=1e-10, atol=1e-12)
    # a scalar dt is the same as a constant array
    np.testing.assert_allclose(_jit_pi(gyro, acc, 0.01, chunk=10, method="accurate"),
                               _jit_pi(gyro, acc, np.full(60, 0.01), chunk=10,
                                       method="accurate"), rtol=1e-13)


def _vee(m):
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def _grad_loss(w, a, h, weights, pos_weights, method):
    """A weighted sum of the PI features (chunk 10) and of the whole window's delta_pos."""
    return (jnp.sum(pj.pi_features(w, a, h, method=method) * weights)
            + jnp.sum(pj.preintegrate(w, a, h, method=method).delta_pos * pos_weights))


_jit_grad_loss = jax.jit(jax.grad(_grad_loss, argnums=(0, 1, 2)), static_argnames="method")
_jit_loss = jax.jit(_grad_loss, static_argnames="method")


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_gradients_finite_at_zero_rotation(dtype, request):
    """The gradient of PI features and of a whole-window preintegration with respect to gyro,
    acc and dt is finite at exactly zero rotation (the small-angle branches' thresholds are
    dtype-dependent, hence both dtypes); the float64 program is the one
    test_gradient_matches_finite_differences checks against finite differences."""
    if dtype == np.float64:
        request.getfixturevalue("x64")
    gyro = jnp.zeros((30, 3), dtype)
    acc = jnp.ones((30, 3), dtype)
    dt = jnp.full((30,), 0.01, dtype)
    weights, pos_weights = jnp.ones((3, 9), dtype), jnp.ones(3, dtype)
    for method in ("accurate", "forster"):
        grads = _jit_grad_loss(gyro, acc, dt, weights, pos_weights, method=method)
        for g in grads:
            assert np.all(np.isfinite(np.asarray(g))), method


@pytest.mark.slow
@pytest.mark.parametrize("method", ["accurate", "forster"])
def test_gradient_matches_finite_differences(x64, method):
    """Reverse mode through the (rematerialised) chunk scan of the PI features and through the
    whole-window preintegration against central differences, for every input: gyro, acc and
    per-sample dt."""
    rng = np.random.default_rng(9)
    gyro, acc, dt = random_window(rng, 30, 1.0)
    dt = np.full(gyro.shape[:-1], dt) * (1.0 + 0.1 * rng.random(gyro.shape[:-1]))
    weights = jnp.asarray(rng.normal(size=(3, 9)))
    pos_weights = jnp.asarray(rng.normal(size=3))

    def f(w, a, h):
        return _jit_loss(w, a, h, weights, pos_weights, method=method)

    inputs = [jnp.asarray(v) for v in (gyro, acc, dt)]
    grads = [np.asarray(g) for g in _jit_grad_loss(*inputs, weights, pos_weights,
                                                   method=method)]
    eps = 1e-6
    for arg, idxs in ((0, [(0, 0), (7, 2), (29, 1), (15, 0)]), (1, [(0, 2), (11, 0), (29, 1)]),
                      (2, [(0,), (13,), (29,)])):
        for idx in idxs:
            plus, minus = list(inputs), list(inputs)
            e = np.zeros(inputs[arg].shape)
            e[idx] = eps
            plus[arg], minus[arg] = inputs[arg] + e, inputs[arg] - e
            fd = (f(*plus) - f(*minus)) / (2 * eps)
            np.testing.assert_allclose(grads[arg][idx], fd, rtol=1e-6, atol=1e-9,
                                       err_msg=f"{method} input {arg} at {idx}")


@pytest.mark.slow
def test_gradient_keeps_only_the_scan_carry():
    """Reverse mode through pi_features stores the 16-array carry per sample, not every
    intermediate of the increment (the chunk scan's body is rematerialised): ~100 bytes of
    temporaries per sample in float32, against ~400 without the remat."""
    b = 64
    x, w = jnp.zeros((b, 200, 3)), jnp.zeros((b, 20, 9))
    grad = jax.jit(jax.grad(lambda g, a: jnp.sum(pj.pi_features(g, a, 0.01) * w), (0, 1)))
    temp = grad.lower(x, x).compile().memory_analysis().temp_size_in_bytes
    assert temp / (b * 200) < 160, f"{temp / (b * 200):.0f} bytes of temporaries per sample"


@pytest.mark.slow
def test_predict_matches_world_frame_integration(x64):
    """predict(state_i, pim) equals integrating the world-frame trajectory sample by sample."""
    rng = np.random.default_rng(4)
    gyro, acc, dt = random_window(rng, 50, 1.0)
    g = np.array(pj.GRAVITY)
    r, v, p = sla.expm(hat([0.1, -0.2, 0.3])), np.array([1.0, 2.0, 0.5]), np.array([3., 4., 5.])
    state = pj.NavState(jnp.asarray(r), jnp.asarray(v), jnp.asarray(p))
    # exact per-sample transition in the world frame
    for w, a, h in zip(gyro, acc, dt, strict=True):
        gen = np.zeros((5, 5))
        gen[:3, :3] = hat(w)
        gen[:3, 3] = a
        gen[3, 4] = 1.0
        e = sla.expm(gen * h)
        p = p + v * h + 0.5 * g * h * h + r @ e[:3, 4]
        v = v + g * h + r @ e[:3, 3]
        r = r @ e[:3, :3]
    out = _jit_predict(state, gyro, acc, dt)
    np.testing.assert_allclose(out.rot, r, atol=1e-12)
    np.testing.assert_allclose(out.vel, v, rtol=1e-11)
    np.testing.assert_allclose(out.pos, p, rtol=1e-11)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["accurate", "forster"])
def test_covariance_matches_monte_carlo(method, x64):
    rng = np.random.default_rng(21)
    n = 20
    gyro, acc, dt = random_window(rng, n, 2.0)
    qg, qa = 1e-4, 4e-3  # (rad/s)^2/Hz, (m/s^2)^2/Hz
    nominal, cov = _jit_cov(gyro, acc, dt, gyro_noise_density=qg, acc_noise_density=qa,
                            method=method)
    runs = 4000
    noise_g = rng.normal(size=(runs, n, 3)) * np.sqrt(qg / dt)[None, :, None]
    noise_a = rng.normal(size=(runs, n, 3)) * np.sqrt(qa / dt)[None, :, None]
    noisy = jax.jit(jax.vmap(functools.partial(pj.preintegrate, method=method)))(
        gyro + noise_g, acc + noise_a, np.broadcast_to(dt, (runs, n)))
    err_rot = _jit_rot_err(nominal.delta_rot, noisy.delta_rot)
    errs = np.concatenate([err_rot, noisy.delta_vel - nominal.delta_vel,
                           noisy.delta_pos - nominal.delta_pos], -1)
    mc = np.cov(errs.T)
    # Whitened by the propagated covariance, the Monte Carlo estimate must be the identity up to
    # sampling error (std of an entry ~ 1/sqrt(runs) = 0.016) and linearisation error.
    w = np.linalg.inv(np.linalg.cholesky(np.asarray(cov)))
    np.testing.assert_allclose(w @ mc @ w.T, np.eye(9), atol=0.08)
    # and it is not trivially so: dropping the acc noise term breaks it
    _, cov_g = _jit_cov(gyro, acc, dt, gyro_noise_density=qg, acc_noise_density=1e-12,
                        method=method)
    assert np.abs(np.diag(cov_g)[3:] / np.diag(mc)[3:] - 1).max() > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("method", ["accurate", "forster"])
def test_bias_correction_matches_reintegration(method, x64):
    rng = np.random.default_rng(8)
    gyro, acc, dt = random_window(rng, 100, 1.0)
    bg0, ba0 = np.array([0.01, -0.02, 0.005]), np.array([0.1, 0.05, -0.2])
    pim, jac = _jit_bias_jac(gyro, acc, dt, method=method, gyro_bias=bg0, acc_bias=ba0)
    errors = []
    for scale in (1.0, 0.5):
        dbg, dba = scale * np.array([2e-3, -1e-3, 3e-3]), scale * np.array([2e-2, -3e-2, 1e-2])
        truth = _jit_pre(gyro, acc, dt, method=method, gyro_bias=bg0 + dbg,
                         acc_bias=ba0 + dba)
        corr = _jit_bias_correct(pim, jac, dbg, dba)
        e_corr = max(_rel(corr.delta_vel, np.asarray(truth.delta_vel)),
                     _rel(corr.delta_pos, np.asarray(truth.delta_pos)),
                     np.abs(np.asarray(_jit_rot_err(corr.delta_rot, truth.delta_rot))).max())
        e_raw = _rel(pim.delta_vel, np.asarray(truth.delta_vel))
        assert e_corr < 0.05 * e_raw
        errors.append(e_corr)
    assert 3.0 < errors[0] / errors[1] < 5.0  # second-order remainder: halving db quarters it


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(gyro=np.full((20, 3), np.nan)), "gyro contains"),
        (dict(acc=np.full((20, 3), np.inf)), "acc contains"),
        (dict(dt=np.zeros(20)), "dt must be > 0"),
        (dict(dt=-0.01), "dt must be > 0"),
        (dict(dt=np.full(20, np.nan)), "dt contains"),
        (dict(gyro=np.zeros((20, 4))), r"gyro must have shape \(\.\.\., N, 3\)"),
        (dict(acc=np.zeros((19, 3))), "do not broadcast"),
        (dict(dt=np.ones(7) * 0.01), "do not broadcast"),
        (dict(method="euler"), "unknown preintegration method"),
        (dict(chunk=7), "not divisible by chunk"),
        (dict(chunk=0), "chunk must be a positive integer"),
    ],
)
def test_bad_input_raises_clear_error(kwargs, match):
    args = dict(gyro=np.zeros((20, 3)), acc=np.zeros((20, 3)), dt=0.01)
    args.update(kwargs)
    chunk = args.pop("chunk", 10)
    method = args.pop("method", "accurate")
    with pytest.raises(ValueError, match=match):
        pj.pi_features(args["gyro"], args["acc"], args["dt"], chunk=chunk, method=method)
    if "chunk" not in kwargs:
        with pytest.raises(ValueError, match=match):
            pj.preintegrate(args["gyro"], args["acc"], args["dt"], method=method)


@pytest.mark.slow
def test_checked_variant_raises_under_jit():
    pi = pj.checked(pj.pi_features, chunk=10, method="accurate")
    good = pi(np.zeros((20, 3), np.float32), np.ones((20, 3), np.float32), np.float32(0.01))
    assert good.shape == (2, 9)
    bad = np.zeros((20, 3), np.float32)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="gyro contains NaN"):
        pi(bad, np.ones((20, 3), np.float32), np.float32(0.01))
    with pytest.raises(ValueError, match="dt must be > 0"):
        pi(np.zeros((20, 3), np.float32), np.ones((20, 3), np.float32), np.float32(-1.0))
    # the unchecked function under jit does not raise on NaN (documented): it propagates it
    out = jax.jit(pj.pi_features)(bad, np.ones((20, 3), np.float32), np.float32(0.01))
    assert np.isnan(np.asarray(out)).any()


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 23])
def test_short_and_ragged_lengths(n, x64):
    """Lengths that are not a multiple of the internal block (padded with dt = 0 samples)."""
    rng = np.random.default_rng(n)
    gyro, acc, dt = random_window(rng, n, 2.0)
    ref = exact_reference(gyro, acc, dt)
    for algorithm in ("scan", "associative"):
        out = _jit_pre(gyro, acc, dt, algorithm=algorithm)
        for got, want in zip(out, ref, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-13)
        cum = _jit_pre(gyro, acc, dt, algorithm=algorithm, cumulative=True)
        assert cum.delta_pos.shape == (n, 3)
        np.testing.assert_allclose(cum.delta_pos[-1], ref[2], rtol=1e-11, atol=1e-13)
    one = jax.jit(pj.increment)(gyro[0], acc[0], dt[0])
    first = _jit_pre(gyro[:1], acc[:1], dt[:1])
    for a, b in zip(one, first, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)


# --------------------------------------------------------------------------------------------
# Half precision: computed in float32, returned in the input dtype


def _rot_error_deg(a, b):
    """Angle (deg) of the rotation between a and the SO(3) projection of b (float64, SVD)."""
    u, _, vt = np.linalg.svd(np.asarray(b, np.float64))
    m = np.asarray(a, np.float64).T @ (u @ vt)
    return np.degrees(np.arccos(np.clip((np.trace(m) - 1) / 2, -1.0, 1.0)))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [jnp.bfloat16, jnp.float16])
def test_half_precision_inputs_are_integrated_in_float32(dtype):
    """float16/bfloat16 inputs give the float32 result on the same (upcast) inputs, rounded to
    the input dtype: the rotation error is the output rounding only, far below the 0.1-0.5 deg
    that composing 200 increments in half precision loses (driving-like yaw at ~1 rad/s)."""
    rng = np.random.default_rng(12)
    axis = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    gyro = axis * rng.uniform(0.8, 1.2, size=(200, 1))
    acc = rng.normal(size=(200, 3)) * 3 + np.array([0, 0, 9.81])
    dt = rng.uniform(0.008, 0.012, size=200)
    bias = np.array([0.01, -0.02, 0.03])
    g, a, h, b = (jnp.asarray(x, dtype) for x in (gyro, acc, dt, bias))
    up = [x.astype(jnp.float32) for x in (g, a, h, b)]
    eps = float(jnp.finfo(dtype).eps)  # one ulp at 1: the output rounding is half of it
    w = jnp.asarray(rng.normal(size=(20, 9)), jnp.float32)
    out, feats, grad = _jit_half(g, a, h, b, w)  # under jit
    ref, feats32, grad32 = _jit_half(*up, w)  # the float32 program is shared by both dtypes
    for got, want in zip(out, ref, strict=True):
        assert got.dtype == dtype and want.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(got, np.float32), want, rtol=eps, atol=1e-3 * eps)
    err = _rot_error_deg(ref.delta_rot, out.delta_rot)
    rounding = _rot_error_deg(ref.delta_rot, ref.delta_rot.astype(dtype))
    assert err <= 1.01 * rounding + 1e-5
    assert err < (0.02 if dtype == jnp.float16 else 0.05)  # in half precision: 0.1, 0.5 deg
    assert feats.dtype == dtype and feats32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(feats, np.float32), feats32, rtol=eps,
                               atol=1e-3 * eps)
    # gradients: flow through the casts, in the input dtype, equal to the rounded float32 ones
    assert grad.dtype == dtype and grad32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(grad, np.float32), grad32, rtol=eps,
                               atol=eps * float(np.abs(grad32).max()))


def _half_loss(gy, acc_, dt_, w):
    return jnp.sum(pj.pi_features(gy, acc_, dt_).astype(jnp.float32) * w)


@jax.jit
def _jit_half(g, a, h, b, w):
    """The half-precision test's preintegration (gyro bias b), PI features and gradient of a
    weighted sum of them by gyro: one program per dtype."""
    return (pj.preintegrate(g, a, h, gyro_bias=b),
            pj.pi_features(g, a, h, method="accurate", algorithm="scan"),
            jax.grad(_half_loss)(g, a, h, w))
