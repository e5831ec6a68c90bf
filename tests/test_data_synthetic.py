"""Synthetic domains: determinism, statistics bands, consistency with the exact truth."""

import numpy as np
import pytest

from pidio_jax import lie
from pidio_jax.data import diagnostics, motion, sensors
from pidio_jax.data import synthetic as S


def test_deterministic_and_seed_dependent():
    a = S.generate_domain("driving", size=0.02, seed=3)
    b = S.generate_domain("driving", size=0.02, seed=3)
    c = S.generate_domain("driving", size=0.02, seed=4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.acc, y.acc)
        np.testing.assert_array_equal(x.pos, y.pos)
    assert not np.allclose(a[0].acc, c[0].acc)
    assert [s.name for s in a] == [s.name for s in c]


def test_layout_sizes_match_paper_splits():
    for dom, n, train, test in (("driving", 10, 1730, 500), ("handheld", 24, 7000, 1800)):
        lay = S.domain_layout(dom)
        assert len(lay) == n
        tr = sum(d for _, d, s in lay if s == "train")
        te = sum(d for _, d, s in lay if s == "test")
        assert abs(tr - train) < 0.01 * train and abs(te - test) < 0.02 * test


# Medium size (a quarter of the full durations: 560 s driving, 2200 s handheld, every sequence)
# takes ~6 s; the bands were also checked on the full size (see the report of describe_data).
@pytest.fixture(scope="module")
def medium():
    return {d: S.generate_domain(d, size="medium", seed=0) for d in ("driving", "handheld")}


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_driving_statistics_in_band(medium):
    st = diagnostics.domain_statistics(medium["driving"])
    assert 2.25 < st["dyn_acc"]["p90"] < 2.75  # paper's Fig. 2: ~2.5 m/s^2 (KITTI)
    assert 3.0 < st["dyn_acc"]["max"] < 6.0
    assert st["speed"]["max"] <= 26.0 and st["speed"]["p10"] < 0.5  # stops
    assert st["speed"]["p90"] > 15.0
    assert 0.35 < st["yaw_rate"]["max"] < 0.65
    for s in medium["driving"]:
        a_long = np.einsum("ni,ni->n", np.gradient(s.vel, s.t, axis=0), s.rot[:, :, 0])
        assert np.abs(a_long).max() < 4.0


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_handheld_statistics_in_band(medium):
    st = diagnostics.domain_statistics(medium["handheld"])
    assert 1.125 < st["dyn_acc"]["p90"] < 1.375  # paper's Fig. 2: ~1.25 m/s^2 (OxIOD)
    assert st["speed"]["p90"] < 2.0 and st["speed"]["p10"] < 0.7
    # step oscillation at OxIOD's 1.37-1.46 Hz: dominant frequency of the true vertical
    # acceleration (plain periodogram, independent of pidio_jax.data.spectra)
    s = medium["handheld"][0]
    az = np.gradient(s.vel[:, 2], s.t)
    spec = np.abs(np.fft.rfft(az - az.mean()))
    f = np.fft.rfftfreq(az.size, 0.01)
    assert 1.25 < f[np.argmax(spec)] < 1.6


# Measured on the real 100 Hz data (KITTI raw, OxIOD) (Welch, 1024-sample segments, mean removed,
# summed over axes), restated here so that the tests do not depend on spectra.REAL_RANGES.
REAL_KITTI = {"acc_rms_10_inf": (0.13, 0.15), "gyro_rms_10_inf": (0.004, 0.004)}
REAL_OXIOD = {
    "acc_rms_0.5_5": (1.2, 1.4), "acc_rms_5_15": (0.40, 0.43), "acc_rms_15_inf": (0.06, 0.09),
    "gyro_rms_0.5_5": (0.36, 0.48), "gyro_rms_5_15": (0.21, 0.21),
    "gyro_rms_15_inf": (0.017, 0.017),
}


@pytest.fixture(scope="module")
def test_split_stats():
    """Spectral statistics of each full-size test sequence of both domains (~8 s)."""
    from pidio_jax.data import spectra

    out = {}
    for dom in ("driving", "handheld"):
        seqs = [S.simulate_sequence(dom, d, seed=0, index=i, name=n)
                for i, (n, d, split) in enumerate(S.domain_layout(dom)) if split == "test"]
        out[dom] = [spectra.imu_spectral_statistics(s) for s in seqs]
    return out


