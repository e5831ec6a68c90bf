"""An error-state EKF that fuses the IMU with the network's se(3) steps, pure JAX.

State. The nominal state is the world-from-body orientation ``rot`` (3x3), the velocity ``vel``
(m/s) and position ``pos`` (m) in the world frame (z up, gravity ``GRAVITY`` along -z, as in
:func:`pidio_jax.predict`), the gyro bias ``gyro_bias`` (rad/s) and the accelerometer bias
``acc_bias`` (m/s^2). The 15-dimensional error state, in this order, is

    [dtheta (0:3), dv (3:6), dp (6:9), db_g (9:12), db_a (12:15)],

with ``R_true = R Exp(dtheta)`` (a right, body-frame rotation error, the convention of
:func:`pidio_jax.preintegrate_covariance`), ``v_true = v + dv``, ``p_true = p + dp``,
``b_true = b + db``. During a step the covariance is augmented with a stochastic clone of the
pose at the step's start, error ``[dtheta_c (15:18), dp_c (18:21)]`` (``R_c,true = R_c
Exp(dtheta_c)``, ``p_c,true = p_c + dp_c``): 21x21. The clone lives for one step only (each
step's measurement links the pose at its start to the pose at its end), so the carried state
holds the 15x15 covariance and the clone is made from it at the start of every step.

One step (:func:`filter_step`, the body of a ``jax.lax.scan``) over a network step of ``chunk``
IMU samples [i, j]:

1. clone the pose: ``P_aug = A P A^T``, ``A = [I_15; S]``, ``S`` picking (dtheta, dp);
2. propagate with the chunk's preintegration (the library's :func:`pidio_jax.preintegrate`
   of the chosen method, computed for all chunks at once at the linearisation biases, the
   initial bias estimate) corrected to the current bias estimate to first order
   (:func:`pidio_jax.bias_correct`, Forster et al. eq. 44):
   ``R_j = R_i dR``, ``v_j = v_i + g dt + R_i dv``, ``p_j = p_i + v_i dt + g dt^2 / 2 + R_i dp``;
   covariance ``F P F^T + Q`` (:func:`kf_predict`) with

       F = [[dR^T,       0,     0, J_rg,     0   ],
            [-R_i dv^,   I,     0, R_i J_vg, R_i J_va],
            [-R_i dp^,   dt I,  I, R_i J_pg, R_i J_pa],
            [0,          0,     0, I,        0   ],
            [0,          0,     0, 0,        I   ]]

   (identity on the clone), ``Q = blockdiag(G Sigma_pim G^T, s_bg^2 dt I, s_ba^2 dt I)``,
   ``G = blockdiag(I, R_i, R_i)``, ``Sigma_pim`` the chunk's 9x9 noise covariance
   (:func:`pidio_jax.preintegrate_covariance`) and ``J`` its bias Jacobians
   (:func:`pidio_jax.bias_jacobians`), both at the linearisation biases;
3. update with the step's measurement ``xi`` (6,), ordered ``[rho (m), phi (rad)]`` as the
   model predicts it: ``Exp(xi)`` estimates the relative pose ``T_c^-1 T_j`` between the
   clone and the current pose, in the clone's body frame (the label ``T*_a^-1 T*_b`` of
   :class:`pidio_jax.data.Windows`); its noise enters as the loss's geodesic residual does,
   ``Exp(xi) = h(x) Exp(n)``, ``n ~ N(0, Sigma)``. The residual on the manifold is
   ``r = Log(h(x)^-1 Exp(xi))`` (:func:`pidio_jax.lie.se3_log`) with ``h(x) = T_c^-1 T_j``,
   and its Jacobian (:func:`measurement_jacobian`), with ``dR = R_c^T R_j`` and
   ``t = R_c^T (p_j - p_c)``, is

       d rho = R_j^T dp - R_j^T dp_c + dR^T t^ dtheta_c,
       d phi = dtheta - dR^T dtheta_c;

   :func:`kf_update` applies the Joseph form ``(I - K H) P (I - K H)^T + K Sigma K^T`` and
   returns a symmetric covariance; the error is injected into the nominal state (the reset's
   Jacobian ``I - dtheta^ / 2`` is taken as the identity, as usual) and the clone dropped.

Noise parameters (:class:`FilterParams`) are continuous-time densities as in
:class:`pidio_jax.data.sensors.SensorNoise`: white noise in rad/s/sqrt(Hz) and
m/s^2/sqrt(Hz) (their squares are the ``*_noise_density`` arguments of
:func:`pidio_jax.preintegrate_covariance`), bias random walks in rad/s^2/sqrt(Hz) and
m/s^3/sqrt(Hz) (variance ``rw^2 dt`` over dt seconds). ``FilterParams`` is a pytree, so
gradients flow to them.

Initial state (:func:`initial_state`): from the first truth pose when one is given (the
velocity from the truth too, when given, else zero), else a static alignment from the first
samples: roll and pitch from the mean specific force (gravity), yaw 0, velocity zero, position
at the origin. :class:`FilterOutput` says which.

Everything is float32 by default (the dtype of the IMU samples); with float64 inputs and x64
enabled it runs in float64 (the tests verify the equations there).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pidio_jax import lie
from pidio_jax.covariance import (
    BiasJacobians,
    bias_correct,
    bias_jacobians,
    preintegrate_covariance,
)
from pidio_jax.errors import ConfigError
from pidio_jax.preintegration import GRAVITY, METHODS, NavState, Preintegration, predict

__all__ = [
    "ERROR_STATE",
    "AUGMENTED_STATE",
    "PRESETS",
    "FilterParams",
    "FilterState",
    "StepInputs",
    "StepOutput",
    "FilterOutput",
    "check_filter_config",
    "filter_params",
    "initial_state",
    "static_alignment",
    "kf_predict",
    "kf_update",
    "measurement_jacobian",
    "measurement_residual",
    "propagation_jacobians",
    "filter_step",
    "filter_scan",
    "filter_continue",
    "run_filter",
    "pose_error",
    "pose_covariance",
    "nees",
    "sigma_from_log_std",
]

#: The 15-dimensional error state: (name, slice) in order.
ERROR_STATE = (("rot", slice(0, 3)), ("vel", slice(3, 6)), ("pos", slice(6, 9)),
               ("gyro_bias", slice(9, 12)), ("acc_bias", slice(12, 15)))
#: The augmented error state of a step: the 15 above, then the clone's rotation and position.
AUGMENTED_STATE = ERROR_STATE + (("clone_rot", slice(15, 18)), ("clone_pos", slice(18, 21)))


# --------------------------------------------------------------------------------------------
# Parameters


@dataclasses.dataclass(frozen=True)
class FilterParams:
    """Noise densities and initial standard deviations of the filter (SI units).

    A pytree (every field a leaf), so ``jax.grad`` can differentiate a filter's output with
    respect to them.

    Attributes:
      gyro_noise_density: gyro white noise, rad/s/sqrt(Hz) (angular random walk).
      acc_noise_density: accelerometer white noise, m/s^2/sqrt(Hz) (velocity random walk).
      gyro_bias_rw: gyro bias random walk, rad/s^2/sqrt(Hz).
      acc_bias_rw: accelerometer bias random walk, m/s^3/sqrt(Hz).
      init_rot_sigma: rad, initial orientation std per axis (from a truth pose; with a static
        alignment, of yaw, which the alignment defines as 0).
      init_tilt_sigma: rad, initial roll and pitch std after a static alignment.
      init_vel_sigma: m/s, initial velocity std per axis.
      init_pos_sigma: m, initial position std per axis.
      init_gyro_bias_sigma: rad/s, initial gyro bias std per axis (the turn-on bias).
      init_acc_bias_sigma: m/s^2, initial accelerometer bias std per axis.
    """

    gyro_noise_density: float = 1.7e-4
    acc_noise_density: float = 2.0e-3
    gyro_bias_rw: float = 2.0e-5
    acc_bias_rw: float = 3.0e-3
    init_rot_sigma: float = 1e-3
    init_tilt_sigma: float = 2e-2
    init_vel_sigma: float = 0.5
    init_pos_sigma: float = 1e-3
    init_gyro_bias_sigma: float = 1e-2
    init_acc_bias_sigma: float = 5e-2


_FIELDS = tuple(f.name for f in dataclasses.fields(FilterParams))
jax.tree_util.register_dataclass(FilterParams, data_fields=list(_FIELDS), meta_fields=[])


def _preset(noise: dict, **init) -> dict:
    return {**dataclasses.asdict(FilterParams()), **noise, **init}


#: The named parameter sets of the ``filter`` config block. ``mems``, the default: an
#: industrial MEMS IMU (ADIS16448 class, EuRoC's sensor.yaml: 1.7e-4 rad/s/sqrt(Hz), 2e-3
#: m/s^2/sqrt(Hz), random walks 2e-5 rad/s^2/sqrt(Hz) and 3e-3 m/s^3/sqrt(Hz)), turn-on biases
#: up to 1e-2 rad/s and 5e-2 m/s^2. ``driving``, ``handheld``, ``aggressive``: the synthetic
#: domains' own sensor models (``pidio_jax.data.sensors.DEFAULT_NOISE``: densities, random
#: walks, and the turn-on bias sigmas as the initial bias sigmas; a test checks they agree).
#: With ``data.intrinsics="device"`` the device's fixed bias adds to the turn-on bias (and its
#: scale and misalignment errors are not modelled by the filter).
PRESETS: dict[str, dict] = {
    "mems": _preset({}),
    "driving": _preset(dict(gyro_noise_density=6e-5, acc_noise_density=2e-3, gyro_bias_rw=1e-6,
                            acc_bias_rw=1e-5), init_gyro_bias_sigma=5e-5,
                       init_acc_bias_sigma=1e-2),
    "handheld": _preset(dict(gyro_noise_density=1.2e-4, acc_noise_density=1.8e-3,
                             gyro_bias_rw=2e-5, acc_bias_rw=3e-4), init_gyro_bias_sigma=5e-3,
                        init_acc_bias_sigma=5e-2),
    "aggressive": _preset(dict(gyro_noise_density=1.7e-4, acc_noise_density=2.0e-3,
                               gyro_bias_rw=2e-5, acc_bias_rw=3e-3), init_gyro_bias_sigma=1e-2,
                          init_acc_bias_sigma=5e-2),
}


def filter_params(preset: str = "mems", **overrides) -> FilterParams:
    """The :class:`FilterParams` of a preset of :data:`PRESETS`, with fields overridden."""
    return check_filter_config({"preset": preset, **overrides})


def check_filter_config(block: Mapping | None) -> FilterParams:
    """Validates a ``filter`` config block and returns its :class:`FilterParams`.

    The block (a dict or ``ml_collections.ConfigDict``) has ``preset`` (one of
    :data:`PRESETS`, default ``"mems"``) and optionally any field of :class:`FilterParams`; a
    field absent or ``None`` takes the preset's value. Every value must be a finite number:
    the noise densities and random walks >= 0, the initial sigmas > 0.

    Raises:
      ConfigError: naming the field and the problem (unknown field or preset, bad value).
    """
    block = dict(block or {})
    if hasattr(block, "to_dict"):
        block = block.to_dict()
    preset = block.pop("preset", None) or "mems"
    if preset not in PRESETS:
        raise ConfigError(f"filter.preset={preset!r} is not a known preset; expected one of "
                          f"{sorted(PRESETS)}")
    unknown = sorted(set(block) - set(_FIELDS))
    if unknown:
        raise ConfigError(f"filter: unknown field(s) {unknown}; the fields are "
                          f"{['preset', *_FIELDS]}")
    values = dict(PRESETS[preset])
    for name, value in block.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                             np.integer)):
            raise ConfigError(f"filter.{name}={value!r} must be a number")
        value = float(value)
        positive = name.startswith("init_")
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            need = "> 0" if positive else ">= 0"
            raise ConfigError(f"filter.{name}={value!r} must be finite and {need}")
        values[name] = value
    return FilterParams(**values)


# --------------------------------------------------------------------------------------------
# State and inputs


class FilterState(NamedTuple):
    """The filter's state at a network step boundary (a pytree of arrays; add leading axes to
    run many filters under ``vmap``).

    rot (3, 3) world-from-body; vel (3,) m/s and pos (3,) m in the world frame; gyro_bias (3,)
    rad/s; acc_bias (3,) m/s^2; cov (15, 15) covariance of the error state
    :data:`ERROR_STATE` (units rad, m/s, m, rad/s, m/s^2).
    """

    rot: jax.Array
    vel: jax.Array
    pos: jax.Array
    gyro_bias: jax.Array
    acc_bias: jax.Array
    cov: jax.Array


class StepInputs(NamedTuple):
    """What one step reads (leading axis S under ``lax.scan``).

    pim: the chunk's :class:`pidio_jax.Preintegration` at the linearisation biases;
    pim_cov (9, 9) its noise covariance [rot, vel, pos]; jac its
    :class:`pidio_jax.BiasJacobians`; lin_gyro_bias, lin_acc_bias (3,) the linearisation
    biases; meas (6,) the step's se(3) measurement [rho (m), phi (rad)]; meas_cov (6, 6) its
    covariance; valid () bool, False to skip the update (propagation only).
    """

    pim: Preintegration
    pim_cov: jax.Array
    jac: BiasJacobians
    lin_gyro_bias: jax.Array
    lin_acc_bias: jax.Array
    meas: jax.Array
    meas_cov: jax.Array
    valid: jax.Array


class StepOutput(NamedTuple):
    """What one step emits: the state after the update and the update's innovation.

    state: :class:`FilterState`; innovation (6,) the residual ``Log(h(x)^-1 Exp(xi))`` before
    the update [rho, phi]; innovation_cov (6, 6) its covariance ``H P H^T + Sigma``.
    """

    state: FilterState
    innovation: jax.Array
    innovation_cov: jax.Array


class FilterOutput(NamedTuple):
    """The filter over a whole recording of S network steps.

    Attributes:
      rot: (S + 1, 3, 3) world-from-body orientation at every step boundary (index 0: the
        initial state, index k: after the update of step k, at sample k * chunk).
      vel: (S + 1, 3) m/s, world frame.
      pos: (S + 1, 3) m, world frame.
      gyro_bias: (S + 1, 3) rad/s.
      acc_bias: (S + 1, 3) m/s^2.
      cov: (S + 1, 15, 15) error-state covariance (order :data:`ERROR_STATE`).
      innovation: (S, 6) each update's residual [rho (m), phi (rad)] before the update.
      innovation_cov: (S, 6, 6) its covariance; ``innovation^T innovation_cov^-1 innovation``
        (:func:`nees`) is the update's NIS, chi-square with 6 degrees of freedom when the
        filter is consistent.
      time: (S + 1,) s, time of each boundary from the first sample.
      init: how the initial state was set: "truth", "static alignment" or "given".
    """

    rot: jax.Array
    vel: jax.Array
    pos: jax.Array
    gyro_bias: jax.Array
    acc_bias: jax.Array
    cov: jax.Array
    innovation: jax.Array
    innovation_cov: jax.Array
    time: jax.Array
    init: str


# --------------------------------------------------------------------------------------------
# Initial state


def _diag(*blocks):
    return jnp.diag(jnp.concatenate([jnp.broadcast_to(b, (3,)) for b in blocks]))


def static_alignment(acc, dtype=None) -> jax.Array:
    """World-from-body rotation with roll and pitch from gravity and yaw 0.

    Args:
      acc: (K, 3) specific force samples (m/s^2) of a body at rest; their mean is taken as
        ``R^T (0, 0, g)``.

    Returns:
      (3, 3) ``Rz(0) Ry(pitch) Rx(roll)`` with roll = atan2(f_y, f_z), pitch = atan2(-f_x,
      sqrt(f_y^2 + f_z^2)).
    """
    acc = jnp.asarray(acc, dtype)
    f = jnp.mean(acc, axis=0)
    roll = jnp.arctan2(f[1], f[2])
    pitch = jnp.arctan2(-f[0], jnp.sqrt(f[1] ** 2 + f[2] ** 2))
    return lie.euler_zyx_to_matrix(roll, pitch, jnp.zeros_like(roll))


def initial_state(params: FilterParams, *, rot=None, pos=None, vel=None, acc=None,
                  align_samples: int = 100, dtype=jnp.float32) -> tuple[FilterState, str]:
    """The initial :class:`FilterState` and how it was set.

    From a truth pose when ``rot`` is given (``pos`` default the origin, ``vel`` default zero;
    orientation std ``init_rot_sigma`` on every axis), else a static alignment from the first
    ``align_samples`` samples of ``acc`` (:func:`static_alignment`, velocity zero, position the
    origin; roll and pitch std ``init_tilt_sigma``, yaw std ``init_rot_sigma`` about the world
    z axis: the alignment defines the world frame's heading). Biases start at zero with the
    params' initial sigmas.

    Args:
      params: :class:`FilterParams`.
      rot: (3, 3) world-from-body truth orientation, or None.
      pos: (3,) m truth position. vel: (3,) m/s truth velocity.
      acc: (N, 3) m/s^2 samples (for the static alignment).
      align_samples: samples averaged by the alignment.
      dtype: of the state.

    Returns:
      (FilterState, "truth" or "static alignment").

    Raises:
      ValueError: neither ``rot`` nor ``acc`` given, or bad shapes.
    """
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    zero = jnp.zeros(3, dtype)
    if rot is not None:
        rot = jnp.asarray(rot, dtype)
        if rot.shape != (3, 3):
            raise ValueError(f"the initial rotation must be (3, 3); got {rot.shape}")
        how = "truth"
        rot_cov = jnp.eye(3, dtype=dtype) * p.init_rot_sigma**2
    else:
        if acc is None:
            raise ValueError("initial_state needs a truth rotation or accelerometer samples")
        acc = jnp.asarray(acc, dtype)
        if acc.ndim != 2 or acc.shape[-1] != 3 or acc.shape[0] == 0:
            raise ValueError(f"acc must be (N, 3) with N >= 1; got {acc.shape}")
        rot = static_alignment(acc[:align_samples], dtype)
        how = "static alignment"
        world = jnp.diag(jnp.stack([p.init_tilt_sigma**2, p.init_tilt_sigma**2,
                                    p.init_rot_sigma**2]))
        rot_cov = rot.T @ world @ rot  # body-frame (right) error of a world-frame spread
    pos = zero if pos is None else jnp.asarray(pos, dtype)
    vel = zero if vel is None else jnp.asarray(vel, dtype)
    for name, x in (("pos", pos), ("vel", vel)):
        if x.shape != (3,):
            raise ValueError(f"the initial {name} must be (3,); got {x.shape}")
    cov = _diag(zero, p.init_vel_sigma**2, p.init_pos_sigma**2, p.init_gyro_bias_sigma**2,
                p.init_acc_bias_sigma**2)
    cov = cov.at[:3, :3].set(rot_cov)
    return FilterState(rot, vel, pos, zero, zero, cov), how


# --------------------------------------------------------------------------------------------
# Generic Kalman kernels (any linear(ised) model)


def _sym(m):
    return 0.5 * (m + jnp.swapaxes(m, -1, -2))


def kf_predict(cov, transition, noise):
    """Covariance propagation ``F P F^T + Q``, symmetrised.

    Args:
      cov: (n, n) covariance. transition: (n, n) F. noise: (n, n) Q.
    """
    return _sym(transition @ cov @ transition.T + noise)


def kf_update(cov, jacobian, residual, meas_cov):
    """Kalman update of an error state in Joseph form.

    Args:
      cov: (n, n) prior covariance P.
      jacobian: (m, n) measurement Jacobian H.
      residual: (m,) innovation r (measurement minus prediction, in the measurement's
        tangent space).
      meas_cov: (m, m) measurement noise covariance R.

    Returns:
      (dx (n,) the error-state correction K r, the posterior covariance
      ``(I - K H) P (I - K H)^T + K R K^T`` (n, n), symmetrised, and the innovation covariance
      ``S = H P H^T + R`` (m, m)), with ``K = P H^T S^-1`` from a Cholesky solve.
    """
    h = jacobian
    hp = h @ cov
    s = _sym(hp @ h.T + meas_cov)
    chol = jnp.linalg.cholesky(s)
    gain = jax.scipy.linalg.cho_solve((chol, True), hp).T  # P H^T S^-1
    dx = gain @ residual
    ikh = jnp.eye(cov.shape[-1], dtype=cov.dtype) - gain @ h
    new = _sym(ikh @ cov @ ikh.T + gain @ meas_cov @ gain.T)
    return dx, new, s


# --------------------------------------------------------------------------------------------
# The model: propagation and measurement


def propagation_jacobians(state: FilterState, pim: Preintegration, jac: BiasJacobians,
                          pim_cov, params: FilterParams):
    """F (15, 15) and Q (15, 15) of one step (see the module docstring).

    ``pim`` is the chunk's preintegration at the current bias estimate, ``jac`` and
    ``pim_cov`` its bias Jacobians and noise covariance.
    """
    dtype = state.rot.dtype
    r = state.rot
    eye = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros((3, 3), dtype)
    t = pim.delta_t
    f = jnp.block([
        [pim.delta_rot.T, zero, zero, jac.d_rot_d_gyro_bias, zero],
        [-r @ lie.hat(pim.delta_vel), eye, zero, r @ jac.d_vel_d_gyro_bias,
         r @ jac.d_vel_d_acc_bias],
        [-r @ lie.hat(pim.delta_pos), t * eye, eye, r @ jac.d_pos_d_gyro_bias,
         r @ jac.d_pos_d_acc_bias],
        [zero, zero, zero, eye, zero],
        [zero, zero, zero, zero, eye],
    ])
    g = jax.scipy.linalg.block_diag(eye, r, r)
    q_nav = g @ pim_cov @ g.T
    q_bias = jnp.concatenate([jnp.broadcast_to(params.gyro_bias_rw**2 * t, (3,)),
                              jnp.broadcast_to(params.acc_bias_rw**2 * t, (3,))])
    q = jax.scipy.linalg.block_diag(q_nav, jnp.diag(q_bias))
    return f, q


def _relative(clone_rot, clone_pos, rot, pos):
    return lie.relative_pose(clone_rot, clone_pos, rot, pos)


def measurement_residual(clone_rot, clone_pos, rot, pos, meas):
    """``Log(h(x)^-1 Exp(xi))`` (6,) [rho, phi], ``h(x) = T_c^-1 T`` (see the module
    docstring): zero when the measured step equals the state's."""
    rel = _relative(clone_rot, clone_pos, rot, pos)
    return lie.se3_log(lie.se3_inverse(rel) @ lie.se3_exp(meas))


def measurement_jacobian(clone_rot, clone_pos, rot, pos):
    """H (6, 21): the derivative of ``Log(h(x)^-1 h(x [+] dx))`` at dx = 0, for the augmented
    error state :data:`AUGMENTED_STATE` (rows [rho, phi])."""
    dtype = rot.dtype
    eye = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros((3, 3), dtype)
    d_rot = clone_rot.T @ rot
    t = clone_rot.T @ (pos - clone_pos)
    rt = rot.T
    rho = [zero, zero, rt, zero, zero, d_rot.T @ lie.hat(t), -rt]
    phi = [eye, zero, zero, zero, zero, -d_rot.T, zero]
    return jnp.block([rho, phi])


def _inject(state: FilterState, dx) -> FilterState:
    return state._replace(
        rot=state.rot @ lie.so3_exp(dx[0:3]),
        vel=state.vel + dx[3:6],
        pos=state.pos + dx[6:9],
        gyro_bias=state.gyro_bias + dx[9:12],
        acc_bias=state.acc_bias + dx[12:15],
    )


def _pose_cols(m):
    """The columns (dtheta, dp) of (..., 15) rows."""
    return jnp.concatenate([m[..., 0:3], m[..., 6:9]], axis=-1)


def _augment(cov15):
    """``A P A^T``, A = [I_15; S]: the pose clone appended (its error equals the pose's)."""
    cross = _pose_cols(cov15)
    top = jnp.concatenate([cov15, cross], axis=1)
    bottom = jnp.concatenate([cross.T, _pose_cols(_pose_cols(cov15.T).T)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def filter_step(state: FilterState, inputs: StepInputs, params: FilterParams,
                gravity=GRAVITY) -> tuple[FilterState, StepOutput]:
    """One network step: clone, propagate over the chunk, update with its measurement.

    A pure ``(state, inputs) -> (state, output)`` for ``jax.lax.scan`` (see the module
    docstring for the equations).
    """
    dtype = state.rot.dtype
    clone_rot, clone_pos = state.rot, state.pos
    cov = _augment(state.cov)
    pim = bias_correct(inputs.pim, inputs.jac, state.gyro_bias - inputs.lin_gyro_bias,
                       state.acc_bias - inputs.lin_acc_bias)
    nav = predict(NavState(state.rot, state.vel, state.pos), pim, gravity)
    f15, q15 = propagation_jacobians(state, pim, inputs.jac, inputs.pim_cov, params)
    f = jax.scipy.linalg.block_diag(f15, jnp.eye(6, dtype=dtype))
    q = jax.scipy.linalg.block_diag(q15, jnp.zeros((6, 6), dtype))
    cov = kf_predict(cov, f, q)
    pred = state._replace(rot=nav.rot, vel=nav.vel, pos=nav.pos)

    r = measurement_residual(clone_rot, clone_pos, nav.rot, nav.pos, inputs.meas)
    h = measurement_jacobian(clone_rot, clone_pos, nav.rot, nav.pos)
    dx, cov_upd, s = kf_update(cov, h, r, inputs.meas_cov)
    valid = inputs.valid
    dx = jnp.where(valid, dx, 0.0)
    cov = jnp.where(valid, cov_upd, cov)
    new = _inject(pred, dx[:15])._replace(cov=cov[:15, :15])
    return new, StepOutput(new, r, s)


# --------------------------------------------------------------------------------------------
# A whole recording


def _step_inputs(gyro, acc, dt, measurements, meas_cov, valid, lin_gyro_bias, lin_acc_bias,
                 params: FilterParams, chunk: int, method: str) -> StepInputs:
    n = gyro.shape[0]
    s = n // chunk
    g = gyro[: s * chunk].reshape(s, chunk, 3)
    a = acc[: s * chunk].reshape(s, chunk, 3)
    d = jnp.broadcast_to(dt, (n,))[: s * chunk].reshape(s, chunk)
    pim, pim_cov = preintegrate_covariance(
        g, a, d, gyro_noise_density=params.gyro_noise_density**2,
        acc_noise_density=params.acc_noise_density**2, method=method,
        gyro_bias=lin_gyro_bias, acc_bias=lin_acc_bias)
    _, jac = bias_jacobians(g, a, d, method=method, gyro_bias=jnp.broadcast_to(
        lin_gyro_bias, (s, 3)), acc_bias=jnp.broadcast_to(lin_acc_bias, (s, 3)))
    return StepInputs(pim, pim_cov, jac, jnp.broadcast_to(lin_gyro_bias, (s, 3)),
                      jnp.broadcast_to(lin_acc_bias, (s, 3)), measurements,
                      jnp.broadcast_to(meas_cov, (s, 6, 6)), jnp.broadcast_to(valid, (s,)))


def filter_scan(init: FilterState, gyro, acc, dt, measurements, meas_cov, valid,
                params: FilterParams, *, chunk: int = 10, method: str = "accurate",
                gravity=GRAVITY) -> tuple[FilterState, StepOutput]:
    """The filter over S = N // chunk steps: pure, for ``jit``, ``vmap`` and ``grad``.

    The chunks' preintegrations, noise covariances and bias Jacobians are computed for all
    chunks at once at the initial bias estimate, then ``jax.lax.scan`` runs
    :func:`filter_step`. No input checks (see :func:`run_filter`).

    Args:
      init: the initial :class:`FilterState`.
      gyro: (N, 3) rad/s. acc: (N, 3) m/s^2. dt: scalar or (N,) s.
      measurements: (S, 6) se(3) steps [rho (m), phi (rad)].
      meas_cov: (6, 6) or (S, 6, 6) their covariance.
      valid: () or (S,) bool, False where a step has no update.
      params: :class:`FilterParams`.
      chunk: IMU samples per network step. method: "accurate" or "forster".
      gravity: (3,) world-frame gravity (m/s^2).

    Returns:
      (final FilterState, StepOutput with a leading axis S).
    """
    inputs = _step_inputs(gyro, acc, dt, measurements, meas_cov, valid, init.gyro_bias,
                          init.acc_bias, params, chunk, method)
    return jax.lax.scan(lambda st, x: filter_step(st, x, params, gravity), init, inputs)


def filter_continue(state: FilterState, gyro, acc, dt, measurements, meas_cov, valid,
                    params: FilterParams, lin_gyro_bias, lin_acc_bias, *, chunk: int = 10,
                    method: str = "accurate", gravity=GRAVITY
                    ) -> tuple[FilterState, StepOutput]:
    """The filter from ``state`` over the next S = N // chunk steps of a recording whose
    chunks are preintegrated at the fixed linearisation biases ``lin_gyro_bias`` (3,) rad/s and
    ``lin_acc_bias`` (3,) m/s^2 (those of the recording's initial state): pure, for ``jit``.

    :func:`filter_scan` from the initial state is this with the initial state's biases; over
    consecutive pieces of a recording, carrying the returned state, it gives the states of one
    :func:`filter_scan` over the whole recording (the streaming filter of
    :meth:`pidio_jax.predictor.Predictor.stream` runs it window by window). Arguments as
    :func:`filter_scan`'s. No input checks.
    """
    inputs = _step_inputs(gyro, acc, dt, measurements, meas_cov, valid, lin_gyro_bias,
                          lin_acc_bias, params, chunk, method)
    return jax.lax.scan(lambda st, x: filter_step(st, x, params, gravity), state, inputs)


#: :func:`filter_continue`, jitted (``chunk`` and ``method`` static).
filter_continue_jit = jax.jit(filter_continue, static_argnames=("chunk", "method"))


def _filter_trajectory(init, gyro, acc, dt, measurements, meas_cov, valid, params, chunk,
                       method, gravity):
    _, out = filter_scan(init, gyro, acc, dt, measurements, meas_cov, valid, params,
                         chunk=chunk, method=method, gravity=gravity)
    states = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), init, out.state)
    return states, out.innovation, out.innovation_cov


_filter_jit = jax.jit(_filter_trajectory, static_argnames=("chunk", "method"))


def _as_array(name, x, shape_tail, dtype):
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.number) or x.shape[x.ndim - len(shape_tail):] != shape_tail:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, shape_tail))}); "
                         f"got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return jnp.asarray(x, dtype)


