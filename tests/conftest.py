"""Shared fixtures. float64 is enabled per test through the ``x64`` fixture only, so every other
test runs with JAX's float32 default, as users do."""

import jax
import pytest


@pytest.fixture
def x64():
    """Runs the test with float64 enabled (``jax.enable_x64``), restoring the default after."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def data_cache(tmp_path_factory):
    """One data cache (synthetic domains, windows) for the whole session: each small domain is
    generated once, not once per test module."""
    return str(tmp_path_factory.mktemp("data_cache"))


@pytest.fixture(scope="session", autouse=True)
def jax_cache(tmp_path_factory):
    """JAX's persistent compilation cache for the session: the many short trainings of the
    end-to-end tests compile the same steps (each ``make_steps`` call makes new closures), and
    the subprocess tests share it through ``JAX_COMPILATION_CACHE_DIR``."""
    path = str(tmp_path_factory.mktemp("jax_cache"))
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    yield path
