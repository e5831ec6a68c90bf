"""pidio_jax.resample against a 1 kHz truth: a smooth 3-D motion's IMU (rates up to 1.5 rad/s,
specific force with gravity) sampled at 200, 100 and 50 Hz; the rotation and velocity
integrated over 1 s windows (an exact numpy integrator of held samples, written here) of the
resampled samples against those of the truth, of the input samples and of samples taken at
the target rate directly. Also its low-pass response, clock jitter, the truth interpolation
against scipy's slerp, and its errors."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from pidio_jax import resample as rs

TRUTH_HZ, SECONDS = 1000, 10
#: ΔR (rad) and Δv (m/s) over 1 s: resampled against its input (the coning and sculling terms).
ROT_TOL, VEL_TOL = 5e-5, 5e-4


def motion(t):
    """Body rate (rad/s) and specific force (m/s^2, gravity on z) at times t."""
    w = np.stack([np.sin(2 * np.pi * 0.3 * t) + 0.3, 0.8 * np.cos(2 * np.pi * 0.5 * t),
                  1.2 * np.sin(2 * np.pi * 0.2 * t + 1)], -1)
    a = np.stack([2.0 * np.sin(2 * np.pi * 0.4 * t), 1.5 * np.cos(2 * np.pi * 0.25 * t + 0.5),
                  9.81 + np.sin(2 * np.pi * 0.6 * t)], -1)
    return w, a


def _hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _exp_and_jl(phi):
    """Exp(phi) and the left Jacobian (∫_0^1 Exp(s phi) ds), Rodrigues."""
    th, k = np.linalg.norm(phi), _hat(phi)
    if th < 1e-8:
        return np.eye(3) + k, np.eye(3) + k / 2
    a, b, c = np.sin(th) / th, (1 - np.cos(th)) / th**2, (th - np.sin(th)) / th**3
    return np.eye(3) + a * k + b * k @ k, np.eye(3) + b * k + c * k @ k


def _advance(rot, vel, w, a, d):
    """The held sample (w, a) over d seconds from (rot, vel): exact for a constant body rate."""
    e, jl = _exp_and_jl(w * d)
    return rot @ e, vel + rot @ jl @ a * d


def integrated(t, w, a, bounds):
    """(ΔR (B-1, 3, 3), Δv (B-1, 3)) between consecutive ``bounds`` (inside [t[0], t[-1]]) of
    held samples, Δv in the frame at the window's start (gravity not removed)."""
    states, rot, vel, b = [], np.eye(3), np.zeros(3), 0
    for k in range(t.size - 1):
        while b < len(bounds) and bounds[b] < t[k + 1] - 1e-12:
            states.append(_advance(rot, vel, w[k], a[k], bounds[b] - t[k]))
            b += 1
        rot, vel = _advance(rot, vel, w[k], a[k], t[k + 1] - t[k])
    while b < len(bounds):  # a bound at the last sample
        states.append((rot, vel))
        b += 1
    pairs = list(zip(states[:-1], states[1:], strict=True))
    d_rot = np.stack([r0.T @ r1 for (r0, _), (r1, _) in pairs])
    d_vel = np.stack([r0.T @ (v1 - v0) for (r0, v0), (_, v1) in pairs])
    return d_rot, d_vel


def errors(a, b):
    """Largest rotation angle (rad) and velocity difference (m/s) between two integrations."""
    ang = Rotation.from_matrix(np.einsum("nji,njk->nik", a[0], b[0])).magnitude()
    return float(ang.max()), float(np.linalg.norm(a[1] - b[1], axis=-1).max())


def point_samples(rate, jitter=0.0, seed=0):
    t = np.arange(SECONDS * rate + 1) / rate
    if jitter:
        t = t + np.random.default_rng(seed).uniform(-jitter, jitter, t.size) / rate
    return (t, *motion(t))


BOUNDS = np.arange(SECONDS, dtype=np.float64)  # 1 s windows [0, 1), ..., [8, 9)


@pytest.fixture(scope="module")
def truth():
    """The 1 kHz truth (the rate at each interval's midpoint) and its 1 s integrals."""
    t = np.arange(SECONDS * TRUTH_HZ + 1) / TRUTH_HZ
    w, a = motion(t + 0.5 / TRUTH_HZ)
    return (t, w, a), integrated(t, w, a, BOUNDS)