def run_filter(gyro, acc, dt, measurements=None, meas_cov=None,
               params: FilterParams | None = None, *, chunk: int = 10,
               method: str = "accurate", init: FilterState | None = None, truth_rot=None,
               truth_pos=None, truth_vel=None, align_samples: int = 100,
               gravity=GRAVITY) -> FilterOutput:
    """Filters a whole recording: the IMU propagated, each network step fused.

    Args:
      gyro: (N, 3) measured angular rate (rad/s), N a multiple of ``chunk`` (extra samples at
        the end are an error).
      acc: (N, 3) measured specific force (m/s^2, gravity included).
      dt: scalar or (N,) interval from sample k to k+1 (s), > 0.
      measurements: (S, 6), S = N // chunk, the network's se(3) steps [rho (m), phi (rad)]
        (``Exp(xi)`` the relative pose from the step's first sample to the sample after its
        last, in the body frame at its start), or None for the IMU alone (no updates).
      meas_cov: (6, 6) or (S, 6, 6) covariance of the steps' geodesic residuals (the model's
        predicted Sigma or the fixed one; :func:`sigma_from_log_std` builds it from
        log-sigmas). Required with ``measurements``.
      params: :class:`FilterParams` (default ``filter_params("mems")``).
      chunk: IMU samples per network step (the model's chunk).
      method: the preintegration method ("accurate" or "forster"; the model's integrator).
      init: an explicit initial :class:`FilterState`; else from ``truth_rot`` (and
        ``truth_pos``, ``truth_vel``) when given, else a static alignment from the first
        ``align_samples`` samples (:func:`initial_state`).
      gravity: (3,) world-frame gravity (m/s^2).

    Returns:
      :class:`FilterOutput` (arrays in the dtype of ``gyro``; float32 unless x64 is enabled
      and the inputs are float64).

    Raises:
      ValueError: bad shapes, non-finite values, dt <= 0, N not a multiple of chunk, an
        unknown method, a covariance that is not symmetric positive definite.
    """
    if method not in METHODS:
        raise ValueError(f"unknown preintegration method {method!r}; expected one of {METHODS}")
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be a positive integer; got {chunk!r}")
    params = FilterParams() if params is None else params
    g = np.asarray(gyro)
    dtype = jnp.float64 if (g.dtype == np.float64 and jax.config.jax_enable_x64) else jnp.float32
    gyro = _as_array("gyro", gyro, (3,), dtype)
    acc = _as_array("acc", acc, (3,), dtype)
    if gyro.ndim != 2 or acc.shape != gyro.shape:
        raise ValueError(f"gyro and acc must both be (N, 3); got {gyro.shape} and {acc.shape}")
    n = gyro.shape[0]
    if n == 0 or n % chunk:
        raise ValueError(f"the number of samples N={n} is not a positive multiple of "
                         f"chunk={chunk}; trim the recording to whole network steps")
    s = n // chunk
    dt_np = np.asarray(dt, np.float64)
    if dt_np.shape not in ((), (n,)) or not np.all(np.isfinite(dt_np)) or np.any(dt_np <= 0):
        raise ValueError(f"dt must be a scalar or (N,) = ({n},) of finite values > 0 s; got "
                         f"shape {dt_np.shape}")
    dt = jnp.asarray(dt_np, dtype)
    if measurements is None:
        meas = jnp.zeros((s, 6), dtype)
        cov = jnp.eye(6, dtype=dtype)
        valid = jnp.zeros((s,), bool)
    else:
        meas = _as_array("measurements", measurements, (6,), dtype)
        if meas.shape != (s, 6):
            raise ValueError(f"measurements must be (S, 6) = ({s}, 6) for N={n} samples and "
                             f"chunk={chunk}; got {meas.shape}")
        if meas_cov is None:
            raise ValueError("meas_cov is required with measurements: (6, 6) or (S, 6, 6)")
        cov_np = np.asarray(meas_cov, np.float64)
        if cov_np.shape not in ((6, 6), (s, 6, 6)):
            raise ValueError(f"meas_cov must be (6, 6) or (S, 6, 6) = ({s}, 6, 6); got "
                             f"{cov_np.shape}")
        if not np.all(np.isfinite(cov_np)) or not np.allclose(
                cov_np, np.swapaxes(cov_np, -1, -2), rtol=1e-6, atol=0):
            raise ValueError("meas_cov must be finite and symmetric")
        if np.any(np.linalg.eigvalsh(cov_np) <= 0):
            raise ValueError("meas_cov must be positive definite")
        cov = jnp.asarray(cov_np, dtype)
        valid = jnp.ones((s,), bool)
    if init is not None:
        how = "given"
        init = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), init)
    else:
        init, how = initial_state(params, rot=truth_rot, pos=truth_pos, vel=truth_vel,
                                  acc=np.asarray(acc), align_samples=align_samples, dtype=dtype)
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    states, innov, innov_cov = _filter_jit(init, gyro, acc, dt, meas, cov, valid, p, chunk,
                                           method, jnp.asarray(gravity, dtype))
    steps = jnp.broadcast_to(dt, (n,)).reshape(s, chunk).sum(axis=1)
    time = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(steps)])
    return FilterOutput(states.rot, states.vel, states.pos, states.gyro_bias, states.acc_bias,
                        states.cov, innov, innov_cov, time, how)


