"""Train-step and inference throughput of IO-Net (raw) vs PI-Net (PI features).

    python -m experiments.benchmark_training [--batch_sizes=1,32,256] [--repeats=5] [--hidden=128]
        [--torch] [--impl=fused|nnx]

Steady state after compilation: each measurement is the median over ``repeats`` timed runs of
``iters`` calls (``block_until_ready``); compile time (first call) is reported apart. Inference
for PI inputs includes the preintegration: the timed function maps raw gyro/acc (B, 200, 3)
through ``pidio_jax.pi_features`` (accurate) and the model. Prints a table with raw/PI ratios.

``--torch`` adds a side-by-side table of train steps against the same architecture in PyTorch
(:class:`TorchIONet`: ``torch.nn.LSTM(bidirectional=True)``, learned h0/c0, dropout 0.25, FC
128 -> ReLU -> 6, the same read-outs, Adam lr 1e-3, ``torch.set_num_threads(2)``). Both sides
use the MSE of the 6-vectors as the loss there (the geodesic loss is not written in torch), and
are timed interleaved in the same process (warm-up 5 steps, then alternating repeats, median).
``--impl=nnx`` times the flax-cell reference path (``tests/reference/flax_cells.py``, from a
source checkout) instead of the fused kernel, for comparison.

``--breakdown`` times the parts of the batch-256 train step in both modes: the bi-LSTM forward +
backward alone (per recurrent step), the head (dropout, FC layers) forward + backward on fixed
features, the dropout mask alone, and the rest (loss, optimizer; the whole step minus the two),
with torch's LSTM forward + backward beside it. The LSTM part scales with the number of
recurrent steps (200 raw, 20 PI); the head and the rest do not, which bounds PI/raw below 10.

``--e2e`` times the end-to-end PI-Net's train step (``model.pi_layer``: raw windows in, the PI
features and the learned calibration computed inside the jitted step) against the
fixed-feature PI-Net's, both the trainer's own step (:func:`trainer_step`), interleaved, with
the minor page faults per step of each (``resource.getrusage``) and its temporary buffers
(XLA's memory analysis of the compiled step) beside the times.

``--tune_malloc`` (default on, as in the trainer's entry points) applies
:func:`pidio_jax.hostmem.tune_malloc` before anything is timed; ``--tune_malloc=false`` times
with glibc's default allocator settings, under which a step with more than ~32 MB of temporary
buffers pays a page fault per 4 KiB of them on every step (see :mod:`pidio_jax.hostmem`).

``--epoch`` times the real trainer (:func:`pidio_jax.training.train_and_evaluate`, synthetic
driving, ``--epoch_steps`` steps of the largest batch size per epoch, 2 epochs): the second
epoch's measured time of its steps (``train_time_s`` in metrics.jsonl) against steps x the pure
step time (median of repeats of the trainer's own jitted ``train_step`` on device-resident data).
Their ratio shows what the loop adds per step (host work, index upload, logging).
"""

import resource
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import app, flags
from flax import nnx

import pidio_jax
from pidio_jax import hostmem, losses, models

FLAGS = flags.FLAGS
flags.DEFINE_list("batch_sizes", ["1", "32", "256"], "Batch sizes.")
flags.DEFINE_integer("repeats", 5, "Timed repeats (median reported).")
flags.DEFINE_float("min_time", 0.3, "Minimum seconds per repeat (sets the iterations).")
flags.DEFINE_integer("hidden", 128, "LSTM hidden size.")
flags.DEFINE_bool("torch", False, "Also time the PyTorch model side by side (MSE loss).")
flags.DEFINE_bool("geodesic", True, "Print the pidio_jax table (geodesic loss, inference).")
flags.DEFINE_enum("impl", "fused", ["fused", "nnx"], "LSTM path of pidio_jax.")
flags.DEFINE_integer("torch_threads", 2, "torch.set_num_threads.")
flags.DEFINE_bool("epoch", False, "Also time trainer epochs against steps x pure step time.")
flags.DEFINE_bool("breakdown", False, "Also time the parts of a train step (LSTM, head, rest) "
                  "for both modes and both frameworks: what bounds the step and PI/raw.")