def test_200_to_100_hz_keeps_the_integrals_and_beats_sampling_at_100_hz(truth):
    _, ref = truth
    src = point_samples(200)
    out = rs.resample_imu(*src, 100)
    np.testing.assert_allclose(out[0], np.arange(SECONDS * 100 + 1) / 100, atol=1e-12)
    got, of_src = integrated(*out, BOUNDS), integrated(*src, BOUNDS)
    rot, vel = errors(got, of_src)
    assert rot < ROT_TOL and vel < VEL_TOL
    rot_src, vel_src = errors(of_src, ref)
    rot_got, vel_got = errors(got, ref)
    assert rot_got < rot_src + ROT_TOL and vel_got < vel_src + VEL_TOL
    rot_100, vel_100 = errors(integrated(*point_samples(100), BOUNDS), ref)
    assert rot_got < 0.6 * rot_100 and vel_got < 0.6 * vel_100  # 100 Hz samples drift twice
    # every 2nd sample (no low-pass) integrates like the 100 Hz samples, not like its input
    t, w, a = src
    assert errors(integrated(t[::2], w[::2], a[::2], BOUNDS), ref)[0] > 0.9 * rot_100


def test_an_integrating_200_hz_imu_resampled_is_the_integrating_100_hz_imu(truth):
    (t, w, a), ref = truth

    def integrating(rate):  # each sample the mean of the truth over its interval
        f = TRUTH_HZ // rate
        m = (t.size - 1) // f
        mean = [np.concatenate([x[: m * f].reshape(m, f, 3).mean(1), x[-1:]]) for x in (w, a)]
        return (np.arange(m + 1) / rate, *mean)

    src, at_100 = integrating(200), integrating(100)
    out = rs.resample_imu(*src, 100)
    for got, want in zip(out, at_100, strict=True):
        np.testing.assert_allclose(got[:-1], want[:-1], rtol=0, atol=1e-10)
    rot, vel = errors(integrated(*out, BOUNDS), ref)
    assert rot < ROT_TOL and vel < VEL_TOL  # the 100 Hz IMU's own coning and sculling


def test_upsampling_50_to_100_hz_keeps_the_integrals(truth):
    src = point_samples(50)
    out = rs.resample_imu(*src, 100)
    assert out[0].size == SECONDS * 100 + 1
    rot, vel = errors(integrated(*out, BOUNDS), integrated(*src, BOUNDS))
    assert rot < 1e-10 and vel < 1e-10
    np.testing.assert_allclose(out[1][:-1:2], src[1][:-1], atol=1e-12)  # the held values


def test_jittered_clock_is_integrated_as_it_is():
    src = point_samples(200, jitter=0.1, seed=1)
    out = rs.resample_imu(*src, 100)
    assert out[0][0] == src[0][0] and np.allclose(np.diff(out[0]), 0.01, atol=1e-12)
    bounds = out[0][::100]  # whole new intervals, 1 s each
    rot, vel = errors(integrated(*out, bounds), integrated(*src, bounds))
    assert rot < ROT_TOL and vel < VEL_TOL
    # the linear integrals to rounding
    for x, y in ((out[1], src[1]), (out[2], src[2])):
        got = (x[:-1] * np.diff(out[0])[:, None]).sum(0)
        cut = out[0][-1]
        d = np.clip(np.minimum(src[0][1:], cut) - src[0][:-1], 0, None)
        np.testing.assert_allclose(got, (y[:-1] * d[:, None]).sum(0), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("freq", [2.0, 30.0, 70.0])
def test_the_low_pass_is_the_mean_over_the_new_interval(freq):
    """A sinusoid sampled at 200 Hz, resampled to 100 Hz: its amplitude there is cos(π f /
    200) (the mean of two samples), at f or aliased to 100 - f; taking every 2nd sample keeps
    the full amplitude."""
    t = np.arange(2001) / 200
    x = np.cos(2 * np.pi * freq * t)[:, None] * np.ones(3)
    out = rs.resample_imu(t, x, x, 100)[1][:-1, 0]
    seen = freq if freq < 50 else 100 - freq
    spec = np.abs(np.fft.rfft(out)) * 2 / out.size
    amp = spec[int(round(seen * out.size / 100))]
    np.testing.assert_allclose(amp, abs(np.cos(np.pi * freq / 200)), rtol=2e-3)
    assert abs(np.cos(np.pi * 70 / 200)) < 0.46


def test_truth_is_interpolated_by_slerp_and_lines():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.004, 0.006, 50))
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (50, 3)), 0))
    pos, vel = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    new_t = np.linspace(t[0], t[-1], 33)
    r, p, v = rs.interpolate_truth(t, rot.as_matrix(), pos, new_t, vel)
    np.testing.assert_allclose(r, Slerp(t, rot)(new_t).as_matrix(), atol=1e-12)
    for got, x in ((p, pos), (v, vel)):
        np.testing.assert_allclose(got, np.stack([np.interp(new_t, t, x[:, c])
                                                  for c in range(3)], -1), atol=1e-12)