def _within_30_percent(stats, ranges):
    return {(k, round(st[k], 4)) for st in stats for k, (lo, hi) in ranges.items()
            if not 0.7 * lo <= st[k] <= 1.3 * hi}


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_driving_spectrum_matches_kitti(test_split_stats):
    from pidio_jax.data import spectra

    stats = test_split_stats["driving"]
    assert len(stats) == 3
    assert _within_30_percent(stats, REAL_KITTI) == set()
    # broadband above 5 Hz (KITTI: highest bin 4-18x the median; target <= 30), no narrow
    # line such as a wheel-rotation line would make
    for st in stats:
        assert st["acc_peak_to_median_5"] <= 30 and st["gyro_peak_to_median_5"] <= 30
    assert spectra.REAL_RANGES["driving"]["acc_rms_10_inf"] == REAL_KITTI["acc_rms_10_inf"]


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_handheld_spectrum_matches_oxiod(test_split_stats):
    from pidio_jax.data import spectra

    stats = test_split_stats["handheld"]
    assert len(stats) == 7
    assert _within_30_percent(stats, REAL_OXIOD) == set()
    for st in stats:
        # gait peaks within 0.15 Hz of OxIOD's: steps in the accelerometer, strides in the gyro
        assert 1.37 - 0.15 <= st["acc_peak_hz"] <= 1.46 + 0.15
        assert 0.68 - 0.15 <= st["gyro_peak_hz"] <= 0.78 + 0.15
        assert 0.75 <= st["speed_median"] <= 0.90
    typical = np.median([st["speed_median"] for st in stats])
    assert 0.78 <= typical <= 0.87  # the middle test sequence walks at OxIOD's median speeds
    assert spectra.REAL_RANGES["handheld"]["acc_rms_5_15"] == REAL_OXIOD["acc_rms_5_15"]


