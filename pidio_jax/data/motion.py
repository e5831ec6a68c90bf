"""Motion designs of the synthetic domains: smooth world-from-body rotations and world velocities
on the 1 kHz truth grid, from which :mod:`pidio_jax.data.synthetic` makes the exact truth and the
IMU samples.

A design (:data:`DESIGNS`) maps a random generator and the grid ``t`` (M+1,) s to
``(R_d (M+1, 3, 3) world-from-body, v_d (M+1, 3) world velocity m/s)``; the generator is
consumed in a fixed order, so one seed gives one motion. Two domains mimic the paper's datasets,
a third is more aggressive than either:

* ``driving`` (KITTI-like, :func:`design_driving`): a car with speed 0-25 m/s and stops,
  longitudinal acceleration and braking up to about +-3.4 m/s^2, turns and roundabouts with yaw
  rates up to about 0.45 rad/s (lateral acceleration softly limited to ~2.4 m/s^2), road grade,
  small pitch/roll from the suspension, and broadband road and engine vibration of the body.
* ``handheld`` (OxIOD-like, :func:`design_handheld`): a pedestrian carrying a phone, walking at
  ~0.84 m/s (targets N(0.84, 0.08) m/s, 0.45-1.5) with pauses, a step-frequency oscillation
  (f_step = c (1.0 + 0.5 v) Hz, about 1.42 Hz, c a per-walker cadence within +-3 %) of the body
  and the phone, sway and phone roll/yaw at the stride frequency (f_step / 2), broadband hand
  jitter and heel-strike shocks, turns (including on the spot) and changes of hand orientation.
* ``aggressive`` (beyond the paper): a multirotor flown aggressively (drone-racing-like indoor
  flight, :func:`design_aggressive`): band-limited manoeuvres with tilts up to ~60 deg (p90
  ~30), fast yaw turns, body rates of several rad/s (full size: rotation per 100 Hz sample
  median / p90 1.13 / 2.21 deg, |omega| ~2 / ~3.9 rad/s, against the handheld domain's
  0.26 / 0.47 deg: 4.3x / 4.7x), dynamic acceleration p90 5.9 m/s^2 (median 2.9), median
  speed 3 m/s (p90 5.5), rotor vibration of the frame.

Calibration to real sensors (the measured ranges are
:data:`pidio_jax.data.spectra.REAL_RANGES`, the method
:func:`pidio_jax.data.spectra.imu_spectral_statistics`: Welch PSD of the 100 Hz IMU,
1024-sample segments, mean removed, summed over axes; ``python -m experiments.describe_data``
prints both):

* driving, against KITTI's OXTS unit: accelerometer rms above 10 Hz 0.13-0.15 m/s^2, gyro
  ~0.004 rad/s, and a broadband spectrum above 5 Hz (highest PSD bin 4-18x the median). The
  vibration is a stationary Gaussian process (PSD: a broad resonance at 5 Hz on a plateau to
  ~30 Hz, :func:`_driving_acc_vib`, :func:`_driving_gyro_vib`) of the body's velocity (3 axes)
  and attitude (roll, pitch, yaw), with amplitude 0.25 + sqrt(v / 12 m/s): the speed changes
  its level, not its frequency. (Until generator version 2 a wheel-rotation line at
  v / (2 pi 0.3 m) and sums of a few sinusoids made narrow lines 900-11000x the median.)
* handheld, against OxIOD: accelerometer rms in 0.5-5 / 5-15 / >15 Hz 1.2-1.4 / 0.40-0.43 /
  0.06-0.09 m/s^2, gyro 0.36-0.48 / 0.21 / 0.017 rad/s, accelerometer PSD peak at the step
  frequency 1.37-1.46 Hz, gyro peak at the stride frequency 0.68-0.78 Hz, median speed
  0.78-0.87 m/s (parameters :data:`_GAIT`; jitter :func:`_handheld_acc_jitter`,
  :func:`_handheld_gyro_jitter`). The accelerometer's 0.5-5 Hz band is the one statistic
  left low (~0.95-1.15 m/s^2, within the -30 % tolerance): it is linear acceleration plus
  gravity tilted by the phone's rotation, and with the gyro held at 0.36-0.48 rad/s (which
  bounds the tilt) more linear acceleration would push the dynamic-acceleration p90 of
  Fig. 2 (~1.25 m/s^2) to ~1.5.

Vibration and jitter are true motion (they are in the design, hence in the exact truth), not

Vibration and jitter are true motion (they are in the design, hence in the exact truth), not
sensor noise (:mod:`pidio_jax.data.sensors`).
"""

