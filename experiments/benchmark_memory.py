"""Memory and speed of the data path against the data's size: hours of 100 Hz IMU data loaded
as :class:`pidio_jax.data.Windows` streams, then a few training steps gathered from them.

    python -m experiments.benchmark_memory                       # 1, 4, 16, 64 hours
    python -m experiments.benchmark_memory --hours=1,4 --write   # and rewrite docs/benchmarks.md
    python -m experiments.benchmark_memory --compare_tree=../base  # train windows/s vs a tree

The data is one synthetic driving recording (``--base_s`` seconds, 100 Hz, generated once)
tiled: each tile is a separate float64 copy of it (its own sequence), as many as the hours
need. Each size runs in a fresh subprocess, so its peak RSS (``VmHWM``) is its own: the
process loads the tiles (float64, as a reader returns them), cuts the training windows
(2 s windows every 0.1 s, :func:`pidio_jax.data.make_windows`, no cache), releases the
sequences (and the heap's free pages, :func:`pidio_jax.hostmem.release_free_memory`, as the
trainer does), and trains ``--steps`` steps of batch ``--batch`` in raw and in PI (accurate) mode,
each step gathering its batch on the device from the streams (:mod:`pidio_jax.steps`).

Columns: samples (T) and windows (W); host bytes per sample after loading (the ``Windows``
arrays' bytes / T, and the growth of the RSS over the process's RSS before the data / T); the
peak RSS while loading and over the whole run; device bytes (the streams a mode's steps read:
the sum of the device arrays' ``nbytes`` / T, per mode: raw, PI and the end-to-end PI-Net's
with its velocity targets and recording indices, which is not trained here); load time
(make_windows: streams, per-chunk PI features of both methods and labels); train windows/s per
mode (after one compiled warm-up step). The 100-hour row is a straight line through the
measured rows (least squares against the samples), not a measurement.

``--compare_tree`` times the trainer's train step (:func:`experiments.benchmark_training.
trainer_step`: the loop's setup, data resident on the device) at batch 32 and 256 in raw and
PI mode in this tree and in another checkout, alternating trees, the best of ``--rounds``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
from absl import app, flags

from experiments import benchmarking

FLAGS = flags.FLAGS
flags.DEFINE_list("hours", ["1", "4", "16", "64"], "Data sizes, hours of 100 Hz samples.")
flags.DEFINE_float("base_s", 600.0, "Seconds of the synthetic recording that is tiled.")
flags.DEFINE_integer("batch", 256, "Training batch of the timed steps.")
flags.DEFINE_integer("steps", 5, "Timed training steps per mode (after one warm-up step).")
flags.DEFINE_integer("hidden", 64, "LSTM width of the trained model.")
flags.DEFINE_bool("write", False, "Rewrite the region memory_benchmark of docs/benchmarks.md.")
flags.DEFINE_string("compare_tree", "", "Another checkout to compare train windows/s with.")
flags.DEFINE_integer("rounds", 2, "Alternating timing rounds per tree (--compare_tree).")
flags.DEFINE_string("child", "", "internal: run one size from this base recording (npz).")
flags.DEFINE_float("child_hours", 1.0, "internal: hours of the child.")

ROOT = benchmarking.ROOT
REGION = "memory_benchmark"
EXTRAPOLATED_HOURS = 100
WINDOW, CHUNK, STRIDE, RATE = 200, 10, 10, 100


def _tiles(base_npz: str, hours: float):
    """The tiled sequences: float64 copies of the base recording, enough for ``hours``."""
    from pidio_jax.data import ImuSequence

    with np.load(base_npz) as z:
        base = {k: z[k] for k in z.files}
    n_base = base["t"].size
    n_tiles = max(1, int(round(hours * 3600 * RATE / n_base)))
    return [ImuSequence(name=f"tile_{k}", **{a: base[a].copy() for a in
                                              ("t", "gyro", "acc", "rot", "pos", "vel")},
                        meta={}) for k in range(n_tiles)]


def _train_rate(w, mode: str) -> tuple[float, int]:
    """(train windows/s of ``FLAGS.steps`` gathered steps, device bytes of the streams)."""
    import jax
    import jax.numpy as jnp
    import optax
    from flax import nnx

    from pidio_jax import data, losses, models, steps

    index = np.arange(len(w))
    stats = data.training_statistics(w, index, mode)
    model = models.IONet(mode, hidden=FLAGS.hidden, fc_features=(FLAGS.hidden,),
                         window=WINDOW, chunk=CHUNK, rngs=nnx.Rngs(params=0))
    model.set_normalization(*(stats[k] for k in models.NORM_KEYS))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    sigma = losses.regularized_covariance(stats["label_covariance"], 0.1)
    tx = optax.adam(1e-3)
    fns = steps.make_steps(graphdef, jnp.asarray(np.linalg.inv(sigma), jnp.float32), tx,
                           layout=steps.layout_for(w, mode))
    streams = jax.device_put(steps.make_streams(w, index, mode))
    device_bytes = sum(int(x.nbytes) for x in jax.tree.leaves(streams))
    b = FLAGS.batch
    order = np.random.default_rng(0).permutation(len(w))[: b * (FLAGS.steps + 1)]
    epoch_idx = jnp.asarray(order.reshape(-1, b).astype(np.int32))
    state = steps.TrainState(np.uint32(0), {"model": params}, tx.init({"model": params}),
                             jax.random.key(0), other)
    state, loss, _ = fns.train_step_at(state, streams, epoch_idx, np.int32(0))
    jax.block_until_ready(loss)
    t0 = time.perf_counter()
    for k in range(1, FLAGS.steps + 1):
        state, loss, _ = fns.train_step_at(state, streams, epoch_idx, np.int32(k))
    jax.block_until_ready(loss)
    return FLAGS.steps * b / (time.perf_counter() - t0), device_bytes


def _e2e_device_bytes(w) -> int:
    """Device bytes of the end-to-end PI-Net's streams (samples and intervals, labels, the
    velocity term's per-chunk targets and the per-recording offsets' window recordings)."""
    import jax

    from pidio_jax import steps

    streams = jax.device_put(steps.make_streams(
        w, np.arange(len(w)), "accurate", pi_layer=True, chunk_extras={"label_pi": w.label_pi},
        window_extras={"seq": w.seq_index}))
    return sum(int(x.nbytes) for x in jax.tree.leaves(streams))


def child(base_npz: str, hours: float) -> dict:
    """One size, in this (fresh) process: the row of the table as a dict."""
    import gc

    import jax

    from pidio_jax import hostmem
    from pidio_jax.data import make_windows

    hostmem.tune_malloc()
    jax.numpy.zeros(1).block_until_ready()  # jax initialised before the baseline RSS
    hostmem.release_free_memory()
    rss0 = benchmarking.status_kb("VmRSS")
    seqs = _tiles(base_npz, hours)
    samples = sum(len(s) for s in seqs)
    t0 = time.perf_counter()
    w = make_windows(seqs, window=WINDOW, chunk=CHUNK, stride=STRIDE, cache_dir=None)
    load_s = time.perf_counter() - t0
    del seqs
    gc.collect()
    hostmem.release_free_memory()  # as the trainer does after loading
    rss_loaded = benchmarking.status_kb("VmRSS")
    peak_load = benchmarking.status_kb("VmHWM")
    host_bytes = sum(int(getattr(w, k).nbytes) for k in (
        "imu", "dt", "pi_forster", "pi_accurate", "label_se3", "label_log", "label_pi",
        "gstart", "first_chunk", "seq_index", "start")) + (
        0 if w.chunk_table is None else int(w.chunk_table.nbytes))
    row = {"hours": hours, "samples": samples, "windows": len(w), "load_s": load_s,
           "host_bytes": host_bytes, "rss_growth": 1024 * (rss_loaded - rss0),
           "peak_load": 1024 * peak_load}
    for mode in ("raw", "accurate"):
        row[f"wps_{mode}"], row[f"device_{mode}"] = _train_rate(w, mode)
    row["device_e2e"] = _e2e_device_bytes(w)
    row["peak_run"] = 1024 * benchmarking.status_kb("VmHWM")
    return row


def _base_recording(path: str) -> None:
    from pidio_jax.data import simulate_sequence

    s = simulate_sequence("driving", FLAGS.base_s, seed=0, name="base")
    np.savez(path, t=s.t, gyro=s.gyro, acc=s.acc, rot=s.rot, pos=s.pos, vel=s.vel)


def _gb(x: float) -> str:
    return f"{x / 1e9:.2f}"


def table(rows: list[dict]) -> str:
    """The markdown table of the rows, with the straight-line 100-hour row."""
    from pidio_jax.evaluation_io import markdown_table

    head = ["hours", "samples", "windows", "host B/sample (arrays / RSS growth)",
            "peak RSS GB (loading / run)", "device B/sample raw / PI / e2e", "load s",
            "train windows/s raw / PI"]
    body = []
    for r in rows:
        t = r["samples"]
        body.append([f"{r['hours']:g}", f"{t:,}", f"{r['windows']:,}",
                     f"{r['host_bytes'] / t:.1f} / {r['rss_growth'] / t:.1f}",
                     f"{_gb(r['peak_load'])} / {_gb(r['peak_run'])}",
                     f"{r['device_raw'] / t:.1f} / {r['device_accurate'] / t:.1f} / "
                     f"{r['device_e2e'] / t:.1f}",
                     f"{r['load_s']:.1f}", f"{r['wps_raw']:.0f} / {r['wps_accurate']:.0f}"])
    if len(rows) >= 2:
        t = np.array([r["samples"] for r in rows], np.float64)
        t100 = EXTRAPOLATED_HOURS * 3600 * RATE

        def line(key):
            a, c = np.polyfit(t, np.array([r[key] for r in rows], np.float64), 1)
            return a * t100 + c

        body.append([f"{EXTRAPOLATED_HOURS} (straight line, not measured)", f"{t100:,}",
                     f"~{t100 // STRIDE:,}",
                     f"{line('host_bytes') / t100:.1f} / {line('rss_growth') / t100:.1f}",
                     f"{_gb(line('peak_load'))} / {_gb(line('peak_run'))}",
                     f"{line('device_raw') / t100:.1f} / {line('device_accurate') / t100:.1f}"
                     f" / {line('device_e2e') / t100:.1f}",
                     f"{line('load_s'):.0f}", "-"])
    text = markdown_table(head, body)
    if len(rows) >= 2:
        fits = []
        for key, what in (("rss_growth", "RSS growth after loading"),
                          ("peak_load", "peak RSS while loading"), ("peak_run", "peak RSS")):
            a, c = np.polyfit(t, np.array([r[key] for r in rows], np.float64), 1)
            fits.append(f"{what} {a:.0f} B/sample + {c / 1e9:.2f} GB")
        text += "\nStraight lines through the measured rows: " + "; ".join(fits) + ".\n"
    return text


def _compare_snippet(mode: str, batch: int) -> str:
    return (
        "import json\n"
        "from experiments import benchmark_training as bt\n"
        f"c = bt._epoch_config({mode!r}, {batch}, 8, 64, None)\n"
        "c.data.size = 'small'\n"
        "fn, args = bt.trainer_step(c)\n"
        "t, _ = bt._time(fn, args, 3, 1.0)\n"
        f"print('WPS', json.dumps({batch} / t))\n")


def compare(other: str) -> str:
    """Train windows/s of this tree and ``other`` (markdown table), alternating trees."""
    from pidio_jax.evaluation_io import markdown_table

    best = {}
    for _ in range(FLAGS.rounds):
        for mode in ("raw", "accurate"):
            for batch in (32, 256):
                for name, tree in (("this", ROOT), ("other", os.path.abspath(other))):
                    out = subprocess.run([sys.executable, "-c", _compare_snippet(mode, batch)],
                                         cwd=tree, capture_output=True, text=True, check=True)
                    wps = float(next(x for x in out.stdout.splitlines()
                                     if x.startswith("WPS")).split()[1])
                    key = (mode, batch, name)
                    best[key] = max(best.get(key, 0.0), wps)
                    print(f"{name} {mode} batch {batch}: {wps:.0f} windows/s", flush=True)
    body = [[m, str(b), f"{best[(m, b, 'other')]:.0f}", f"{best[(m, b, 'this')]:.0f}",
             f"{best[(m, b, 'this')] / best[(m, b, 'other')]:.3f}"]
            for m in ("raw", "accurate") for b in (32, 256)]
    return markdown_table(["mode", "batch", "materialised windows/s", "streams windows/s",
                           "ratio"], body)


def _commit(tree: str) -> str:
    """The short commit of the git checkout ``tree`` ("?" when it is not one)."""
    import subprocess

    try:
        return subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


def main(argv):
    del argv
    if FLAGS.child:
        benchmarking.print_row(child(FLAGS.child, FLAGS.child_hours))
        return
    import tempfile

    sections = []
    with tempfile.TemporaryDirectory() as tmp:
        base = os.path.join(tmp, "base.npz")
        _base_recording(base)
        rows = []
        for h in (float(x) for x in FLAGS.hours):
            row, why = benchmarking.run_child([
                "-m", "experiments.benchmark_memory", f"--child={base}", f"--child_hours={h}",
                f"--batch={FLAGS.batch}", f"--steps={FLAGS.steps}", f"--hidden={FLAGS.hidden}"])
            if row is None:
                print(f"{h:g} h failed ({why})")
                break
            rows.append(row)
            print(table(rows[-1:]), flush=True)
    if rows:
        sections.append(
            f"Synthetic driving data: one {FLAGS.base_s:g} s recording at 100 Hz tiled "
            f"(float64 copies, one sequence each); windows of {WINDOW} samples every {STRIDE}; "
            f"{FLAGS.steps} timed steps of batch {FLAGS.batch}, hidden {FLAGS.hidden}, after "
            "one warm-up step; one fresh process per size.\n\n" + table(rows))
    if FLAGS.compare_tree:
        sections.append(f"Train windows/s of the trainer's step (batch 32 and 256, small "
                        f"driving data, hidden 64; best of {FLAGS.rounds} alternating rounds) "
                        f"against the checkout at commit {_commit(FLAGS.compare_tree)} (windows "
                        "materialised on the device), in the same run:\n\n"
                        + compare(FLAGS.compare_tree))
    text = "\n\n".join(sections) + "\n"
    print(text)
    if FLAGS.write and rows:
        benchmarking.write_region(REGION, text)


if __name__ == "__main__":
    app.run(main)
