"""pidio_jax.hostmem: glibc keeps freed buffers for reuse instead of faulting fresh pages.

Each case runs in a fresh interpreter, since the allocator settings are per process and the
allocator's state depends on everything allocated before.
"""

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="glibc mallopt is Linux only")

# Three 25 MiB blocks allocated, touched and freed per round: with glibc's defaults the first
# is unmapped and the top of the heap is trimmed, so every round faults fresh pages.
_ROUNDS = """
import resource, sys
import numpy as np
from pidio_jax import hostmem
applied = hostmem.tune_malloc() if sys.argv[1] == "tune" else False

def round_():
    blocks = [np.ones((25 << 20) // 8) for _ in range(3)]
    del blocks

for _ in range(3):
    round_()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    round_()
print(applied, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5)
"""


def _run(mode: str, **env) -> tuple[str, float]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(_ROUNDS), mode],
                         capture_output=True, text=True, check=True,
                         env={**os.environ, **env}).stdout.split()
    return out[0], float(out[1])


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_tuned_allocator_reuses_freed_blocks():
    applied, untuned = _run("default")
    assert applied == "False"
    assert untuned > 500, f"glibc's defaults should fault every round here; got {untuned}"
    applied, tuned = _run("tune")
    assert applied == "True"
    assert tuned < 20, f"tuned allocator still faults {tuned} pages per round"


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_environment_variable_turns_it_off():
    applied, faults = _run("tune", PIDIO_JAX_TUNE_MALLOC="0")
    assert applied == "False"
    assert faults > 500


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_cli_entry_points_apply_it():
    code = textwrap.dedent("""
        from absl import flags
        from experiments import cli
        from pidio_jax import hostmem
        flags.DEFINE_bool("dummy", False, "")
        cli.run(lambda argv: print("applied", hostmem._applied), config_flag=None)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=os.path.dirname(os.path.dirname(__file__)),
                         env={**os.environ, "PYTHONPATH": os.getcwd()}).stdout
    assert "applied True" in out


def test_release_free_memory_returns_freed_heap_blocks():
    """Arrays below the mmap threshold (the arrays of short recordings) stay in the heap once
    freed under the tuned allocator; release_free_memory hands their pages back."""
    code = textwrap.dedent("""
        import numpy as np
        from pidio_jax import hostmem

        def rss_mb():
            with open("/proc/self/status") as f:
                return next(int(x.split()[1]) for x in f if x.startswith("VmRSS:")) / 1024

        hostmem.tune_malloc()
        blocks = [np.ones((1 << 20) // 8) for _ in range(300)]  # 300 blocks of 1 MiB
        top = np.ones(8)  # a live block above them: the heap's top cannot shrink
        before = rss_mb()
        del blocks
        freed = rss_mb()
        released = hostmem.release_free_memory()
        print(before - freed, freed - rss_mb(), released, top.size)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    kept_mb, returned_mb = float(out[0]), float(out[1])
    assert kept_mb < 50, f"the freed blocks should stay with the process; {kept_mb} MB left"
    assert returned_mb > 250 and out[2] == "True", out