from __future__ import annotations

import types

import numpy as np

from pidio_jax import lie
from pidio_jax.constants import STANDARD_GRAVITY

#: Gravity in the world frame (z up), m/s^2.
G_WORLD = np.array([0.0, 0.0, -STANDARD_GRAVITY])


# --------------------------------------------------------------------------------------------
# Smooth profile helpers
# --------------------------------------------------------------------------------------------
def _smootherstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6 * x - 15) + 10)


def _ramp_profile(t: np.ndarray, starts, durations, values) -> np.ndarray:
    """Hold-and-ramp profile: transition k goes values[k] -> values[k+1] over
    [starts[k], starts[k] + durations[k]] with a quintic smootherstep (C2), holding between.
    """
    starts = np.asarray(starts, np.float64)
    durations = np.asarray(durations, np.float64)
    values = np.asarray(values, np.float64)
    if starts.size == 0:
        return np.full_like(t, values[0])
    k = np.searchsorted(starts, t, side="right") - 1
    kc = np.clip(k, 0, None)
    frac = np.where(k >= 0, (t - starts[kc]) / durations[kc], 0.0)
    return values[kc] + (values[kc + 1] - values[kc]) * _smootherstep(frac) * (k >= 0)


def _events(total, first_hold, pick):
    """Build (starts, durations, values) by calling ``pick(value) -> (new, ramp, hold)``."""
    starts, durs, vals = [], [], [pick.initial]
    t = first_hold
    while t < total:
        new, ramp, hold = pick(vals[-1])
        starts.append(t)
        durs.append(max(ramp, 1e-3))
        vals.append(new)
        t += ramp + hold
    return np.array(starts), np.array(durs), np.array(vals)


class _Picker:
    def __init__(self, initial, fn):
        self.initial = initial
        self.fn = fn

    def __call__(self, v):
        return self.fn(v)


def _sinusoids(rng, t, n, fmin, fmax, amp_fn):
    """Sum of n sinusoids with random frequencies/phases; amplitude amp_fn(f) each."""
    f = rng.uniform(fmin, fmax, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = amp_fn(f)
    return np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None]), axis=0)


def _broadband(rng, n, h, psd_fn, channels):
    """Integral of a stationary Gaussian process with a given one-sided PSD, by FFT shaping.

    White noise of length n (step h) is shaped in the frequency domain so that its derivative
    has the one-sided PSD ``psd_fn(f)`` (unit^2/Hz, per channel), then divided by i 2 pi f (the
    time integral, with no DC term). ``psd_fn`` must vanish at f -> 0 (a high-pass) and should
    vanish above ~40 Hz (the 100 Hz IMU is point sampled, so what lies above 50 Hz aliases).

    Returns:
      (n, channels) zero-mean process (e.g. velocity, m/s, for an acceleration PSD in
      (m/s^2)^2/Hz; angle, rad, for an angular-rate PSD in (rad/s)^2/Hz).
    """
    nfft = 1 << max(n - 1, 1).bit_length()  # a power of two >= n (fast FFT); the tail is cut
    f = np.fft.rfftfreq(nfft, h)
    gain = np.zeros_like(f)
    gain[1:] = np.sqrt(psd_fn(f[1:]) / (2.0 * h)) / (2 * np.pi * f[1:])
    spec = np.fft.rfft(rng.normal(0.0, 1.0, (channels, nfft)), axis=1)
    return np.fft.irfft(spec * (gain / 1j), nfft, axis=1)[:, :n].T