def test_bad_inputs_are_one_clear_error():
    t, w, a = point_samples(200)
    with pytest.raises(rs.ResampleError, match="M >= 2"):
        rs.resample_imu(t[:1], w[:1], a[:1], 100)
    bad = t.copy()
    bad[7] = bad[6]
    with pytest.raises(rs.ResampleError, match="increasing \\(at sample 7\\)"):
        rs.resample_imu(bad, w, a, 100)
    with pytest.raises(rs.ResampleError, match="rate must be > 0"):
        rs.resample_imu(t, w, a, 0.0)
    with pytest.raises(rs.ResampleError, match="shorter than one interval"):
        rs.resample_imu(t[:3], w[:3], a[:3], 50)
    with pytest.raises(rs.ResampleError, match="gyro has"):
        rs.resample_imu(t, w[:-1], a, 100)
    assert rs.needs_resampling(200.0, 100.0) and not rs.needs_resampling(100.5, 100.0)


# ------------------------------------------------------------------ the predictor at a rate


@pytest.mark.slow  # runs the trained model (compiles it)
def test_the_predictor_resamples_a_200_hz_recording_to_its_100_hz(trained_accurate, data_cache,
                                                                  caplog):
    """The 100 Hz test sequence upsampled to 200 Hz (every sample held twice) and given to the
    100 Hz model is averaged back to the 100 Hz samples: the same trajectory and truth."""
    from helpers import tiny_train_config

    from pidio_jax import data
    from pidio_jax.predictor import RecordingError, load_predictor

    seq = data.load_splits(tiny_train_config(cache_dir=data_cache).data)["test"][0]
    p = load_predictor(trained_accurate[0])
    assert p.rate_hz == 100
    t = np.arange(2 * (seq.t.size - 1) + 1) / 200 + seq.t[0]
    up = type(seq)(name=seq.name, t=t, gyro=np.repeat(seq.gyro, 2, 0)[:-1],
                   acc=np.repeat(seq.acc, 2, 0)[:-1], rot=np.repeat(seq.rot, 2, 0)[:-1],
                   pos=np.repeat(seq.pos, 2, 0)[:-1], vel=None, meta=dict(seq.meta))
    with caplog.at_level("INFO"):
        (back,), (same,) = p.to_model_rate([up], name="rec"), p.to_model_rate([seq])
    assert same is seq
    lines = [r.getMessage() for r in caplog.records if "resampled" in r.getMessage()]
    assert lines == ["rec: resampled 1 of 1 part(s) from 200 Hz to the model's 100 Hz (the mean "
                     "over each new interval, pidio_jax.resample)"]
    np.testing.assert_allclose(back.t, seq.t, atol=1e-9)
    np.testing.assert_allclose(back.gyro[:-1], seq.gyro[:-1], atol=1e-12)
    np.testing.assert_allclose(back.pos, seq.pos, atol=1e-12)  # the truth at the new times
    times, poses = p.trajectory(back.t, back.gyro, back.acc, check_inputs=False)
    ref_t, ref = p.trajectory(seq.t, seq.gyro, seq.acc, check_inputs=False)
    np.testing.assert_allclose(poses, ref, atol=1e-5)
    np.testing.assert_allclose(times, ref_t, atol=1e-9)
    with pytest.raises(RecordingError, match="sampled at 200 Hz but the model was trained at "
                                             "100 Hz"):
        p.to_model_rate([up], resample=False)


def test_rates_text_names_one_rate_or_the_range():
    """The log lines' rates: one rate when the recordings agree within 1 %, else the range."""
    assert rs.rates_text([200.0, 200.5, 199.9]) == "199.9 Hz"
    assert rs.rates_text([199.0, 250.0]) == "199 to 250 Hz"