# --------------------------------------------------------------------------------------------
# Consistency


def pose_error(rot_est, pos_est, rot_true, pos_true) -> jax.Array:
    """The error of estimated poses in the filter's convention: (..., 6) [dtheta, dp] with
    ``R_true = R_est Exp(dtheta)`` (rad, body frame) and ``dp = p_true - p_est`` (m)."""
    rot_est = jnp.asarray(rot_est)
    dtheta = lie.so3_log(jnp.swapaxes(rot_est, -1, -2) @ jnp.asarray(rot_true, rot_est.dtype))
    return jnp.concatenate([dtheta, jnp.asarray(pos_true, rot_est.dtype) - pos_est], axis=-1)


def pose_covariance(cov) -> jax.Array:
    """The (..., 6, 6) block [dtheta, dp] of (..., 15, 15) error-state covariances."""
    cov = jnp.asarray(cov)
    rows = jnp.concatenate([cov[..., 0:3, :], cov[..., 6:9, :]], axis=-2)
    return _pose_cols(rows)


def nees(error, cov) -> jax.Array:
    """Normalised squared errors ``e^T P^-1 e`` (...) of errors (..., n) with covariances
    (..., n, n) (the NEES of a state error, or the NIS of an innovation)."""
    error = jnp.asarray(error)
    sol = jnp.linalg.solve(jnp.asarray(cov, error.dtype), error[..., None])[..., 0]
    return jnp.sum(error * sol, axis=-1)


def sigma_from_log_std(log_std) -> jax.Array:
    """Diagonal covariances (..., 6, 6) from log standard deviations (..., 6) [rho, phi]."""
    log_std = jnp.asarray(log_std)
    return jnp.exp(2.0 * log_std)[..., None] * jnp.eye(6, dtype=log_std.dtype)