def _vibration_shape(f, f0, width, floor, f_hp, f_lp):
    """Unit-peak PSD shape: a Lorentzian resonance at f0 (Hz) of half-width ``width`` on a
    ``floor`` plateau, high-passed (4th order) at f_hp and low-passed (8th order) at f_lp."""
    hp = (f / f_hp) ** 4 / (1.0 + (f / f_hp) ** 4)
    lp = 1.0 / (1.0 + (f / f_lp) ** 8)
    return (1.0 / (1.0 + ((f - f0) / width) ** 2) + floor) * hp * lp


def _driving_acc_vib(f):
    """Per-axis PSD of the car's linear vibration acceleration at envelope 1, (m/s^2)^2/Hz."""
    return 1.2e-3 * _vibration_shape(f, 5.0, 3.0, 0.15, 1.5, 30.0)


def _driving_gyro_vib(f):
    """Per-axis PSD of the car's angular vibration rate at envelope 1, (rad/s)^2/Hz."""
    return 1.0e-6 * _vibration_shape(f, 5.0, 3.0, 0.15, 1.5, 30.0)



# --------------------------------------------------------------------------------------------
# Domain designs: return (R_d (M+1, 3, 3), v_d (M+1, 3)) on the 1 kHz grid
# --------------------------------------------------------------------------------------------
def design_driving(rng: np.random.Generator, t: np.ndarray, *, speed_scale: float = 1.0,
                   vibration_scale: float = 1.0):
    """A car drive (module docstring) on the grid ``t`` (M+1,) s.

    ``speed_scale`` multiplies the speed profile (the accelerations and yaw rates follow it),
    ``vibration_scale`` the road and engine vibration; neither consumes random numbers, and at
    1 the drive is the domain's own.

    Returns:
      (R_d (M+1, 3, 3) world-from-body, v_d (M+1, 3) world velocity, m/s).
    """
    total = t[-1]
    h = t[1] - t[0]

    def speed_pick(v):
        if v > 0 and rng.random() < 0.22:
            target = 0.0
        else:
            target = rng.uniform(3.0, 25.0)
        a_pk = rng.uniform(1.2, 3.1)
        ramp = max(1.875 * abs(target - v) / a_pk, 0.8)
        hold = rng.uniform(4.0, 25.0) if target == 0.0 else rng.exponential(10.0) + 0.5
        return target, ramp, hold

    sp = _events(total, rng.uniform(1.0, 4.0), _Picker(0.0, speed_pick))
    speed = np.maximum(_ramp_profile(t, *sp), 0.0)
    if speed_scale != 1.0:
        speed = speed * speed_scale
    a_long = np.gradient(speed, h)

    def kappa_pick(k):
        if k != 0.0:
            return 0.0, rng.uniform(1.0, 3.0), rng.exponential(6.0) + 1.0
        mag = np.exp(rng.uniform(np.log(1 / 200), np.log(1 / 9)))
        return rng.choice([-1.0, 1.0]) * mag, rng.uniform(1.0, 3.0), rng.uniform(1.0, 8.0)

    kappa = _ramp_profile(t, *_events(total, rng.uniform(2.0, 8.0), _Picker(0.0, kappa_pick)))
    kappa = kappa + 1e-3 * _sinusoids(rng, t, 3, 0.005, 0.03, lambda f: np.ones_like(f) / 3)
    a_lat_max = 2.4
    lat = kappa * speed**2
    yaw_rate = kappa * speed / (1.0 + (np.abs(lat) / a_lat_max) ** 4) ** 0.25
    heading = rng.uniform(-np.pi, np.pi) + np.concatenate(
        [[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * h)]
    )
    a_lat = yaw_rate * speed

    def grade_pick(g):
        return rng.uniform(-0.04, 0.04), rng.uniform(8.0, 25.0), rng.uniform(10.0, 60.0)

    grade = _ramp_profile(t, *_events(total, 5.0, _Picker(rng.uniform(-0.02, 0.02), grade_pick)))

    # Road and engine vibration: true motion of the car body (so it is in the exact truth),
    # a broadband random process as on KITTI's OXTS unit, whose spectrum above 5 Hz has no
    # narrow line (highest bin 4-18x the median level, maximum near 5 Hz, as measured):
    # - linear (3 axes, world frame) and angular (roll, pitch, yaw) vibration with the
    #   one-sided PSD shapes _driving_acc_vib / _driving_gyro_vib of the acceleration and
    #   the angular rate (a broad body/seat resonance near 5 Hz on a plateau out to ~30 Hz),
    #   integrated in the frequency domain to the velocity and the angles;
    # - amplitude envelope 0.25 + sqrt(v / 12 m/s) (engine vibration when stopped, road
    #   roughness growing with speed: a random road profile with displacement PSD ~ n^-2 seen
    #   through the suspension gives body-acceleration rms roughly proportional to sqrt(v)).
    # The speed thus sets the vibration level only, not a frequency (no wheel-rotation line).
    env = 0.25 + np.sqrt(np.maximum(speed, 0.0) / 12.0)
    if vibration_scale != 1.0:
        env = env * vibration_scale
    vel_vib = env[:, None] * _broadband(rng, t.size, h, _driving_acc_vib, 3)
    ang_vib = env[:, None] * _broadband(rng, t.size, h, _driving_gyro_vib, 3)
    roll_vib, pitch_vib, yaw_vib = ang_vib.T

    pitch = -grade - 0.008 * a_long + pitch_vib
    roll = 0.01 * a_lat + roll_vib
    yaw = heading + yaw_vib
    rot = lie.euler_zyx_to_matrix_f64(roll, pitch, yaw)
    cg = np.cos(grade)
    vel = np.stack(
        [speed * cg * np.cos(heading), speed * cg * np.sin(heading), speed * np.sin(grade)], -1
    )
    vel += vel_vib
    return rot, vel


