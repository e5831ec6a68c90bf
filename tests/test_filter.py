"""The error-state EKF (pidio_jax.filter) against independent references: a numpy Kalman filter
on a linear-Gaussian model, jax.jacfwd of the measurement and of the exact propagation, a
Monte-Carlo NEES on synthetic data with known noise, a trajectory integrated exactly with scipy's
matrix exponential, and central finite differences."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.stats

import pidio_jax as pj
from pidio_jax import filter as flt
from pidio_jax import lie
from pidio_jax.errors import ConfigError

#: Compiler options of this module's own jitted test programs: XLA's fusion and LLVM's
#: optimisation off, which cuts their compile time to a third or less (measured 45 against 19
#: CPU-s, compile, trace and run, for :data:`_filter_runs`) and changes only how fast they run,
#: not what they compute (the same operations, one kernel each; the same tolerances hold). The
#: library's jitted functions (``run_filter``) compile as users get them.
TEST_JIT = dict(compiler_options={"xla_backend_optimization_level": 0,
                                   "xla_disable_hlo_passes": "fusion,cpu-instruction-fusion"})
G = np.array(pj.GRAVITY)
#: Samples of the float32 runs (one shape, so run_filter compiles once for all of them).
N_SAMPLES = 3000


# ------------------------------------------------------------------ an exact reference trajectory


def _hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _motion(n, dt, t0=0.0):
    """Body rate (n, 3) and specific force (n, 3) of a smooth 3-D motion, held constant over
    each sample interval, and the initial state (R0, v0, p0)."""
    t = t0 + dt * np.arange(n)
    omega = np.stack([0.5 * np.sin(0.9 * t), 0.4 * np.sin(0.7 * t + 1.0),
                      0.3 * np.cos(0.5 * t)], -1)
    acc_world = np.stack([1.0 * np.sin(0.6 * t), 0.8 * np.cos(0.8 * t),
                          0.3 * np.sin(1.1 * t)], -1)
    r0 = scipy.linalg.expm(_hat([0.1, -0.2, 0.3]))
    steps = scipy.linalg.expm(np.array([_hat(w * dt) for w in omega[:-1]]))
    rot = [r0]
    for step in steps:
        rot.append(rot[-1] @ step)
    rot = np.array(rot)
    force = np.einsum("nji,nj->ni", rot, acc_world - G)
    return omega, force, (r0, np.array([1.0, 0.5, 0.0]), np.array([2.0, -1.0, 0.5]))


def _exact_states(omega, force, dt, init):
    """States (n + 1) of R' = R w^, v' = R f + g, p' = v for inputs constant per interval:
    the body-frame part is the matrix exponential of the 5x5 generator
    [[w^, f, 0], [0, 0, 1], [0, 0, 0]] (scipy), gravity added in closed form."""
    n = omega.shape[0]
    gen = np.zeros((n, 5, 5))
    gen[:, :3, :3] = np.array([_hat(w) for w in omega])
    gen[:, :3, 3] = force
    gen[:, 3, 4] = 1.0
    steps = scipy.linalg.expm(gen * dt)
    r0, v0, p0 = init
    x = np.eye(5)
    rot, vel, pos = [r0], [v0], [p0]
    for k in range(n):
        x = x @ steps[k]
        t = dt * (k + 1)
        rot.append(r0 @ x[:3, :3])
        vel.append(v0 + G * t + r0 @ x[:3, 3])
        pos.append(p0 + v0 * t + 0.5 * G * t * t + r0 @ x[:3, 4])
    return np.array(rot), np.array(vel), np.array(pos)


def _truth_steps(rot, pos, chunk):
    """The se(3) logs [rho, phi] of T_a^-1 T_b between consecutive chunk boundaries."""
    r, p = rot[::chunk], pos[::chunk]
    rel = lie.relative_pose_f64(r[:-1], p[:-1], r[1:], p[1:])
    return lie.se3_log_f64(rel)


@pytest.fixture(scope="module")
def trajectory():
    """30 s at 100 Hz of the reference motion, exact states at every sample."""
    dt = 0.01
    omega, force, init = _motion(N_SAMPLES, dt)
    rot, vel, pos = _exact_states(omega, force, dt, init)
    return dict(dt=dt, omega=omega, force=force, rot=rot, vel=vel, pos=pos)


@pytest.mark.slow
def test_reference_trajectory_is_exact(trajectory):
    """The fixture's states obey the closed-form solution for inputs constant over a sample
    (R' = R Exp(w dt), v' = v + g dt + R Gamma f dt, p' = p + v dt + g dt^2 / 2 + R Lambda
    f dt^2) to rounding: the truth the accurate preintegration describes."""
    tr = trajectory
    dt = tr["dt"]
    for k in (0, 1234, 2999):
        w, f = tr["omega"][k] * dt, tr["force"][k]
        r = tr["rot"][k]
        np.testing.assert_allclose(tr["rot"][k + 1], r @ lie.so3_exp_f64(w), atol=1e-12)
        np.testing.assert_allclose(
            tr["vel"][k + 1], tr["vel"][k] + G * dt + r @ lie.so3_left_jacobian_f64(w) @ f * dt,
            atol=1e-11)
        np.testing.assert_allclose(
            tr["pos"][k + 1], tr["pos"][k] + tr["vel"][k] * dt + 0.5 * G * dt**2
            + r @ lie.so3_lambda_f64(w) @ f * dt**2, atol=1e-10)


# ------------------------------------------------------------------ the generic kernels


def test_linear_gaussian_equals_numpy_kalman_filter(x64):
    """kf_predict / kf_update on x' = F x + w, z = H x + v equal a plain numpy Kalman filter
    (gain by inverse, covariance (I - K H) P) to 1e-10, step by step."""
    rng = np.random.default_rng(0)
    n, m, steps = 4, 2, 25
    f = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    a = rng.normal(size=(n, n))
    q = 0.01 * a @ a.T + 1e-3 * np.eye(n)
    h = rng.normal(size=(m, n))
    b = rng.normal(size=(m, m))
    r = 0.1 * b @ b.T + 0.05 * np.eye(m)
    x_true = rng.normal(size=n)
    zs = []
    for _ in range(steps):
        x_true = f @ x_true + rng.multivariate_normal(np.zeros(n), q)
        zs.append(h @ x_true + rng.multivariate_normal(np.zeros(m), r))
    zs = np.array(zs)
    x0, p0 = np.zeros(n), np.eye(n)

    xs_np, ps_np = [], []
    x, p = x0.copy(), p0.copy()
    for z in zs:
        x = f @ x
        p = f @ p @ f.T + q
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        x = x + k @ (z - h @ x)
        p = (np.eye(n) - k @ h) @ p
        xs_np.append(x)
        ps_np.append(p)

    def body(carry, z):
        x, p = carry
        x = jnp.asarray(f) @ x
        p = flt.kf_predict(p, jnp.asarray(f), jnp.asarray(q))
        dx, p, _ = flt.kf_update(p, jnp.asarray(h), z - jnp.asarray(h) @ x, jnp.asarray(r))
        return (x + dx, p), (x + dx, p)

    _, (xs, ps) = jax.lax.scan(body, (jnp.asarray(x0), jnp.asarray(p0)), jnp.asarray(zs))
    np.testing.assert_allclose(np.asarray(xs), np.array(xs_np), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(ps), np.array(ps_np), rtol=0, atol=1e-10)
    assert np.array_equal(np.asarray(ps), np.swapaxes(np.asarray(ps), 1, 2))  # symmetric


# ------------------------------------------------------------------ the EKF's Jacobians


def _random_pose(rng):
    return np.asarray(lie.so3_exp_f64(rng.normal(size=3))), rng.normal(size=3) * 2.0


@pytest.mark.slow
def test_measurement_jacobian_equals_jacfwd(x64):
    """H of the update equals jax.jacfwd of dx -> Log(h(x)^-1 h(x [+] dx)) at 0, for the
    augmented error state [15 current, clone rot, clone pos], and the residual of the state's
    own step is zero."""
    rng = np.random.default_rng(1)

    def meas(dx, rc, pc, r, p):
        rel0 = lie.relative_pose(rc, pc, r, p)
        rel = lie.relative_pose(rc @ lie.so3_exp(dx[15:18]), pc + dx[18:21],
                                r @ lie.so3_exp(dx[0:3]), p + dx[6:9])
        return lie.se3_log(lie.se3_inverse(rel0) @ rel)

    @functools.partial(jax.jit, **TEST_JIT)
    def check(rc, pc, r, p):  # one program: the reference, H, and the own step's residual
        xi = lie.se3_log(lie.relative_pose(rc, pc, r, p))
        return (jax.jacfwd(meas)(jnp.zeros(21), rc, pc, r, p),
                flt.measurement_jacobian(rc, pc, r, p),
                flt.measurement_residual(rc, pc, r, p, xi))

    for _ in range(3):
        rc, pc = _random_pose(rng)
        r, p = _random_pose(rng)
        ref, got, res = check(rc, pc, r, p)
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(res), 0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["accurate", "forster"])
def test_propagation_jacobian_equals_jacfwd_of_exact_propagation(method, x64):
    """F of the propagation equals jax.jacfwd of the exact propagation (the chunk preintegrated
    again at the perturbed biases, pidio_jax.predict from the perturbed state), in the error
    convention of the filter."""
    rng = np.random.default_rng(2)
    dt = 0.01
    omega, force, _ = _motion(10, dt, t0=3.0)
    gyro = jnp.asarray(omega + 0.01 * rng.normal(size=(10, 3)))
    acc = jnp.asarray(force + 0.1 * rng.normal(size=(10, 3)))
    r0, p0 = _random_pose(rng)
    bg, ba = rng.normal(size=3) * 1e-2, rng.normal(size=3) * 1e-1
    state = flt.FilterState(jnp.asarray(r0), jnp.asarray(rng.normal(size=3)), jnp.asarray(p0),
                            jnp.asarray(bg), jnp.asarray(ba), jnp.eye(15))

    def compute(gyro, acc, state):
        def propagate(dx):
            rot = state.rot @ lie.so3_exp(dx[0:3])
            pim = pj.preintegrate(gyro, acc, dt, method=method,
                                  gyro_bias=state.gyro_bias + dx[9:12],
                                  acc_bias=state.acc_bias + dx[12:15])
            nav = pj.predict(pj.NavState(rot, state.vel + dx[3:6], state.pos + dx[6:9]), pim)
            return nav, state.gyro_bias + dx[9:12], state.acc_bias + dx[12:15]

        nominal = propagate(jnp.zeros(15))

        def error(dx):
            nav, bgp, bap = propagate(dx)
            return jnp.concatenate([lie.vee(nominal[0].rot.T @ nav.rot), nav.vel - nominal[0].vel,
                                    nav.pos - nominal[0].pos, bgp - nominal[1], bap - nominal[2]])

        ref = jax.jacfwd(error)(jnp.zeros(15))
        cov = jnp.asarray(np.cov(rng.normal(size=(9, 20))))  # any 9x9 noise covariance
        pim, jac = pj.bias_jacobians(gyro, acc, dt, method=method, gyro_bias=state.gyro_bias,
                                   acc_bias=state.acc_bias)
        f, q = flt.propagation_jacobians(state, pim, jac, cov, flt.FilterParams())
        return ref, f, q, cov

    ref, f, q, cov = jax.jit(compute, **TEST_JIT)(gyro, acc, state)
    np.testing.assert_allclose(np.asarray(f), np.asarray(ref), rtol=0, atol=1e-10)
    # the noise: the preintegration's covariance rotated into the world frame for v and p
    np.testing.assert_allclose(np.asarray(q[3:6, 3:6]), r0 @ np.asarray(cov[3:6, 3:6]) @ r0.T,
                               atol=1e-15)
    np.testing.assert_allclose(np.diag(np.asarray(q))[9:], [2e-5**2 * 0.1] * 3
                               + [3e-3**2 * 0.1] * 3, rtol=1e-12)


# ------------------------------------------------------------------ consistency (Monte Carlo)

#: Runs, samples and chunk of the float64 filter program shared by the Monte-Carlo NEES test
#: and the gradient test (one compiled program for both, batch and shapes fixed).
RUNS, N_F64, CHUNK_F64 = 40, 300, 10


def _filter_loss(init, gyro, acc, z, sigma, params, rw, pos_true):
    """A scalar of one filter run (float64): the final position error plus the sum of the NIS,
    with the bias random walks ``rw`` = (gyro, acc) in place of ``params``'; the final state
    and the step outputs as its aux."""
    p = dataclasses.replace(params, gyro_bias_rw=rw[0], acc_bias_rw=rw[1])
    final, out = flt.filter_scan(init, gyro, acc, 0.01, z, sigma, True, p, chunk=CHUNK_F64)
    loss = (jnp.sum((final.pos - pos_true) ** 2)
            + jnp.sum(flt.nees(out.innovation, out.innovation_cov)))
    return loss, (final, out)


#: jit(vmap(value_and_grad)) of :func:`_filter_loss` over RUNS runs, the gradient with respect
#: to the measurements and the bias random walks: the Monte-Carlo test reads the runs' filter
#: outputs, the gradient test the values and gradients (one compile for both tests).
_filter_runs = jax.jit(jax.vmap(jax.value_and_grad(_filter_loss, argnums=(3, 6), has_aux=True)),
                       **TEST_JIT)


def _run_batch(init, gyro, acc, z, sigma, params, rw, pos_true):
    """:data:`_filter_runs` with every array broadcast to RUNS runs unless its leading axis is
    already RUNS (no unbatched input here has a leading axis of that size)."""
    def lanes(x):
        x = jnp.asarray(x, jnp.float64)
        return x if x.shape[:1] == (RUNS,) and x.ndim > 0 else jnp.broadcast_to(
            x, (RUNS,) + x.shape)

    params = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), params)
    args = (init, gyro, acc, z, sigma, params, rw, pos_true)
    return _filter_runs(*jax.tree_util.tree_map(lanes, args))


@pytest.mark.slow
def test_monte_carlo_nees_in_chi_square_band(trajectory, x64):
    """Synthetic data with known white IMU noise, turn-on biases, initial errors drawn from the
    initial covariance and measurements drawn with a known Sigma: over 40 runs (under vmap)
    the mean NEES of the 15-state at the end of the 3 s lies in the two-sided 95 % chi-square
    band, and so does the mean NIS of the updates. (The filter runs in the program of the
    gradient test, :data:`_filter_runs`: its gradients are not used here.)"""
    runs, chunk, steps = RUNS, CHUNK_F64, N_F64 // CHUNK_F64
    n = chunk * steps
    dt = trajectory["dt"]
    assert dt == 0.01  # the dt of _filter_loss
    rot, vel, pos = (trajectory[k][: n + 1] for k in ("rot", "vel", "pos"))
    params = flt.filter_params("handheld", gyro_bias_rw=0.0, acc_bias_rw=0.0,
                               gyro_noise_density=1e-3, acc_noise_density=1e-2,
                               init_vel_sigma=0.05, init_pos_sigma=0.01, init_rot_sigma=0.01)
    sigma = np.diag([0.02, 0.02, 0.02, 0.01, 0.01, 0.01]) ** 2
    truth_steps = _truth_steps(rot, pos, chunk)
    rng = np.random.default_rng(3)
    p0 = np.diag(np.repeat([params.init_rot_sigma, params.init_vel_sigma, params.init_pos_sigma,
                            params.init_gyro_bias_sigma, params.init_acc_bias_sigma], 3) ** 2)
    e0 = rng.multivariate_normal(np.zeros(15), p0, size=runs)
    b_g, b_a = e0[:, 9:12], e0[:, 12:15]  # true biases (the estimate starts at zero)
    gyro = (trajectory["omega"][:n] + b_g[:, None]
            + rng.normal(size=(runs, n, 3)) * params.gyro_noise_density / np.sqrt(dt))
    acc = (trajectory["force"][:n] + b_a[:, None]
           + rng.normal(size=(runs, n, 3)) * params.acc_noise_density / np.sqrt(dt))
    noise = rng.multivariate_normal(np.zeros(6), sigma, size=(runs, steps))
    rel = lie.se3_exp_f64(truth_steps) @ lie.se3_exp_f64(noise)  # Exp(xi) = T_rel Exp(n)
    meas = lie.se3_log_f64(rel)
    init = flt.FilterState(
        rot=jnp.asarray(rot[0] @ lie.so3_exp_f64(-e0[:, 0:3])),  # R_true = R_est Exp(e)
        vel=jnp.asarray(vel[0] - e0[:, 3:6]), pos=jnp.asarray(pos[0] - e0[:, 6:9]),
        gyro_bias=jnp.zeros((runs, 3)), acc_bias=jnp.zeros((runs, 3)),
        cov=jnp.broadcast_to(jnp.asarray(p0), (runs, 15, 15)))
    (_, (final, out)), _ = _run_batch(init, gyro, acc, meas, sigma, params,
                                      np.zeros(2), pos[-1])
    final = jax.tree_util.tree_map(np.asarray, final)
    err = np.concatenate([np.asarray(flt.pose_error(final.rot, final.pos, rot[-1], pos[-1]))[
        :, :3], vel[-1] - final.vel, pos[-1] - final.pos,
        b_g - final.gyro_bias, b_a - final.acc_bias], axis=1)
    mean_nees = float(np.mean(flt.nees(jnp.asarray(err), final.cov)))
    lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], 15 * runs) / runs
    assert lo < mean_nees < hi, (lo, mean_nees, hi)
    mean_nis = float(np.mean(flt.nees(out.innovation, out.innovation_cov)))
    lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], 6 * runs * steps) / (runs * steps)
    assert lo < mean_nis < hi, (lo, mean_nis, hi)


# ------------------------------------------------------------------ tracking and biases


def _noisy_imu(trajectory, n, rng, gyro_bias=0.0, acc_bias=0.0, params=None):
    params = params or flt.filter_params("handheld")
    dt = trajectory["dt"]
    gyro = (trajectory["omega"][:n] + gyro_bias
            + rng.normal(size=(n, 3)) * params.gyro_noise_density / np.sqrt(dt))
    acc = (trajectory["force"][:n] + acc_bias
           + rng.normal(size=(n, 3)) * params.acc_noise_density / np.sqrt(dt))
    return gyro.astype(np.float32), acc.astype(np.float32)


@pytest.mark.slow
def test_filter_follows_truth_steps(trajectory):
    """float32, 30 s of noisy IMU with turn-on biases, the truth steps as measurements
    (Sigma: 1 mm, 1 mrad): the filter stays within 10 cm, 5 mrad and 3 cm/s of the truth at
    every step (the absolute pose is not observed: its error is a random walk of the steps'
    noise), and every pose error within 4 sigma of its own covariance; the IMU alone drifts
    by metres."""
    n, chunk = N_SAMPLES, 10
    rng = np.random.default_rng(4)
    gyro, acc = _noisy_imu(trajectory, n, rng, gyro_bias=[3e-3, -2e-3, 4e-3],
                           acc_bias=[0.05, -0.03, 0.04])
    rot, vel, pos = (trajectory[k][: n + 1] for k in ("rot", "vel", "pos"))
    meas = _truth_steps(rot, pos, chunk).astype(np.float32)
    sigma = np.diag([1e-3] * 3 + [1e-3] * 3) ** 2
    params = flt.filter_params("handheld")
    out = flt.run_filter(gyro, acc, trajectory["dt"], meas, sigma, params, chunk=chunk,
                         truth_rot=rot[0], truth_pos=pos[0], truth_vel=vel[0])
    assert out.init == "truth"
    assert out.pos.dtype == jnp.float32 and out.pos.shape == (n // chunk + 1, 3)
    err = np.asarray(flt.pose_error(out.rot, out.pos, rot[::chunk], pos[::chunk]))
    assert np.max(np.linalg.norm(err[:, 3:], axis=1)) < 0.1
    assert np.max(np.linalg.norm(err[:, :3], axis=1)) < 5e-3
    assert np.max(np.linalg.norm(np.asarray(out.vel) - vel[::chunk], axis=1)) < 0.03
    sd = np.sqrt(np.diagonal(np.asarray(flt.pose_covariance(out.cov)), axis1=1, axis2=2))
    assert np.max(np.abs(err[1:]) / sd[1:]) < 4.0
    imu = flt.run_filter(gyro, acc, trajectory["dt"], None, None, params, chunk=chunk,
                         truth_rot=rot[0], truth_pos=pos[0], truth_vel=vel[0])
    assert np.linalg.norm(np.asarray(imu.pos[-1]) - pos[-1]) > 1.0
    np.testing.assert_allclose(np.asarray(out.time), trajectory["dt"] * chunk
                               * np.arange(n // chunk + 1), rtol=1e-5)


@pytest.mark.slow
def test_constant_biases_recovered(trajectory):
    """Constant gyro and accelerometer biases (much larger than their prior sigmas allow for
    by chance: 1e-2 rad/s, 0.1 m/s^2 per axis) are recovered from 30 s of truth steps to
    within 5e-4 rad/s and 1e-2 m/s^2 per axis."""
    n, chunk = N_SAMPLES, 10
    rng = np.random.default_rng(5)
    bg = np.array([1.2e-2, -0.8e-2, 1.0e-2])
    ba = np.array([0.12, -0.09, 0.1])
    params = flt.filter_params("mems")
    gyro, acc = _noisy_imu(trajectory, n, rng, bg, ba, params)
    rot, vel, pos = (trajectory[k][: n + 1] for k in ("rot", "vel", "pos"))
    meas = _truth_steps(rot, pos, chunk).astype(np.float32)
    sigma = np.diag([1e-3] * 3 + [1e-3] * 3) ** 2
    out = flt.run_filter(gyro, acc, trajectory["dt"], meas, sigma, params, chunk=chunk,
                         truth_rot=rot[0], truth_pos=pos[0], truth_vel=vel[0])
    np.testing.assert_allclose(np.asarray(out.gyro_bias[-1]), bg, atol=5e-4)
    np.testing.assert_allclose(np.asarray(out.acc_bias[-1]), ba, atol=1e-2)


# ------------------------------------------------------------------ differentiability


@pytest.mark.slow
def test_gradients_match_finite_differences(trajectory, x64):
    """jax.grad of a scalar of the filter's output (final position error plus the sum of the
    NIS) with respect to the measurements and to the bias random walks (both enter only the
    filter's scan: the updates and the propagation noise) is finite and equals central finite
    differences along random directions (float64). The noise densities, which enter through
    the chunks' covariance propagation before the scan, are left out: their gradient doubles
    the compile (measured 27 against 56 CPU-s) without reaching another part of the scan.
    The gradient and the finite differences' points are the runs of one call of the
    Monte-Carlo test's jit(vmap(value_and_grad)) program (:data:`_filter_runs`, 3 s): run 0
    the point itself, runs 1-12 the stencils, so jit, vmap and grad compose as well."""
    n, chunk = N_F64, CHUNK_F64
    rng = np.random.default_rng(6)
    rot, vel, pos = (trajectory[k][: n + 1] for k in ("rot", "vel", "pos"))
    params = flt.filter_params("handheld")
    gyro, acc = (np.asarray(x, np.float64) for x in _noisy_imu(trajectory, n, rng, 1e-3, 0.02))
    meas = _truth_steps(rot, pos, chunk) + rng.normal(size=(n // chunk, 6)) * 1e-3
    sigma = np.diag([1e-2] * 3 + [5e-3] * 3) ** 2
    init, _ = flt.initial_state(params, rot=rot[0], pos=pos[0], vel=vel[0], dtype=jnp.float64)
    rw = np.array([params.gyro_bias_rw, params.acc_bias_rw])
    d = rng.normal(size=meas.shape)
    h_z, h_rw = 1e-5, 1e-2 * rw
    stencil = np.array([2.0, 1.0, -1.0, -2.0])  # t -> fun(t h): fourth-order central difference
    z_runs = np.broadcast_to(meas, (RUNS,) + meas.shape).copy()
    rw_runs = np.broadcast_to(rw, (RUNS, 2)).copy()
    z_runs[1:5] += (stencil * h_z)[:, None, None] * d
    for k in range(2):
        rw_runs[5 + 4 * k : 9 + 4 * k, k] += stencil * h_rw[k]
    (loss, _), (gz, grw) = _run_batch(init, gyro, acc, z_runs, sigma, params, rw_runs, pos[-1])
    loss, gz, grw = np.asarray(loss), np.asarray(gz[0]), np.asarray(grw[0])
    assert np.all(np.isfinite(gz)) and np.any(gz != 0)

    def five_point(values, h):
        return (-values[0] + 8 * values[1] - 8 * values[2] + values[3]) / (12 * h)

    np.testing.assert_allclose(np.sum(gz * d), five_point(loss[1:5], h_z), rtol=1e-6)
    for k, name in enumerate(("gyro_bias_rw", "acc_bias_rw")):
        assert np.isfinite(grw[k]) and grw[k] != 0.0, name
        fd = five_point(loss[5 + 4 * k : 9 + 4 * k], h_rw[k])
        np.testing.assert_allclose(grw[k], fd, rtol=1e-4, err_msg=name)


# ------------------------------------------------------------------ initial state, config, input


@pytest.mark.slow
def test_static_alignment_recovers_roll_and_pitch():
    """Specific force of a body at rest with roll 0.2 and pitch -0.3 rad (and yaw 1.0, which
    the alignment cannot see): roll and pitch recovered, yaw 0, and the orientation's
    covariance is the tilt and yaw sigmas about the world axes."""
    r = np.asarray(lie.euler_zyx_to_matrix_f64(np.array(0.2), np.array(-0.3), np.array(1.0)))
    rng = np.random.default_rng(7)
    acc = (r.T @ -G)[None] + rng.normal(size=(N_SAMPLES, 3)) * 1e-3
    gyro = np.zeros((N_SAMPLES, 3))
    out = flt.run_filter(gyro.astype(np.float32), acc.astype(np.float32), 0.01, chunk=10)
    assert out.init == "static alignment"
    est = np.asarray(out.rot[0], np.float64)
    expect = np.asarray(lie.euler_zyx_to_matrix_f64(np.array(0.2), np.array(-0.3),
                                                    np.array(0.0)))
    np.testing.assert_allclose(est, expect, atol=1e-3)
    # the orientation's covariance: roll and pitch init_tilt_sigma, yaw init_rot_sigma (world)
    p = flt.FilterParams()
    world = est @ np.asarray(out.cov[0, :3, :3], np.float64) @ est.T
    np.testing.assert_allclose(world, np.diag([p.init_tilt_sigma**2] * 2 + [
        p.init_rot_sigma**2]), rtol=1e-4, atol=1e-10)


def test_presets_are_the_synthetic_sensor_models():
    """The driving / handheld / aggressive presets carry the synthetic domains' sensor noise
    (pidio_jax.data.sensors), the turn-on bias sigmas as initial bias sigmas."""
    from pidio_jax.data import sensors

    for domain, noise in sensors.DEFAULT_NOISE.items():
        p = flt.filter_params(domain)
        assert p.gyro_noise_density == noise.gyro_noise_density
        assert p.acc_noise_density == noise.acc_noise_density
        assert p.gyro_bias_rw == noise.gyro_bias_rw
        assert p.acc_bias_rw == noise.acc_bias_rw
        assert p.init_gyro_bias_sigma == noise.gyro_bias_sigma
        assert p.init_acc_bias_sigma == noise.acc_bias_sigma


def test_check_filter_config():
    assert flt.check_filter_config(None) == flt.FilterParams()
    p = flt.check_filter_config({"preset": "driving", "acc_noise_density": 1e-3,
                                 "gyro_bias_rw": None})
    assert p.acc_noise_density == 1e-3 and p.gyro_bias_rw == flt.PRESETS["driving"][
        "gyro_bias_rw"]
    for block, words in [({"preset": "phone"}, "preset"), ({"gyro_noise": 1.0}, "unknown"),
                         ({"acc_bias_rw": -1.0}, "acc_bias_rw"),
                         ({"init_pos_sigma": 0.0}, "> 0"),
                         ({"gyro_noise_density": float("nan")}, "finite"),
                         ({"acc_noise_density": "big"}, "number")]:
        with pytest.raises(ConfigError, match=words):
            flt.check_filter_config(block)


def test_filter_params_are_a_pytree():
    p = flt.FilterParams()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 10
    doubled = jax.tree_util.tree_map(lambda x: 2 * x, p)
    assert isinstance(doubled, flt.FilterParams)
    assert doubled.acc_bias_rw == 2 * p.acc_bias_rw


def test_run_filter_rejects_bad_input():
    gyro = np.zeros((20, 3), np.float32)
    acc = np.tile([0, 0, 9.8], (20, 1)).astype(np.float32)
    cases = [
        (dict(gyro=np.zeros((25, 3))), "multiple of chunk"),
        (dict(gyro=np.zeros((20, 2))), "gyro must have shape"),
        (dict(dt=-0.01), "dt must be"),
        (dict(measurements=np.zeros((3, 6)), meas_cov=np.eye(6)), r"\(S, 6\) = \(2, 6\)"),
        (dict(measurements=np.zeros((2, 6))), "meas_cov is required"),
        (dict(measurements=np.zeros((2, 6)), meas_cov=-np.eye(6)), "positive definite"),
        (dict(measurements=np.full((2, 6), np.nan), meas_cov=np.eye(6)), "non-finite"),
        (dict(method="euler"), "unknown preintegration method"),
    ]
    for kwargs, words in cases:
        args = dict(gyro=gyro, acc=acc, dt=0.01)
        args.update(kwargs)
        if args["gyro"].shape != acc.shape and args["gyro"].shape[-1] == 3:
            args["acc"] = np.tile([0, 0, 9.8], (args["gyro"].shape[0], 1))
        with pytest.raises(ValueError, match=words):
            flt.run_filter(**args)
