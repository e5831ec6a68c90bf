"""pidio_jax.distributed.initialize: the settings it refuses, each with the setting named, and
the single-process default (the 2-process run itself is in test_cli_parallel.py)."""

import pytest

from pidio_jax import distributed
from pidio_jax.errors import ConfigError


@pytest.fixture(autouse=True)
def no_cluster_env(monkeypatch):
    for name in distributed.ENV:
        monkeypatch.delenv(name, raising=False)


def test_single_process_is_a_no_op():
    assert distributed.initialize() is False
    assert distributed.initialize(num_processes=1, process_id=0) is False
    assert distributed.is_primary()
    distributed.barrier("single")  # returns at once


@pytest.mark.parametrize("kwargs, match", [
    (dict(num_processes=2, process_id=0), "needs --coordinator_address"),
    (dict(coordinator_address="localhost:1", num_processes=2), "process_id=None"),
    (dict(coordinator_address="localhost:1", num_processes=2, process_id=2), "one of 0..1"),
    (dict(coordinator_address="localhost", num_processes=2, process_id=1), "HOST:PORT"),
    (dict(num_processes=0), "must be >= 1"),
    (dict(process_id=1), "single-process run"),
])
def test_inconsistent_settings_are_named(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        distributed.initialize(**kwargs)


def test_environment_is_read(monkeypatch):
    monkeypatch.setenv("JAX_NUM_PROCESSES", "2")
    monkeypatch.setenv("JAX_PROCESS_ID", "0")
    with pytest.raises(ConfigError, match="JAX_COORDINATOR_ADDRESS"):
        distributed.initialize()
    monkeypatch.setenv("JAX_NUM_PROCESSES", "two")
    with pytest.raises(ConfigError, match="JAX_NUM_PROCESSES='two'"):
        distributed.initialize()