#: Handheld gait and jitter parameters (see design_handheld), calibrated on the OxIOD
#: statistics of :data:`pidio_jax.data.spectra.REAL_RANGES`:
#:   p_pause: probability that a speed change is a stop; speed_mean/std (m/s): walking speed
#:     targets N(mean, std) clipped to 0.45-1.5 (median speed ~0.83 m/s);
#:   f0 + f1 v (Hz): step frequency at speed v (1.42 Hz at 0.84 m/s), times a per-walker
#:     cadence in 1 +- cadence_spread; level_spread: per-walker gait level 1 +- spread;
#:   a_vert / a_vert2 / a_surge / a_sway (m/s^2): vertical acceleration at the step frequency
#:     and its 2nd harmonic, forward (surge, phase surge_phase rad) at the step frequency,
#:     lateral sway at the stride frequency;
#:   pitch_step / roll_stride / yaw_stride (rad): phone rotation amplitudes at the step
#:     (pitch) and stride (roll, yaw) frequencies; the roll and pitch tilt gravity into the
#:     accelerometer, the stride ones make the gyro's peak, the step ones the accelerometer's;
#:   jitter_still: level of the broadband hand jitter when standing (1 + ... when walking).
_GAIT = types.MappingProxyType({
    "p_pause": 0.12, "speed_mean": 0.84, "speed_std": 0.08,
    "f0": 1.0, "f1": 0.5, "cadence_spread": 0.03, "level_spread": 0.1,
    "a_vert": 0.9, "a_vert2": 0.35, "a_surge": 0.4, "surge_phase": 0.6, "a_sway": 0.2,
    "pitch_step": -0.04, "roll_stride": 0.085, "yaw_stride": 0.05,
    "jitter_still": 0.2,
})


def _handheld_acc_jitter(f):
    """Per-axis PSD of the phone's linear jitter acceleration at gait level 1, (m/s^2)^2/Hz."""
    return 5.0e-3 * _vibration_shape(f, 8.0, 4.0, 0.0, 4.0, 14.0)


def _handheld_gyro_jitter(f):
    """Per-axis PSD of the phone's angular jitter rate at gait level 1, (rad/s)^2/Hz."""
    return 2.3e-3 * _vibration_shape(f, 8.0, 4.0, 0.0, 4.0, 11.0)


