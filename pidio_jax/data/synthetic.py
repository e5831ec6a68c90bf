"""Deterministic synthetic motion domains with exact continuous-time ground truth.

Two domains mimic the paper's datasets, a third is more aggressive than either:

* ``driving`` (KITTI-like): a car with speed 0-25 m/s and stops, longitudinal acceleration and
  braking up to about +-3.4 m/s^2, turns and roundabouts with yaw rates up to about 0.45 rad/s
  (lateral acceleration softly limited to ~2.4 m/s^2), road grade, small pitch/roll from the
  suspension, and broadband road and engine vibration of the body. Sequences ``drive_00`` ...
  ``drive_10`` (no 03) have the durations of KITTI odometry 00-10; test = 05, 07, 10 (about
  1734 s train, 506 s test).
* ``handheld`` (OxIOD-like): a pedestrian carrying a phone, walking at ~0.84 m/s (targets
  N(0.84, 0.08) m/s, 0.45-1.5) with pauses, a step-frequency oscillation (f_step = c (1.0 +
  0.5 v) Hz, about 1.42 Hz, c a per-walker cadence within +-3 %) of the body and the phone,
  sway and phone roll/yaw at the stride frequency (f_step / 2), broadband hand jitter and
  heel-strike shocks, turns (including on the spot) and changes of hand orientation.
  24 sequences named as OxIOD's handheld folders (``handheld/data<k>/imu<j>``); the paper's
  test split (data1: 2, 5, 6; data3: 1; data4: 1, 3; data5: 1) has 1800 s, the rest 7000 s.
* ``aggressive`` (beyond the paper): a multirotor flown aggressively (drone-racing-like indoor
  flight, :func:`_design_aggressive`): band-limited manoeuvres with tilts up to ~60 deg (p90
  ~30), fast yaw turns, body rates of several rad/s (full size: rotation per 100 Hz sample
  median / p90 1.13 / 2.21 deg, |omega| ~2 / ~3.9 rad/s, against the handheld domain's
  0.26 / 0.47 deg: 4.3x / 4.7x), dynamic acceleration p90 5.9 m/s^2 (median 2.9), median
  speed 3 m/s (p90 5.5), rotor vibration of the frame; an ADIS16448-class IMU
  (:data:`AGGRESSIVE_NOISE`, EuRoC's). 14 sequences ``flight_00`` ... ``flight_13``; test =
  03, 07, 10, 13 (1220 s train, 400 s test at full size).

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
sensor noise; the sensor model (:class:`SensorNoise`) adds white noise and biases only, and,
with ``intrinsics="device"``, the fixed scale-factor, misalignment and bias errors of
the domain's device (:class:`DeviceIntrinsics`, :data:`DEVICE_INTRINSICS`).

How the truth is made (continuous time):
  1. A smooth design trajectory (world-from-body rotation R_d and world velocity v_d) is
     evaluated on a 1 kHz grid t_j = j * 1 ms.
  2. For each 1 ms sub-step a constant body rate w_j and constant body specific force f_j are
     chosen so that exact integration reproduces R_d and v_d at the grid points:
     ``w_j = so3_log(R_j^T R_{j+1}) / h`` and
     ``f_j = J_l(w_j h)^-1 R_j^T (v_{j+1} - v_j - g h) / h``.
  3. The truth is the exact solution of the IMU kinematics with these piecewise-constant
     inputs: ``R_{j+1} = R_j exp(w_j h)``, ``v_{j+1} = v_j + g h + h R_j J_l(w_j h) f_j``,
     ``p_{j+1} = p_j + v_j h + g h^2 / 2 + h^2 R_j N(w_j h) f_j`` with
     ``N(phi) = sum_n phi^n / (n+2)!`` (the closed form of the 5x5 matrix exponential of
     [[w^, f, 0], [0, 0, 1], [0, 0, 0]] h).
  4. The 100 Hz IMU is point-sampled from the sub-step inputs (sample k = sub-step 10 k), and
     the truth is sampled at the same instants. Between two 100 Hz samples both the body rate
     and the specific force vary (in body and in world frame), so neither Forster's
     (constant world acceleration) nor the accurate (constant body acceleration) assumption
     holds exactly, as in real data. Other IMU rates (``rate_hz``, :data:`RATE_OPTIONS`, e.g.
     20 Hz: sample k = sub-step 50 k) are point-sampled the same way from the same 1 kHz
     signal, with the white noise of the rate (std ``density * sqrt(rate_hz)``); nothing is
     low-pass filtered, so at 20 Hz the vibration above 10 Hz aliases, as it would for an
     unfiltered point-sampling sensor.

"Dynamic acceleration" (used by the statistics, the tests and ``experiments/describe_data``) is
the norm of the world-frame acceleration of the body excluding gravity, ``|| dv/dt ||`` (m/s^2),
estimated from the ground-truth velocity at the IMU rate by central differences (or from the
position by second differences when a sequence has no velocity); see
:func:`dynamic_acceleration`.

Generation is vectorised numpy (Python loops run only over motion events, a few hundred per
sequence); the Lie-group maps are those of :mod:`pidio_jax.lie`, evaluated in float64 on whole
arrays through :func:`pidio_jax.lie.numpy64`. The full size of both domains takes a few seconds
and is cached on disk.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from pidio_jax import lie
from pidio_jax.constants import STANDARD_GRAVITY
from pidio_jax.data import _cache
from pidio_jax.data.splits import AGGRESSIVE_TEST, KITTI_TEST, OXIOD_HANDHELD_TEST
from pidio_jax.data.types import ImuSequence
from pidio_jax.schema import (
    IMU_RATE_HZ,
    INTERNAL_RATE_HZ,
    INTRINSICS_OPTIONS,
    SAMPLING_OPTIONS,
    size_scale,
    synthetic_rate,
)

log = logging.getLogger(__name__)

GRAVITY = STANDARD_GRAVITY  # m/s^2
G_WORLD = np.array([0.0, 0.0, -GRAVITY])
SUBSTEPS = INTERNAL_RATE_HZ // IMU_RATE_HZ
_VERSION = 3  # bump when the generator changes (renames the cache files); 3: calibrated spectra
#: The modules whose code computes the cached sequences (with what they import; see
#: :func:`pidio_jax.data._cache.code_digest`).
CODE_MODULES = ("pidio_jax.data.synthetic",)
# Version of the device-intrinsics model, part of the cache key of ``intrinsics="device"`` data
# only (so the keys of "none" data stay those of _VERSION 3); bump when DeviceIntrinsics, its
# application or DEVICE_INTRINSICS change.
_INTRINSICS_VERSION = 1


def check_sampling(sampling) -> str:
    """``sampling`` if it is one of :data:`SAMPLING_OPTIONS`, else ValueError."""
    if not isinstance(sampling, str) or sampling not in SAMPLING_OPTIONS:
        raise ValueError(f"unknown sampling {sampling!r}; expected one of {SAMPLING_OPTIONS}")
    return sampling


# --------------------------------------------------------------------------------------------
# Sensor model
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """IMU error model (continuous-time parameters, SI units).

    The measurement at sample k (interval dt) is
    ``y_k = x_k + b_k + n_k``, ``n_k ~ N(0, density^2 / dt)``,
    ``b_k = b_0 + sum_{i<k} u_i``, ``u_i ~ N(0, rw^2 dt)``, ``b_0 ~ N(0, bias_sigma^2)``,
    independently per axis for gyro and accelerometer.

    Attributes:
      gyro_noise_density: rad/s/sqrt(Hz) (angular random walk).
      acc_noise_density: m/s^2/sqrt(Hz) (velocity random walk).
      gyro_bias_sigma: rad/s, std of the constant turn-on bias.
      acc_bias_sigma: m/s^2, std of the constant turn-on bias.
      gyro_bias_rw: rad/s^2/sqrt(Hz), bias random walk.
      acc_bias_rw: m/s^3/sqrt(Hz), bias random walk.
    """

    gyro_noise_density: float = 0.0
    acc_noise_density: float = 0.0
    gyro_bias_sigma: float = 0.0
    acc_bias_sigma: float = 0.0
    gyro_bias_rw: float = 0.0
    acc_bias_rw: float = 0.0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# Navigation-grade GNSS/INS (OXTS RT3000 class, the unit of KITTI). OXTS RT3000 v2/v3
# datasheets list gyro bias instability ~2 deg/h and angular random walk ~0.2 deg/sqrt(h),
# accelerometer bias stability ~2-5 ug and velocity random walk ~0.005 m/s/sqrt(h) for the
# bare sensor; the 100 Hz outputs of a car-mounted unit are noisier than that, so the
# white-noise terms below are those of an installed unit (~0.0006 rad/s and ~0.02 m/s^2 per
# 100 Hz sample, 0.001 rad/s and 0.03 m/s^2 rms above 10 Hz summed over axes), and the biases
# are those of the datasheet rounded up. The engine and road vibration itself is motion of the
# car body, modelled in the design (_design_driving), not here: together they give KITTI's
# 0.13-0.15 m/s^2 and ~0.004 rad/s rms above 10 Hz.
#   gyro  ARW 0.2 deg/sqrt(h) = 5.8e-5 rad/s/sqrt(Hz)  (used: 6e-5)
#   gyro  turn-on bias ~10 deg/h residual             = 5e-5 rad/s
#   gyro  bias random walk                            = 1e-6 rad/s^2/sqrt(Hz)
#   acc   noise (vibration)                           = 2e-3 m/s^2/sqrt(Hz)
#   acc   turn-on bias ~1 mg residual                 = 1e-2 m/s^2
#   acc   bias random walk                            = 1e-5 m/s^3/sqrt(Hz)
DRIVING_NOISE = SensorNoise(
    gyro_noise_density=6e-5,
    acc_noise_density=2e-3,
    gyro_bias_sigma=5e-5,
    acc_bias_sigma=1e-2,
    gyro_bias_rw=1e-6,
    acc_bias_rw=1e-5,
)

# Smartphone MEMS (Bosch BMI160 / TDK ICM-20600 class, as in the iPhones of OxIOD).
# BMI160 datasheet: gyro output noise 0.007 deg/s/sqrt(Hz) (1.2e-4 rad/s/sqrt(Hz)), zero-rate
# offset +-3 deg/s before calibration; accelerometer noise density 180 ug/sqrt(Hz)
# (1.8e-3 m/s^2/sqrt(Hz)), zero-g offset +-40 mg. ICM-20600: 0.004 deg/s/sqrt(Hz) and
# 100 ug/sqrt(Hz). Phone OS outputs are factory/online calibrated, so the turn-on biases below
# are residuals after calibration (0.3 deg/s, 5 mg); the bias random walks are typical values
# for such parts (as in VIO configurations for phone IMUs).
HANDHELD_NOISE = SensorNoise(
    gyro_noise_density=1.2e-4,
    acc_noise_density=1.8e-3,
    gyro_bias_sigma=5e-3,
    acc_bias_sigma=5e-2,
    gyro_bias_rw=2e-5,
    acc_bias_rw=3e-4,
)

# Industrial MEMS IMU of a multirotor (Analog Devices ADIS16448 class, the IMU of EuRoC MAV).
# Typical values, recalled from the ADIS16448 datasheet and EuRoC's sensor.yaml and NOT checked
# against the datasheet PDF: gyro rate noise density ~0.0135 deg/s/sqrt(Hz) (2.4e-4
# rad/s/sqrt(Hz); angular random walk ~0.66 deg/sqrt(h) = 1.9e-4), in-run bias stability
# ~14.5 deg/h; accelerometer noise density ~0.23 mg/sqrt(Hz) (2.3e-3 m/s^2/sqrt(Hz)), in-run
# bias stability ~0.25 mg. EuRoC's sensor.yaml (used by VIO systems for this unit): gyro
# 1.6968e-4 rad/s/sqrt(Hz), gyro random walk 1.9393e-5 rad/s^2/sqrt(Hz), accelerometer
# 2.0e-3 m/s^2/sqrt(Hz), accelerometer random walk 3.0e-3 m/s^3/sqrt(Hz) (inflated over the
# datasheet for estimator robustness); those are used here. Turn-on biases: residuals of the
# factory calibration, of the order of the biases VIO estimates on EuRoC (0.01 rad/s, 5 mg
# per axis std). The frame vibration of the rotors is motion (_design_aggressive), not noise.
AGGRESSIVE_NOISE = SensorNoise(
    gyro_noise_density=1.7e-4,
    acc_noise_density=2.0e-3,
    gyro_bias_sigma=1e-2,
    acc_bias_sigma=5e-2,
    gyro_bias_rw=2e-5,
    acc_bias_rw=3e-3,
)

DEFAULT_NOISE = {"driving": DRIVING_NOISE, "handheld": HANDHELD_NOISE,
                 "aggressive": AGGRESSIVE_NOISE}


def _as_vector(name: str, x) -> tuple[float, float, float]:
    a = np.asarray(x, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"DeviceIntrinsics.{name}: expected 3 finite numbers, got {x!r}")
    return tuple(float(v) for v in a)


def _as_misalignment(name: str, x) -> tuple[tuple[float, ...], ...]:
    a = np.asarray(x, np.float64)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"DeviceIntrinsics.{name}: expected a finite 3x3 matrix, got {x!r}")
    if np.any(np.diag(a) != 0.0):
        raise ValueError(f"DeviceIntrinsics.{name}: the diagonal must be zero (scale errors are "
                         f"the *_scale fields), got {x!r}")
    return tuple(tuple(float(v) for v in row) for row in a)


@dataclasses.dataclass(frozen=True)
class DeviceIntrinsics:
    """Deterministic per-device IMU errors: scale factors, axis misalignment, constant bias.

    They are properties of one physical unit, hence the same for every recording made with it
    (unlike the per-sequence turn-on bias and random walk of :class:`SensorNoise`). With the
    true body rate ``w`` (rad/s) and specific force ``f`` (m/s^2) of a sample, the measurement
    is

    ``gyro_meas = T_g w + b_g + (SensorNoise biases and white noise)``,
    ``acc_meas  = T_a f + b_a + (SensorNoise biases and white noise)``,

    ``T = diag(1 + scale) (I + misalignment)`` (see :meth:`matrices`), where ``scale[i]`` is the
    fractional scale-factor error of sensing axis i and ``misalignment[i, j]`` (i != j, rad) the
    small angle by which sensing axis i leans towards body axis j (axis non-orthogonality plus
    the mounting error of the sensor triad, to first order; the diagonal is zero). The learnable
    calibration of :class:`pidio_jax.layers.PIFeatures`, ``w = M_g (gyro_meas - b_g)``,
    ``f = M_a (acc_meas - b_a)``, inverts it exactly with ``M = T^-1`` and the same ``b`` (see
    :meth:`calibration`); the per-sequence biases and the white noise remain (multiplied by
    ``M``).

    Attributes (stored as tuples of floats; arrays are accepted):
      gyro_scale: (3,) fractional gyro scale-factor errors (0.01 = 1 %).
      gyro_misalignment: (3, 3) gyro axis misalignment, rad, zero diagonal.
      gyro_bias: (3,) constant gyro bias, rad/s.
      acc_scale: (3,) fractional accelerometer scale-factor errors.
      acc_misalignment: (3, 3) accelerometer axis misalignment, rad, zero diagonal.
      acc_bias: (3,) constant accelerometer bias, m/s^2.
    """

    gyro_scale: tuple = (0.0, 0.0, 0.0)
    gyro_misalignment: tuple = ((0.0, 0.0, 0.0),) * 3
    gyro_bias: tuple = (0.0, 0.0, 0.0)
    acc_scale: tuple = (0.0, 0.0, 0.0)
    acc_misalignment: tuple = ((0.0, 0.0, 0.0),) * 3
    acc_bias: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            conv = _as_misalignment if f.name.endswith("misalignment") else _as_vector
            object.__setattr__(self, f.name, conv(f.name, getattr(self, f.name)))

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(T_g, T_a): the (3, 3) float64 matrices ``diag(1 + scale) (I + misalignment)``."""
        def t(scale, mis):
            return np.diag(1.0 + np.asarray(scale)) @ (np.eye(3) + np.asarray(mis))

        return t(self.gyro_scale, self.gyro_misalignment), t(self.acc_scale, self.acc_misalignment)

    def biases(self) -> tuple[np.ndarray, np.ndarray]:
        """(b_g (3,) rad/s, b_a (3,) m/s^2) float64."""
        return np.asarray(self.gyro_bias), np.asarray(self.acc_bias)

    def calibration(self) -> dict[str, np.ndarray]:
        """The exact inverse in the parametrisation of :class:`pidio_jax.layers.PIFeatures`:
        ``{"gyro_matrix": T_g^-1, "gyro_bias": b_g, "acc_matrix": T_a^-1, "acc_bias": b_a}``
        (float64; (3, 3) matrices, (3,) biases)."""
        tg, ta = self.matrices()
        bg, ba = self.biases()
        return {"gyro_matrix": np.linalg.inv(tg), "gyro_bias": bg,
                "acc_matrix": np.linalg.inv(ta), "acc_bias": ba}

    def apply(self, gyro: np.ndarray, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T_g w + b_g, T_a f + b_a) of (N, 3) true samples (float64; consumes no random
        numbers)."""
        tg, ta = self.matrices()
        bg, ba = self.biases()
        return gyro @ tg.T + bg, acc @ ta.T + ba

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _mis_deg(rows) -> tuple:
    """A misalignment matrix given in degrees, in rad."""
    return tuple(tuple(float(np.deg2rad(v)) for v in row) for row in rows)


_MG = 9.80665e-3  # 1 mg in m/s^2

# The fixed device of each domain (data.intrinsics="device"): specific, deliberately
# non-symmetric values per axis, within the ranges of the sensor class. They are typical
# datasheet-level magnitudes for that class, NOT checked against the datasheet PDFs here.
#
# driving: navigation-grade GNSS/INS, OXTS RT3003 class (the unit of KITTI): scale-factor errors
# ~0.1-0.2 %, axis misalignment ~0.05-0.1 deg, gyro bias a few 1e-5 rad/s (~5-9 deg/h),
# accelerometer bias ~1 mg.
DRIVING_INTRINSICS = DeviceIntrinsics(
    gyro_scale=(1.4e-3, -1.1e-3, 1.8e-3),
    gyro_misalignment=_mis_deg(((0.0, 0.06, -0.08), (0.09, 0.0, 0.05), (-0.07, 0.10, 0.0))),
    gyro_bias=(3.1e-5, -2.4e-5, 4.2e-5),
    acc_scale=(-1.6e-3, 1.2e-3, 1.0e-3),
    acc_misalignment=_mis_deg(((0.0, -0.05, 0.07), (0.08, 0.0, -0.06), (0.10, -0.09, 0.0))),
    acc_bias=(0.8 * _MG, -1.1 * _MG, 1.3 * _MG),
)

# handheld: consumer-grade smartphone MEMS, Bosch BMI160 / InvenSense MPU-6500 class (as in the
# phones of OxIOD): scale-factor errors ~0.5-1 %, axis misalignment ~0.3-0.8 deg, gyro bias
# ~3-5e-3 rad/s (0.17-0.29 deg/s), accelerometer bias tens of mg.
HANDHELD_INTRINSICS = DeviceIntrinsics(
    gyro_scale=(6.0e-3, -8.5e-3, 7.0e-3),
    gyro_misalignment=_mis_deg(((0.0, 0.45, -0.30), (0.60, 0.0, 0.35), (-0.75, 0.50, 0.0))),
    gyro_bias=(3.6e-3, -4.7e-3, 3.2e-3),
    acc_scale=(-7.5e-3, 5.5e-3, 9.0e-3),
    acc_misalignment=_mis_deg(((0.0, -0.40, 0.55), (0.70, 0.0, -0.32), (0.38, -0.65, 0.0))),
    acc_bias=(25.0 * _MG, -38.0 * _MG, 18.0 * _MG),
)

# aggressive: factory-calibrated industrial MEMS, ADIS16448 class: scale-factor errors
# ~0.2-0.4 %, axis misalignment ~0.1-0.2 deg, gyro bias ~1e-3 rad/s, accelerometer bias a
# few mg (typical magnitudes, not checked against the datasheet).
AGGRESSIVE_INTRINSICS = DeviceIntrinsics(
    gyro_scale=(2.5e-3, -3.5e-3, 3.0e-3),
    gyro_misalignment=_mis_deg(((0.0, 0.12, -0.18), (0.15, 0.0, 0.10), (-0.20, 0.14, 0.0))),
    gyro_bias=(1.2e-3, -0.8e-3, 1.5e-3),
    acc_scale=(-3.0e-3, 2.0e-3, 4.0e-3),
    acc_misalignment=_mis_deg(((0.0, -0.10, 0.16), (0.18, 0.0, -0.12), (0.11, -0.17, 0.0))),
    acc_bias=(4.0 * _MG, -6.0 * _MG, 3.0 * _MG),
)

DEVICE_INTRINSICS = {"driving": DRIVING_INTRINSICS, "handheld": HANDHELD_INTRINSICS,
                     "aggressive": AGGRESSIVE_INTRINSICS}


def resolve_intrinsics(domain: str, intrinsics) -> DeviceIntrinsics | None:
    """The DeviceIntrinsics of an ``intrinsics`` option: None or "none" -> None (no device
    errors), "device" -> the domain's :data:`DEVICE_INTRINSICS`, a DeviceIntrinsics (or a dict of
    its fields) as given. Raises ValueError for anything else."""
    if intrinsics is None or (isinstance(intrinsics, str) and intrinsics == "none"):
        return None
    if isinstance(intrinsics, str) and intrinsics == "device":
        return DEVICE_INTRINSICS[domain]
    if isinstance(intrinsics, DeviceIntrinsics):
        return intrinsics
    if isinstance(intrinsics, dict):
        return DeviceIntrinsics(**intrinsics)
    raise ValueError(
        f"unknown intrinsics {intrinsics!r}; expected one of {INTRINSICS_OPTIONS}, a "
        "DeviceIntrinsics or None"
    )


def apply_sensor_noise(
    gyro: np.ndarray,
    acc: np.ndarray,
    dt: float,
    noise: SensorNoise,
    rng: np.random.Generator,
    *,
    intrinsics: DeviceIntrinsics | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Add device errors, white noise, turn-on bias and bias random walk to noise-free samples.

    Args:
      gyro: (N, 3) true body rate, rad/s.
      acc: (N, 3) true specific force, m/s^2.
      dt: sample interval, s.
      noise: error model.
      rng: random generator (consumed in a fixed order, so results are deterministic).
      intrinsics: device errors applied first, ``T x + b`` (:class:`DeviceIntrinsics`); they
        consume no random numbers, so the noise is the same with and without them. None (the
        default) leaves ``x`` as it is.

    Returns:
      (gyro_meas (N, 3), acc_meas (N, 3), {"gyro_bias": (N, 3), "acc_bias": (N, 3)}); the biases
      are the per-sequence ones of ``noise`` (the device bias is ``intrinsics.gyro_bias`` /
      ``intrinsics.acc_bias``).
    """
    if intrinsics is not None:
        gyro, acc = intrinsics.apply(np.asarray(gyro, np.float64), np.asarray(acc, np.float64))
    n = gyro.shape[0]
    out, biases = [], {}
    for name, x, dens, b0s, rw in (
        ("gyro", gyro, noise.gyro_noise_density, noise.gyro_bias_sigma, noise.gyro_bias_rw),
        ("acc", acc, noise.acc_noise_density, noise.acc_bias_sigma, noise.acc_bias_rw),
    ):
        b0 = rng.normal(0.0, 1.0, 3) * b0s
        walk = np.cumsum(rng.normal(0.0, 1.0, (n, 3)) * (rw * np.sqrt(dt)), axis=0)
        walk = np.concatenate([np.zeros((1, 3)), walk[:-1]], axis=0)
        bias = b0 + walk
        white = rng.normal(0.0, 1.0, (n, 3)) * (dens / np.sqrt(dt))
        out.append(x + bias + white)
        biases[f"{name}_bias"] = bias
    return out[0], out[1], biases


