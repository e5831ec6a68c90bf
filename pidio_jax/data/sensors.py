"""The synthetic IMU's sensor models: white noise, turn-on bias and bias random walk
(:class:`SensorNoise`, one per domain) and a device's fixed scale-factor, misalignment and bias
errors (:class:`DeviceIntrinsics`, :data:`DEVICE_INTRINSICS`), applied to the noise-free samples
of a synthetic sequence by :func:`apply_sensor_noise`.

The vibration of the car body, the hand jitter of the phone and the rotor vibration of the
multirotor are true motion (:mod:`pidio_jax.data.motion`: they are in the design, hence in the
exact truth), not sensor noise; the sensor model adds white noise and biases only, and, with
``intrinsics="device"``, the fixed errors of the domain's device.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np

from pidio_jax.schema import INTRINSICS_OPTIONS

#: Version of the device-intrinsics model, part of the cache key of ``intrinsics="device"``
#: data only (so the keys of "none" data stay those they had); bump when DeviceIntrinsics, its
#: application or DEVICE_INTRINSICS change.
INTRINSICS_VERSION = 1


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
# car body, modelled in the design (design_driving), not here: together they give KITTI's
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
# per axis std). The frame vibration of the rotors is motion (design_aggressive), not noise.
AGGRESSIVE_NOISE = SensorNoise(
    gyro_noise_density=1.7e-4,
    acc_noise_density=2.0e-3,
    gyro_bias_sigma=1e-2,
    acc_bias_sigma=5e-2,
    gyro_bias_rw=2e-5,
    acc_bias_rw=3e-3,
)

DEFAULT_NOISE = types.MappingProxyType({"driving": DRIVING_NOISE, "handheld": HANDHELD_NOISE,
                 "aggressive": AGGRESSIVE_NOISE})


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

DEVICE_INTRINSICS = types.MappingProxyType({
    "driving": DRIVING_INTRINSICS, "handheld": HANDHELD_INTRINSICS,
    "aggressive": AGGRESSIVE_INTRINSICS})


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

