"""Spectral statistics of IMU sequences (Welch PSD, band rms, gait peaks), numpy only.

The synthetic domains (:mod:`pidio_jax.data.synthetic`) are calibrated against the statistics
of real 100 Hz data listed in :data:`REAL_RANGES`, measured with this module:
Welch power spectral density with 1024-sample
segments (10.24 s at 100 Hz, 0.098 Hz resolution), a Hann window, 50 % overlap, each segment's
mean removed, one-sided density, summed over the three axes; a band rms is the square root of
the PSD integrated over the band.

Conventions:
  * ``welch_psd`` returns a one-sided density in (unit)^2/Hz whose integral over
    ``[0, fs/2]`` is the window-weighted mean square of the (segment-mean-removed) signal, so
    white noise of variance sigma^2 has the flat level ``2 sigma^2 / fs`` and a sinusoid of
    amplitude A integrates to ``A^2 / 2`` (its rms squared).
  * Bands are half open, ``lo <= f < hi``; ``hi = inf`` includes the Nyquist bin.
"""

from __future__ import annotations

import types

import numpy as np

#: Bands (Hz) of the handheld band rms, as measured on OxIOD.
HANDHELD_BANDS = ((0.5, 5.0), (5.0, 15.0), (15.0, np.inf))
#: Segment length of :func:`imu_spectral_statistics` (10.24 s at 100 Hz).
NPERSEG = 1024
#: Band (Hz) searched for the gait peaks (step in the accelerometer, stride in the gyro).
GAIT_BAND = (0.5, 5.0)
#: Frequency (Hz) above which the peak-to-median ratio of the driving spectra is taken.
BROADBAND_FROM_HZ = 5.0

# Real-sensor statistics, (low, high) over the measured sequences (equal bounds: one value
# stated). Measured on real 100 Hz data with the method of this module:
#   KITTI OXTS IMU (two drives) and OxIOD handheld (four sequences).
# Keys are those of :func:`imu_spectral_statistics`; units m/s^2, rad/s, Hz, m/s.
REAL_RANGES = types.MappingProxyType({
    "driving": {
        "acc_rms_10_inf": (0.13, 0.15),
        "gyro_rms_10_inf": (0.004, 0.004),
        "acc_peak_to_median_5": (4.0, 18.0),
        "gyro_peak_to_median_5": (4.0, 18.0),
    },
    "handheld": {
        "acc_rms_0.5_5": (1.2, 1.4),
        "acc_rms_5_15": (0.40, 0.43),
        "acc_rms_15_inf": (0.06, 0.09),
        "gyro_rms_0.5_5": (0.36, 0.48),
        "gyro_rms_5_15": (0.21, 0.21),
        "gyro_rms_15_inf": (0.017, 0.017),
        "acc_peak_hz": (1.37, 1.46),
        "gyro_peak_hz": (0.68, 0.78),
        "speed_median": (0.78, 0.87),
    },
})

#: The calibration targets: band rms within +-30 % of the real range, driving
#: peak-to-median above 5 Hz at most 30, gait peaks within 0.15 Hz, speed median in range.
RMS_TOLERANCE = 0.30
PEAK_TO_MEDIAN_MAX = 30.0
PEAK_HZ_TOLERANCE = 0.15


def target_range(domain: str, key: str) -> tuple[float, float]:
    """The accepted (low, high) of statistic ``key`` of ``domain``: the real range widened by
    the calibration tolerance (``*_rms_*``: +-30 %; ``*_peak_hz``: +-0.15 Hz;
    ``*_peak_to_median_5``: (0, 30]; ``speed_median``: the real range itself)."""
    lo, hi = REAL_RANGES[domain][key]
    if "_rms_" in key:
        return lo * (1 - RMS_TOLERANCE), hi * (1 + RMS_TOLERANCE)
    if key.endswith("_peak_hz"):
        return lo - PEAK_HZ_TOLERANCE, hi + PEAK_HZ_TOLERANCE
    if "peak_to_median" in key:
        return 0.0, PEAK_TO_MEDIAN_MAX
    return lo, hi


