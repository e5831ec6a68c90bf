"""Windowing: labels, PI features, caching, covariance, batching, configs."""

import jax.numpy as jnp
import numpy as np
import pytest

import pidio_jax
from pidio_jax import lie
from pidio_jax.data import (
    ImuSequence,
    SensorNoise,
    batch_iterator,
    label_covariance,
    make_windows,
    simulate_sequence,
)


@pytest.fixture(scope="module")
def seqs():
    return [simulate_sequence("driving", 14.0, seed=0, index=i, name=f"d{i}") for i in range(2)]


@pytest.fixture(scope="module")
def win(seqs):
    return make_windows(seqs, window=200, chunk=10, stride=30)


@pytest.mark.slow  # the windows of two 14 s sequences (their PI features compile)
def test_shapes_and_starts(seqs, win):
    w, u = len(win), win.label_log.shape[0]
    t = sum(len(q) for q in seqs)
    assert win.imu.shape == (t, 6) and win.imu.dtype == np.float32 and win.dt.shape == (t,)
    assert win.pi_accurate.shape == (u, 9) and win.label_se3.shape == (u, 4, 4)
    assert win.label_log.shape == (u, 6) and win.gstart.shape == (w,)
    assert win.window_raw().shape == (w, 200, 6) and win.window_dt().shape == (w, 200)
    assert win.per_window("label_se3").shape == (w, 20, 4, 4)
    assert win.sequence_names == ("d0", "d1")
    n = len(seqs[0])
    assert win.start[win.seq_index == 0].max() + 200 <= n - 1
    k = 7
    s, i = win.start[k], win.seq_index[k]
    np.testing.assert_array_equal(win.window_raw()[k, :, :3],
                                  seqs[i].gyro[s:s + 200].astype(np.float32))
    np.testing.assert_array_equal(win.inputs("raw"), win.window_raw())
    np.testing.assert_array_equal(win.inputs("forster"), win.per_window("pi_forster"))


def _poses(seq, idx):
    """World-from-body 4x4 poses of a sequence at sample indices idx (any shape), plain numpy."""
    t = np.zeros(np.shape(idx) + (4, 4))
    t[..., :3, :3] = seq.rot[idx]
    t[..., :3, 3] = seq.pos[idx]
    t[..., 3, 3] = 1.0
    return t


@pytest.mark.slow  # reads the module's windows (their PI features compile)
def test_labels_compose_to_window_relative_pose(seqs, win):
    for k in (0, 5, len(win) - 1):
        s, sq = win.start[k], seqs[win.seq_index[k]]
        t = np.eye(4)
        for step in lie.se3_exp_f64(win.per_window("label_log")[k]):
            t = t @ step
        want = np.linalg.inv(_poses(sq, s)) @ _poses(sq, s + 200)
        np.testing.assert_allclose(t[:3, :3], want[:3, :3], atol=2e-5)
        tol = 2e-4 * max(1, np.abs(want[:3, 3]).max())
        np.testing.assert_allclose(t[:3, 3], want[:3, 3], atol=tol)


# Noise-free sequences (SensorNoise() has zero noise and zero biases: raw == the true inputs)
# with the 1 kHz inputs they were sampled from, in both domains (driving: long translations;
# handheld: rotation about every axis).
@pytest.fixture(scope="module", params=["driving", "handheld"])
def clean(request):
    seq, traj = simulate_sequence(
        request.param, 14.0, seed=0, noise=SensorNoise(), return_internal=True
    )
    np.testing.assert_array_equal(seq.gyro, seq.meta["gyro_clean"])
    win = make_windows([seq], window=200, chunk=10, stride=30)
    steps = win.start[:, None] + 10 * np.arange(20)[None]  # (W, S) first sample of each step
    return seq, traj, win, steps


@pytest.mark.slow  # the windows of a 14 s sequence per domain
def test_labels_are_body_frame_relative_poses_of_the_truth(clean):
    """label_se3[w, i] = T_s^-1 T_{s+10}, T the true world-from-body pose, s = start + 10 i."""
    seq, _, win, s = clean
    want = np.linalg.inv(_poses(seq, s)) @ _poses(seq, s + 10)
    got = win.per_window("label_se3")
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)  # float32 storage
    assert np.abs(want[..., :3, 3]).max() > 0.05  # the labels move (not the identity)
    w, i = np.unravel_index(np.argmax(np.abs(want[..., :3, 3]).max(-1)), s.shape)
    world_frame = _poses(seq, s[w, i]) @ np.linalg.inv(_poses(seq, s[w, i] + 10))
    assert np.abs(world_frame - want[w, i]).max() > 1e-2  # T_a T_b^-1 is another convention