# --------------------------------------------------------------------------------------------
# Exact integration of piecewise-constant body rate and specific force
# --------------------------------------------------------------------------------------------
def _apply(m, x):
    return jnp.einsum("...ij,...j->...i", m, x)


@lie.numpy64(1, 1)
def _exact_step(phi, acc):
    """Exp(phi), J_l(phi) acc and N(phi) acc (N = lie.so3_lambda) of (..., 3) phi and acc."""
    jac, lam = lie.so3_left_jacobian(phi), lie.so3_lambda(phi)
    return lie.so3_exp(phi), _apply(jac, acc), _apply(lam, acc)


@lie.numpy64(2, 2, 1, 0)
def _substep_inputs(rot_a, rot_b, dv_world, h):
    """(phi, f, h^2 N(phi) f) of the sub-steps R_a -> R_b with world velocity change dv_world:
    phi = so3_log(R_a^T R_b), f = J_l(phi)^-1 R_a^T dv_world / h."""
    rt = jnp.swapaxes(rot_a, -1, -2)
    phi = lie.so3_log(rt @ rot_b)
    h = h[..., None]
    acc = _apply(lie.so3_left_jacobian_inv(phi), _apply(rt, dv_world)) / h
    return phi, acc, h * h * _apply(lie.so3_lambda(phi), acc)


