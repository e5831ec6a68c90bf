"""Reference implementations that the tests compare the library against (test oracles).

They are slower, simpler formulations of what the library computes: the covariance propagation
with autodiff Jacobians and the bi-LSTM read-out through the flax cells. Nothing in
``pidio_jax`` imports them; benchmarks that time them import them from a source checkout.
"""

from tests.reference.covariance_autodiff import (
    covariance_single_autodiff,
    preintegrate_covariance_autodiff,
)
from tests.reference.flax_cells import features_nnx

__all__ = ["covariance_single_autodiff", "features_nnx", "preintegrate_covariance_autodiff"]