def design_handheld(rng: np.random.Generator, t: np.ndarray, *, speed_scale: float = 1.0,
                    vibration_scale: float = 1.0):
    """A walk with a phone in the hand (module docstring, :data:`_GAIT`) on the grid ``t``
    (M+1,) s.

    ``speed_scale`` multiplies the walking speed (the step frequency and the gait level follow
    it), ``vibration_scale`` the hand jitter and heel-strike shocks; neither consumes random
    numbers, and at 1 the walk is the domain's own.

    Returns:
      (R_d (M+1, 3, 3) world-from-body, v_d (M+1, 3) world velocity, m/s).
    """
    total = t[-1]
    h = t[1] - t[0]

    gp = _GAIT

    def speed_pick(v):
        if v > 0 and rng.random() < gp["p_pause"]:
            return 0.0, 1.875 * v / rng.uniform(0.5, 1.0) + 0.3, rng.uniform(1.5, 6.0)
        target = np.clip(rng.normal(gp["speed_mean"], gp["speed_std"]), 0.45, 1.5)
        ramp = max(1.875 * abs(target - v) / rng.uniform(0.4, 1.0), 0.5)
        return target, ramp, rng.uniform(4.0, 25.0)

    speed = np.maximum(
        _ramp_profile(t, *_events(total, rng.uniform(1.0, 4.0), _Picker(0.0, speed_pick))), 0.0
    )
    if speed_scale != 1.0:
        speed = speed * speed_scale

    def heading_pick(psi):
        d = rng.choice([-1.0, 1.0]) * rng.uniform(np.deg2rad(20), np.deg2rad(180))
        return psi + d, 1.875 * abs(d) / rng.uniform(0.5, 1.2), rng.uniform(3.0, 15.0)

    heading = _ramp_profile(
        t,
        *_events(total, rng.uniform(2.0, 8.0), _Picker(rng.uniform(-np.pi, np.pi), heading_pick)),
    )
    heading = heading + 0.05 * _sinusoids(rng, t, 3, 0.02, 0.2, lambda f: np.ones_like(f) / 3)

    # Gait (calibrated on OxIOD, see _GAIT): the step frequency grows with speed,
    # f_step = c (f0 + f1 v) with a per-walker cadence c, 1.42 Hz at 0.84 m/s; the stride is
    # half of it. The amplitudes are accelerations (m/s^2) and angles (rad) at gait level 1,
    # the level gated by speed (no bobbing when still) and growing like sqrt(v).
    cadence = rng.uniform(1.0 - gp["cadence_spread"], 1.0 + gp["cadence_spread"])
    f_step = cadence * (gp["f0"] + gp["f1"] * speed)
    phase = (
        2 * np.pi * np.concatenate([[0.0], np.cumsum(f_step[1:] * h)]) + rng.uniform(0, 2 * np.pi)
    )
    level = rng.uniform(1.0 - gp["level_spread"], 1.0 + gp["level_spread"])
    gait = (1.0 - np.exp(-((speed / 0.4) ** 2))) * level * np.sqrt(speed / gp["speed_mean"])
    w2 = (2 * np.pi * f_step) ** 2  # displacement = -acceleration / w^2 at the step frequency
    vert = -gait * (gp["a_vert"] * np.cos(phase) + gp["a_vert2"] / 4 * np.cos(2 * phase + 0.8)) / w2
    surge = -gait * gp["a_surge"] * np.sin(phase + gp["surge_phase"]) / w2
    sway = -gait * gp["a_sway"] * 4 * np.sin(0.5 * phase) / w2
    # Heel-strike shocks and hand jitter: broadband linear and angular vibration of the phone
    # (a resonance near 8 Hz, most power in 4-14 Hz, little above 15 Hz), level 0.2 when
    # standing and 0.2 + gait when walking; true motion, so it is in the exact truth
    # (velocity (M, 3) m/s, angles (M, 3) rad).
    jitter = (gp["jitter_still"] + gait)[:, None]
    if vibration_scale != 1.0:
        jitter = jitter * vibration_scale
    vel_jit = jitter * _broadband(rng, t.size, h, _handheld_acc_jitter, 3)
    ang_jit = jitter * _broadband(rng, t.size, h, _handheld_gyro_jitter, 3)

    def off_pick(lo, hi):
        return lambda x: (rng.uniform(lo, hi), rng.uniform(0.8, 2.5), rng.uniform(5.0, 45.0))

    yaw_off = _ramp_profile(
        t,
        *_events(
            total, rng.uniform(3, 20), _Picker(rng.uniform(-0.4, 0.4), off_pick(-0.6, 0.6))
        ),
    )
    pitch_off = _ramp_profile(
        t,
        *_events(
            total, rng.uniform(3, 20), _Picker(rng.uniform(-0.8, 0.1), off_pick(-1.0, 0.2))
        ),
    )
    roll_off = _ramp_profile(
        t,
        *_events(
            total, rng.uniform(3, 20), _Picker(rng.uniform(-0.3, 0.3), off_pick(-0.5, 0.5))
        ),
    )

    yaw = heading + yaw_off + gait * gp["yaw_stride"] * np.sin(0.5 * phase + 1.0) + ang_jit[:, 2]
    pitch = pitch_off + gait * gp["pitch_step"] * np.sin(phase + 0.3) + ang_jit[:, 1]
    roll = roll_off + gait * gp["roll_stride"] * np.sin(0.5 * phase) + ang_jit[:, 0]
    rot = lie.euler_zyx_to_matrix_f64(roll, pitch, yaw)

    ch, sh = np.cos(heading), np.sin(heading)
    offset = np.stack([surge * ch - sway * sh, surge * sh + sway * ch, vert], -1)
    vel = np.stack([speed * ch, speed * sh, np.zeros_like(speed)], -1)
    vel = vel + np.gradient(offset, h, axis=0) + vel_jit
    return rot, vel


