"""Speed of the predictor: whole recordings, streamed windows, compilation.

    python -m experiments.benchmark_predict [--workdir=W] [--minutes=10] [--repeats=5]

Without ``--workdir`` it times untrained models of the paper's size (window 200, chunk 10,
hidden 128, head (128,)) of the three kinds (IO-Net ``raw``, PI-Net ``accurate``, end-to-end
PI-Net ``forster+pi_layer``): the weights' values do not change the speed. It prints a table:

- ``compile s``: the first ``trajectory`` call on one window (jit compilation);
- ``predict samples/s``: ``Predictor.trajectory`` on a random ``--minutes`` long 100 Hz
  recording, compiled, median of ``--repeats``, without the input check against the training
  data (``check_inputs=False``: the untrained models' normalisation is not a training set's);
- ``push ms``: steady-state latency of a :class:`pidio_jax.predictor.Stream` push of one
  sample that completes a window (median over ``--repeats`` x 10 windows, after the first).
"""

from __future__ import annotations

import time

import numpy as np
from absl import app, flags

from experiments import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "Time this workdir's best checkpoint instead.")
flags.DEFINE_float("minutes", 10.0, "Length of the recording of the samples/s column.")
flags.DEFINE_integer("repeats", 5, "Repeats (the table shows medians).")


def paper_sized(mode: str, pi_layer: bool):
    from flax import nnx

    from pidio_jax import models
    from pidio_jax.predictor import Predictor

    model = models.IONet(mode, pi_layer=pi_layer, rngs=nnx.Rngs(params=0))
    return Predictor(model=model, info={}, rate_hz=100.0)


def recording(m: int, rate: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(m) / rate
    return t, rng.normal(0, 0.3, (m, 3)), rng.normal(0, 1, (m, 3)) + [0, 0, 9.81]


def time_predictor(p, minutes: float, repeats: int) -> dict:
    n = p.window
    t, g, a = recording(n + 1, p.rate_hz)
    t0 = time.perf_counter()
    p.trajectory(t, g, a, check_inputs=False)
    compile_s = time.perf_counter() - t0
    m = int(minutes * 60 * p.rate_hz) + 1
    t, g, a = recording(m, p.rate_hz, seed=1)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        p.trajectory(t, g, a, check_inputs=False)
        runs.append(time.perf_counter() - t0)
    rate = m / float(np.median(runs))
    lat = []
    windows = 10 * repeats + 1
    t, g, a = recording(windows * n + 1, p.rate_hz, seed=2)
    stream = p.stream()
    pushed = 0
    for k in range(1, windows + 1):
        end = k * n  # pushing sample k * n completes window k - 1
        stream.push(t[pushed:end], g[pushed:end], a[pushed:end])
        t0 = time.perf_counter()
        stream.push(t[end : end + 1], g[end : end + 1], a[end : end + 1])
        if k > 1:
            lat.append(time.perf_counter() - t0)
        pushed = end + 1
    return {"compile_s": compile_s, "samples_per_s": rate, "push_ms": 1e3 * np.median(lat)}


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    if FLAGS.workdir:
        from pidio_jax.predictor import load_predictor

        cases = {FLAGS.workdir: load_predictor(FLAGS.workdir)}
    else:
        cases = {"raw": paper_sized("raw", False), "accurate": paper_sized("accurate", False),
                 "forster+pi_layer": paper_sized("forster", True)}
    print(f"machine: {cli.cpu_name()}; recording {FLAGS.minutes:g} min at 100 Hz; medians of "
          f"{FLAGS.repeats}")
    print("| model | compile s | predict samples/s | push ms (window-completing) |")
    print("|---|---|---|---|")
    for name, p in cases.items():
        r = time_predictor(p, FLAGS.minutes, FLAGS.repeats)
        print(f"| {name} | {r['compile_s']:.1f} | {r['samples_per_s']:.3g} | "
              f"{r['push_ms']:.2f} |", flush=True)


if __name__ == "__main__":
    cli.run(main, config_flag=None)
