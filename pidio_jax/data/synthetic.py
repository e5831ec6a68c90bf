"""The synthetic data sources: sequences of the three synthetic domains with exact
continuous-time ground truth, generated and cached (:func:`generate_domain`,
:func:`simulate_sequence`).

Each sequence is the motion of its domain's design (:mod:`pidio_jax.data.motion`) seen through
the domain's sensor model (:mod:`pidio_jax.data.sensors`). The sequences and splits of each
domain (:func:`domain_layout`):

* ``driving``: ``drive_00`` ... ``drive_10`` (no 03) have the durations of KITTI odometry 00-10;
  test = 05, 07, 10 (about 1734 s train, 506 s test).
* ``handheld``: 24 sequences named as OxIOD's handheld folders (``handheld/data<k>/imu<j>``);
  the paper's test split (data1: 2, 5, 6; data3: 1; data4: 1, 3; data5: 1) has 1800 s, the rest
  7000 s.
* ``aggressive``: 14 sequences ``flight_00`` ... ``flight_13`` with an ADIS16448-class IMU
  (:data:`pidio_jax.data.sensors.AGGRESSIVE_NOISE`, EuRoC's); test = 03, 07, 10, 13 (1220 s
  train, 400 s test at full size).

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

Generation is vectorised numpy (Python loops run only over motion events, a few hundred per
sequence); the Lie-group maps are those of :mod:`pidio_jax.lie`, evaluated in float64 on whole
arrays through :func:`pidio_jax.lie.numpy64`. The full size of both domains takes a few seconds
and is cached on disk.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import types

import jax.numpy as jnp
import numpy as np

from pidio_jax import lie
from pidio_jax.data import _cache
from pidio_jax.data.motion import DESIGNS, G_WORLD
from pidio_jax.data.sensors import (
    AGGRESSIVE_NOISE,
    DEFAULT_NOISE,
    DRIVING_NOISE,
    HANDHELD_NOISE,
    INTRINSICS_VERSION,
    DeviceIntrinsics,
    SensorNoise,
    apply_sensor_noise,
    resolve_intrinsics,
)
from pidio_jax.data.splits import AGGRESSIVE_TEST, KITTI_TEST, OXIOD_HANDHELD_TEST
from pidio_jax.data.types import ImuSequence
from pidio_jax.registry import Rate, Source
from pidio_jax.schema import (
    IMU_RATE_HZ,
    INTERNAL_RATE_HZ,
    RATE_OPTIONS,
    SAMPLING_OPTIONS,
    Field,
    size_scale,
)
from pidio_jax.schema import grid_rate as synthetic_rate

log = logging.getLogger(__name__)

SUBSTEPS = INTERNAL_RATE_HZ // IMU_RATE_HZ
_VERSION = 3  # bump when the generator changes (renames the cache files); 3: calibrated spectra
#: The modules whose code computes the cached sequences: the generator, the motion designs and
#: the sensor models (with what they import; see :func:`pidio_jax.data._cache.code_digest`).
CODE_MODULES = ("pidio_jax.data.synthetic", "pidio_jax.data.motion", "pidio_jax.data.sensors")


def check_sampling(sampling) -> str:
    """``sampling`` if it is one of :data:`SAMPLING_OPTIONS`, else ValueError."""
    if not isinstance(sampling, str) or sampling not in SAMPLING_OPTIONS:
        raise ValueError(f"unknown sampling {sampling!r}; expected one of {SAMPLING_OPTIONS}")
    return sampling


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


def _truth_from_design(rot_d: np.ndarray, vel_d: np.ndarray, h: float,
                       g_world: np.ndarray = G_WORLD) -> InternalTrajectory:
    """Piecewise-constant inputs reproducing a design (R_d, v_d) on the grid, and exact truth,
    under the world gravity ``g_world`` (3,) m/s^2 (default :data:`G_WORLD`)."""
    dv_world = vel_d[1:] - vel_d[:-1] - g_world * h
    phi, acc, dp_body = _substep_inputs(rot_d[:-1], rot_d[1:], dv_world, h)
    gyro = phi / h
    dp = vel_d[:-1] * h + 0.5 * g_world * h * h + (rot_d[:-1] @ dp_body[..., None])[..., 0]
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)], axis=0)
    return InternalTrajectory(h, gyro, acc, rot_d, vel_d, pos)


# --------------------------------------------------------------------------------------------
# Randomized domains (data.randomize)
# --------------------------------------------------------------------------------------------
#: Version of the randomized generation (the draws and how they are applied), part of the
#: cache key of randomized data only; bump when :class:`Randomize`, :func:`draw_recording` or
#: :func:`_randomized_samples` change.
RANDOMIZE_VERSION = 1
#: The motion models a randomized domain mixes (:data:`pidio_jax.data.motion.DESIGNS`).
MOTIONS = tuple(DESIGNS)
#: The ranges drawn log-uniformly (positive, spanning decades); the other ranges are uniform.
_LOG_RANGES = ("vibration_scale", "gyro_noise_density", "acc_noise_density", "gyro_bias_sigma",
               "acc_bias_sigma", "gyro_bias_rw", "acc_bias_rw")
_NOISE_RANGES = ("gyro_noise_density", "acc_noise_density", "gyro_bias_sigma",
                 "acc_bias_sigma", "gyro_bias_rw", "acc_bias_rw")


@dataclasses.dataclass(frozen=True)
class Randomize:
    """What a randomized synthetic domain draws per recording (``data.randomize``; each
    ``(lo, hi)`` a range, drawn uniformly, or log-uniformly for the scales and the sensor
    parameters, which span decades).

    Attributes:
      enabled: draw per recording (False: the domain's own fixed sensor, mounting and motion).
      motions: the motion models mixed (:data:`MOTIONS`: driving, handheld, aggressive), as
        many recordings of each in each split as its count allows, in a seeded order
        (:func:`mixture`); () the source's own domain only.
      speed_scale: (lo, hi) factor on the motion's speeds (uniform).
      vibration_scale: (lo, hi) factor on its vibration or hand jitter (log-uniform).
      gyro_noise_density: (lo, hi) rad/s/sqrt(Hz) white noise (log-uniform; (0, 0): none).
        The defaults of the sensor ranges span tactical-grade (fibre-optic / high-end MEMS,
        ARW ~0.01 deg/sqrt(h), ~3 ug/sqrt(Hz)-class accelerometers) to consumer MEMS (phone
        IMUs, ~0.015 deg/s/sqrt(Hz), ~300 ug/sqrt(Hz)).
      acc_noise_density: (lo, hi) m/s^2/sqrt(Hz).
      gyro_bias_sigma: (lo, hi) rad/s, std of the turn-on bias.
      acc_bias_sigma: (lo, hi) m/s^2.
      gyro_bias_rw: (lo, hi) rad/s^2/sqrt(Hz), bias random walk (the bias instability).
      acc_bias_rw: (lo, hi) m/s^3/sqrt(Hz).
      scale_error: per-axis scale-factor errors uniform in +-scale_error (fraction).
      misalignment_deg: per-pair axis misalignments uniform in +-misalignment_deg, deg.
      mount_deg: (lo, hi) deg, the angle of the body-to-IMU rotation, with the angle density
        of a uniform rotation restricted to the range about a uniform axis ((0, 180): any
        rotation, uniform on SO(3); (0, 0): the IMU axes are the body's).
      lever_arm_m: (lo, hi) m, the length of the IMU's offset from the body origin, in a
        uniform direction (body frame).
      gravity: (lo, hi) m/s^2, the magnitude of gravity (uniform; Earth's surface spans
        9.78-9.83).
      time_offset_s: the IMU clock's offset from the truth's, uniform in +-time_offset_s, s.
      jitter_s: the std of each sample's timing jitter, drawn per recording uniform in
        [0, jitter_s], s.
    """

    enabled: bool = False
    motions: tuple = ()
    speed_scale: tuple = (0.7, 1.3)
    vibration_scale: tuple = (0.5, 2.0)
    gyro_noise_density: tuple = (3e-6, 3e-4)
    acc_noise_density: tuple = (3e-5, 4e-3)
    gyro_bias_sigma: tuple = (1e-5, 1e-2)
    acc_bias_sigma: tuple = (1e-3, 1e-1)
    gyro_bias_rw: tuple = (1e-7, 5e-5)
    acc_bias_rw: tuple = (1e-6, 3e-3)
    scale_error: float = 0.01
    misalignment_deg: float = 1.0
    mount_deg: tuple = (0.0, 180.0)
    lever_arm_m: tuple = (0.0, 0.3)
    gravity: tuple = (9.78, 9.835)
    time_offset_s: float = 0.005
    jitter_s: float = 0.0005

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, tuple) and f.name != "motions":
                object.__setattr__(self, f.name, tuple(float(x) for x in v))
            elif f.name == "motions":
                object.__setattr__(self, f.name, tuple(str(x) for x in v))
            elif f.name != "enabled":
                object.__setattr__(self, f.name, float(v))
            problem = _randomize_problem(f.name, getattr(self, f.name))
            if problem:
                raise ValueError(f"Randomize.{f.name}={v!r}: must be {problem}")

    @classmethod
    def from_config(cls, block) -> Randomize | None:
        """The Randomize of a ``data.randomize`` block (a ConfigDict or dict; absent fields
        keep their defaults), or None when it is absent or not enabled."""
        if block is None:
            return None
        d = dict(block)
        if not d.get("enabled", False):
            return None
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"data.randomize: unknown fields {unknown}; expected {sorted(names)}")
        return cls(**d)

    def as_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


#: The rule of each Randomize field, as the schema states it.
RANDOMIZE_RULES = types.MappingProxyType({
    "enabled": "True or False (True needs data.intrinsics='none': the draws hold the device "
               "errors)",
    "motions": f"a tuple of motion models of {MOTIONS}, no repeats (empty: the source's own)",
    "speed_scale": "a range (lo, hi) with 0 < lo <= hi",
    "vibration_scale": "a range (lo, hi) with 0 < lo <= hi",
    **{k: "a range (lo, hi) with 0 < lo <= hi, or (0, 0)" for k in _NOISE_RANGES},
    "scale_error": "a finite number in [0, 0.5)",
    "misalignment_deg": "a finite number in [0, 10]",
    "mount_deg": "a range (lo, hi) with 0 <= lo <= hi <= 180",
    "lever_arm_m": "a range (lo, hi) with 0 <= lo <= hi <= 10",
    "gravity": "a range (lo, hi) with 9 <= lo <= hi <= 10.5",
    "time_offset_s": "a finite number in [0, 0.1]",
    "jitter_s": "a finite number in [0, 0.01]",
})


def _range_ok(v, lo_min, hi_max, positive=False, zero_ok=False) -> bool:
    if isinstance(v, (str, bytes)) or len(v) != 2 or any(isinstance(x, bool) for x in v):
        return False
    lo, hi = (float(x) for x in v)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        return False
    if zero_ok and lo == hi == 0.0:
        return True
    return (lo > 0 if positive else lo >= lo_min) and hi <= hi_max


def _randomize_problem(name: str, v) -> str:
    """'' when ``v`` is a valid value of the Randomize field ``name``, else its rule."""
    try:
        if name == "enabled":
            ok = isinstance(v, bool)
        elif name == "motions":
            ok = (not isinstance(v, str) and all(isinstance(m, str) and m in MOTIONS for m in v)
                  and len(set(v)) == len(v))
        elif name in ("speed_scale", "vibration_scale"):
            ok = _range_ok(v, 0.0, np.inf, positive=True)
        elif name in _NOISE_RANGES:
            ok = _range_ok(v, 0.0, np.inf, positive=True, zero_ok=True)
        elif name == "mount_deg":
            ok = _range_ok(v, 0.0, 180.0)
        elif name == "lever_arm_m":
            ok = _range_ok(v, 0.0, 10.0)
        elif name == "gravity":
            ok = _range_ok(v, 9.0, 10.5)
        else:
            hi = {"scale_error": 0.5, "misalignment_deg": 10.0, "time_offset_s": 0.1,
                  "jitter_s": 0.01}[name]
            x = float(v)
            ok = (not isinstance(v, bool) and np.isfinite(x) and 0.0 <= x
                  and (x < hi if name == "scale_error" else x <= hi))
    except (TypeError, ValueError):
        ok = False
    return "" if ok else RANDOMIZE_RULES[name]


def _check_randomize_field(name: str):
    """The schema check of the field ``data.randomize.<name>``."""
    def check(v, get):
        if _randomize_problem(name, v):
            return False
        if name == "enabled" and v:
            return get("data.intrinsics") == "none"
        return True
    return check


_RANDOMIZE_DOCS = types.MappingProxyType({
    "enabled": "Draw each generated recording's sensor, mounting, gravity, timing and motion "
               "from the ranges of data.randomize (a seed's draws are fixed; False: the "
               "domain's own fixed model, docs/datasets.md).",
    "motions": "Randomized: the motion models mixed, one per recording, balanced in each "
               "split, in a seeded order (empty: the source's domain).",
    "speed_scale": "Randomized: factor on the motion's speeds (uniform).",
    "vibration_scale": "Randomized: factor on the motion's vibration / hand jitter "
                       "(log-uniform).",
    "gyro_noise_density": "Randomized: gyro white noise, rad/s/sqrt(Hz) (log-uniform).",
    "acc_noise_density": "Randomized: accelerometer white noise, m/s^2/sqrt(Hz) "
                         "(log-uniform).",
    "gyro_bias_sigma": "Randomized: std of the gyro turn-on bias, rad/s (log-uniform).",
    "acc_bias_sigma": "Randomized: std of the accelerometer turn-on bias, m/s^2 "
                      "(log-uniform).",
    "gyro_bias_rw": "Randomized: gyro bias random walk, rad/s^2/sqrt(Hz) (log-uniform).",
    "acc_bias_rw": "Randomized: accelerometer bias random walk, m/s^3/sqrt(Hz) "
                   "(log-uniform).",
    "scale_error": "Randomized: scale-factor errors uniform in +- this (fraction), per axis.",
    "misalignment_deg": "Randomized: axis misalignments uniform in +- this, deg.",
    "mount_deg": "Randomized: angle range of the body-to-IMU rotation, deg ((0, 180): any).",
    "lever_arm_m": "Randomized: length range of the IMU's lever arm from the body origin, m.",
    "gravity": "Randomized: gravity magnitude range, m/s^2.",
    "time_offset_s": "Randomized: IMU-to-truth clock offset uniform in +- this, s.",
    "jitter_s": "Randomized: the largest std of the per-sample timing jitter, s.",
})


def randomize_fields() -> tuple[Field, ...]:
    """The ``data.randomize.*`` fields of the synthetic sources (defaults: :class:`Randomize`'s;
    older configs read them at their defaults, randomization off)."""
    out = []
    for f in dataclasses.fields(Randomize):
        out.append(Field(f"data.randomize.{f.name}", f.default, RANDOMIZE_RULES[f.name],
                         _check_randomize_field(f.name), _RANDOMIZE_DOCS[f.name],
                         since=f.default))
    return tuple(out)


def _log_uniform(rng, lo, hi) -> float:
    u = rng.uniform(0.0, 1.0)
    if hi == 0.0:
        return 0.0
    return float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))


def _haar_angle(u: float, lo: float, hi: float) -> float:
    """The rotation angle (rad) at quantile ``u`` of the angle density of a uniform rotation,
    (1 - cos a) / pi, restricted to [lo, hi] rad (its CDF (a - sin a) / pi, inverted by
    bisection)."""
    def cdf(a):
        return (a - np.sin(a)) / np.pi

    target = cdf(lo) + u * (cdf(hi) - cdf(lo))
    a, b = lo, hi
    for _ in range(60):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if cdf(mid) < target else (a, mid)
    return 0.5 * (a + b)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula: the (3, 3) rotation by ``angle`` rad about the unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def mixture(rand: Randomize, seed: int, domain: str, splits) -> list[str]:
    """The motion model of each recording of a randomized domain whose recordings are in the
    splits ``splits`` (one name per recording, layout order): in each split the models of
    ``rand.motions`` (the domain's own when empty) in turn, as balanced as the split's count
    allows (counts differ by at most one), in an order shuffled by the random stream of
    ``(seed, domain, len(splits))`` for the mixture."""
    motions = rand.motions or (domain,)
    rng = _seq_seed(seed, domain, len(splits), 4)
    out = [""] * len(splits)
    for split in dict.fromkeys(splits):  # first-seen order
        where = [i for i, s in enumerate(splits) if s == split]
        for k, j in enumerate(rng.permutation(len(where))):
            out[where[j]] = motions[k % len(motions)]
    return out


def draw_recording(rand: Randomize, seed: int, domain: str, index: int,
                   motion: str | None = None) -> dict:
    """The draws of recording ``index`` of a randomized domain, with the motion model
    ``motion`` (its :func:`mixture`'s; None: the first of ``rand.motions``, or the domain's own
    when empty): a JSON-serialisable dict.

    They come from their own random stream of ``(seed, domain, index)`` (neither the motion's
    nor the noise's), consumed in a fixed order, so one seed gives one set of draws.

    Returns:
      {"motion": a name of :data:`MOTIONS`, "speed_scale", "vibration_scale", "noise": the
      :class:`SensorNoise` fields, "intrinsics": the :class:`DeviceIntrinsics` fields (scale
      factors and misalignments, zero bias: the turn-on bias is the noise's),
      "mount_rotation": (3, 3) body-from-IMU rotation as nested lists, "mount_angle_deg",
      "lever_arm_m": (3,) the IMU's position in the body frame, m, "gravity": m/s^2,
      "time_offset_s", "jitter_std_s"}.
    """
    if motion is None:
        motion = (rand.motions or (domain,))[0]
    if motion not in MOTIONS:
        raise ValueError(f"unknown motion model {motion!r}; expected one of {MOTIONS}")
    rng = _seq_seed(seed, domain, index, 2)
    speed = float(rng.uniform(*rand.speed_scale))
    vib = _log_uniform(rng, *rand.vibration_scale)
    noise = {k: _log_uniform(rng, *getattr(rand, k)) for k in _NOISE_RANGES}
    mis = np.deg2rad(rand.misalignment_deg)

    def matrix():
        m = np.zeros((3, 3))
        m[~np.eye(3, dtype=bool)] = rng.uniform(-mis, mis, 6)
        return m.tolist()

    intr = {"gyro_scale": rng.uniform(-rand.scale_error, rand.scale_error, 3).tolist(),
            "gyro_misalignment": matrix(),
            "acc_scale": rng.uniform(-rand.scale_error, rand.scale_error, 3).tolist(),
            "acc_misalignment": matrix()}
    axis = rng.normal(0.0, 1.0, 3)
    axis /= np.linalg.norm(axis)
    angle = _haar_angle(rng.uniform(0.0, 1.0), *np.deg2rad(rand.mount_deg))
    direction = rng.normal(0.0, 1.0, 3)
    direction /= np.linalg.norm(direction)
    lever = direction * rng.uniform(*rand.lever_arm_m)
    gravity = float(rng.uniform(*rand.gravity))
    offset = float(rng.uniform(-rand.time_offset_s, rand.time_offset_s))
    jitter = float(rng.uniform(0.0, rand.jitter_s))
    return {
        "motion": motion, "speed_scale": speed, "vibration_scale": vib, "noise": noise,
        "intrinsics": {**intr, "gyro_bias": [0.0] * 3, "acc_bias": [0.0] * 3},
        "mount_rotation": _rotation(axis, angle).tolist(),
        "mount_angle_deg": float(np.rad2deg(angle)), "lever_arm_m": lever.tolist(),
        "gravity": gravity, "time_offset_s": offset, "jitter_std_s": jitter,
    }


def _interp_rows(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Rows of ``x`` (M, 3) linearly interpolated at the fractional row positions ``idx`` (n,),
    clipped to [0, M - 1]."""
    idx = np.clip(idx, 0.0, x.shape[0] - 1.0)
    j = np.minimum(np.floor(idx).astype(np.int64), x.shape[0] - 2)
    w = (idx - j)[:, None]
    return x[j] * (1.0 - w) + x[j + 1] * w


def _randomized_samples(traj: InternalTrajectory, draws: dict, n: int, sub: int,
                        sampling: str, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The noise-free IMU samples (n, 3) gyro and accelerometer of a randomized recording.

    At 1 kHz, the body inputs are moved to the IMU: ``w_S = R_BS^T w`` and ``f_S = R_BS^T
    (f + w x (w x r) + a x r)`` with ``R_BS`` the body-from-IMU rotation, ``r`` the lever arm
    (body frame) and ``a`` the body's angular acceleration (central differences of the 1 kHz
    rates; the first and last two sub-steps take the nearest interior value, as the designs'
    edge rates come from one-sided differences). Sample k is taken at ``t_k + offset +
    jitter_k`` (``jitter_k ~ N(0, std^2)`` from ``rng``; the stamp stays ``t_k``, the truth is
    at ``t_k``): "point" interpolates the 1 kHz
    inputs linearly between sub-steps (input j at ``j ms``, so a zero offset gives the plain
    point sample), "average" is the exact mean of the piecewise-constant inputs over the
    shifted interval.
    """
    rot_bs = np.asarray(draws["mount_rotation"], np.float64)
    lever = np.asarray(draws["lever_arm_m"], np.float64)
    w, f = traj.gyro, traj.acc
    if np.any(lever != 0.0):
        alpha = np.gradient(w, traj.dt, axis=0)
        if alpha.shape[0] > 4:  # the designs' first and last sub-steps are one-sided
            alpha[:2], alpha[-2:] = alpha[2], alpha[-3]
        f = f + np.cross(w, np.cross(w, lever)) + np.cross(alpha, lever)
    w, f = w @ rot_bs, f @ rot_bs  # rows: R_BS^T x
    shift = (draws["time_offset_s"] + draws["jitter_std_s"] * rng.normal(0.0, 1.0, n)) / traj.dt
    idx = np.arange(n) * sub + shift
    if sampling == "point":
        return _interp_rows(w, idx), _interp_rows(f, idx)
    out = []
    for x in (w, f):  # the integral of piecewise-constant inputs is piecewise linear
        c = np.concatenate([np.zeros((1, 3)), np.cumsum(x, axis=0)])
        a = np.clip(idx, 0.0, x.shape[0] - float(sub))
        out.append((_interp_rows(c, a + sub) - _interp_rows(c, a)) / sub)
    return out[0], out[1]


# --------------------------------------------------------------------------------------------
# Domains, sizes, generation
# --------------------------------------------------------------------------------------------
_KITTI_FRAMES = types.MappingProxyType({
    "00": 4541, "01": 1101, "02": 4661, "04": 271, "05": 2761, "06": 1101, "07": 1101,
    "08": 4071, "09": 1591, "10": 1201})
# data folder -> number of sequences
_OXIOD_HANDHELD = types.MappingProxyType({1: 7, 2: 3, 3: 5, 4: 5, 5: 4})
#: Aggressive-flight sequences (name suffix -> full-size duration, s; the test ones are
#: :data:`pidio_jax.data.splits.AGGRESSIVE_TEST`):
#: 1220 s train, 400 s test at full size (the handheld domain's medium size has 1750 s train);
#: each at least 80 s, so that at medium size (>= 20 s) the 10 % validation tail holds a 2 s
#: window (at small size every flight lasts the 12 s minimum: use val_fraction >= 0.17).
_FLIGHTS = types.MappingProxyType({
    "00": 140.0, "01": 95.0, "02": 160.0, "03": 100.0, "04": 120.0, "05": 85.0, "06": 150.0,
    "07": 110.0, "08": 130.0, "09": 80.0, "10": 90.0, "11": 115.0, "12": 145.0, "13": 100.0})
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
    raise ValueError(f"unknown synthetic domain {domain!r}; expected one of {tuple(DESIGNS)}")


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
    draws: dict | None = None,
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
      intrinsics: device errors (see :func:`~pidio_jax.data.sensors.resolve_intrinsics`): None
        or "none" (default) for none, "device" for the domain's
        :data:`~pidio_jax.data.sensors.DEVICE_INTRINSICS`, or a DeviceIntrinsics.
        They consume no random numbers: the motion and the noise do not depend on them.
      rate_hz: IMU rate, one of :data:`RATE_OPTIONS` (default 100). Sample k is the sub-step
        input ``1000 / rate_hz * k`` of the 1 kHz signal (a point sample, as at 100 Hz), the
        truth is taken at the same instants, and the sensor noise is that of
        :func:`~pidio_jax.data.sensors.apply_sensor_noise` with ``dt = 1 / rate_hz``
        (white-noise std ``density * sqrt(rate_hz)``, bias random-walk step ``rw *
        sqrt(dt)``). The motion is
        the same at every rate; the noise draws differ (their number is the sample count).
      sampling: "point" (default: sample k is the sub-step input at its instant) or "average"
        (sample k is the mean of the sub-step inputs over its interval ``[t_k, t_k + 1 /
        rate_hz)``, an integrating sensor; the truth is still taken at the sample instants).
        Point samples of the handheld domain's 4-14 Hz hand jitter leave 1.6-1.9 mrad (rms) of
        rotation error per 0.1 s between the integrated noise-free gyro and the truth; averaged
        samples 0.002 mrad (:func:`pidio_jax.data.diagnostics.gyro_sampling_error`). The noise
        draws are the same for both.
      draws: the draws of a randomized recording (:func:`draw_recording`; None: the
        domain's own model). They set the motion model and its scales, the sensor noise and
        device errors (``noise`` and ``intrinsics`` must then be None), the gravity, and the
        mounting and timing of the samples (:func:`_randomized_samples`); the motion and the
        noise use the streams of ``(seed, index)`` as without draws. The truth is the body's.
      return_internal: also return the 1 kHz :class:`InternalTrajectory`.

    Returns:
      ImuSequence at ``rate_hz`` (meta has ``gyro_true``/``acc_true``-free fields only; the
      noise-free samples are ``meta['gyro_clean']``/``meta['acc_clean']`` (N, 3); with device
      errors ``meta['intrinsics']`` holds their
      :meth:`~pidio_jax.data.sensors.DeviceIntrinsics.as_dict`), and optionally the internal
      trajectory.
    """
    if draws is not None:
        if noise is not None or resolve_intrinsics(domain, intrinsics) is not None:
            raise ValueError("a randomized recording draws its own noise and device errors: "
                             "pass noise=None and intrinsics=None with draws")
        noise = SensorNoise(**draws["noise"])
        intrinsics = DeviceIntrinsics(**draws["intrinsics"])
    if noise is None:
        noise = DEFAULT_NOISE[domain]
    intrinsics = resolve_intrinsics(domain, intrinsics)
    rate_hz = synthetic_rate(rate_hz)
    sampling = check_sampling(sampling)
    n, m, sub = sample_counts(duration_s, rate_hz)
    h = 1.0 / INTERNAL_RATE_HZ
    t_grid = np.arange(m + 1) * h
    k = np.arange(n) * sub
    if draws is None:
        rot_d, vel_d = DESIGNS[domain](_seq_seed(seed, domain, index, 0), t_grid)
        traj = _truth_from_design(rot_d, vel_d, h)
        if sampling == "point":
            gyro_clean, acc_clean = traj.gyro[k], traj.acc[k]
        else:  # equal sub-steps: the time average is the plain mean of the n * sub inputs
            gyro_clean, acc_clean = (x[: n * sub].reshape(n, sub, 3).mean(axis=1)
                                     for x in (traj.gyro, traj.acc))
    else:
        rot_d, vel_d = DESIGNS[draws["motion"]](
            _seq_seed(seed, domain, index, 0), t_grid, speed_scale=draws["speed_scale"],
            vibration_scale=draws["vibration_scale"])
        traj = _truth_from_design(rot_d, vel_d, h, np.array([0.0, 0.0, -draws["gravity"]]))
        gyro_clean, acc_clean = _randomized_samples(
            traj, draws, n, sub, sampling, _seq_seed(seed, domain, index, 3))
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
    if draws is not None:  # absent for the domain's own model
        seq.meta["randomize"] = draws
    return (seq, traj) if return_internal else seq


_SEQ_ARRAYS = ("t", "gyro", "acc", "rot", "pos", "vel")
_META_ARRAYS = ("gyro_clean", "acc_clean", "gyro_bias", "acc_bias")


@dataclasses.dataclass(frozen=True)
class DomainPlan:
    """What :func:`generate_domain` generates, before generating it (:func:`domain_plan`).

    Attributes:
      noise: the domain's :class:`SensorNoise` (unused with ``draws``: each recording's own).
      intrinsics: the :class:`DeviceIntrinsics` of every recording, or None.
      rate_hz: the IMU rate, Hz.
      layout: (name, duration_s, split) of each recording, at the size.
      randomize: the enabled :class:`Randomize`, or None.
      draws: each recording's :func:`draw_recording` (layout order), or None.
      name_key: the hash in the cache file's name (``synthetic_<domain>_<name_key>.npz``) of
        everything the data depend on: the domain, layout, seed and noise, and the intrinsics,
        rate, sampling and randomization (its fields and the draws) where they are not the
        defaults (so that the default data keep the name they had before these options).
    """

    noise: SensorNoise
    intrinsics: DeviceIntrinsics | None
    rate_hz: int
    layout: list
    randomize: Randomize | None
    draws: list | None
    name_key: str


def domain_plan(domain: str, *, size="full", seed: int = 0, noise=None, intrinsics="none",
                rate_hz: int = IMU_RATE_HZ, sampling: str = "point",
                randomize=None) -> DomainPlan:
    """The :class:`DomainPlan` of :func:`generate_domain`'s arguments (cheap: the draws, no
    motion)."""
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
    if isinstance(randomize, dict) or hasattr(randomize, "to_dict"):
        randomize = Randomize.from_config(randomize)
    elif randomize is not None and not randomize.enabled:
        randomize = None
    draws = None
    if randomize is not None:
        if intrinsics is not None:
            raise ValueError("a randomized domain draws its device errors: intrinsics must be "
                             f"'none', got {intrinsics!r}")
        motions = mixture(randomize, seed, domain, [split for *_, split in layout])
        draws = [draw_recording(randomize, seed, domain, i, m) for i, m in enumerate(motions)]
    key_fields = {
        "v": _VERSION,
        "domain": domain,
        "layout": layout,
        "seed": int(seed),
        "noise": noise.as_dict(),
    }
    if randomize is not None:  # off keeps the key (and cache file) it had before
        key_fields["randomize"] = {"v": RANDOMIZE_VERSION, **randomize.as_dict(),
                                   "draws": draws}
    if intrinsics is not None:  # "none" keeps the key (and cache file) it had before
        key_fields["intrinsics"] = {"v": INTRINSICS_VERSION, **intrinsics.as_dict()}
    if rate_hz != IMU_RATE_HZ:  # 100 Hz keeps the key (and cache file) it had before
        key_fields["rate_hz"] = rate_hz
    if check_sampling(sampling) != "point":  # "point" keeps the key it had before
        key_fields["sampling"] = sampling
    return DomainPlan(noise, intrinsics, rate_hz, layout, randomize, draws,
                      _cache.config_hash(key_fields))


def generate_domain(
    domain: str,
    *,
    size="full",
    seed: int = 0,
    noise: SensorNoise | dict | None = None,
    intrinsics: DeviceIntrinsics | dict | str | None = "none",
    rate_hz: int = IMU_RATE_HZ,
    sampling: str = "point",
    randomize: Randomize | dict | None = None,
    cache_dir: str | None = None,
) -> list[ImuSequence]:
    """All sequences of a synthetic domain (each with ``meta['split']`` = 'train' | 'test').

    Args:
      domain: "driving", "handheld" or "aggressive".
      size: "full" (paper-like durations), "medium", "small" or a float duration scale;
        every sequence lasts at least 12 s.
      seed: generation seed.
      noise: SensorNoise, a dict of its fields, or None for the domain default.
      intrinsics: device errors, the same for every sequence (see
        :func:`~pidio_jax.data.sensors.resolve_intrinsics`): "none" (default) or None, "device"
        (the domain's :data:`~pidio_jax.data.sensors.DEVICE_INTRINSICS`), or a DeviceIntrinsics
        or a dict of its fields.
      rate_hz: IMU rate, one of :data:`RATE_OPTIONS` (default 100; see
        :func:`simulate_sequence`).
      sampling: "point" (default) or "average" (see :func:`simulate_sequence`).
      randomize: a :class:`Randomize` (or the dict of a ``data.randomize`` block) that is
        enabled: each recording draws its sensor, mounting, gravity, timing and motion
        (:func:`draw_recording`, in ``meta['randomize']``), and ``noise`` is not used (the
        draws hold each recording's); ``intrinsics`` must be "none". None or not enabled
        (default): the domain's own model. The draws are part of the cache key and are
        written beside the cache file as ``<name>.draws.json`` (a list, one per recording in
        layout order: its name, split and draws).
      cache_dir: if given, the result is cached in ``<cache_dir>/synthetic_<domain>_<hash>.npz``
        named by a hash of (domain, durations, seed, noise, generator version) and, with device
        errors only, of the intrinsics and their model version, and, at rates other than
        100 Hz only, of the rate, with averaged samples only, of the sampling, and with
        randomization only, of its fields and draws (:func:`domain_plan`; so the names of
        "none" point-sampled data at 100 Hz are those from before these options existed);
        the key stored inside also covers the package version and the code of
        :data:`CODE_MODULES` (:func:`pidio_jax.data._cache.stamped_key`), so a file written by
        other code, or an invalid or partial file, is rebuilt.

    Returns:
      List of ImuSequence in layout order (see :func:`domain_layout`).
    """
    plan = domain_plan(domain, size=size, seed=seed, noise=noise, intrinsics=intrinsics,
                       rate_hz=rate_hz, sampling=sampling, randomize=randomize)
    noise, intrinsics, rate_hz = plan.noise, plan.intrinsics, plan.rate_hz
    layout, draws, name_key = plan.layout, plan.draws, plan.name_key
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
            if draws is not None:
                _write_draws(path, layout, draws)
            return _unpack(domain, layout, z, noise, seed, intrinsics, rate_hz, sampling, draws)
    seqs = [
        simulate_sequence(
            domain, d, seed=seed, index=i, name=name,
            noise=noise if draws is None else None, intrinsics=intrinsics,
            rate_hz=rate_hz, sampling=sampling, draws=None if draws is None else draws[i],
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
        if draws is not None:
            _write_draws(path, layout, draws)
    return seqs


def draws_path(cache_path: str) -> str:
    """The draws file beside a randomized domain's cache file (``<name>.draws.json``)."""
    return os.path.splitext(cache_path)[0] + ".draws.json"


def _write_draws(cache_path: str, layout, draws) -> None:
    """Writes the draws of each recording beside the cache file (:func:`draws_path`) when it
    is absent or holds other draws."""
    from pidio_jax import fileio

    rows = [{"name": name, "split": split, **d}
            for (name, _, split), d in zip(layout, draws, strict=True)]
    path = draws_path(cache_path)
    try:
        if fileio.read_json(path) == rows:
            return
    except Exception:  # absent or unreadable: written below
        pass
    fileio.write_json(path, rows)


def _unpack(domain, layout, z, noise, seed, intrinsics=None, rate_hz=IMU_RATE_HZ,
            sampling="point", draws=None):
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
        if draws is not None:
            meta["noise"] = SensorNoise(**draws[i]["noise"]).as_dict()
            meta["intrinsics"] = DeviceIntrinsics(**draws[i]["intrinsics"]).as_dict()
            meta["randomize"] = draws[i]
        seqs.append(ImuSequence(name, *(z[a][sl] for a in _SEQ_ARRAYS), meta=meta))
    return seqs


# --------------------------------------------------------------------------------------------
# The synthetic data sources (pidio_jax.data.sources)
# --------------------------------------------------------------------------------------------
#: Prefix of a domain's sequence names that its split ids leave out ("handheld/data1/imu2" is
#: the id "data1/imu2", as OxIOD's).
_ID_PREFIX = types.MappingProxyType({"handheld": "handheld/"})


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
    seed, noise, intrinsics, rate, sampling and randomization (``data.randomize``, absent in a
    config saved before it: off), as {"train": [...], "test": [...], "val": [...]}.

    Raises:
      ValueError: an id that is not a sequence of the domain.
    """
    seqs = generate_domain(
        domain, size=data_cfg.size, seed=data_cfg.seed, noise=dict(data_cfg.noise),
        intrinsics=data_cfg.get("intrinsics", "none"),
        rate_hz=int(data_cfg.get("rate_hz", IMU_RATE_HZ)),
        sampling=data_cfg.get("sampling", "point"), randomize=data_cfg.get("randomize"),
        cache_dir=data_cfg.get("cache_dir") or None,
    )
    prefix = _ID_PREFIX.get(domain, "")
    by_name = {s.name: s for s in seqs}

    def pick(names):
        missing = [i for i in names if prefix + i not in by_name]
        if missing:
            raise ValueError(f"{data_cfg.source}: unknown sequence ids {missing}")
        return [by_name[prefix + i] for i in names]

    return {split: pick(ids[split]) for split in ("train", "test", "val")}


def _source(domain: str, noise: SensorNoise, description: str) -> Source:
    return Source(f"synthetic_{domain}", description, domain, noise, data_block,
                  functools.partial(load, domain), synthetic=True,
                  rate=Rate.grid(RATE_OPTIONS, IMU_RATE_HZ), fields=RANDOMIZE_FIELDS)


#: The ``data.randomize.*`` fields the synthetic sources share (:func:`randomize_fields`).
RANDOMIZE_FIELDS = randomize_fields()


#: The synthetic sources (:class:`pidio_jax.registry.Source`): any rate of the 1 kHz grid, no
#: files (``data.root`` stays "").
SOURCES = (
    _source("driving", DRIVING_NOISE, "synthetic car drives mirroring KITTI's odometry "
            "sequences (exact truth, any rate of RATE_OPTIONS)"),
    _source("handheld", HANDHELD_NOISE, "a synthetic pedestrian carrying a phone, mirroring "
            "OxIOD's handheld recordings"),
    _source("aggressive", AGGRESSIVE_NOISE, "synthetic aggressive multirotor flights "
            "(drone-racing-like, an ADIS16448-class IMU)"),
)
