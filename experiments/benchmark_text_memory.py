"""Peak memory of the text readers against the arrays they return: a TUM file, a plain IMU CSV
and an EuRoC ``imu0/data.csv`` of ``--mib`` MiB each, read in a fresh subprocess whose peak RSS
growth (``VmHWM`` after the read minus ``VmRSS`` before it) is divided by the bytes of the
arrays the reader returns (the ratio the readers keep under 2: rows are packed into buffers
sized once from the file's line count, never held as Python objects).

    python -m experiments.benchmark_text_memory --mib=256
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np
from absl import app, flags

flags.DEFINE_integer("mib", 256, "Size of each file, MiB (at most 1024, the readers' limit).")
FLAGS = flags.FLAGS


def _status(key: str) -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key))


def _write(kind: str, path: str, mib: int) -> None:
    """``kind`` ("tum", "csv", "euroc") rows of '%.17g' numbers until the file holds ``mib``."""
    rng = np.random.default_rng(0)
    block = rng.normal(size=(100_000, 8 if kind == "tum" else 7))
    block[:, 0] = np.arange(block.shape[0])
    with open(path, "w") as f:
        if kind != "tum":
            f.write("t,wx,wy,wz,ax,ay,az\n" if kind == "csv" else "#timestamp [ns],a,b,c,d,e,f\n")
        k = 0
        while f.tell() < mib << 20:
            b = block.copy()
            b[:, 0] += k * block.shape[0]
            if kind == "euroc":
                lines = "".join(f"{int(r[0]) * 5_000_000}," + ",".join(f"{x:.17g}" for x in r[1:])
                                + "\n" for r in b)
            else:
                sep = " " if kind == "tum" else ","
                b[:, 0] *= 0.01
                lines = "".join(sep.join(f"{x:.17g}" for x in r) + "\n" for r in b)
            f.write(lines)
            k += 1


def _measure(kind: str, path: str) -> dict:
    """In this process: read ``path``; the peak RSS growth over the arrays' bytes (the
    readers imported before the baseline)."""
    from pidio_jax.data import euroc, plain_csv, tum

    tum.read_tum.__name__  # noqa: B018 (imported and loaded before the baseline)
    before = _status("VmRSS")
    if kind == "tum":
        out = tum.read_tum(path)
    elif kind == "csv":
        out = plain_csv.read_plain_csv(path)
    else:
        out = euroc.parse_asl_csv(path, ("timestamp", "a", "b", "c", "d", "e", "f"))[:2]
    held = sum(np.asarray(a).nbytes for a in out)
    peak = _status("VmHWM") - before
    return {"kind": kind, "file_mib": os.path.getsize(path) / 2**20, "rows": len(out[0]),
            "arrays_mib": held / 2**20, "peak_growth_mib": peak / 2**20,
            "ratio": peak / held}


def main(argv):
    if len(argv) == 3 and argv[1] == "--child":
        kind, path = argv[2].split(":", 1)
        print(json.dumps(_measure(kind, path)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("tum", "csv", "euroc"):
            path = os.path.join(tmp, f"rec.{kind}")
            _write(kind, path, FLAGS.mib)
            p = subprocess.run([sys.executable, "-m", "experiments.benchmark_text_memory",
                                "--child", f"{kind}:{path}"], capture_output=True, text=True,
                               check=True)
            r = json.loads(p.stdout.strip().splitlines()[-1])
            print(f"{r['kind']:6s} {r['file_mib']:7.1f} MiB, {r['rows']} rows: arrays "
                  f"{r['arrays_mib']:.1f} MiB, peak RSS growth {r['peak_growth_mib']:.1f} MiB "
                  f"({r['ratio']:.2f}x)")
            os.remove(path)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        main(sys.argv)
    else:
        app.run(main)
