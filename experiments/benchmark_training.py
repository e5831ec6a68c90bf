"""Train-step and inference throughput of IO-Net (raw) vs PI-Net (PI features).

    python -m experiments.benchmark_training [--batch_sizes=1,32,256] [--repeats=5] [--hidden=128]

Steady state after compilation: each measurement is the median over ``repeats`` timed runs of
``iters`` calls (``block_until_ready``); compile time (first call) is reported apart. Inference
for PI inputs includes the preintegration: the timed function maps raw gyro/acc (B, 200, 3)
through ``pidio_jax.pi_features`` (accurate) and the model. Prints a table with raw/PI ratios.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import app, flags
from flax import nnx

import pidio_jax
from pidio_jax import losses, models

FLAGS = flags.FLAGS
flags.DEFINE_list("batch_sizes", ["1", "32", "256"], "Batch sizes.")
flags.DEFINE_integer("repeats", 5, "Timed repeats (median reported).")
flags.DEFINE_float("min_time", 0.3, "Minimum seconds per repeat (sets the iterations).")
flags.DEFINE_integer("hidden", 128, "LSTM hidden size.")


def _time(fn, args, repeats, min_time):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    one = max(time.perf_counter() - t0, 1e-6)
    iters = max(1, int(min_time / one))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iters):
            out = fn(*args)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) / iters)
    return float(np.median(times)), compile_s


def bench(mode: str, batch: int, repeats: int, min_time: float, hidden: int) -> dict:
    model = models.IONet(mode, hidden=hidden, rngs=nnx.Rngs(0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    tx = optax.adam(1e-3)
    opt_state = tx.init(params)
    rng = np.random.default_rng(0)
    gyro = jnp.asarray(rng.normal(0, 0.3, (batch, 200, 3)), jnp.float32)
    acc = jnp.asarray(rng.normal(0, 1.0, (batch, 200, 3)) + [0, 0, 9.81], jnp.float32)
    dt = jnp.full((batch, 200), 0.01, jnp.float32)
    target = jnp.broadcast_to(jnp.eye(4), (batch, 20, 4, 4))
    sigma_inv = jnp.eye(6)
    x = (jnp.concatenate([gyro, acc], -1) if mode == "raw"
         else pidio_jax.pi_features(gyro, acc, dt, chunk=10, method=mode))

    @jax.jit
    def train_step(params, opt_state, x, key):
        def loss_fn(p):
            m = nnx.merge(graphdef, p, other)
            return losses.geodesic_loss(m(x, deterministic=False, rngs=key), target, sigma_inv)

        loss, g = jax.value_and_grad(loss_fn)(params)
        up, opt_state = tx.update(g, opt_state, params)
        return optax.apply_updates(params, up), opt_state, loss

    @jax.jit
    def infer(params, gyro, acc, dt):
        m = nnx.merge(graphdef, params, other)
        inp = (jnp.concatenate([gyro, acc], -1) if mode == "raw"
               else pidio_jax.pi_features(gyro, acc, dt, chunk=10, method=mode))
        return m(inp)

    t_train, c_train = _time(train_step, (params, opt_state, x, jax.random.key(0)), repeats,
                             min_time)
    t_inf, c_inf = _time(infer, (params, gyro, acc, dt), repeats, min_time)
    return {"train_wps": batch / t_train, "infer_wps": batch / t_inf, "train_ms": t_train * 1e3,
            "infer_ms": t_inf * 1e3, "compile_train_s": c_train, "compile_infer_s": c_inf}


def main(argv):
    del argv
    print(f"device: {jax.devices()[0].device_kind}, hidden {FLAGS.hidden}, "
          f"median of {FLAGS.repeats}, windows of 200 samples")
    hdr = (f"{'batch':>5} | {'mode':>8} | {'train win/s':>11} | {'train ms':>9} | "
           f"{'infer win/s':>11} | {'infer ms':>9} | {'compile s (train/infer)':>23}")
    print(hdr)
    print("-" * len(hdr))
    ratios = []
    for b in map(int, FLAGS.batch_sizes):
        res = {}
        for mode in ("raw", "accurate"):
            r = res[mode] = bench(mode, b, FLAGS.repeats, FLAGS.min_time, FLAGS.hidden)
            print(f"{b:>5} | {mode:>8} | {r['train_wps']:>11.1f} | {r['train_ms']:>9.3f} | "
                  f"{r['infer_wps']:>11.1f} | {r['infer_ms']:>9.3f} | "
                  f"{r['compile_train_s']:>11.2f} / {r['compile_infer_s']:<9.2f}")
        ratios.append((b, res["accurate"]["train_wps"] / res["raw"]["train_wps"],
                       res["accurate"]["infer_wps"] / res["raw"]["infer_wps"]))
    print("\nPI/raw speed-up (throughput ratio):")
    for b, rt, ri in ratios:
        print(f"  batch {b:>3}: train x{rt:.1f}, inference x{ri:.1f}")


if __name__ == "__main__":
    app.run(main)
