"""Multi-process (multi-host) runs: start-up, the primary process, barriers.

One training run may span several processes (one per host, each with its local devices); they
form one global device mesh (see :func:`pidio_jax.steps.make_mesh`) and run the same program.
Every process loads the same (small) window arrays, and each process's devices gather and
compute only their shard of every batch; gradients are reduced over all devices by XLA.
Only the primary process (index 0) writes the workdir's own files (config.json, metrics.jsonl,
results, plots, the lock); checkpoints are written by Orbax with its multi-process support
(every process takes part, the workdir must be on a file system all hosts share).

Launch (two machines, the coordinator on host A, any free port)::

    # on host A                                   # on host B
    python -m experiments.train ... \\              python -m experiments.train ... \\
      --coordinator_address=hostA:1234 \\            --coordinator_address=hostA:1234 \\
      --num_processes=2 --process_id=0               --num_processes=2 --process_id=1

or set ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` instead of
the flags; under a cluster launcher that JAX detects (SLURM, Open MPI, ...) pass
``--num_processes=-1`` and JAX reads the cluster's environment. On CPU the collectives use
gloo.
"""

from __future__ import annotations

import logging
import os

import jax

from pidio_jax.errors import ConfigError

ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> bool:
    """Joins a multi-process run when one is asked for; a no-op for a single process.

    Args:
      coordinator_address: ``host:port`` of process 0 (default ``$JAX_COORDINATOR_ADDRESS``).
      num_processes: number of processes (default ``$JAX_NUM_PROCESSES``, else 1). ``-1``: let
        JAX detect the cluster (SLURM, Open MPI, ...) from its environment.
      process_id: this process, 0 .. num_processes - 1 (default ``$JAX_PROCESS_ID``).

    Must run before anything touches a JAX device.

    Returns:
      True when this process joined a multi-process run.

    Raises:
      ConfigError: an incomplete or inconsistent set of settings (named in the message).
    """
    env = {k: os.environ.get(k, "") for k in ENV}
    address = coordinator_address or env["JAX_COORDINATOR_ADDRESS"] or None
    num = num_processes if num_processes is not None else _env_int(env, "JAX_NUM_PROCESSES")
    pid = process_id if process_id is not None else _env_int(env, "JAX_PROCESS_ID")
    if num == -1:  # cluster auto-detection by JAX
        _use_gloo()
        jax.distributed.initialize(coordinator_address=address)
        _log_joined()
        return True
    if num is None or num == 1:
        if pid not in (None, 0):
            raise ConfigError(f"process_id={pid} given for a single-process run "
                              "(set num_processes too)")
        return False
    if num < 1:
        raise ConfigError(f"num_processes={num}: must be >= 1 (or -1 to detect the cluster)")
    if not address:
        raise ConfigError(f"num_processes={num} needs --coordinator_address=HOST:PORT "
                          "(or JAX_COORDINATOR_ADDRESS), the address of process 0")
    if pid is None or not 0 <= pid < num:
        raise ConfigError(f"process_id={pid}: must be one of 0..{num - 1} for "
                          f"num_processes={num}")
    if ":" not in address:
        raise ConfigError(f"coordinator_address={address!r}: expected HOST:PORT")
    _use_gloo()
    jax.distributed.initialize(coordinator_address=address, num_processes=num, process_id=pid)
    _log_joined()
    return True


def _env_int(env, name):
    value = env[name]
    if not value:
        return None
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"{name}={value!r}: expected an integer") from None


def _use_gloo():
    # CPU collectives across processes (ignored by accelerator backends)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")


def _log_joined():
    logging.info("process %d of %d: %d local of %d devices", jax.process_index(),
                 jax.process_count(), jax.local_device_count(), jax.device_count())


def is_primary() -> bool:
    """True in the process that writes the workdir's files (process 0)."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Waits until every process reaches the barrier ``name`` (no-op for one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
