"""Shared fixtures. float64 is enabled per test through the ``x64`` fixture only, so every other
test runs with JAX's float32 default, as users do."""

import jax
import pytest


@pytest.fixture
def x64():
    """Runs the test with float64 enabled (``jax.enable_x64``), restoring the default after."""
    with jax.enable_x64(True):
        yield
