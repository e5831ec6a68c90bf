"""IMU recordings resampled to another rate, the integrated rotation and velocity kept.

The library integrates IMU samples as held over their intervals: sample k (``gyro[k]``,
``acc[k]``) acts from ``t[k]`` to ``t[k + 1]`` (:func:`pidio_jax.preintegrate`). A
resampled recording at ``rate_hz`` has samples at ``T_j = t[0] + j / rate_hz``; sample j is the
mean of the held input over its interval ``[T_j, T_j+1)``:

    x_new[j] = (F(T_j+1) - F(T_j)) / (T_j+1 - T_j),   F(t) = integral from t[0] to t of x,

with ``F`` exact for the held samples (piecewise linear between the input times, so any
clock jitter is integrated as it is). This is the output of an integrating IMU (delta angle,
delta velocity) at the new rate, and

- it preserves the integrals: the sum of ``gyro_new * dT`` over any span of whole new
  intervals equals the input's integral over that span (to float64 rounding), the same for
  ``acc``; the integrated rotation and velocity change only by the second-order terms
  (coning and sculling: the rotation within an interval that one mean sample no longer
  resolves);
- it is the anti-aliasing filter of the decimation: a moving average over the new interval,
  gain ``|sinc(f / rate_hz)|`` (1 at DC, -3.9 dB at the new Nyquist frequency, 0 at
  multiples of ``rate_hz``), where taking every n-th sample would fold vibrations above the
  new Nyquist frequency unattenuated onto low frequencies;
- it upsamples too (each new sample the held input value, or the mean of two across an
  input sample): no information is added, the integrals are kept.

Tolerance (``tests/test_resample.py``, against a 1 kHz truth of a smooth 3-D motion with
rates up to 1.5 rad/s and gravity in the specific force): over every 1 s window, the rotation
and velocity integrated from 200 Hz samples resampled to 100 Hz are within 5e-5 rad and 5e-4
m/s of those of the 200 Hz samples (measured 2.0e-5 rad, 1.7e-4 m/s: the coning and
sculling terms), so within that of the truth as the 200 Hz samples are, and closer to it than
100 Hz samples taken from the truth directly; an integrating 200 Hz IMU resampled to 100 Hz
gives the integrating 100 Hz IMU's samples to 1e-10; 50 Hz samples resampled to 100 Hz keep
their integrals to 1e-10.

The truth of a recording (rotation, position, velocity at each sample) is interpolated to the
new times: slerp for the rotation, linear for the position and velocity
(:func:`resample_sequence`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pidio_jax import lie
from pidio_jax.errors import UserError

__all__ = ["ResampleError", "resampled_times", "resample_imu", "resample_sequence",
           "interpolate_truth", "needs_resampling", "median_rate", "rates_text"]

#: Relative difference of two rates within which a recording is used as it is (the readers'
#: rate tolerance, :data:`pidio_jax.data.parsing.RATE_TOLERANCE`).
RATE_TOLERANCE = 0.01


class ResampleError(UserError, ValueError):
    """A recording cannot be resampled (too short, times not increasing, a bad rate)."""


def median_rate(t) -> float:
    """1 / the median sample interval of times ``t`` (M,) s, Hz (M >= 2)."""
    d = np.diff(np.asarray(t, np.float64))
    if d.size == 0:
        raise ResampleError("a rate needs at least 2 samples")
    return 1.0 / float(np.median(d))


def rates_text(rates) -> str:
    """The measured rates of resampled recordings as a log line says them: one rate ("200
    Hz") when they agree within :data:`RATE_TOLERANCE`, else their range ("199 to 250 Hz")."""
    lo, hi = min(rates), max(rates)
    return f"{lo:.4g} Hz" if hi - lo <= RATE_TOLERANCE * hi else f"{lo:.4g} to {hi:.4g} Hz"


def needs_resampling(rate_hz: float, model_rate_hz: float) -> bool:
    """Whether a recording at ``rate_hz`` is more than :data:`RATE_TOLERANCE` off
    ``model_rate_hz``."""
    return abs(rate_hz - model_rate_hz) > RATE_TOLERANCE * model_rate_hz


def resampled_times(t, rate_hz: float) -> np.ndarray:
    """The new sample times ``t[0] + j / rate_hz`` (J + 1,) s that lie within ``[t[0],
    t[-1]]`` (the input's integrated span)."""
    t = np.asarray(t, np.float64)
    span = float(t[-1] - t[0])
    count = int(np.floor(span * rate_hz * (1.0 + 1e-12))) + 1
    return t[0] + np.arange(count, dtype=np.float64) / float(rate_hz)


def _check(t, rate_hz: float, arrays: dict) -> np.ndarray:
    t = np.asarray(t, np.float64)
    if t.ndim != 1 or t.size < 2:
        raise ResampleError(f"resampling needs times t (M,) with M >= 2; got {t.shape}")
    for name, x in arrays.items():
        if np.shape(x)[:1] != t.shape:
            raise ResampleError(f"{name} has {np.shape(x)[:1]} samples, t has {t.size}")
    d = np.diff(t)
    if not np.all(np.isfinite(t)) or not (d > 0).all():
        k = int(np.flatnonzero(~(d > 0))[0]) + 1 if not (d > 0).all() else 0
        raise ResampleError(f"timestamps are not finite and increasing (at sample {k})")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ResampleError(f"the target rate must be > 0 Hz; got {rate_hz!r}")
    if float(t[-1] - t[0]) * rate_hz < 1.0:
        raise ResampleError(f"the recording ({float(t[-1] - t[0]):.4g} s) is shorter than one "
                            f"interval at {rate_hz:g} Hz")
    return t


def _held_means(t: np.ndarray, x: np.ndarray, new_t: np.ndarray) -> np.ndarray:
    """Means (J + 1, C) of the held samples ``x`` (M, C) over ``[new_t[j], new_t[j + 1])``;
    the last new sample (at or before ``t[-1]``, no interval after it inside the input) takes
    the held value at its time."""
    cum = np.concatenate([np.zeros((1, x.shape[1])),
                          np.cumsum(x[:-1] * np.diff(t)[:, None], axis=0)])  # F(t[k])
    f = np.stack([np.interp(new_t, t, cum[:, c]) for c in range(x.shape[1])], -1)
    out = np.empty((new_t.size, x.shape[1]))
    out[:-1] = np.diff(f, axis=0) / np.diff(new_t)[:, None]
    last = np.clip(np.searchsorted(t, new_t[-1], side="right") - 1, 0, t.size - 1)
    out[-1] = x[last]
    return out


def resample_imu(t, gyro, acc, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A recording's IMU samples at ``rate_hz`` (module docstring).

    Args:
      t: (M,) s, increasing; gyro: (M, 3) rad/s; acc: (M, 3) m/s^2 (sample k held over
        ``[t[k], t[k + 1])``).
      rate_hz: the new rate, Hz (lower or higher).

    Returns:
      ``(t_new (J + 1,), gyro_new (J + 1, 3), acc_new (J + 1, 3))`` float64, ``t_new`` from
      :func:`resampled_times`; sample j < J is the mean of the held input over ``[t_new[j],
      t_new[j + 1])``, the last the held input value at ``t_new[J]``.

    Raises:
      ResampleError: fewer than 2 samples, times not increasing, a rate <= 0, or a recording
        shorter than one new interval.
    """
    t = _check(t, rate_hz, {"gyro": gyro, "acc": acc})
    new_t = resampled_times(t, rate_hz)
    both = np.concatenate([np.asarray(gyro, np.float64).reshape(t.size, 3),
                           np.asarray(acc, np.float64).reshape(t.size, 3)], -1)
    out = _held_means(t, both, new_t)
    return new_t, out[:, :3], out[:, 3:]


def interpolate_truth(t, rot, pos, new_t, vel=None):
    """Truth at the times ``new_t`` (inside ``[t[0], t[-1]]``) from truth at ``t`` (M,):
    ``(rot (J, 3, 3), pos (J, 3), vel (J, 3) or None)``, slerp for the rotation (``R_k
    Exp(u Log(R_k^T R_k+1))``), linear for the position and velocity."""
    t = np.asarray(t, np.float64)
    new_t = np.asarray(new_t, np.float64)
    k = np.clip(np.searchsorted(t, new_t, side="right") - 1, 0, t.size - 2)
    u = np.clip((new_t - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0)[:, None]
    rot = np.asarray(rot, np.float64)
    rel = np.einsum("nji,njk->nik", rot[k], rot[k + 1])
    out_rot = rot[k] @ lie.so3_exp_f64(u * lie.so3_log_f64(rel))

    def lin(x):
        x = np.asarray(x, np.float64)
        return x[k] + u * (x[k + 1] - x[k])

    return out_rot, lin(pos), None if vel is None else lin(vel)


def resample_sequence(seq, rate_hz: float):
    """An :class:`pidio_jax.data.ImuSequence` at ``rate_hz``: its IMU samples by
    :func:`resample_imu`, its truth by :func:`interpolate_truth`, ``meta`` with ``rate_hz``
    set and ``resampled_from_hz`` (the measured input rate) added."""
    t, gyro, acc = resample_imu(seq.t, seq.gyro, seq.acc, rate_hz)
    rot, pos, vel = interpolate_truth(seq.t, seq.rot, seq.pos, t, seq.vel)
    meta = {**seq.meta, "rate_hz": float(rate_hz), "resampled_from_hz": median_rate(seq.t)}
    return dataclasses.replace(seq, t=t, gyro=gyro, acc=acc, rot=rot, pos=pos, vel=vel,
                               meta=meta)