flags.DEFINE_integer("epoch_steps", 10, "Steps per epoch of the --epoch measurement.")
flags.DEFINE_bool("e2e", False, "Also time the end-to-end PI-Net's train step (model.pi_layer: "
                  "PI features and calibration inside the step) against the fixed-feature one.")
flags.DEFINE_bool("tune_malloc", True, "Apply pidio_jax.hostmem.tune_malloc (the trainer's "
                  "allocator settings) before timing; false: glibc's defaults.")


def _forward(m, x, **kw):
    """The model's output through the LSTM path chosen by ``--impl``."""
    if FLAGS.impl == "nnx":
        from tests.reference import features_nnx  # the tests' reference (a source checkout)

        return m.head(features_nnx(m, x), **kw)
    return m(x, **kw)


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
            out = _forward(m, x, deterministic=False, rngs=key)
            return losses.geodesic_loss(out, target, sigma_inv)

        loss, g = jax.value_and_grad(loss_fn)(params)
        up, opt_state = tx.update(g, opt_state, params)
        return optax.apply_updates(params, up), opt_state, loss

    @jax.jit
    def infer(params, gyro, acc, dt):
        m = nnx.merge(graphdef, params, other)
        inp = (jnp.concatenate([gyro, acc], -1) if mode == "raw"
               else pidio_jax.pi_features(gyro, acc, dt, chunk=10, method=mode))
        return _forward(m, inp)

    t_train, c_train = _time(train_step, (params, opt_state, x, jax.random.key(0)), repeats,
                             min_time)
    t_inf, c_inf = _time(infer, (params, gyro, acc, dt), repeats, min_time)
    return {"train_wps": batch / t_train, "infer_wps": batch / t_inf, "train_ms": t_train * 1e3,
            "infer_ms": t_inf * 1e3, "compile_train_s": c_train, "compile_infer_s": c_inf}


def _inputs(mode: str, batch: int, seed: int = 0):
    """(x, y): model inputs (B, 200, 6) raw or (B, 20, 9) accurate PI features, targets
    (B, 20, 6), as numpy float32."""
    rng = np.random.default_rng(seed)
    gyro = rng.normal(0, 0.3, (batch, 200, 3)).astype(np.float32)
    acc = (rng.normal(0, 1.0, (batch, 200, 3)) + [0, 0, 9.81]).astype(np.float32)
    if mode == "raw":
        x = np.concatenate([gyro, acc], -1)
    else:
        dt = np.full((batch, 200), 0.01, np.float32)
        x = np.array(pidio_jax.pi_features(gyro, acc, dt, chunk=10, method=mode))
    y = rng.normal(0, 0.1, (batch, 20, 6)).astype(np.float32)
    return x, y


