"""Speed and memory of the error-state EKF (:func:`pidio_jax.filter.run_filter`).

    python -m experiments.benchmark_filter [--hours=0.25,0.5,1] [--rate=200] [--repeats=3]
    python -m experiments.benchmark_filter --write   # also rewrite docs/benchmarks.md's region

Each size runs in a fresh process: a synthetic float32 recording of ``--rate`` Hz IMU samples
(a smooth 3-D motion with white noise) and one se(3) measurement per ``--chunk`` samples with
a fixed Sigma, filtered with the ``mems`` preset and the chosen preintegration method. The
first call (tracing, XLA compilation and one run) is timed apart; the steady state is the
median of ``--repeats`` further calls on ready inputs (``block_until_ready`` included), with
the process's CPU time beside it (on a shared machine the wall time includes waiting for a
core). Peak RSS is the process's maximum resident set (``VmHWM``,
:func:`experiments.benchmarking.peak_rss_bytes`) after the runs, in 1e9 bytes.
"""

from __future__ import annotations

import time

import numpy as np
from absl import app, flags

from experiments import benchmarking

FLAGS = flags.FLAGS
flags.DEFINE_list("hours", ["0.25", "0.5", "1"], "Recording lengths, hours.")
flags.DEFINE_integer("rate", 200, "IMU rate, Hz.")
flags.DEFINE_integer("chunk", 10, "IMU samples per network step (one update each).")
flags.DEFINE_integer("repeats", 3, "Timed steady-state calls per size (median reported).")
flags.DEFINE_enum("method", "accurate", ["accurate", "forster"], "Preintegration method.")
flags.DEFINE_bool("write", False, "Rewrite the region filter_benchmark of docs/benchmarks.md.")
flags.DEFINE_float("child", 0.0, "internal: run one size (hours) in this process.")

REGION = "filter_benchmark"


def _recording(n: int, rate: int, chunk: int, seed: int = 0):
    """float32 gyro, acc (n, 3) of a smooth motion with noise, and (n // chunk, 6) steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    gyro = np.stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), 0.4 * np.sin(0.2 * t)], -1)
    acc = np.stack([0.5 * np.sin(0.7 * t), 0.4 * np.cos(0.4 * t), 9.80665 + 0.2 * np.sin(t)],
                   -1)
    gyro = gyro + rng.normal(size=(n, 3)) * 1.7e-4 * np.sqrt(rate)
    acc = acc + rng.normal(size=(n, 3)) * 2e-3 * np.sqrt(rate)
    steps = rng.normal(size=(n // chunk, 6)) * np.array([1e-2] * 3 + [1e-3] * 3)
    return gyro.astype(np.float32), acc.astype(np.float32), steps.astype(np.float32)


def child(hours: float) -> dict:
    import jax

    from pidio_jax import filter as flt

    n = int(round(hours * 3600 * FLAGS.rate)) // FLAGS.chunk * FLAGS.chunk
    gyro, acc, steps = _recording(n, FLAGS.rate, FLAGS.chunk)
    sigma = np.diag([1e-2] * 3 + [1e-3] * 3).astype(np.float32) ** 2
    params = flt.filter_params("mems")

    def run():
        out = flt.run_filter(gyro, acc, 1.0 / FLAGS.rate, steps, sigma, params,
                             chunk=FLAGS.chunk, method=FLAGS.method)
        return jax.block_until_ready(out[:-1])

    t0 = time.perf_counter()
    out = run()
    first = time.perf_counter() - t0
    walls, cpus = [], []
    for _ in range(FLAGS.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = run()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    assert np.all(np.isfinite(np.asarray(out[2]))), "the filter diverged"
    steady = float(np.median(walls))
    return {"hours": hours, "samples": n, "updates": n // FLAGS.chunk, "first_s": first,
            "compile_s": first - steady, "steady_s": steady, "cpu_s": float(np.median(cpus)),
            "peak_rss_gb": benchmarking.peak_rss_bytes() / 1e9}


def table(rows) -> str:
    from pidio_jax.evaluation_io import markdown_table

    head = ["hours", "samples", "updates", "compile s (first call - steady)",
            "steady s (median)", "CPU s", "peak RSS GB"]
    return markdown_table(head, [[f"{r['hours']:g}", f"{r['samples']:,}", f"{r['updates']:,}",
                                  f"{r['compile_s']:.1f}", f"{r['steady_s']:.2f}",
                                  f"{r['cpu_s']:.2f}", f"{r['peak_rss_gb']:.2f}"]
                                 for r in rows])


def main(argv) -> None:
    del argv
    if FLAGS.child:
        benchmarking.print_row(child(FLAGS.child))
        return
    machine = benchmarking.machine()
    rows = []
    for h in FLAGS.hours:
        row, why = benchmarking.run_child([
            "-m", "experiments.benchmark_filter", f"--child={h}", f"--rate={FLAGS.rate}",
            f"--chunk={FLAGS.chunk}", f"--repeats={FLAGS.repeats}", f"--method={FLAGS.method}"])
        if row is None:
            raise SystemExit(f"size {h} h failed ({why})")
        rows.append(row)
        print(table(rows[-1:]), flush=True)
    text = (f"`python -m experiments.benchmark_filter` ({FLAGS.method} preintegration, "
            f"{FLAGS.rate} Hz, one update per {FLAGS.chunk} samples, float32, one fresh process "
            f"per size, median of {FLAGS.repeats}; {machine}):\n\n" + table(rows))
    print(text)
    if FLAGS.write:
        benchmarking.write_region(REGION, text)


if __name__ == "__main__":
    app.run(main)
