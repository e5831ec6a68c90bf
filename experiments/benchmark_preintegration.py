"""Throughput of pidio_jax's preintegration, and of pypose's IMUPreintegrator if installed.

    python -m experiments.benchmark_preintegration [--batches=1,64,1024] [--repeats=7]

Prints one table row per (function, method, algorithm, batch): compile time (first call,
lowering + XLA compilation, apart) and the steady-state throughput in million IMU samples per
second (median of ``--repeats`` timed calls on ready inputs, ``block_until_ready`` included).
Inputs are float32 windows of ``--window`` samples at 100 Hz. With the ``bench`` extra
(``pip install torch==2.13.0 pypose``), pypose's ``IMUPreintegrator`` is timed on the same
inputs: for ``preintegrate`` whole windows, for ``pi_features`` the same samples reshaped into
windows of ``chunk`` samples (the equivalent work), and the ratio is printed. The
``covariance`` rows time ``preintegrate_covariance`` (both methods) beside pypose's
``IMUPreintegrator(prop_cov=True)``; ``--covariance_autodiff`` adds the rows of the autodiff
linearisation (the tests' reference, ``tests/reference``: run from a source checkout), for the
speed-up.
"""

from __future__ import annotations

import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

import pidio_jax

FLAGS = flags.FLAGS
flags.DEFINE_list("batches", ["1", "64", "1024"], "Numbers of windows per call.")
flags.DEFINE_integer("window", 200, "Samples per window.")
flags.DEFINE_integer("chunk", 10, "Samples per PI feature.")
flags.DEFINE_integer("repeats", 7, "Timed calls per configuration (median reported).")
flags.DEFINE_list("methods", list(pidio_jax.METHODS), "Preintegration methods.")
flags.DEFINE_bool("pypose", True, "Also time pypose.module.IMUPreintegrator if importable.")
flags.DEFINE_bool("unroll", False,
                  "Fully unroll the inner 10-sample scan (faster steps, slower compile).")
flags.DEFINE_bool("covariance_autodiff", False,
                  "Also time the autodiff covariance propagation (the tests' reference).")


def _inputs(batch, n, seed=0):
    rng = np.random.default_rng(seed)
    gyro = (rng.normal(size=(batch, n, 3)) * 0.5).astype(np.float32)
    acc = (rng.normal(size=(batch, n, 3)) * 2.0 + np.array([0, 0, 9.81])).astype(np.float32)
    dt = np.full((batch, n), 0.01, np.float32)
    return gyro, acc, dt


def _time(fn, args, repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def _pypose_timer(repeats):
    try:
        import pypose as pp
        import torch
    except ImportError:
        return None
    torch.set_num_threads(2)

    def run(gyro, acc, dt, windows_of, prop_cov=False):
        g = torch.from_numpy(gyro.reshape(-1, windows_of, 3))
        a = torch.from_numpy(acc.reshape(-1, windows_of, 3))
        d = torch.from_numpy(dt.reshape(-1, windows_of, 1))
        integrator = pp.module.IMUPreintegrator(reset=True, prop_cov=prop_cov)
        with torch.no_grad():
            integrator(d, g, a)  # warm-up
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                integrator(d, g, a)
                times.append(time.perf_counter() - t0)
        return float(np.median(times))

    return run


def _autodiff_reference():
    """The tests' autodiff covariance reference (needs the source checkout's ``tests/``)."""
    try:
        from tests.reference import preintegrate_covariance_autodiff
    except ImportError as e:
        raise SystemExit("--covariance_autodiff times tests/reference/covariance_autodiff.py: "
                         f"run from the root of a source checkout ({e})") from None
    return preintegrate_covariance_autodiff


def main(argv):
    del argv
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} "
          f"({platform.processor() or platform.machine()}, {jax.device_count()} device(s)); "
          f"float32, windows of {FLAGS.window} samples, chunk {FLAGS.chunk}, "
          f"unroll={FLAGS.unroll}")
    pypose = _pypose_timer(FLAGS.repeats) if FLAGS.pypose else None
    if FLAGS.pypose and pypose is None:
        print("pypose not installed: pip install torch==2.13.0 pypose  (the `bench` extra)")
    header = (f"{'function':<13} {'method':<9} {'algorithm':<12} {'batch':>6} {'compile s':>10} "
              f"{'M samples/s':>12}")
    if pypose:
        header += f" {'pypose M/s':>11} {'ratio':>7}"
    print(header)
    print("-" * len(header))
    for fn_name in ("pi_features", "preintegrate"):
        for method in FLAGS.methods:
            for algorithm in ("scan", "associative"):
                for batch in map(int, FLAGS.batches):
                    gyro, acc, dt = _inputs(batch, FLAGS.window)
                    unroll = True if FLAGS.unroll else 1
                    if fn_name == "pi_features":
                        fn = jax.jit(lambda g, a, d, m=method, al=algorithm, u=unroll:
                                     pidio_jax.pi_features(g, a, d, chunk=FLAGS.chunk, method=m,
                                                           algorithm=al, unroll=u))
                    else:
                        fn = jax.jit(lambda g, a, d, m=method, al=algorithm, u=unroll:
                                     pidio_jax.preintegrate(g, a, d, method=m, algorithm=al,
                                                            unroll=u))
                    args = tuple(jnp.asarray(x) for x in (gyro, acc, dt))
                    compile_s, steady = _time(fn, args, FLAGS.repeats)
                    samples = batch * FLAGS.window
                    row = (f"{fn_name:<13} {method:<9} {algorithm:<12} {batch:>6} "
                           f"{compile_s:>10.2f} {samples / steady / 1e6:>12.2f}")
                    if pypose and method == "forster" and algorithm == "scan":
                        # pypose integrates with Forster's equations (world-frame constant acc).
                        per = FLAGS.chunk if fn_name == "pi_features" else FLAGS.window
                        t_pp = pypose(gyro, acc, dt, per)
                        row += f" {samples / t_pp / 1e6:>11.2f} {t_pp / steady:>6.1f}x"
                    print(row, flush=True)
    # Covariance propagation (closed-form Jacobians; one sequential scan, no algorithm choice).
    # pypose's IMUPreintegrator(prop_cov=True) propagates Forster's covariance likewise.
    from pidio_jax import covariance

    kinds = [("covariance", covariance.preintegrate_covariance)]
    if FLAGS.covariance_autodiff:
        kinds.append(("cov-autodiff", _autodiff_reference()))
    for (name, cov_fn), method in ((k, m) for k in kinds for m in FLAGS.methods):
        for batch in map(int, FLAGS.batches):
            gyro, acc, dt = _inputs(batch, FLAGS.window)
            fn = jax.jit(lambda g, a, d, m=method, f=cov_fn: f(
                g, a, d, gyro_noise_density=1e-4, acc_noise_density=1e-3, method=m))
            args = tuple(jnp.asarray(x) for x in (gyro, acc, dt))
            compile_s, steady = _time(fn, args, FLAGS.repeats)
            samples = batch * FLAGS.window
            row = (f"{name:<13} {method:<9} {'scan':<12} {batch:>6} "
                   f"{compile_s:>10.2f} {samples / steady / 1e6:>12.2f}")
            if pypose and method == "forster" and name == "covariance":
                t_pp = pypose(gyro, acc, dt, FLAGS.window, prop_cov=True)
                row += f" {samples / t_pp / 1e6:>11.2f} {t_pp / steady:>6.1f}x"
            print(row, flush=True)


if __name__ == "__main__":
    app.run(main)
