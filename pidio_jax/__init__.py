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


def __getattr__(name):
    # load_predictor / Predictor import the model and evaluation code, on first use only
    if name in ("load_predictor", "Predictor"):
        from pidio_jax import predictor

        return getattr(predictor, name)
    raise AttributeError(f"module 'pidio_jax' has no attribute {name!r}")

__all__ = [
    "__version__",
    "GRAVITY",
    "METHODS",
    "BiasJacobians",
    "NavState",
    "Predictor",
    "Preintegration",
    "bias_correct",
    "bias_jacobians",
    "check_inputs",
    "checked",
    "compose",
    "identity",
    "increment",
    "lie",
    "load_predictor",
    "pi_features",
    "predict",
    "preintegrate",
    "preintegrate_covariance",
    "step",
]