def _holding_error_bounds(traj, s):
    """Bounds on |error| of integrating 10 samples each held for 10 ms, chunks s (W, S).

    The truth holds its 1 kHz inputs w_j, f_j for 1 ms; the 100 Hz sample k holds w_10k, f_10k
    for 10 ms. The geodesic distance of the two rotations grows at most at |w_j - w_10k|, so
    after sub-step j it is <= theta_j = sum h |w_j - w_10k|; the world accelerations R f differ
    by at most |f_j - f_10k| + |f_10k| theta_j (gravity is the same), which bounds the velocity
    error, and its integral bounds the position error. Returns (rot (rad), vel (m/s), pos (m)).
    """
    h = traj.dt
    j = 10 * s[..., None] + np.arange(100)  # the chunk's 1 kHz sub-steps
    held = 10 * (j // 10)
    theta = np.cumsum(h * np.linalg.norm(traj.gyro[j] - traj.gyro[held], axis=-1), axis=-1)
    df = np.linalg.norm(traj.acc[j] - traj.acc[held], axis=-1)
    vel = np.cumsum(h * (df + np.linalg.norm(traj.acc[held], axis=-1) * theta), axis=-1)
    pos = np.cumsum(h * vel, axis=-1)
    return theta[..., -1], vel[..., -1], pos[..., -1]


@pytest.mark.slow  # compiles the float64 preintegration
def test_preintegrated_raw_predicts_the_truth(clean, x64):
    """predict(truth at s, preintegrate(raw[s : s + 10])) is the truth at s + 10.

    Between samples the true inputs vary, so the prediction is exact only up to the first-order
    holding error, bounded per step by :func:`_holding_error_bounds` (at most ~9e-3 rad, 2e-2
    m/s, 8e-4 m here: the hand jitter of the handheld domain); on top of that only the float32
    rounding of raw and dt (slack below).
    """
    seq, traj, win, s = clean
    w, n = s.shape
    raw = win.window_raw().reshape(w, n, 10, 6).astype(np.float64)
    dt = win.window_dt().reshape(w, n, 10).astype(np.float64)
    pim = pidio_jax.preintegrate(raw[..., :3], raw[..., 3:], dt, method="accurate")
    state = pidio_jax.NavState(*(jnp.asarray(getattr(seq, a)[s]) for a in ("rot", "vel", "pos")))
    rot, vel, pos = (np.asarray(x) for x in pidio_jax.predict(state, pim))
    e = s + 10
    cos = 0.5 * (np.einsum("...ji,...ji->...", seq.rot[e], rot) - 1.0)
    err_rot = np.arccos(np.clip(cos, -1.0, 1.0))
    err_vel = np.linalg.norm(vel - seq.vel[e], axis=-1)
    err_pos = np.linalg.norm(pos - seq.pos[e], axis=-1)
    b_rot, b_vel, b_pos = _holding_error_bounds(traj, s)
    assert b_rot.max() < 1e-2 and b_vel.max() < 2e-2 and b_pos.max() < 1e-3
    assert np.all(err_rot <= b_rot + 1e-8)
    assert np.all(err_vel <= b_vel + 1e-7)
    assert np.all(err_pos <= b_pos + 1e-8)
    assert np.abs(seq.pos[e] - seq.pos[s]).max() > 0.05  # steps that move


@pytest.mark.slow  # the windows of a 14 s sequence per domain
def test_label_pi_bounded_by_the_holding_error_of_clean_samples(clean):
    """On noise-free samples the accurate PI features' dv, dp equal the truth's preintegration
    targets (label_pi) up to the holding error of :func:`_holding_error_bounds`: with
    v_pred = v_i + g dt + R_i dv, |v_pred - v_j| = |dv - dv*| (and the same for p), the bound
    test_preintegrated_raw_predicts_the_truth checks through ``predict``; float32 slack."""
    seq, traj, win, s = clean
    _, b_vel, b_pos = _holding_error_bounds(traj, s)
    pi, label_pi = win.per_window("pi_accurate"), win.per_window("label_pi")
    err_v = np.linalg.norm(pi[..., 3:6] - label_pi[..., :3], axis=-1)
    err_p = np.linalg.norm(pi[..., 6:9] - label_pi[..., 3:], axis=-1)
    assert np.all(err_v <= b_vel + 2e-6) and np.all(err_p <= b_pos + 2e-7)
    # gravity is in the targets: a level body at rest preintegrates ~ +9.81 m/s^2 x 0.1 s up
    assert np.abs(np.linalg.norm(label_pi[..., :3], axis=-1) - 0.981).min() < 0.05


def _hand_built_sequence(with_vel: bool) -> ImuSequence:
    """A body yawing at 0.5 rad/s about world z, tilted 0.3 rad about x, whose position is
    quadratic in time (world acceleration a, initial velocity v0), sampled at 100 Hz."""
    t = np.arange(60) * 0.01
    a, v0, p0 = np.array([0.4, -0.2, 0.1]), np.array([3.0, 1.0, -0.5]), np.array([5.0, 6.0, 7.0])
    rot = np.asarray(lie.so3_exp(np.stack([np.zeros_like(t), np.zeros_like(t), 0.5 * t], -1)))
    rot = rot @ np.asarray(lie.so3_exp(np.array([0.3, 0.0, 0.0])))
    pos = p0 + v0 * t[:, None] + 0.5 * a * t[:, None] ** 2
    vel = v0 + a * t[:, None]
    z = np.zeros((t.size, 3))
    return ImuSequence("hand", t, z, z, rot, pos, vel if with_vel else None, {})


@pytest.mark.slow  # the PI features of its windows compile
@pytest.mark.parametrize("with_vel", [True, False])
def test_label_pi_of_a_hand_built_trajectory(with_vel):
    """dv* = R_i^T (a - g) dt and dp* = R_i^T (a - g) dt^2 / 2 for a trajectory of constant
    world acceleration a (g = (0, 0, -9.80665)), R_i the rotation at the step's start; without a
    velocity the central differences of the (quadratic) positions give the same targets."""
    seq = _hand_built_sequence(with_vel)
    win = make_windows([seq], window=20, chunk=10, stride=10)
    a, g = np.array([0.4, -0.2, 0.1]), np.array([0.0, 0.0, -9.80665])
    s = win.start[:, None] + 10 * np.arange(2)[None]
    dt = seq.t[s + 10] - seq.t[s]
    rt = np.swapaxes(seq.rot[s], -1, -2)
    want_v = np.einsum("...ij,j->...i", rt, a - g) * dt[..., None]
    want_p = 0.5 * np.einsum("...ij,j->...i", rt, a - g) * dt[..., None] ** 2
    np.testing.assert_allclose(win.per_window("label_pi")[..., :3], want_v, rtol=0, atol=2e-6)
    np.testing.assert_allclose(win.per_window("label_pi")[..., 3:], want_p, rtol=0, atol=2e-7)
    # the step's end rotation would give other targets (the body yaws 0.05 rad a step)
    assert np.abs(np.einsum("...ij,j->...i", np.swapaxes(seq.rot[s + 10], -1, -2), a - g)
                  * dt[..., None] - want_v).max() > 1e-3


@pytest.mark.slow  # reads the module's windows (their PI features compile)
def test_label_log_matches_lie_convention(win):
    got = np.asarray(lie.se3_log(jnp.asarray(win.per_window("label_se3")[:40])))
    np.testing.assert_allclose(got, win.per_window("label_log")[:40], atol=2e-5)
    assert np.abs(win.per_window("label_log")[..., 0]).max() > 0.05  # forward motion in rho x


@pytest.mark.slow  # compiles pi_features of both methods
def test_pi_features_equal_pi_features_of_raw(win):
    from pidio_jax import pi_features

    raw, dt = win.window_raw(np.arange(16)), win.window_dt(np.arange(16))
    for method in ("accurate", "forster"):
        arr = win.per_window(f"pi_{method}", np.arange(16))
        g, a = raw[..., :3], raw[..., 3:]
        f = np.asarray(pi_features(g, a, dt, chunk=10, method=method))
        np.testing.assert_allclose(f, arr, rtol=1e-6, atol=1e-6)
    assert not np.allclose(win.per_window("pi_accurate"), win.per_window("pi_forster"))


@pytest.mark.slow  # builds the windows four times
def test_cache_hit_and_corrupt_rebuild(seqs, win, tmp_path):
    a = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    (f,) = list(tmp_path.glob("windows_*.npz"))
    np.testing.assert_array_equal(a.pi_accurate, win.pi_accurate)
    with np.load(f) as z:  # per-chunk arrays only, nothing per window
        assert z["pi_accurate"].shape == (win.label_log.shape[0], 9) and "raw" not in z.files
        assert z["chunk_start"].shape == (win.label_log.shape[0],)
    b = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(b.label_log, a.label_log)
    f.write_bytes(b"PK\x03\x04garbage")
    c = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(c.pi_forster, a.pi_forster)
    assert f.stat().st_size > 1000
    d = make_windows(seqs, stride=40, cache_dir=str(tmp_path))  # other config -> other key
    assert len(list(tmp_path.glob("windows_*.npz"))) == 2 and len(d) != len(a)


def test_label_covariance_of_a_hand_built_set():
    """Four steps over two windows: component 0 = 1, 2, 3, 4 (mean 2.5, squared deviations
    2.25 + 0.25 + 0.25 + 2.25 = 5), component 3 = -2 x component 0, the others constant; the
    unbiased estimator divides by 4 - 1 = 3."""
    x = np.zeros((2, 2, 6), np.float32)
    x[..., 0] = [[1.0, 2.0], [3.0, 4.0]]
    x[..., 3] = -2.0 * x[..., 0]
    x[..., 5] = 7.0
    want = np.zeros((6, 6))
    want[0, 0], want[3, 3], want[0, 3] = 5.0 / 3.0, 20.0 / 3.0, -10.0 / 3.0
    want[3, 0] = want[0, 3]
    cov = label_covariance(x)
    assert cov.dtype == np.float64
    np.testing.assert_allclose(cov, want, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="at least 2"):
        label_covariance(x[:1, :1])


def test_label_covariance_recovers_a_known_gaussian():
    """Labels drawn from N(mu, sigma) with a known sigma: the estimate is within 5 standard
    errors of sigma, se_ij = sqrt((s_ii s_jj + s_ij^2) / (n - 1)) for Gaussian data."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6)) * np.array([0.3, 0.3, 0.1, 0.01, 0.01, 0.03])[:, None]
    sigma = a @ a.T + np.diag([1e-2, 1e-2, 1e-3, 1e-5, 1e-5, 1e-4])
    mu = np.array([1.5, 0.0, 0.02, 0.0, 0.001, 0.05])
    n = 2000 * 20
    x = rng.multivariate_normal(mu, sigma, size=n).reshape(2000, 20, 6)
    cov = label_covariance(x)
    se = np.sqrt((np.outer(np.diag(sigma), np.diag(sigma)) + sigma**2) / (n - 1))
    assert np.all(np.abs(cov - sigma) < 5 * se)


def test_batch_iterator():
    a = list(batch_iterator(103, 10, seed=1, epoch=0))
    b = list(batch_iterator(103, 10, seed=1, epoch=0))
    c = list(batch_iterator(103, 10, seed=1, epoch=1))
    assert len(a) == 10 and all(len(x) == 10 for x in a)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    full = np.concatenate(list(batch_iterator(103, 10, seed=1, epoch=0, drop_remainder=False)))
    assert sorted(full) == list(range(103))
    ordered = np.concatenate(list(batch_iterator(5, 2, seed=0, epoch=0, shuffle=False)))
    assert np.array_equal(ordered, [0, 1, 2, 3])


@pytest.mark.parametrize("block", [1, 3, 4, 1 << 20])
def test_weighted_moments_equal_those_of_the_repeated_rows_for_any_block(block):
    """Rows (11, 2, 3) counted 0-4 times each: the mean, the sum of outer products of the
    deviations and the total weight equal numpy's of the rows repeated, whether one block holds
    every row or each block one row (the sums run across blocks)."""
    from pidio_jax.data import weighted_moments

    rng = np.random.default_rng(7)
    x = (rng.normal(size=(11, 2, 3)) * [1.0, 10.0, 0.1] + 5.0).astype(np.float32)
    weights = np.array([1, 0, 3, 2, 4, 1, 0, 2, 1, 3, 2])
    rows = np.repeat(x.reshape(11, 6).astype(np.float64), weights, axis=0)
    mean, m2, n = weighted_moments(x, weights, block=block)
    assert n == weights.sum() == rows.shape[0]
    np.testing.assert_allclose(mean, rows.mean(0), rtol=1e-12)
    np.testing.assert_allclose(m2, np.cov(rows, rowvar=False, bias=True) * n, rtol=1e-10,
                               atol=1e-12)
    np.testing.assert_allclose(np.diag(m2) / n, rows.var(0), rtol=1e-10)
