"""Welch PSD and spectral statistics against analytic and independent (scipy) references."""

import numpy as np
import pytest

from pidio_jax.data import spectra as P

FS = 100.0


def test_sinusoid_rms_and_peak_frequency():
    # A = 0.7 at 1.4 Hz on a 3 Hz-spaced second line; rms of a sinusoid is A / sqrt(2)
    t = np.arange(60000) / FS
    x = 0.7 * np.sin(2 * np.pi * 1.4 * t + 0.3) + 0.2 * np.sin(2 * np.pi * 7.3 * t)
    f, p = P.welch_psd(x, FS, 1024)
    assert f[1] == pytest.approx(FS / 1024)
    assert P.peak_frequency(f, p, 0.5, 5.0) == pytest.approx(1.4, abs=FS / 1024 / 2)
    assert P.peak_frequency(f, p, 5.0, 15.0) == pytest.approx(7.3, abs=FS / 1024 / 2)
    # the Hann window spreads a line over +-2 bins: bands a few bins wide hold all its power
    assert P.band_rms(f, p, 0.5, 5.0) == pytest.approx(0.7 / np.sqrt(2), rel=2e-3)
    assert P.band_rms(f, p, 5.0, 15.0) == pytest.approx(0.2 / np.sqrt(2), rel=2e-3)
    # a line far from any broadband floor: the peak is many times the median level
    assert P.peak_to_median(f, p + 1e-6, 5.0) > 1e3


def test_white_noise_level_and_parseval():
    rng = np.random.default_rng(0)
    sigma = 0.3
    x = rng.normal(0.0, sigma, (200000, 3))
    f, p = P.welch_psd(x, FS, 512)
    assert p.shape == (257, 3)
    level = 2 * sigma**2 / FS  # one-sided density of white noise
    np.testing.assert_allclose(p[1:-1].mean(0), level, rtol=0.01)
    # flat: the peak-to-median ratio of ~390 segments averaged is close to 1
    assert 1.0 < P.peak_to_median(f, p[:, 0], 5.0) < 1.5
    # Parseval: the PSD integrates to the variance, in total and split into bands
    np.testing.assert_allclose(P.band_rms(f, p, 0.0), x.std(0), rtol=0.01)
    np.testing.assert_allclose(P.band_rms(f, p, 10.0), sigma * np.sqrt(40 / 50), rtol=0.02)


def test_matches_scipy_welch():
    signal = pytest.importorskip("scipy.signal")
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=(5000, 2)), axis=0) + rng.normal(size=(5000, 2))
    for nperseg in (512, 1024, 333):
        f, p = P.welch_psd(x, FS, nperseg)
        fr, pr = signal.welch(x, FS, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
                              detrend="constant", scaling="density", axis=0)
        np.testing.assert_allclose(f, fr)
        np.testing.assert_allclose(p, pr, rtol=1e-10, atol=1e-14 * pr.max())


def test_imu_statistics_of_a_known_sequence():
    from pidio_jax.data.types import ImuSequence

    rng = np.random.default_rng(2)
    n = 40000
    t = np.arange(n) / FS
    acc = rng.normal(0.0, 0.05, (n, 3))
    acc[:, 2] += 9.81 + 1.0 * np.sin(2 * np.pi * 1.42 * t)  # gravity (removed) and steps
    gyro = rng.normal(0.0, 0.01, (n, 3))
    gyro[:, 0] += 0.5 * np.sin(2 * np.pi * 0.71 * t)  # strides
    vel = np.zeros((n, 3))
    vel[:, 0] = 0.8 + 0.1 * np.sin(2 * np.pi * 1.42 * t)
    seq = ImuSequence("x", t, gyro, acc, np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), vel,
                      {"rate_hz": FS})
    st = P.imu_spectral_statistics(seq)
    assert st["acc_peak_hz"] == pytest.approx(1.42, abs=0.05)
    assert st["gyro_peak_hz"] == pytest.approx(0.71, abs=0.05)
    # white noise of 0.05 per axis over 3 axes: rms in a band of width B is 0.05 sqrt(3 B / 50)
    assert st["acc_rms_15_inf"] == pytest.approx(0.05 * np.sqrt(3 * 35 / 50), rel=0.03)
    assert st["acc_rms_10_inf"] == pytest.approx(0.05 * np.sqrt(3 * 40 / 50), rel=0.03)
    assert st["acc_rms_0.5_5"] == pytest.approx(np.hypot(1 / np.sqrt(2), 0.05 * np.sqrt(0.27)),
                                                rel=0.01)
    assert st["gyro_rms_5_15"] == pytest.approx(0.01 * np.sqrt(3 * 10 / 50), rel=0.03)
    assert st["speed_median"] == pytest.approx(0.8, abs=0.01)


def test_target_ranges():
    assert P.target_range("handheld", "acc_rms_5_15") == pytest.approx((0.28, 0.559))
    assert P.target_range("handheld", "gyro_peak_hz") == pytest.approx((0.53, 0.93))
    assert P.target_range("driving", "acc_peak_to_median_5") == (0.0, 30.0)
    assert P.target_range("handheld", "speed_median") == (0.78, 0.87)


def test_band_edges_half_open():
    # 1 Hz bins of unit density: [5, 15) holds 10 bins, [15, inf) the 36 bins 15 ... 50 (Nyquist)
    f = np.arange(51.0)
    psd = np.ones(51)
    assert P.band_rms(f, psd, 5.0, 15.0) == pytest.approx(np.sqrt(10))
    assert P.band_rms(f, psd, 15.0) == pytest.approx(6.0)
    psd[14], psd[15] = 50.0, 100.0
    assert P.peak_frequency(f, psd, 5.0, 15.0) == 14.0 and P.peak_frequency(f, psd, 15, 20) == 15
