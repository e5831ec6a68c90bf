"""Serialises a trained model's window predictor with ``jax.export``.

    python -m experiments.export --workdir=runs/quick --out=model.jaxexport \\
        [--checkpoint=best|latest|<step>]

What is serialised is :meth:`pidio_jax.predictor.Predictor.increments` with the checkpoint's
weights bound in: the input normalisation, the PI features (PI-Net) or the raw samples
(IO-Net), the learned calibration (end-to-end PI-Net), the bi-LSTM, the head and the output
de-normalisation. The batch dimension is symbolic (``b``), so one file serves any batch.

The file is one header line, ``pidio-jaxexport 1 <payload bytes> <sha256 of the payload, hex>``,
then the payload, ``jax.export.Exported.serialize()``.
:func:`pidio_jax.predictor.load_exported` checks the size and the digest before deserialising,
so a changed byte or a truncated file is a clear error
(``ValueError`` naming the file), never a model that returns NaN. It needs only jax, numpy and
hashlib (not pidio_jax, flax, optax or orbax); copy it, or import it from
:mod:`pidio_jax.predictor`::

    import hashlib, jax, numpy as np

    def load_exported(path):
        with open(path, "rb") as f:
            head, payload = f.readline(200).split(), f.read()
        if len(head) != 4 or head[:2] != [b"pidio-jaxexport", b"1"]:
            raise ValueError(f"{path}: not a file written by experiments.export")
        if head[2] != str(len(payload)).encode() or \\
                head[3] != hashlib.sha256(payload).hexdigest().encode():
            raise ValueError(f"{path}: damaged (size or sha256 digest differs from its header)")
        return jax.export.deserialize(payload)

    exported = load_exported("model.jaxexport")
    xi = exported.call(gyro, acc, dt)   # float32 (B, N, 3) rad/s, (B, N, 3) m/s^2, (B, N) s
    # xi: (B, N // chunk, 6) float32 se(3) steps [rho (m), phi (rad)], one per 0.1 s

A model with the covariance head (``model.uncertainty="diagonal"``) returns the pair
``xi, log_sigma = exported.call(gyro, acc, dt)``, ``log_sigma`` (B, N // chunk, 6) float32 the
log standard deviations of each step's error twist, ordered as ``xi`` (log m, log rad).

N (the window, samples) is ``exported.in_avals[0].shape[1]``; ``dt[:, k]`` is the interval from
sample k to the next. Chain ``Exp(xi)`` over consecutive windows for a trajectory (see
:mod:`pidio_jax.predictor`). The file is for the platform it was exported on (``cpu`` here;
``exported.platforms``).

``--out`` is written to a temporary file beside it and renamed (a full disk leaves no torn
file and names ``--out``; never written through a link). Export replaces only its own earlier
output: an existing ``--out`` must start with the header ``pidio-jaxexport `` (the user named
it, so it is replaced without a flag); anything else there (a CSV, a notes file, a symbolic
link, a folder, a path under a file) is refused with one line naming it, exit 2, before the
model is loaded. So are a path inside the workdir's ``data.root`` (the recordings it was
trained on) and, inside any workdir (a folder holding ``config.json``), a path below its top
level or at the name of one of its own files (``config.json``, ``metrics.jsonl``, ...:
:func:`pidio_jax.fileio.check_replace`).
"""

from __future__ import annotations

import os

from absl import app, flags

from experiments import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train, or pretrained:NAME.")
flags.DEFINE_string("out", None, "Output file (the serialised jax.export.Exported).")
flags.DEFINE_string("checkpoint", "best", "best | latest | <step>.")
flags.mark_flags_as_required(["workdir", "out"])


def export_predictor(predictor):
    """The ``jax.export.Exported`` of ``predictor``'s increments, batch dimension symbolic."""
    import jax
    import jax.numpy as jnp

    (b,) = jax.export.symbolic_shape("b")
    n = predictor.window
    args = (jax.ShapeDtypeStruct((b, n, 3), jnp.float32),
            jax.ShapeDtypeStruct((b, n, 3), jnp.float32),
            jax.ShapeDtypeStruct((b, n), jnp.float32))
    f = predictor.function(log_sigma=predictor.model.uncertainty == "diagonal")
    # vmapped over single windows: the preintegration code sizes its packed arrays from
    # concrete shapes, which a symbolic batch dimension does not have
    per_window = jax.vmap(lambda g, a, d: jax.tree.map(lambda o: o[0],
                                                       f(g[None], a[None], d[None])))
    return jax.export.export(jax.jit(per_window))(*args)


def check_out(out: str, data_root: str | None = None) -> bool:
    """Refuses an ``--out`` that export would replace without having written it (module
    docstring); ``data_root``: the model's ``data.root`` ("" or None: none). Returns whether
    an earlier export is there.

    Raises:
      UserError: naming ``out`` and why.
    """
    from pidio_jax import fileio
    from pidio_jax.predictor import EXPORT_MAGIC

    keep = [(os.path.abspath(os.path.expanduser(data_root)),
             "the recordings folder data.root of --workdir")] if data_root else []
    return fileio.check_replace(out, mark=EXPORT_MAGIC + b" ", writer="export",
                                keep=keep) is not None


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    from pidio_jax import fileio
    from pidio_jax.predictor import load_predictor, pack_exported

    check_out(FLAGS.out)  # before the model loads
    predictor = load_predictor(FLAGS.workdir, FLAGS.checkpoint)
    config = predictor.info.get("config")
    check_out(FLAGS.out, config.data.get("root", "") if config is not None else "")
    exported = export_predictor(predictor)
    blob = pack_exported(exported.serialize())
    os.makedirs(os.path.dirname(os.path.abspath(FLAGS.out)), exist_ok=True)
    with fileio.atomic_open(FLAGS.out, "wb") as f:
        f.write(blob)
    out = f"(b, {predictor.steps}, 6)"
    if predictor.model.uncertainty == "diagonal":
        out = f"(xi {out}, log_sigma {out})"
    print(f"{FLAGS.out}: {len(blob)} bytes; call(gyro (b, {predictor.window}, 3), acc (b, "
          f"{predictor.window}, 3), dt (b, {predictor.window})) float32 -> {out}; platforms "
          f"{', '.join(exported.platforms)}")


if __name__ == "__main__":
    cli.run(main, config_flag=None)