def jax_mse_step(mode: str, batch: int, hidden: int):
    """A zero-argument callable doing one Adam train step (MSE loss) of :class:`IONet`."""
    model = models.IONet(mode, hidden=hidden, rngs=nnx.Rngs(0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    tx = optax.adam(1e-3)
    x, y = (jnp.asarray(a) for a in _inputs(mode, batch))

    @jax.jit
    def step(params, opt_state, key):
        def loss_fn(p):
            out = _forward(nnx.merge(graphdef, p, other), x, deterministic=False, rngs=key)
            return jnp.mean((out - y) ** 2)

        loss, g = jax.value_and_grad(loss_fn)(params)
        up, opt_state = tx.update(g, opt_state, params)
        return optax.apply_updates(params, up), opt_state, loss

    state = [params, tx.init(params), 0]

    def run():
        state[2] += 1
        state[0], state[1], loss = step(state[0], state[1], jax.random.key(state[2]))
        return loss

    return run


def torch_mse_step(mode: str, batch: int, hidden: int):
    """A zero-argument callable doing one Adam train step (MSE loss) of :class:`TorchIONet`."""
    import torch

    torch.manual_seed(0)
    model = TorchIONet(mode, hidden=hidden)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x, y = (torch.from_numpy(a) for a in _inputs(mode, batch))

    def run():
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(model(x), y)
        loss.backward()
        opt.step()
        return loss

    return run


def _torch_module():
    import torch

    class _TorchIONet(torch.nn.Module):
        """IO-Net / PI-Net in PyTorch, the architecture of :class:`pidio_jax.models.IONet`.

        Input (B, 200, 6) raw or (B, 20, 9) PI; output (B, 20, 6). Raw read-out: forward
        state after sample 10i+9, backward state after sample 10i (the module docstring of
        :mod:`pidio_jax.models`); PI read-out: both at step i.
        """

        def __init__(self, mode, hidden=128, chunk=10, dropout=0.25, fc=128):
            super().__init__()
            nin = models.in_features(mode)
            self.raw, self.chunk, self.hidden = mode == "raw", chunk, hidden
            self.register_buffer("mean", torch.zeros(nin))
            self.register_buffer("std", torch.ones(nin))
            self.lstm = torch.nn.LSTM(nin, hidden, batch_first=True, bidirectional=True)
            self.h0 = torch.nn.Parameter(0.1 * torch.randn(2, 1, hidden))
            self.c0 = torch.nn.Parameter(0.1 * torch.randn(2, 1, hidden))
            self.drop = torch.nn.Dropout(dropout)
            self.fc = torch.nn.Linear(2 * hidden, fc)
            self.out = torch.nn.Linear(fc, 6)

        def forward(self, x):
            b, hid = x.shape[0], self.hidden
            x = (x - self.mean) / self.std
            h0 = self.h0.expand(2, b, hid).contiguous()
            c0 = self.c0.expand(2, b, hid).contiguous()
            out, _ = self.lstm(x, (h0, c0))
            f, bw = out[..., :hid], out[..., hid:]
            if self.raw:
                f, bw = f[:, self.chunk - 1 :: self.chunk], bw[:, :: self.chunk]
            h = self.drop(torch.cat([f, bw], -1))
            return self.out(torch.relu(self.fc(h)))

    return _TorchIONet


def TorchIONet(mode: str, hidden: int = 128):  # noqa: N802 (a class factory)
    """The PyTorch model (torch is imported lazily, only with ``--torch``)."""
    return _torch_module()(mode, hidden=hidden)


def side_by_side(mode: str, batch: int, repeats: int, min_time: float, hidden: int) -> dict:
    """Train throughput (windows/s) of pidio_jax and torch: medians of alternating repeats."""
    fns = {"jax": jax_mse_step(mode, batch, hidden), "torch": torch_mse_step(mode, batch, hidden)}
    ms = _interleaved_ms(fns, repeats, min_time, sync={"torch": lambda v: v.item()}, warmup=5)
    med = {k: ms[k] / 1e3 for k in fns}
    compile_s = ms["jax_first_ms"] / 1e3
    return {"jax_wps": batch / med["jax"], "torch_wps": batch / med["torch"],
            "compile_s": compile_s}


def print_side_by_side(batch_sizes, repeats, min_time, hidden) -> None:
    import torch

    torch.set_num_threads(FLAGS.torch_threads)
    print(f"\nside by side, train step (MSE loss, Adam), torch {torch.__version__} with "
          f"{torch.get_num_threads()} threads, pidio_jax impl={FLAGS.impl}")
    hdr = (f"{'batch':>5} | {'mode':>8} | {'pidio_jax win/s':>15} | {'torch win/s':>11} | "
           f"{'jax/torch':>9} | {'jax compile s':>13}")
    print(hdr)
    print("-" * len(hdr))
    pi_raw = []
    for b in batch_sizes:
        res = {}
        for mode in ("raw", "accurate"):
            r = res[mode] = side_by_side(mode, b, repeats, min_time, hidden)
            print(f"{b:>5} | {mode:>8} | {r['jax_wps']:>15.1f} | {r['torch_wps']:>11.1f} | "
                  f"{r['jax_wps'] / r['torch_wps']:>9.2f} | {r['compile_s']:>13.2f}")
        pi_raw.append((b, res["accurate"]["jax_wps"] / res["raw"]["jax_wps"],
                       res["accurate"]["torch_wps"] / res["raw"]["torch_wps"]))
    print("\nPI/raw train speed-up (throughput ratio):")
    for b, rj, rt in pi_raw:
        print(f"  batch {b:>3}: pidio_jax x{rj:.1f}, torch x{rt:.1f}")


def _epoch_config(mode: str, batch: int, steps: int, hidden: int, cache_dir: str):
    from experiments.configs import synthetic_driving

    c = synthetic_driving.get_config(f"{mode},quick")
    c.data.size = "medium"
    if cache_dir is not None:
        c.data.cache_dir = cache_dir
    c.model.hidden, c.model.fc_features = hidden, (128,)
    c.batch_size, c.max_train_windows, c.max_val_windows = batch, batch * steps, batch
    c.num_epochs, c.log_every_steps = 2, 50
    return c


def trainer_step(config) -> tuple:
    """(train_step, args): the trainer's jitted train step and its arguments for the first batch,
    set up as the training loop does (normalisation, loss Σ, optimizer: with
    ``model.pi_layer`` the calibration's own Adam), the data's streams resident on the device
    (the step gathers its batch from them)."""
    from pidio_jax import calibration, checkpoint, data, steps

    arrays = data.training_arrays(config)
    mode, pi_layer = config.mode, bool(config.model.pi_layer)
    w, index = arrays["train"], arrays["train_index"]
    stats = data.training_statistics(w, index, mode)
    sigma = losses.regularized_covariance(np.asarray(stats["label_covariance"], np.float64),
                                          float(config.sigma_floor))
    model = checkpoint.build_model(config)
    model.set_normalization(*(stats[k] for k in models.NORM_KEYS))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    tx, _ = calibration.make_optimizer(config.optim, 1000,
                                       calibration=bool(config.model.pi_layer))
    fns = steps.make_steps(graphdef, jnp.asarray(np.linalg.inv(sigma), jnp.float32), tx,
                           steps.make_mesh(), layout=steps.layout_for(w, mode, pi_layer=pi_layer))
    n, b = index.size, int(config.batch_size)
    idx = jnp.asarray(np.arange(n // b * b, dtype=np.int32).reshape(-1, b))
    trained = {"model": params}
    state = steps.TrainState(np.uint32(0), trained, tx.init(trained), jax.random.key(0), other)
    streams = jax.device_put(steps.make_streams(w, index, mode, pi_layer=pi_layer))
    return fns.train_step_at, (state, streams, idx, np.int32(0))


def pure_step_time(config, repeats: int, min_time: float) -> float:
    """Median seconds of the trainer's jitted train step (:func:`trainer_step`)."""
    return _time(*trainer_step(config), repeats, min_time)[0]


def print_e2e(batch: int, repeats: int, min_time: float, hidden: int) -> None:
    """The end-to-end PI-Net's train step (raw windows in, PI features and the learned
    calibration inside the step) against the fixed-feature PI-Net's, both the trainer's own
    step on the medium driving domain's windows, timed interleaved."""
    print(f"\nend-to-end vs fixed-feature PI-Net train step (the trainer's step, geodesic loss, "
          f"batch {batch}, hidden {hidden}; ms, median of {repeats}, interleaved)")
    hdr = (f"{'method':>8} | {'fixed features':>14} | {'end-to-end':>10} | "
           f"{'e2e / fixed':>11} | {'PI layer f+b alone':>18} | "
           f"{'faults/step (fixed / e2e)':>25} | {'temp MB (fixed / e2e)':>21} | "
           f"{'compile s (fixed / e2e)':>23}")
    print(hdr)
    print("-" * len(hdr))
    for mode in ("forster", "accurate"):
        fns, steps = {}, {}
        for name, pi_layer in (("fixed", False), ("e2e", True)):
            config = _epoch_config(mode, batch, 4, hidden, None)
            config.model.pi_layer = pi_layer
            step, args = trainer_step(config)
            steps[name] = step, args
            state = list(args)

            def run(step=step, state=state):
                state[0], state[2], loss, _ = step(*state)  # carry params and optimizer state
                return loss

            fns[name] = run
        fns["pi"] = _pi_layer_grad(mode, args[3][:batch])
        r = _interleaved_ms(fns, repeats, min_time)
        faults = {name: page_faults_per_call(fns[name]) for name in ("fixed", "e2e")}
        temp_mb = {name: _temp_mb(*steps[name]) for name in steps}  # after the timed compile
        print(f"{mode:>8} | {r['fixed']:>14.1f} | {r['e2e']:>10.1f} | "
              f"{r['e2e'] / r['fixed']:>11.2f} | {r['pi']:>18.1f} | "
              f"{faults['fixed']:>11.0f} / {faults['e2e']:<11.0f} | "
              f"{temp_mb['fixed']:>9.1f} / {temp_mb['e2e']:<9.1f} | "
              f"{r['fixed_first_ms'] / 1e3:>11.2f} / {r['e2e_first_ms'] / 1e3:<9.2f}")


def _temp_mb(step, args) -> float:
    """MB of temporary buffers of the jitted ``step`` at ``args`` (XLA's memory analysis)."""
    mem = step.lower(*args).compile().memory_analysis()
    return mem.temp_size_in_bytes / 2**20 if mem is not None else float("nan")


def page_faults_per_call(fn, calls: int = 10) -> float:
    """Mean minor page faults of the process per call of ``fn`` (warm: call it first), waiting
    for each result; on CPU the faults of a jitted step are its fresh host pages."""
    jax.block_until_ready(fn())
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(calls):
        jax.block_until_ready(fn())
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / calls


def _pi_layer_grad(method: str, x):
    """A zero-argument callable: the calibration's gradient through ``PIFeatures`` alone
    (forward + backward of the preintegration) for raw windows x (B, 200, 7)."""
    from pidio_jax.layers import PIFeatures

    graphdef, params = nnx.split(PIFeatures(method=method, calibrate=True), nnx.Param)
    w = jnp.asarray(np.random.default_rng(0).normal(size=(x.shape[0], 20, 9)), jnp.float32)

    @jax.jit
    def grad(params, x):
        def f(p):
            return jnp.sum(nnx.merge(graphdef, p)(x[..., :3], x[..., 3:6], x[..., 6]) * w)
        return jax.grad(f)(params)

    return lambda: grad(params, x)


def print_epoch(batch: int, steps: int, repeats: int, min_time: float, hidden: int) -> None:
    import json
    import os
    import tempfile

    from pidio_jax import training

    print(f"\ntrainer epoch vs steps x pure step time (batch {batch}, up to {steps} steps per "
          f"epoch (the medium driving domain's windows), second epoch; hidden {hidden})")
    hdr = (f"{'mode':>8} | {'steps':>5} | {'pure step ms':>12} | {'steps x step s':>14} | "
           f"{'epoch steps s':>13} | {'epoch / (steps x step)':>22}")
    print(hdr)
    print("-" * len(hdr))
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("raw", "accurate"):
            config = _epoch_config(mode, batch, steps, hidden, os.path.join(tmp, "cache"))
            step_s = pure_step_time(config, repeats, min_time)
            workdir = os.path.join(tmp, mode)
            training.train_and_evaluate(config, workdir)
            with open(os.path.join(workdir, "metrics.jsonl")) as f:
                epochs = [r for r in map(json.loads, f) if r["split"] == "epoch"]
            ep = epochs[-1]
            ideal = ep["steps"] * step_s
            print(f"{mode:>8} | {ep['steps']:>5} | {step_s * 1e3:>12.1f} | {ideal:>14.2f} | "
                  f"{ep['train_time_s']:>13.2f} | {ep['train_time_s'] / ideal:>22.3f}")


def _interleaved_ms(fns: dict, repeats: int, min_time: float, sync: dict | None = None,
                    warmup: int = 3) -> dict:
    """Median milliseconds of each zero-argument callable, timed in alternation (so that all
    see the same machine state); ``sync[name]`` waits for a result (default: jax's). Also
    returns ``"<name>_first_ms"``, the first call (compilation for jax)."""
    sync = {name: (sync or {}).get(name, jax.block_until_ready) for name in fns}
    iters, first = {}, {}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        sync[name](fn())
        first[f"{name}_first_ms"] = (time.perf_counter() - t0) * 1e3
        for _ in range(warmup):
            sync[name](fn())
        t0 = time.perf_counter()
        sync[name](fn())
        iters[name] = max(1, int(min_time / max(time.perf_counter() - t0, 1e-6)))
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(iters[name]):
                out = fn()
            sync[name](out)
            times[name].append((time.perf_counter() - t0) / iters[name])
    return {**{name: float(np.median(t)) * 1e3 for name, t in times.items()}, **first}


def jax_geodesic_step(mode: str, batch: int, hidden: int):
    """A zero-argument callable doing one Adam train step (geodesic loss) of :class:`IONet`."""
    model = models.IONet(mode, hidden=hidden, rngs=nnx.Rngs(0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    tx = optax.adam(1e-3)
    x, _ = (jnp.asarray(a) for a in _inputs(mode, batch))
    target = jnp.broadcast_to(jnp.eye(4), (batch, model.steps, 4, 4))

    @jax.jit
    def step(params, opt_state, key):
        def loss_fn(p):
            out = nnx.merge(graphdef, p, other)(x, deterministic=False, rngs=key)
            return losses.geodesic_loss(out, target, jnp.eye(6))

        loss, g = jax.value_and_grad(loss_fn)(params)
        up, opt_state = tx.update(g, opt_state, params)
        return optax.apply_updates(params, up), opt_state, loss

    state = [params, tx.init(params), jax.random.key(0)]

    def run():
        state[0], state[1], loss = step(state[0], state[1], state[2])
        return loss

    return run


def breakdown(mode: str, batch: int, repeats: int, min_time: float, hidden: int) -> dict:
    """Milliseconds of the parts of one train step (see the module docstring)."""
    model = models.IONet(mode, hidden=hidden, rngs=nnx.Rngs(0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    x, _ = (jnp.asarray(a) for a in _inputs(mode, batch))
    key = jax.random.key(0)
    w = model.lstm_weights()
    every = model.chunk if mode == "raw" else 1
    t_steps = x.shape[1]

    @jax.jit
    def lstm(w, x):  # the weights' gradient only, as in training
        def f(w):
            hf, hb = models.bilstm_readout(x, **w, every=every)
            return jnp.sum(hf) + jnp.sum(hb)
        return jax.grad(f)(w)

    feats = jnp.asarray(np.random.default_rng(1).normal(size=(batch, model.steps, 2 * hidden)),
                        jnp.float32)

    @jax.jit
    def head(p, feats, key):
        def f(p):
            return jnp.sum(nnx.merge(graphdef, p, other).head(feats, deterministic=False,
                                                              rngs=key))
        return jax.grad(f)(p)

    mask = jax.jit(lambda k: models.dropout(feats, model.dropout.rate, k))
    step = jax_geodesic_step(mode, batch, hidden)
    # interleaved repeats: the parts are timed under the same machine state as the whole
    out = _interleaved_ms({"full": step, "lstm": lambda: lstm(w, x),
                           "head": lambda: head(params, feats, key), "mask": lambda: mask(key)},
                          repeats, min_time)
    out["steps"] = t_steps
    out["rest"] = out["full"] - out["lstm"] - out["head"]
    if FLAGS.torch:
        import torch

        lstm_t = torch.nn.LSTM(models.in_features(mode), hidden, batch_first=True,
                               bidirectional=True)
        xt = torch.from_numpy(np.array(x)).requires_grad_(True)

        def run_t():
            lstm_t.zero_grad(set_to_none=True)
            y, _ = lstm_t(xt)
            y.sum().backward()
            return y

        out["torch_lstm"] = _interleaved_ms({"t": run_t}, repeats, min_time,
                                            sync={"t": lambda v: None})["t"]
    return out


def print_breakdown(batch: int, repeats: int, min_time: float, hidden: int) -> None:
    if FLAGS.torch:
        import torch

        torch.set_num_threads(FLAGS.torch_threads)
    print(f"\ntrain step breakdown, batch {batch}, hidden {hidden} (ms; geodesic loss, Adam)")
    hdr = (f"{'mode':>8} | {'steps':>5} | {'whole step':>10} | {'bi-LSTM f+b':>11} | "
           f"{'per step':>8} | {'head f+b':>8} | {'(mask)':>6} | {'rest':>5} | "
           f"{'torch LSTM f+b':>14}")
    print(hdr)
    print("-" * len(hdr))
    res = {}
    for mode in ("raw", "accurate"):
        r = res[mode] = breakdown(mode, batch, repeats, min_time, hidden)
        torch_s = f"{r['torch_lstm']:>14.1f}" if "torch_lstm" in r else f"{'':>14}"
        print(f"{mode:>8} | {r['steps']:>5} | {r['full']:>10.1f} | {r['lstm']:>11.1f} | "
              f"{r['lstm'] / r['steps']:>8.2f} | {r['head']:>8.1f} | {r['mask']:>6.1f} | "
              f"{r['rest']:>5.1f} | {torch_s}")
    fixed = res["accurate"]["full"] - res["accurate"]["lstm"]
    per = res["raw"]["lstm"] / res["raw"]["steps"]
    print(f"PI/raw = {res['raw']['full'] / res['accurate']['full']:.1f}x; with s = {per:.2f} ms "
          f"per recurrent step and F = {fixed:.1f} ms outside the LSTM (PI), the bound is "
          f"(200 s + F) / (20 s + F) = {(200 * per + fixed) / (20 * per + fixed):.1f}x")


def main(argv):
    del argv
    tuned = hostmem.tune_malloc(force=True) if FLAGS.tune_malloc else False
    print(f"allocator: {'pidio_jax.hostmem.tune_malloc' if tuned else 'glibc defaults'}")
    batch_sizes = [int(b) for b in FLAGS.batch_sizes]
    if FLAGS.breakdown:
        print_breakdown(max(batch_sizes), FLAGS.repeats, FLAGS.min_time, FLAGS.hidden)
    if FLAGS.geodesic:
        print_geodesic(batch_sizes)
    if FLAGS.e2e:
        print_e2e(max(batch_sizes), FLAGS.repeats, FLAGS.min_time, FLAGS.hidden)
    if FLAGS.epoch:
        print_epoch(max(batch_sizes), FLAGS.epoch_steps, FLAGS.repeats, FLAGS.min_time,
                    FLAGS.hidden)
    if FLAGS.torch:
        try:
            import torch  # noqa: F401
        except ImportError:
            print("\ntorch is not importable: pip install torch==2.13.0 (the bench extra)")
            return
        print_side_by_side(batch_sizes, FLAGS.repeats, FLAGS.min_time, FLAGS.hidden)


def print_geodesic(batch_sizes) -> None:
    print(f"device: {jax.devices()[0].device_kind}, hidden {FLAGS.hidden}, "
          f"median of {FLAGS.repeats}, windows of 200 samples")
    hdr = (f"{'batch':>5} | {'mode':>8} | {'train win/s':>11} | {'train ms':>9} | "
           f"{'infer win/s':>11} | {'infer ms':>9} | {'compile s (train/infer)':>23}")
    print(hdr)
    print("-" * len(hdr))
    ratios = []
    for b in batch_sizes:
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