def test_internal_rate_integration_reproduces_truth():
    seq, traj = S.simulate_sequence("driving", 20.0, seed=1, return_internal=True)
    rot, vel, pos = S.integrate_exact(
        traj.rot[0], traj.vel[0], traj.pos[0], traj.gyro, traj.acc, traj.dt
    )
    assert np.abs(rot - traj.rot).max() < 1e-9
    assert np.abs(vel - traj.vel).max() < 1e-8
    assert np.abs(pos - traj.pos).max() < 1e-6
    np.testing.assert_allclose(seq.pos, traj.pos[::10][: len(seq)], atol=0)
    # independent check of one sub-step by the 5x5 matrix exponential
    from scipy.linalg import expm

    j = 12345
    wx, wy, wz = traj.gyro[j]
    m = np.zeros((5, 5))
    m[:3, :3] = [[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]
    m[:3, 3] = traj.acc[j]
    m[3, 4] = 1.0
    e = expm(m * traj.dt)
    r0, v0, p0 = traj.rot[j], traj.vel[j], traj.pos[j]
    g = motion.G_WORLD
    np.testing.assert_allclose(r0 @ e[:3, :3], traj.rot[j + 1], atol=1e-12)
    np.testing.assert_allclose(v0 + g * traj.dt + r0 @ e[:3, 3], traj.vel[j + 1], atol=1e-10)
    p1 = p0 + v0 * traj.dt + 0.5 * g * traj.dt**2 + r0 @ e[:3, 4]
    np.testing.assert_allclose(p1, traj.pos[j + 1], atol=1e-10)


def _integrate_100hz(gyro, acc, dt, r0, v0, p0, accurate):
    """Numpy strapdown at 100 Hz, constant body inputs (accurate) or Forster's update."""
    r, v, p = r0.copy(), v0.copy(), p0.copy()
    g = motion.G_WORLD
    phi = np.asarray(gyro) * dt  # the Lie maps in one batched call each, not per sample
    exp, jac, lam = lie.so3_exp_f64(phi), lie.so3_left_jacobian_f64(phi), lie.so3_lambda_f64(phi)
    for k, a in enumerate(acc):
        if accurate:
            dv = r @ (jac[k] @ a) * dt
            dp = r @ (lam[k] @ a) * dt * dt
        else:
            dv = r @ a * dt
            dp = 0.5 * r @ a * dt * dt
        p = p + v * dt + 0.5 * g * dt * dt + dp
        v = v + g * dt + dv
        r = r @ exp[k]
    return r, v, p


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_noise_free_100hz_accurate_closer_than_forster():
    seq, traj = S.simulate_sequence("driving", 30.0, seed=2, return_internal=True)
    gc, ac = seq.meta["gyro_clean"], seq.meta["acc_clean"]
    h, sub = 0.01, int(round(0.01 / traj.dt))  # 100 Hz samples = every 10th 1 ms sub-step
    err_acc, err_for, first_order = [], [], []
    for s in range(0, len(seq) - 201, 200):
        e = s + 200
        ends = [
            _integrate_100hz(gc[s:e], ac[s:e], h, seq.rot[s], seq.vel[s], seq.pos[s], acc_)
            for acc_ in (True, False)
        ]
        err_acc.append(np.linalg.norm(ends[0][2] - seq.pos[e]))
        err_for.append(np.linalg.norm(ends[1][2] - seq.pos[e]))
        # Leading error of holding the left sample over each interval (the 100 Hz IMU is point
        # sampled): dp ~ h/2 * integral of (a_w(t) - a_w(t_s)) dt = h/2 |v_e - v_s - a_w(t_s) T|
        a_w0 = seq.rot[s] @ ac[s] + motion.G_WORLD
        first_order.append(0.5 * h * np.linalg.norm(seq.vel[e] - seq.vel[s] - a_w0 * 200 * h))
    assert np.mean(err_acc) < np.mean(err_for)
    # Neither assumption holds exactly between 100 Hz samples: the accurate method's error is the
    # sampling error of the inputs, not an integration error. Fed the 1 ms inputs the truth was
    # generated with (constant in the body frame over each sub-step), the same integrator is
    # exact to rounding; at 100 Hz its error matches the first-order sampling estimate.
    for s in (600, 2000):
        a, b = s * sub, (s + 200) * sub
        end = _integrate_100hz(traj.gyro[a:b], traj.acc[a:b], traj.dt, traj.rot[a], traj.vel[a],
                               traj.pos[a], True)
        assert np.linalg.norm(end[2] - seq.pos[s + 200]) < 1e-9
        assert err_acc[s // 200] > 1e-3  # these windows move: the 100 Hz error is 1e6 x larger
    assert 0.5 < np.mean(err_acc) / np.mean(first_order) < 2.0


def test_noise_model_statistics():
    n = 200000
    noise = sensors.SensorNoise(gyro_noise_density=1e-3, acc_noise_density=2e-2,
                                gyro_bias_sigma=0.0, acc_bias_sigma=0.0, gyro_bias_rw=0.0,
                                acc_bias_rw=0.0)
    zeros = np.zeros((n, 3))
    g, a, b = sensors.apply_sensor_noise(zeros, zeros, 0.01, noise, np.random.default_rng(0))
    np.testing.assert_allclose(g.std(0), 1e-3 / np.sqrt(0.01), rtol=0.02)
    np.testing.assert_allclose(a.std(0), 2e-2 / np.sqrt(0.01), rtol=0.02)
    noise = sensors.SensorNoise(acc_bias_rw=1e-2)
    _, a, b = sensors.apply_sensor_noise(zeros, zeros, 0.01, noise, np.random.default_rng(1))
    inc = np.diff(b["acc_bias"], axis=0)
    np.testing.assert_allclose(inc.std(0), 1e-2 * np.sqrt(0.01), rtol=0.02)


def test_generation_cache_roundtrip_and_corruption(tmp_path):
    a = S.generate_domain("handheld", size=0.01, seed=5, cache_dir=str(tmp_path))
    files = list(tmp_path.glob("synthetic_handheld_*.npz"))
    assert len(files) == 1
    b = S.generate_domain("handheld", size=0.01, seed=5, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(a[3].rot, b[3].rot)
    assert b[3].meta["split"] == a[3].meta["split"]
    files[0].write_bytes(files[0].read_bytes()[:1000])  # partial file
    c = S.generate_domain("handheld", size=0.01, seed=5, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(a[3].acc, c[3].acc)
    assert len(files[0].read_bytes()) > 1000  # rebuilt
