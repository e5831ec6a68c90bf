"""What the size benchmarks (``experiments.benchmark_memory``, ``experiments.benchmark_filter``)
share: one fresh process per size, its row printed as one ``ROW <json>`` line and read back,
the process's resident memory, the machine in words, and the rewrite of a generated region of
``docs/benchmarks.md``.

No absl flags are defined here (each benchmark defines its own).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
from collections.abc import Sequence

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: The page whose generated regions the benchmarks rewrite (``--write``).
BENCHMARKS_DOC = os.path.join(ROOT, "docs", "benchmarks.md")
#: The first word of a child process's result line.
ROW_PREFIX = "ROW "


def status_kb(field: str) -> int:
    """A ``/proc/self/status`` field in kB (``VmRSS`` the resident set, ``VmHWM`` its peak);
    the ``getrusage`` peak where there is no such file or field."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def peak_rss_bytes() -> int:
    """The process's peak resident set so far, bytes."""
    return 1024 * status_kb("VmHWM")


def print_row(row: dict) -> None:
    """Prints a child's result as its ``ROW <json>`` line (what :func:`run_child` reads)."""
    print(ROW_PREFIX + json.dumps(row), flush=True)


def run_child(args: Sequence[str]) -> tuple[dict | None, str]:
    """Runs ``python <args>`` in the repository root: ``(its row, "")``, or ``(None, why)``
    when it exits non-zero or prints no ``ROW`` line (the exit status and the end of its
    standard error)."""
    out = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                         check=False)
    line = next((x for x in out.stdout.splitlines() if x.startswith(ROW_PREFIX)), None)
    if out.returncode or line is None:
        return None, f"exit {out.returncode}:\n{out.stderr[-3000:]}"
    return json.loads(line[len(ROW_PREFIX):]), ""


def machine() -> str:
    """The CPU model and core count, with the load average at the call."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith(
                "model name"))
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores (shared with other jobs: load average "
            f"{load:.1f} at the start)")


def write_region(region: str, text: str, path: str = BENCHMARKS_DOC) -> None:
    """Replaces the generated region ``region`` of ``path`` (``<!-- generated:region -->``,
    :mod:`experiments.tables`) with ``text``; exits naming the file when it has no such
    region."""
    from experiments import tables

    with open(path, encoding="utf-8") as f:
        doc = f.read()
    if region not in tables.regions_in(doc):
        raise SystemExit(f"{path} has no region <!-- generated:{region} -->")
    with open(path, "w", encoding="utf-8") as f:
        f.write(tables.fill(doc, {region: text}))
    print(f"updated {path}")