#: Aggressive multirotor flight parameters (see design_aggressive):
#:   a_man (m/s^2): rms per horizontal axis of the manoeuvre acceleration at level 1, in
#:     f_man (Hz, 4th-order high-pass, 8th-order low-pass); a_vert_ratio: vertical / horizontal;
#:   a_cruise (m/s^2), f_cruise (Hz): the slow cruise component (speeds of a few m/s);
#:   level (lo, hi): the manoeuvre level, changed every hold (s) over a ramp (s);
#:   yaw_rate (lo, hi) rad/s: peak yaw rate of the turns; yaw_turn (lo, hi) rad: their size;
#:   vib_acc / vib_gyro: per-axis rms of the rotor-induced frame vibration (m/s^2, rad/s),
#:     a resonance at vib_f0 Hz (8-35 Hz band), level 0.5 + 0.5 manoeuvre level (throttle).
_FLIGHT = types.MappingProxyType({
    "a_man": 3.0, "f_man": (0.15, 1.6), "a_vert_ratio": 0.45,
    "a_cruise": 0.35, "f_cruise": (0.01, 0.06),
    "level": (0.35, 1.25), "level_hold": (4.0, 20.0), "level_ramp": (1.0, 4.0),
    "yaw_rate": (0.8, 3.5), "yaw_turn": (np.deg2rad(30), np.deg2rad(300)),
    "vib_acc": 0.3, "vib_gyro": 0.03, "vib_f0": 18.0,
})


def _band(f, f_hp, f_lp):
    """Unit band-pass PSD shape: flat between f_hp and f_lp (4th-order high-pass, 8th-order
    low-pass)."""
    return (f / f_hp) ** 4 / (1.0 + (f / f_hp) ** 4) / (1.0 + (f / f_lp) ** 8)


def _band_psd(rms, f_hp, f_lp):
    """A band-pass PSD (unit^2/Hz) of per-channel rms ``rms`` (normalised numerically)."""
    f = np.linspace(1e-4, 20.0 * f_lp, 200001)
    norm = np.trapezoid(_band(f, f_hp, f_lp), f)
    return lambda x: rms**2 / norm * _band(x, f_hp, f_lp)


def _frame_vibration(rms):
    """Per-axis PSD of the rotor-induced frame vibration, unit-level rms ``rms``."""
    fp = _FLIGHT

    def shape(f):
        return _vibration_shape(f, fp["vib_f0"], 6.0, 0.1, 8.0, 35.0)

    f = np.linspace(1e-3, 100.0, 200001)
    norm = np.trapezoid(shape(f), f)
    return lambda x: rms**2 / norm * shape(x)


