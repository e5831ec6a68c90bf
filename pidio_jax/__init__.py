"""pidio_jax: deep inertial odometry with accurate IMU preintegration, in JAX.

Physics (``lie``, ``preintegration``) is pure ``jax.numpy``; ``layers`` and ``models`` hold the
Flax modules; ``data`` holds the synthetic domains and the KITTI / OxIOD readers.
"""

from pidio_jax import lie
from pidio_jax.preintegration import (
    GRAVITY,
    METHODS,
    BiasJacobians,
    NavState,
    Preintegration,
    bias_correct,
    bias_jacobians,
    check_inputs,
    checked,
    compose,
    identity,
    increment,
    pi_features,
    predict,
    preintegrate,
    preintegrate_covariance,
    step,
)

__version__ = "0.1.0"

__all__ = [
    "GRAVITY",
    "METHODS",
    "BiasJacobians",
    "NavState",
    "Preintegration",
    "bias_correct",
    "bias_jacobians",
    "check_inputs",
    "checked",
    "compose",
    "identity",
    "increment",
    "lie",
    "pi_features",
    "predict",
    "preintegrate",
    "preintegrate_covariance",
    "step",
]
