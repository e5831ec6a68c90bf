"""Shared fixtures. float64 is enabled per test through the ``x64`` fixture only, so every other
test runs with JAX's float32 default, as users do."""

import os

import jax
import pytest
from trained import trained_accurate  # noqa: F401 (a session fixture)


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
    the subprocess tests share it through ``JAX_COMPILATION_CACHE_DIR``, set here in the
    environment that every subprocess inherits."""
    path = str(tmp_path_factory.mktemp("jax_cache"))
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    before = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    yield path
    if before is None:
        os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    else:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = before


#: The modules that take longest (seconds of training, compilation or subprocesses), longest
#: first. Under ``pytest -n 2 --dist loadscope`` a worker takes whole modules in collection
#: order as it frees up; collected alphabetically, a long module can start last and run alone
#: at the end. Running the long ones first (longest-processing-time-first) leaves the short
#: ones to fill in.
LONG_MODULES = (
    "test_preintegration.py", "test_cli_errors.py", "test_covariance.py", "test_cli.py",
    "test_cli_parallel.py", "test_training.py", "test_readme.py", "test_losses.py",
    "test_calibration_end_to_end.py", "test_calibration.py", "test_predict_cli.py",
    "test_checkpoint.py", "test_models.py", "test_evaluation.py", "test_init_from.py",
    "test_lie.py", "test_data_synthetic_rates.py", "test_layers.py", "test_predictor.py",
    "test_calibration_identification.py", "test_cli_pi_layer_example.py",
    "test_data_windows.py", "test_reporting.py", "test_data_recordings.py",
    "test_data_recordings_source.py", "test_predict_outputs.py", "test_predictor_workdir.py",
)


def pytest_collection_modifyitems(session, config, items):
    """Runs :data:`LONG_MODULES` first, in that order; the order inside a module is kept."""
    rank = {name: i for i, name in enumerate(LONG_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_MODULES)))