def design_aggressive(rng: np.random.Generator, t: np.ndarray, *, speed_scale: float = 1.0,
                      vibration_scale: float = 1.0):
    """A multirotor flown aggressively (drone-racing-like indoor flight).

    The world velocity is a cruise component plus band-limited manoeuvres (0.15-1.6 Hz,
    :data:`_FLIGHT`) at a level that changes every few seconds; the attitude follows from the
    thrust as for a quadrotor (differential flatness: body z along ``a + g e_z``, the heading
    given by fast yaw turns), plus the frame's rotor vibration (true motion, as the other
    domains' vibration). Tilts up to ~60 deg, body rates of several rad/s, dynamic
    accelerations of a few m/s^2; rotor drag is neglected (the specific force is along the
    thrust, up to the vibration).

    ``speed_scale`` multiplies the cruise and manoeuvre velocities (and so the accelerations
    and tilts), ``vibration_scale`` the rotor vibration; neither consumes random numbers, and
    at 1 the flight is the domain's own.

    Returns:
      (R_d (M+1, 3, 3) world-from-body, v_d (M+1, 3) world velocity, m/s) on the grid ``t``
      (M+1,) s.
    """
    fp = _FLIGHT
    total = t[-1]
    h = t[1] - t[0]

    def level_pick(_):
        return (rng.uniform(*fp["level"]), rng.uniform(*fp["level_ramp"]),
                rng.uniform(*fp["level_hold"]))

    level = _ramp_profile(
        t, *_events(total, rng.uniform(2.0, 6.0), _Picker(rng.uniform(*fp["level"]), level_pick))
    )
    axes = np.array([1.0, 1.0, fp["a_vert_ratio"]])
    vel_man = _broadband(rng, t.size, h, _band_psd(fp["a_man"], *fp["f_man"]), 3) * axes
    vel_cruise = _broadband(rng, t.size, h, _band_psd(fp["a_cruise"], *fp["f_cruise"]), 3)
    vel = level[:, None] * vel_man + vel_cruise * np.array([1.0, 1.0, 0.2])
    if speed_scale != 1.0:
        vel = vel * speed_scale
    acc = np.gradient(vel, h, axis=0)

    def yaw_pick(psi):
        d = rng.choice([-1.0, 1.0]) * rng.uniform(*fp["yaw_turn"])
        return psi + d, 1.875 * abs(d) / rng.uniform(*fp["yaw_rate"]), rng.exponential(2.0) + 0.3

    yaw = _ramp_profile(t, *_events(total, rng.uniform(0.5, 3.0),
                                    _Picker(rng.uniform(-np.pi, np.pi), yaw_pick)))

    thrust = acc - G_WORLD  # along body z (a quadrotor's thrust), never near zero here
    z_b = thrust / np.linalg.norm(thrust, axis=-1, keepdims=True)
    x_c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b, axis=-1, keepdims=True)
    x_b = np.cross(y_b, z_b)
    rot = np.stack([x_b, y_b, z_b], axis=-1)  # columns: body axes in the world frame

    vib = (0.5 + 0.5 * level)[:, None]
    if vibration_scale != 1.0:
        vib = vib * vibration_scale
    vel_vib = vib * _broadband(rng, t.size, h, _frame_vibration(fp["vib_acc"]), 3)
    ang_vib = vib * _broadband(rng, t.size, h, _frame_vibration(fp["vib_gyro"]), 3)
    rot = rot @ lie.euler_zyx_to_matrix_f64(ang_vib[:, 0], ang_vib[:, 1], ang_vib[:, 2])
    return rot, vel + vel_vib


#: The design of each domain: ``design(rng, t, *, speed_scale=1.0, vibration_scale=1.0) ->
#: (R_d (M+1, 3, 3), v_d (M+1, 3))``.
DESIGNS = types.MappingProxyType({"driving": design_driving, "handheld": design_handheld,
                                   "aggressive": design_aggressive})

