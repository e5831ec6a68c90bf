"""pidio_jax: deep inertial odometry with accurate IMU preintegration, in JAX.

Physics (``lie``, ``preintegration``) is pure ``jax.numpy``; ``layers`` and ``models`` hold the
Flax modules; ``data`` holds the synthetic domains, the KITTI / OxIOD / EuRoC readers and the
registry of data sources.
"""

from pidio_jax import lie
from pidio_jax.covariance import (
    BiasJacobians,
    bias_correct,
    bias_jacobians,
    preintegrate_covariance,
)
from pidio_jax.preintegration import (
    GRAVITY,
    METHODS,
    NavState,
    Preintegration,
    check_inputs,
    checked,
    compose,
    identity,
    increment,
    pi_features,
    predict,
    preintegrate,
    step,
)
from pidio_jax.version import __version__

__all__ = [
    "__version__",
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
