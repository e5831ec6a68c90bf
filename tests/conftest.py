"""Shared fixtures. float64 is enabled per test through the ``x64`` fixture only, so every other
test runs with JAX's float32 default, as users do."""

import os

#: XLA's backend (LLVM) optimisation off in the suite's processes and the subprocesses they
#: start, unless ``XLA_FLAGS`` is set already: the suite compiles over a thousand small
#: programs and runs each a few times (measured, back to back: test_preintegration +
#: test_filter 116 -> 96 CPU-s; the whole suite 1067 -> 914). Programs compiled so round some
#: float64 results of the synthetic generator differently in the last bit, so the suite keeps
#: its data cache to itself (:func:`environment_data_cache`).
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

import jax  # noqa: E402
import pytest
from trained import trained_accurate, trained_recordings  # noqa: F401 (session fixtures)


@pytest.fixture
def x64():
    """Runs the test with float64 enabled (``jax.enable_x64``), restoring the default after."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def data_cache(tmp_path_factory):
    """One data cache (synthetic domains, windows) for the whole session, shared by the
    ``pytest -n`` workers like :func:`jax_cache` (the cache's writes are atomic and its readers
    take a finished entry only): each small domain is generated once, not once per module or
    worker."""
    path = _shared_root(tmp_path_factory) / "data_cache"
    path.mkdir(exist_ok=True)
    return str(path)


@pytest.fixture(scope="session", autouse=True)
def environment_data_cache(data_cache):
    """``$PIDIO_CACHE`` is the session's :func:`data_cache` (a test may set its own): the
    commands that cache where the environment says (evaluate, predict) never read or fill the
    user's ``~/.cache/pidio_jax``."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PIDIO_CACHE", data_cache)
        yield data_cache


def _shared_root(tmp_path_factory):
    """The base temporary folder, or under ``pytest -n`` its parent, which every worker of the
    session shares."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


@pytest.fixture(scope="session", autouse=True)
def jax_cache(tmp_path_factory):
    """JAX's persistent compilation cache for the session: the many short trainings of the
    end-to-end tests compile the same steps (each ``make_steps`` call makes new closures), and
    the subprocess tests share it through ``JAX_COMPILATION_CACHE_DIR``, set here in the
    environment that every subprocess inherits. One cache per ``pytest -n`` worker: JAX writes
    an entry in place unless its size limit turns on a file lock, and with that lock the two
    workers spent much of a run waiting for each other (measured: a run twice as long)."""
    path = str(tmp_path_factory.mktemp("jax_cache"))
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    # every program, however quick to compile, in this process and in the subprocesses: a
    # command's run compiles some 150 small programs (~5 s of a ~12 s run) that the same
    # command run again in another test loads instead (JAX's default caches only programs
    # that took over a second)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JAX_COMPILATION_CACHE_DIR", path)
        mp.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
        yield path


#: The modules that take longest (CPU seconds of training, compilation or subprocesses,
#: measured per test), longest first. Under ``pytest -n 3 --dist loadscope`` (with
#: ``--no-loadscope-reorder``, set in pyproject.toml) a worker takes whole modules in this order
#: as it frees up; collected alphabetically, a long module can start last and run alone at the
#: end. Running the long ones first (longest-processing-time-first) leaves the short ones to
#: fill in.
LONG_MODULES = (
    "test_cli_parallel.py", "test_calibration_identification.py", "test_readme.py",
    "test_preintegration.py", "test_cli.py", "test_filter.py", "test_filter_predict.py",
    "test_evaluation.py", "test_covariance.py", "test_pretrained.py",
    "test_data_synthetic_rates.py", "test_calibration.py", "test_predict_cli.py",
    "test_data_rosbag_layouts.py", "test_layers.py", "test_models.py", "test_steps.py",
    "test_calibration_end_to_end.py", "test_data_synthetic.py", "test_training.py",
    "test_add_source.py", "test_losses.py", "test_data_streams.py", "test_data_manifest.py",
    "test_predictor.py", "test_entry_points_config.py", "test_predictor_workdir.py",
    "test_data_synthetic_intrinsics.py", "test_data_windows.py", "test_predict_outputs.py",
    "test_init_from.py", "test_cli_pi_layer_example.py", "test_lie.py", "test_cli_errors.py",
    "test_filter_stream.py", "test_export.py", "test_reporting.py",
    "test_data_recordings_source.py", "test_data_recordings.py", "test_preintegration_study.py",
    "test_hostmem.py", "test_data_config.py", "test_data_resample.py",
    "test_data_synthetic_sampling.py", "test_cli_logging.py", "test_data_cache.py",
    "test_imports.py",
)


#: The session fixtures that train a model (``tests/trained.py``): a test that reads one is in
#: the slow tier, so the fast tier (``-m "not slow"``) trains nothing.
TRAINED_FIXTURES = ("trained_accurate", "trained_recordings")


def pytest_collection_modifyitems(session, config, items):
    """Marks the tests that use a :data:`TRAINED_FIXTURES` workdir ``slow``; runs
    :data:`LONG_MODULES` first, in that order (the order inside a module is kept)."""
    for item in items:
        if set(TRAINED_FIXTURES) & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONG_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_MODULES)))