def _cumprod_rot(step: np.ndarray) -> np.ndarray:
    """Prefix products P_j = A_0 A_1 ... A_{j-1} (P_0 = I) by a log-depth parallel scan."""
    m = step.shape[0]
    pre = step.copy()
    shift = 1
    while shift < m:
        pre[shift:] = pre[:-shift] @ pre[shift:]
        shift *= 2
    return np.concatenate([np.eye(3)[None], pre], axis=0)


def integrate_exact(
    rot0: np.ndarray,
    vel0: np.ndarray,
    pos0: np.ndarray,
    gyro: np.ndarray,
    acc: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate IMU kinematics exactly, holding body rate and specific force constant per step.

    Args:
      rot0: (3, 3) initial world-from-body rotation.
      vel0: (3,) initial world velocity, m/s.
      pos0: (3,) initial world position, m.
      gyro: (M, 3) body rate per step, rad/s.
      acc: (M, 3) body specific force per step, m/s^2.
      dt: step length, s.

    Returns:
      rot (M+1, 3, 3), vel (M+1, 3), pos (M+1, 3) at the step boundaries.
    """
    phi = np.asarray(gyro, np.float64) * dt
    step_rot, jl_acc, n_acc = _exact_step(phi, acc)
    rot = np.einsum("ij,njk->nik", rot0, _cumprod_rot(step_rot))
    dv_body = dt * jl_acc
    dp_body = dt * dt * n_acc
    dv = np.einsum("nij,nj->ni", rot[:-1], dv_body) + G_WORLD * dt
    vel = np.concatenate([vel0[None], vel0 + np.cumsum(dv, axis=0)], axis=0)
    dp = vel[:-1] * dt + 0.5 * G_WORLD * dt * dt + np.einsum("nij,nj->ni", rot[:-1], dp_body)
    pos = np.concatenate([pos0[None], pos0 + np.cumsum(dp, axis=0)], axis=0)
    return rot, vel, pos


@dataclasses.dataclass(frozen=True)
class InternalTrajectory:
    """The 1 kHz inputs and exact truth a synthetic sequence was sampled from.

    Attributes:
      dt: sub-step length (0.001 s).
      gyro: (M, 3) body rate held over each sub-step, rad/s.
      acc: (M, 3) body specific force held over each sub-step, m/s^2.
      rot: (M+1, 3, 3), vel (M+1, 3), pos (M+1, 3): truth at the sub-step boundaries.
    """

    dt: float
    gyro: np.ndarray
    acc: np.ndarray
    rot: np.ndarray
    vel: np.ndarray
    pos: np.ndarray


def _truth_from_design(rot_d: np.ndarray, vel_d: np.ndarray, h: float) -> InternalTrajectory:
    """Piecewise-constant inputs reproducing a design (R_d, v_d) on the grid, and exact truth."""
    dv_world = vel_d[1:] - vel_d[:-1] - G_WORLD * h
    phi, acc, dp_body = _substep_inputs(rot_d[:-1], rot_d[1:], dv_world, h)
    gyro = phi / h
    dp = vel_d[:-1] * h + 0.5 * G_WORLD * h * h + (rot_d[:-1] @ dp_body[..., None])[..., 0]
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)], axis=0)
    return InternalTrajectory(h, gyro, acc, rot_d, vel_d, pos)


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
def _design_driving(rng: np.random.Generator, t: np.ndarray):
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


#: Handheld gait and jitter parameters (see _design_handheld), calibrated on the OxIOD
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
_GAIT = {
    "p_pause": 0.12, "speed_mean": 0.84, "speed_std": 0.08,
    "f0": 1.0, "f1": 0.5, "cadence_spread": 0.03, "level_spread": 0.1,
    "a_vert": 0.9, "a_vert2": 0.35, "a_surge": 0.4, "surge_phase": 0.6, "a_sway": 0.2,
    "pitch_step": -0.04, "roll_stride": 0.085, "yaw_stride": 0.05,
    "jitter_still": 0.2,
}


def _handheld_acc_jitter(f):
    """Per-axis PSD of the phone's linear jitter acceleration at gait level 1, (m/s^2)^2/Hz."""
    return 5.0e-3 * _vibration_shape(f, 8.0, 4.0, 0.0, 4.0, 14.0)


def _handheld_gyro_jitter(f):
    """Per-axis PSD of the phone's angular jitter rate at gait level 1, (rad/s)^2/Hz."""
    return 2.3e-3 * _vibration_shape(f, 8.0, 4.0, 0.0, 4.0, 11.0)


def _design_handheld(rng: np.random.Generator, t: np.ndarray):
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


#: Aggressive multirotor flight parameters (see _design_aggressive):
#:   a_man (m/s^2): rms per horizontal axis of the manoeuvre acceleration at level 1, in
#:     f_man (Hz, 4th-order high-pass, 8th-order low-pass); a_vert_ratio: vertical / horizontal;
#:   a_cruise (m/s^2), f_cruise (Hz): the slow cruise component (speeds of a few m/s);
#:   level (lo, hi): the manoeuvre level, changed every hold (s) over a ramp (s);
#:   yaw_rate (lo, hi) rad/s: peak yaw rate of the turns; yaw_turn (lo, hi) rad: their size;
#:   vib_acc / vib_gyro: per-axis rms of the rotor-induced frame vibration (m/s^2, rad/s),
#:     a resonance at vib_f0 Hz (8-35 Hz band), level 0.5 + 0.5 manoeuvre level (throttle).
_FLIGHT = {
    "a_man": 3.0, "f_man": (0.15, 1.6), "a_vert_ratio": 0.45,
    "a_cruise": 0.35, "f_cruise": (0.01, 0.06),
    "level": (0.35, 1.25), "level_hold": (4.0, 20.0), "level_ramp": (1.0, 4.0),
    "yaw_rate": (0.8, 3.5), "yaw_turn": (np.deg2rad(30), np.deg2rad(300)),
    "vib_acc": 0.3, "vib_gyro": 0.03, "vib_f0": 18.0,
}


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


def _design_aggressive(rng: np.random.Generator, t: np.ndarray):
    """A multirotor flown aggressively (drone-racing-like indoor flight).

    The world velocity is a cruise component plus band-limited manoeuvres (0.15-1.6 Hz,
    :data:`_FLIGHT`) at a level that changes every few seconds; the attitude follows from the
    thrust as for a quadrotor (differential flatness: body z along ``a + g e_z``, the heading
    given by fast yaw turns), plus the frame's rotor vibration (true motion, as the other
    domains' vibration). Tilts up to ~60 deg, body rates of several rad/s, dynamic
    accelerations of a few m/s^2; rotor drag is neglected (the specific force is along the
    thrust, up to the vibration).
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
    vel_vib = vib * _broadband(rng, t.size, h, _frame_vibration(fp["vib_acc"]), 3)
    ang_vib = vib * _broadband(rng, t.size, h, _frame_vibration(fp["vib_gyro"]), 3)
    rot = rot @ lie.euler_zyx_to_matrix_f64(ang_vib[:, 0], ang_vib[:, 1], ang_vib[:, 2])
    return rot, vel + vel_vib


_DESIGNS = {"driving": _design_driving, "handheld": _design_handheld,
            "aggressive": _design_aggressive}


# --------------------------------------------------------------------------------------------
# Domains, sizes, generation
# --------------------------------------------------------------------------------------------
_KITTI_FRAMES = {"00": 4541, "01": 1101, "02": 4661, "04": 271, "05": 2761, "06": 1101,
                 "07": 1101, "08": 4071, "09": 1591, "10": 1201}
_OXIOD_HANDHELD = {1: 7, 2: 3, 3: 5, 4: 5, 5: 4}  # data folder -> number of sequences
#: Aggressive-flight sequences (name suffix -> full-size duration, s; the test ones are
#: :data:`pidio_jax.data.splits.AGGRESSIVE_TEST`):
#: 1220 s train, 400 s test at full size (the handheld domain's medium size has 1750 s train);
#: each at least 80 s, so that at medium size (>= 20 s) the 10 % validation tail holds a 2 s
#: window (at small size every flight lasts the 12 s minimum: use val_fraction >= 0.17).
_FLIGHTS = {"00": 140.0, "01": 95.0, "02": 160.0, "03": 100.0, "04": 120.0, "05": 85.0,
            "06": 150.0, "07": 110.0, "08": 130.0, "09": 80.0, "10": 90.0, "11": 115.0,
            "12": 145.0, "13": 100.0}
MIN_SEQUENCE_S = 12.0


def domain_layout(domain: str) -> list[tuple[str, float, str]]:
    """Full-size (name, duration_s, split) list of a synthetic domain ('train' or 'test')."""
    if domain == "driving":
        return [(f"drive_{k}", n / 10.0, "test" if k in KITTI_TEST else "train")
                for k, n in _KITTI_FRAMES.items()]
    if domain == "handheld":
        out = []
        test = set(OXIOD_HANDHELD_TEST)
        n_test = len(test)
        n_train = sum(_OXIOD_HANDHELD.values()) - n_test
        for k, count in _OXIOD_HANDHELD.items():
            for j in range(1, count + 1):
                is_test = (f"data{k}", j) in test
                dur = 1800.0 / n_test if is_test else 7000.0 / n_train
                out.append((f"handheld/data{k}/imu{j}", dur, "test" if is_test else "train"))
        return out
    if domain == "aggressive":
        return [(f"flight_{k}", d, "test" if k in AGGRESSIVE_TEST else "train")
                for k, d in _FLIGHTS.items()]
    raise ValueError(f"unknown synthetic domain {domain!r}; expected one of {tuple(_DESIGNS)}")


def sample_counts(duration_s: float, rate_hz: int = IMU_RATE_HZ) -> tuple[int, int, int]:
    """(n, m, substeps): the sequence of ``duration_s`` at ``rate_hz`` has n IMU samples, sample k
    being sub-step ``k * substeps`` of the m-step 1 kHz truth grid.

    The grid is the same at every rate: ``m = 10 round(100 duration_s)`` (whole 100 Hz
    samples, as before the rate option), so one (seed, index) gives the same motion at every
    rate; ``n = m // substeps`` with ``substeps = 1000 / rate_hz`` (at 100 Hz n =
    ``round(100 duration_s)``; at 20 Hz up to 40 ms of the grid's tail are not sampled).
    """
    rate_hz = synthetic_rate(rate_hz)
    m = int(round(duration_s * IMU_RATE_HZ)) * SUBSTEPS
    sub = INTERNAL_RATE_HZ // rate_hz
    return m // sub, m, sub


def _seq_seed(seed: int, domain: str, index: int, stream: int) -> np.random.Generator:
    dom = {"driving": 1, "handheld": 2, "aggressive": 3}[domain]
    return np.random.default_rng(np.random.SeedSequence([int(seed), dom, index, stream]))


def simulate_sequence(
    domain: str,
    duration_s: float,
    *,
    seed: int = 0,
    index: int = 0,
    name: str | None = None,
    noise: SensorNoise | None = None,
    intrinsics: DeviceIntrinsics | str | None = None,
    rate_hz: int = IMU_RATE_HZ,
    sampling: str = "point",
    return_internal: bool = False,
):
    """Simulate one sequence of a synthetic domain.

    Args:
      domain: "driving", "handheld" or "aggressive".
      duration_s: length in seconds (the 1 kHz grid is rounded to whole 100 Hz samples at
        every rate; see :func:`sample_counts`).
      seed: domain seed; together with ``index`` fully determines the motion and the noise.
      index: sequence index inside the domain (gives each sequence its own random stream).
      name: sequence name (default ``f"{domain}_{index}"``).
      noise: sensor error model; None uses the domain default, ``SensorNoise()`` is noise-free.
      intrinsics: device errors (see :func:`resolve_intrinsics`): None or "none" (default) for
        none, "device" for the domain's :data:`DEVICE_INTRINSICS`, or a DeviceIntrinsics.
        They consume no random numbers: the motion and the noise do not depend on them.
      rate_hz: IMU rate, one of :data:`RATE_OPTIONS` (default 100). Sample k is the sub-step
        input ``1000 / rate_hz * k`` of the 1 kHz signal (a point sample, as at 100 Hz), the
        truth is taken at the same instants, and the sensor noise is that of
        :func:`apply_sensor_noise` with ``dt = 1 / rate_hz`` (white-noise std
        ``density * sqrt(rate_hz)``, bias random-walk step ``rw * sqrt(dt)``). The motion is
        the same at every rate; the noise draws differ (their number is the sample count).
      sampling: "point" (default: sample k is the sub-step input at its instant) or "average"
        (sample k is the mean of the sub-step inputs over its interval ``[t_k, t_k + 1 /
        rate_hz)``, an integrating sensor; the truth is still taken at the sample instants).
        Point samples of the handheld domain's 4-14 Hz hand jitter leave 1.6-1.9 mrad (rms) of
        rotation error per 0.1 s between the integrated noise-free gyro and the truth; averaged
        samples 0.002 mrad (:func:`gyro_sampling_error`). The noise draws are the same for
        both.
      return_internal: also return the 1 kHz :class:`InternalTrajectory`.

    Returns:
      ImuSequence at ``rate_hz`` (meta has ``gyro_true``/``acc_true``-free fields only; the
      noise-free samples are ``meta['gyro_clean']``/``meta['acc_clean']`` (N, 3); with device errors
      ``meta['intrinsics']`` holds their :meth:`DeviceIntrinsics.as_dict`), and optionally the
      internal trajectory.
    """
    if noise is None:
        noise = DEFAULT_NOISE[domain]
    intrinsics = resolve_intrinsics(domain, intrinsics)
    rate_hz = synthetic_rate(rate_hz)
    sampling = check_sampling(sampling)
    n, m, sub = sample_counts(duration_s, rate_hz)
    h = 1.0 / INTERNAL_RATE_HZ
    t_grid = np.arange(m + 1) * h
    rot_d, vel_d = _DESIGNS[domain](_seq_seed(seed, domain, index, 0), t_grid)
    traj = _truth_from_design(rot_d, vel_d, h)
    k = np.arange(n) * sub
    if sampling == "point":
        gyro_clean, acc_clean = traj.gyro[k], traj.acc[k]
    else:  # equal sub-steps: the time average is the plain mean of the n * sub inputs
        gyro_clean, acc_clean = (x[: n * sub].reshape(n, sub, 3).mean(axis=1)
                                 for x in (traj.gyro, traj.acc))
    gyro, acc, biases = apply_sensor_noise(
        gyro_clean, acc_clean, 1.0 / rate_hz, noise, _seq_seed(seed, domain, index, 1),
        intrinsics=intrinsics,
    )
    seq = ImuSequence(
        name=name or f"{domain}_{index}",
        t=np.arange(n) / rate_hz,
        gyro=gyro,
        acc=acc,
        rot=traj.rot[k],
        pos=traj.pos[k],
        vel=traj.vel[k],
        meta={
            "domain": domain,
            "source": "synthetic",
            "rate_hz": float(rate_hz),
            "internal_rate_hz": float(INTERNAL_RATE_HZ),
            "units": {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "pos": "m", "vel": "m/s"},
            "files": [],
            "seed": int(seed),
            "index": int(index),
            "noise": noise.as_dict(),
            "gyro_clean": gyro_clean,
            "acc_clean": acc_clean,
            **biases,
        },
    )
    if intrinsics is not None:  # absent for "none": its meta carries no intrinsics
        seq.meta["intrinsics"] = intrinsics.as_dict()
    if sampling != "point":  # absent for "point" (its meta carries no sampling key)
        seq.meta["sampling"] = sampling
    return (seq, traj) if return_internal else seq


_SEQ_ARRAYS = ("t", "gyro", "acc", "rot", "pos", "vel")
_META_ARRAYS = ("gyro_clean", "acc_clean", "gyro_bias", "acc_bias")


def generate_domain(
    domain: str,
    *,
    size="full",
    seed: int = 0,
    noise: SensorNoise | dict | None = None,
    intrinsics: DeviceIntrinsics | dict | str | None = "none",
    rate_hz: int = IMU_RATE_HZ,
    sampling: str = "point",
    cache_dir: str | None = None,
) -> list[ImuSequence]:
    """All sequences of a synthetic domain (each with ``meta['split']`` = 'train' | 'test').

    Args:
      domain: "driving", "handheld" or "aggressive".
      size: "full" (paper-like durations), "medium", "small" or a float duration scale;
        every sequence lasts at least 12 s.
      seed: generation seed.
      noise: SensorNoise, a dict of its fields, or None for the domain default.
      intrinsics: device errors, the same for every sequence (see :func:`resolve_intrinsics`):
        "none" (default) or None, "device" (the domain's :data:`DEVICE_INTRINSICS`), or a
        DeviceIntrinsics or a dict of its fields.
      rate_hz: IMU rate, one of :data:`RATE_OPTIONS` (default 100; see
        :func:`simulate_sequence`).
      sampling: "point" (default) or "average" (see :func:`simulate_sequence`).
      cache_dir: if given, the result is cached in ``<cache_dir>/synthetic_<domain>_<hash>.npz``
        named by a hash of (domain, durations, seed, noise, generator version) and, with device
        errors only, of the intrinsics and their model version, and, at rates other than
        100 Hz only, of the rate, and, with averaged samples only, of the sampling (so the
        names of "none" point-sampled data at 100 Hz are those from before these options
        existed); the key stored inside also covers the package version and the code of
        :data:`CODE_MODULES` (:func:`pidio_jax.data._cache.stamped_key`), so a file written by
        other code, or an invalid or partial file, is rebuilt.

    Returns:
      List of ImuSequence in layout order (see :func:`domain_layout`).
    """
    if noise is None:
        noise = DEFAULT_NOISE[domain]
    elif isinstance(noise, dict):
        noise = SensorNoise(**noise)
    intrinsics = resolve_intrinsics(domain, intrinsics)
    rate_hz = synthetic_rate(rate_hz)
    scale = size_scale(size)
    layout = [
        (name, max(d * scale, MIN_SEQUENCE_S), split) for name, d, split in domain_layout(domain)
    ]
    key_fields = {
        "v": _VERSION,
        "domain": domain,
        "layout": layout,
        "seed": int(seed),
        "noise": noise.as_dict(),
    }
    if intrinsics is not None:  # "none" keeps the key (and cache file) it had before
        key_fields["intrinsics"] = {"v": _INTRINSICS_VERSION, **intrinsics.as_dict()}
    if rate_hz != IMU_RATE_HZ:  # 100 Hz keeps the key (and cache file) it had before
        key_fields["rate_hz"] = rate_hz
    if check_sampling(sampling) != "point":  # "point" keeps the key it had before
        key_fields["sampling"] = sampling
    name_key = _cache.config_hash(key_fields)
    key = _cache.stamped_key(name_key, CODE_MODULES)
    path = None
    if cache_dir:
        path = os.path.join(cache_dir, f"synthetic_{domain}_{name_key}.npz")
        lengths = [sample_counts(d, rate_hz)[0] for _, d, _ in layout]

        def check(z):
            total = sum(lengths)
            sizes_ok = all(z[a].shape[0] == total for a in _SEQ_ARRAYS + _META_ARRAYS)
            return sizes_ok and list(z["lengths"]) == lengths

        z = _cache.load_npz_checked(path, key, _SEQ_ARRAYS + _META_ARRAYS + ("lengths",), check)
        if z is not None:
            return _unpack(domain, layout, z, noise, seed, intrinsics, rate_hz, sampling)
    seqs = [
        simulate_sequence(
            domain, d, seed=seed, index=i, name=name, noise=noise, intrinsics=intrinsics,
            rate_hz=rate_hz, sampling=sampling,
        )
        for i, (name, d, _) in enumerate(layout)
    ]
    for s, (_, _, split) in zip(seqs, layout, strict=True):
        s.meta["split"] = split
    if path:
        arrays = {a: np.concatenate([getattr(s, a) for s in seqs]) for a in _SEQ_ARRAYS}
        arrays.update({a: np.concatenate([s.meta[a] for s in seqs]) for a in _META_ARRAYS})
        arrays["lengths"] = np.array([len(s) for s in seqs])
        _cache.save_npz_atomic(path, key, arrays)
    return seqs


def _unpack(domain, layout, z, noise, seed, intrinsics=None, rate_hz=IMU_RATE_HZ,
            sampling="point"):
    bounds = np.concatenate([[0], np.cumsum(z["lengths"])])
    seqs = []
    for i, (name, _, split) in enumerate(layout):
        sl = slice(bounds[i], bounds[i + 1])
        meta = {
            "domain": domain, "source": "synthetic", "rate_hz": float(rate_hz),
            "internal_rate_hz": float(INTERNAL_RATE_HZ),
            "units": {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "pos": "m", "vel": "m/s"},
            "files": [], "seed": int(seed), "index": i, "noise": noise.as_dict(), "split": split,
        }
        meta.update({a: z[a][sl] for a in _META_ARRAYS})
        if intrinsics is not None:
            meta["intrinsics"] = intrinsics.as_dict()
        if sampling != "point":
            meta["sampling"] = sampling
        seqs.append(ImuSequence(name, *(z[a][sl] for a in _SEQ_ARRAYS), meta=meta))
    return seqs


# --------------------------------------------------------------------------------------------
# The synthetic data sources (pidio_jax.data.sources)
# --------------------------------------------------------------------------------------------
#: Prefix of a domain's sequence names that its split ids leave out ("handheld/data1/imu2" is
#: the id "data1/imu2", as OxIOD's).
_ID_PREFIX = {"handheld": "handheld/"}


def data_block(c) -> None:
    """The splits of the synthetic domain ``c.domain`` in a data config ``c``: the layout's
    (:func:`domain_layout`), which mirror the paper's splits of KITTI and OxIOD and
    :data:`pidio_jax.data.splits.AGGRESSIVE_TEST`."""
    prefix = _ID_PREFIX.get(c.domain, "")
    layout = domain_layout(c.domain)
    c.splits.train = tuple(n[len(prefix):] for n, _, s in layout if s == "train")
    c.splits.test = tuple(n[len(prefix):] for n, _, s in layout if s == "test")


def load(domain: str, data_cfg, ids) -> dict[str, list[ImuSequence]]:
    """The sequences ``ids[split]`` of each split of the synthetic ``domain``, generated (or read
    from the cache ``data_cfg.cache_dir``) by :func:`generate_domain` with the config's size,
    seed, noise, intrinsics, rate and sampling, as {"train": [...], "test": [...], "val": [...]}.

    Raises:
      ValueError: an id that is not a sequence of the domain.
    """
    seqs = generate_domain(
        domain, size=data_cfg.size, seed=data_cfg.seed, noise=dict(data_cfg.noise),
        intrinsics=data_cfg.get("intrinsics", "none"),
        rate_hz=int(data_cfg.get("rate_hz", IMU_RATE_HZ)),
        sampling=data_cfg.get("sampling", "point"), cache_dir=data_cfg.get("cache_dir") or None,
    )
    prefix = _ID_PREFIX.get(domain, "")
    by_name = {s.name: s for s in seqs}

    def pick(names):
        missing = [i for i in names if prefix + i not in by_name]
        if missing:
            raise ValueError(f"{data_cfg.source}: unknown sequence ids {missing}")
        return [by_name[prefix + i] for i in names]

    return {split: pick(ids[split]) for split in ("train", "test", "val")}


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------
def gyro_sampling_error(seq: ImuSequence, chunk: int = 10) -> float:
    """rms (rad) over the sequence's ``chunk``-sample intervals of the rotation between the
    noise-free gyro samples (``meta["gyro_clean"]``), integrated at constant rate per sample,
    and the truth ``R_i^T R_j``: the error the sampling alone leaves in a PI feature's rotation
    (1.6-1.9 mrad per 0.1 s on the medium handheld test sequences' point samples, 0.002 mrad
    averaged; ``experiments.describe_data`` prints it). Float64."""
    import jax

    from pidio_jax import preintegration

    n = (len(seq.t) - 1) // chunk * chunk
    with jax.enable_x64(True):
        feats = np.asarray(preintegration.pi_features(
            seq.meta["gyro_clean"][None, :n], np.zeros((1, n, 3)), np.diff(seq.t)[None, :n],
            chunk=chunk))[0]
        rel = np.einsum("kji,kjl->kil", seq.rot[0:n:chunk], seq.rot[chunk : n + 1 : chunk])
        r = np.asarray(lie.so3_log(np.swapaxes(np.asarray(lie.so3_exp(feats[:, :3])), -1, -2)
                                   @ rel))
    return float(np.sqrt(np.mean(np.sum(r**2, axis=-1))))


def velocity_sampling_error(seq: ImuSequence, chunk: int = 10, method: str = "accurate"
                            ) -> float:
    """rms (m/s) over the sequence's ``chunk``-sample intervals of the velocity change that the
    noise-free samples (``meta["gyro_clean"]``, ``meta["acc_clean"]``) preintegrate to by
    ``method``, against the truth's (:func:`pidio_jax.data.windows.preintegration_targets`):
    what the sampling and the method's discretisation alone leave in a PI feature's dv, i.e.
    the floor of an accelerometer calibration fit to those targets
    (``experiments.describe_data`` prints it for both methods). Float64."""
    import jax

    from pidio_jax import preintegration
    from pidio_jax.data import windows

    n = (len(seq.t) - 1) // chunk * chunk
    u = np.arange(0, n, chunk)
    vel = windows.sequence_velocity(seq)
    with jax.enable_x64(True):
        feats = np.asarray(preintegration.pi_features(
            seq.meta["gyro_clean"][None, :n], seq.meta["acc_clean"][None, :n],
            np.diff(seq.t)[None, :n], chunk=chunk, method=method))[0]
    target = windows.preintegration_targets(seq.rot[u], seq.pos[u], vel[u], seq.pos[u + chunk],
                                            vel[u + chunk], seq.t[u + chunk] - seq.t[u])
    return float(np.sqrt(np.mean(np.sum((feats[:, 3:6] - target[:, :3]) ** 2, axis=-1))))


def dynamic_acceleration(seq: ImuSequence) -> np.ndarray:
    """Dynamic acceleration (N,) in m/s^2: norm of the world-frame body acceleration excluding
    gravity, ``|| dv/dt ||``.

    Computed from the ground-truth velocity by central differences at the IMU rate (one-sided at
    the ends), or from the position by second differences when ``seq.vel`` is None.
    """
    t = seq.t
    if seq.vel is not None:
        a = np.gradient(seq.vel, t, axis=0)
    else:
        a = np.gradient(np.gradient(seq.pos, t, axis=0), t, axis=0)
    return np.linalg.norm(a, axis=-1)


def domain_statistics(seqs: Sequence[ImuSequence]) -> dict:
    """Summary statistics of a list of sequences.

    Returns a dict with ``num_sequences``, ``duration_s`` (total), and for ``dyn_acc`` (m/s^2,
    see :func:`dynamic_acceleration`), ``gyro_norm`` (rad/s, measured), ``yaw_rate`` (rad/s,
    world-z component of the true rate, from the ground-truth rotations), ``speed`` (m/s, when
    velocity is known) the percentiles p10, p50, p90, p99 and the max.
    """

    def pct(x):
        q = np.percentile(x, [10, 50, 90, 99])
        return {"p10": q[0], "p50": q[1], "p90": q[2], "p99": q[3], "max": float(np.max(x))}

    dyn = np.concatenate([dynamic_acceleration(s) for s in seqs])
    gyr = np.concatenate([np.linalg.norm(s.gyro, axis=-1) for s in seqs])
    yaw = []
    for s in seqs:
        rel = np.swapaxes(s.rot[:-1], -1, -2) @ s.rot[1:]
        w_body = lie.so3_log_f64(rel) / np.diff(s.t)[:, None]
        yaw.append(np.abs(np.einsum("nj,nj->n", s.rot[:-1, 2], w_body)))
    out = {
        "num_sequences": len(seqs),
        "duration_s": float(sum(s.duration for s in seqs)),
        "dyn_acc": pct(dyn),
        "gyro_norm": pct(gyr),
        "yaw_rate": pct(np.concatenate(yaw)),
    }
    if all(s.vel is not None for s in seqs):
        out["speed"] = pct(np.concatenate([np.linalg.norm(s.vel, axis=-1) for s in seqs]))
    return out