def welch_psd(x: np.ndarray, fs: float, nperseg: int = NPERSEG) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch power spectral density (Hann window, 50 % overlap, per-segment mean
    removed), averaged over segments.

    Args:
      x: (N,) or (N, C) samples (C channels, transformed independently).
      fs: sample rate, Hz.
      nperseg: segment length; a shorter signal uses one segment of its own length.

    Returns:
      f: (nperseg // 2 + 1,) frequencies, Hz (``k fs / nperseg``).
      psd: (F,) or (F, C) density, (unit of x)^2 / Hz.
    """
    x = np.asarray(x, np.float64)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    n = x.shape[0]
    nperseg = int(min(nperseg, n))
    if nperseg < 2:
        raise ValueError(f"welch_psd needs at least 2 samples, got {n}")
    step = nperseg - nperseg // 2
    starts = np.arange(0, n - nperseg + 1, step)
    # periodic Hann window (as scipy.signal.get_window('hann')): w_k = sin^2(pi k / nperseg)
    w = np.sin(np.pi * np.arange(nperseg) / nperseg) ** 2
    seg = x[starts[:, None] + np.arange(nperseg)[None]]  # (S, nperseg, C)
    seg = seg - seg.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(seg * w[None, :, None], axis=1)
    p = (np.abs(spec) ** 2).mean(axis=0) / (fs * np.sum(w * w))  # (F, C) two-sided
    p[1:] *= 2.0  # fold negative frequencies ...
    if nperseg % 2 == 0:
        p[-1] /= 2.0  # ... except the Nyquist bin, which has no mirror
    f = np.arange(p.shape[0]) * fs / nperseg
    return f, (p[:, 0] if squeeze else p)


def band_rms(f: np.ndarray, psd: np.ndarray, lo: float, hi: float = np.inf) -> np.ndarray:
    """rms in the band ``lo <= f < hi`` (Hz): sqrt of the PSD summed over the band's bins times
    the bin width. ``psd`` (F,) or (F, C) gives a scalar or (C,)."""
    df = f[1] - f[0]
    sel = (f >= lo) & (f < hi)
    return np.sqrt(np.sum(psd[sel], axis=0) * df)


def peak_frequency(f: np.ndarray, psd: np.ndarray, lo: float, hi: float) -> float:
    """Frequency (Hz) of the largest PSD bin in ``lo <= f < hi``; ``psd`` (F,)."""
    sel = np.flatnonzero((f >= lo) & (f < hi))
    return float(f[sel[np.argmax(psd[sel])]])


def peak_to_median(f: np.ndarray, psd: np.ndarray, f_min: float) -> float:
    """Highest PSD bin over the median bin at ``f >= f_min`` (Hz): 1 for a flat spectrum,
    large for narrow lines. ``psd`` (F,)."""
    sel = f >= f_min
    return float(np.max(psd[sel]) / np.median(psd[sel]))


def imu_psd(seq, nperseg: int = NPERSEG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Welch PSDs of a sequence's measured IMU summed over axes.

    Args:
      seq: :class:`pidio_jax.data.ImuSequence` (``gyro``/``acc`` (N, 3), ``meta['rate_hz']``).

    Returns:
      f (F,) Hz, acc_psd (F,) (m/s^2)^2/Hz, gyro_psd (F,) (rad/s)^2/Hz.
    """
    fs = float(seq.meta.get("rate_hz", 1.0 / np.median(np.diff(seq.t))))
    f, pa = welch_psd(seq.acc, fs, nperseg)
    _, pg = welch_psd(seq.gyro, fs, nperseg)
    return f, pa.sum(axis=1), pg.sum(axis=1)


def _key_band(lo, hi):
    def s(x):
        return "inf" if np.isinf(x) else f"{x:g}"

    return f"{s(lo)}_{s(hi)}"


def imu_spectral_statistics(seq, nperseg: int = NPERSEG) -> dict[str, float]:
    """The calibration statistics of one sequence (keys as in :data:`REAL_RANGES`).

    Returns a dict with, for ``s`` in (acc, gyro) (PSDs summed over axes, :func:`imu_psd`):

    - ``s_rms_<lo>_<hi>``: band rms (m/s^2 or rad/s) for the bands 0.5-5, 5-15, 15-inf and
      10-inf Hz;
    - ``s_peak_hz``: frequency of the highest PSD bin in 0.5-5 Hz (the step frequency in the
      accelerometer of a walker, the stride frequency in the gyro);
    - ``s_peak_to_median_5``: highest over median PSD bin above 5 Hz;

    and ``speed_median`` (m/s): median of the ground-truth speed ||v|| (from the positions by
    central differences when the sequence has no velocity).
    """
    f, pa, pg = imu_psd(seq, nperseg)
    out = {}
    for name, p in (("acc", pa), ("gyro", pg)):
        for lo, hi in (*HANDHELD_BANDS, (10.0, np.inf)):
            out[f"{name}_rms_{_key_band(lo, hi)}"] = float(band_rms(f, p, lo, hi))
        out[f"{name}_peak_hz"] = peak_frequency(f, p, *GAIT_BAND)
        out[f"{name}_peak_to_median_5"] = peak_to_median(f, p, BROADBAND_FROM_HZ)
    vel = seq.vel if seq.vel is not None else np.gradient(seq.pos, seq.t, axis=0)
    out["speed_median"] = float(np.median(np.linalg.norm(vel, axis=-1)))
    return out


def summarize(stats: list[dict[str, float]]) -> dict[str, tuple[float, float]]:
    """(min, max) of each statistic over a list of :func:`imu_spectral_statistics` dicts."""
    return {k: (min(s[k] for s in stats), max(s[k] for s in stats)) for k in stats[0]}
