"""Host allocator settings for training on CPU (glibc ``mallopt``).

XLA's CPU runtime allocates the temporary buffers of every execution with ``malloc`` and frees
them when it ends. With glibc's default settings a train step whose buffers total a few tens
of MB gives part of them back to the operating system after each step: blocks above the
(dynamic, at most 32 MiB) mmap threshold are unmapped on ``free``, and free memory at the top of
the heap beyond the trim threshold (twice the mmap threshold) is released. The next step then
touches fresh pages and pays one minor page fault, with the kernel zeroing the page, per 4 KiB.

Measured on the 2-core AMD EPYC VM (jax 0.10.2, batch 256, medium driving domain; ``python -m
experiments.benchmark_training --e2e --tune_malloc=false`` prints the faults per step): the
end-to-end PI-Net's train step (38 MB of temporaries) took about 9,800 minor faults per step
and ran 1.3x slower than the fixed-feature step; with :func:`tune_malloc` it takes none. The
fixed-feature step (32 MB) sits right at glibc's largest mmap threshold, so whether it faults
depends on what the process allocated before.

:func:`tune_malloc` fixes the mmap threshold at 32 MiB (glibc's largest; a set value also stops
the dynamic adjustment), raises the trim threshold to 1 GiB and pads heap growth by 64 MiB, so
the freed buffers stay with the process and are reused by the next step. Blocks above 32 MiB
(large numpy arrays) are still mapped and unmapped as before, so memory of big temporary arrays
still goes back to the system. The entry points (``experiments.cli.run`` and the training
benchmark) call it; set ``PIDIO_JAX_TUNE_MALLOC=0`` to keep glibc's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["ENV_VAR", "MMAP_THRESHOLD", "TOP_PAD", "TRIM_THRESHOLD", "release_free_memory",
           "tune_malloc"]

#: Environment variable that turns :func:`tune_malloc` off when set to "0", "false" or "no".
ENV_VAR = "PIDIO_JAX_TUNE_MALLOC"
#: Bytes: blocks above this size are served by mmap (glibc's maximum, 32 MiB on 64-bit).
MMAP_THRESHOLD = 32 << 20
#: Bytes of free memory at the top of the heap kept before any is returned to the system.
TRIM_THRESHOLD = 1 << 30
#: Bytes added to every heap extension.
TOP_PAD = 64 << 20

# mallopt parameter numbers of glibc's <malloc.h>.
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3

_applied: bool | None = None


def tune_malloc(*, force: bool = False) -> bool:
    """Applies the allocator settings of the module docstring to this process (once).

    Args:
      force: apply even if ``PIDIO_JAX_TUNE_MALLOC`` says not to.

    Returns:
      True if the settings are in effect; False on a platform without glibc's ``mallopt``
      (macOS, Windows, musl), when turned off by the environment variable, or if glibc refused
      a value.
    """
    global _applied
    if _applied is not None and not force:
        return _applied
    if not force and os.environ.get(ENV_VAR, "1").strip().lower() in ("0", "false", "no"):
        _applied = False
        return False
    if not sys.platform.startswith("linux"):
        _applied = False
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        _applied = False
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    ok = all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        (_M_TOP_PAD, TOP_PAD)))
    _applied = ok
    return ok


def release_free_memory() -> bool:
    """Returns the heap's free pages to the operating system (glibc ``malloc_trim(0)``), e.g.
    once the float64 sequences are released after loading: blocks below the mmap threshold
    (the arrays of short recordings) otherwise stay with the process, counted in its RSS.

    Returns:
      True if memory was released; False when none was or without glibc.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return False
    trim.argtypes, trim.restype = (ctypes.c_size_t,), ctypes.c_int
    return bool(trim(0))
