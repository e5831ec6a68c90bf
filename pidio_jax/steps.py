"""The train state, the batch, the extension protocol, the optimizer and the jitted steps.

:func:`pidio_jax.training.train_and_evaluate` runs the loop; this module holds what one step
is: a :class:`TrainState` updated by ``train_step(state, batch)`` on a :class:`Batch`, with the
optimizer of :func:`make_optimizer` and the loss of :mod:`pidio_jax.losses`, data-parallel over
a 1-D device mesh (:func:`make_mesh`). An :class:`Extension` adds its own trained state, loss
terms and optimizer transformation (:mod:`pidio_jax.calibration`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import nnx

from pidio_jax import losses, schema
from pidio_jax.errors import ConfigError

# ---------------------------------------------------------------------- the state, the batch


class TrainState(NamedTuple):
    """Everything a training step reads and updates (a pytree).

    Attributes:
      step: () uint32 global step (the dropout key of the step is ``fold_in(rng, step)``).
      params: the trained tree, ``{"model": nnx.State of the model's parameters, <name>: the
        extension's own trained state}``.
      opt_state: the optax state of ``params``.
      rng: the run's base PRNG key.
      model_state: the model's state that is not trained (its normalisation).
    """

    step: Any
    params: dict
    opt_state: Any
    rng: Any
    model_state: Any


class Batch(NamedTuple):
    """One training batch: ``x`` (B, ...) model inputs, ``y`` (B, S, 4, 4) relative-pose
    labels, ``extras`` the extension's arrays of the batch's windows {name: (B, ...)}."""

    x: Any
    y: Any
    extras: dict


class Streams(NamedTuple):
    """The arrays of one split that batches are gathered from on the device (a pytree; a None
    field holds nothing): every sample and chunk once, and where each window starts.

    Attributes:
      imu: (T, 6) float32 samples [gyro, acc] of the split end to end (raw inputs), or None.
      dt: (T,) float32 s sample intervals (the end-to-end PI-Net's inputs), or None.
      features: (U, 9) float32 per-chunk PI features of the mode (PI inputs), or None.
      label_se3: (U, 4, 4) float32 per-chunk relative-pose labels.
      gstart: (W,) int32 each window's first sample in ``imu`` / ``dt``.
      chunks: (W,) int32 each window's first chunk, its chunks ``chunks + k * chunk_step``,
        or (W, S) int32 its chunks.
      chunk_step: () int32 rows between a window's consecutive chunks (unused with a table).
      chunk_extras: an extension's per-chunk arrays {name: (U, ...)}, gathered (B, S, ...).
      window_extras: an extension's per-window arrays {name: (W, ...)}, gathered (B, ...).
    """

    imu: Any
    dt: Any
    features: Any
    label_se3: Any
    gstart: Any
    chunks: Any
    chunk_step: Any
    chunk_extras: dict
    window_extras: dict


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static shape of the windows of :class:`Streams` (what the gather needs to know).

    Attributes:
      inputs: "raw" (``imu`` rows, (B, window, 6)), "features" (``features`` at the window's
        chunks, (B, S, 9)) or "raw_dt" (``imu`` and ``dt`` rows, (B, window, 7)).
      window: samples per window.
      steps: S, chunks per window.
    """

    inputs: str
    window: int
    steps: int


def layout_for(windows, mode: str, *, pi_layer: bool = False) -> Layout:
    """The :class:`Layout` of a :class:`pidio_jax.data.Windows`' inputs in ``mode``."""
    inputs = "raw_dt" if pi_layer else ("raw" if mode == "raw" else "features")
    return Layout(inputs, int(windows.window), int(windows.steps))


def make_streams(windows, index, mode: str, *, pi_layer: bool = False,
                 chunk_extras: dict | None = None, window_extras: dict | None = None
                 ) -> Streams:
    """The (host) :class:`Streams` of the windows ``index`` of a :class:`pidio_jax.data.
    Windows` for ``mode`` (only the arrays the mode's batches read); ``window_extras`` are in
    the order of ``index``."""
    index = np.asarray(index)
    raw = pi_layer or mode == "raw"
    table = windows.chunk_table
    chunks = (table[index] if table is not None else windows.first_chunk[index]).astype(np.int32)
    return Streams(
        imu=windows.imu if raw else None,
        dt=windows.dt if pi_layer else None,
        features=None if raw else getattr(windows, f"pi_{mode}"),
        label_se3=windows.label_se3,
        gstart=windows.gstart[index].astype(np.int32),
        chunks=chunks,
        chunk_step=np.int32(windows.chunk_step),
        chunk_extras=dict(chunk_extras or {}),
        window_extras=dict(window_extras or {}),
    )


def gather_batch(streams: Streams, layout: Layout, idx) -> Batch:
    """The :class:`Batch` of the windows ``idx`` (B,) of ``streams`` (jax; inside the jitted
    steps): inputs per :attr:`Layout.inputs`, labels (B, S, 4, 4) at the windows' chunks,
    extras per chunk (B, S, ...) and per window (B, ...)."""
    rows = jnp.take(streams.chunks, idx, axis=0)
    if streams.chunks.ndim == 1:  # first chunks: the rest follow the step
        rows = rows[:, None] + streams.chunk_step * jnp.arange(layout.steps, dtype=rows.dtype)
    if layout.inputs == "features":
        x = jnp.take(streams.features, rows, axis=0)
    else:
        g = jnp.take(streams.gstart, idx, axis=0)
        samples = g[:, None] + jnp.arange(layout.window, dtype=g.dtype)
        x = jnp.take(streams.imu, samples, axis=0)
        if layout.inputs == "raw_dt":
            x = jnp.concatenate([x, jnp.take(streams.dt, samples, axis=0)[..., None]], -1)
    extras = {k: jnp.take(v, rows, axis=0) for k, v in streams.chunk_extras.items()}
    extras.update({k: jnp.take(v, idx, axis=0) for k, v in streams.window_extras.items()})
    return Batch(x, jnp.take(streams.label_se3, rows, axis=0), extras)


@dataclasses.dataclass
class SetupContext:
    """What an :class:`Extension` sees when a run is set up (before the optimizer).

    Attributes:
      config: the run's config.
      graphdef, params, other: the split model (``nnx.split(model, nnx.Param, ...)``), its
        normalisation set.
      arrays: :func:`pidio_jax.data.training_arrays` (the train and val windows, the subsets).
      sigma: (6, 6) float64 the loss Σ; ``sigma_inv`` its inverse.
    """

    config: ml_collections.ConfigDict
    graphdef: object
    params: object
    other: object
    arrays: dict
    sigma: np.ndarray
    sigma_inv: np.ndarray


class Extension(Protocol):
    """What the loop asks of a training extension (for example
    :class:`pidio_jax.calibration.CalibrationExtension`): four hooks.

    The loop trains ``state.params = {"model": ..., **own}`` with one optimizer; ``own``
    entries are checkpointed beside the model's parameters under their names.
    """

    def setup(self, context: SetupContext) -> tuple[dict, dict, dict]:
        """Once per run, after the model and the data: ``(own, window_arrays, chunk_arrays)``,
        its own trained state {name: pytree}, its per-window training arrays {name: (W', ...)}
        in the order of ``context.arrays["train_index"]`` and its per-chunk arrays {name:
        (U, ...)} over the chunks of ``context.arrays["train"]``, gathered into each
        :class:`Batch`'s ``extras`` as (B, ...) and (B, S, ...)."""

    def forward(self, model, params: dict, batch: Batch, key) -> tuple[Any, tuple]:
        """(ξ (B, S, 6), extra loss terms) of a training batch (dropout on, ``key``); for a
        model with the covariance head (``model.uncertainty == "diagonal"``) the first item is
        the pair (ξ, log σ) of ``model(..., log_sigma=True)``. The terms are added to the
        training loss (the validation loss stays the geodesic loss alone)."""

    def optimizer(self, tx: optax.GradientTransformation) -> optax.GradientTransformation:
        """The optimizer of ``params``, from the loop's (:func:`make_optimizer`)."""

    def results(self, params: dict) -> dict:
        """Extra entries of :func:`train_and_evaluate`'s result."""


# ------------------------------------------------------------------------------- optimisation


def make_optimizer(optim_cfg, total_steps: int) -> tuple[optax.GradientTransformation,
                                                         optax.Schedule]:
    """Adam with a schedule ("constant" | "cosine" | "exponential"), warm-up and clipping.

    Returns:
      (the optax transformation, its learning-rate schedule of the step).
    """
    lr = float(optim_cfg.lr)
    warmup = int(optim_cfg.warmup_steps)
    decay_steps = max(total_steps - warmup, 1)
    if optim_cfg.schedule == "constant":
        sched = optax.constant_schedule(lr)
    elif optim_cfg.schedule == "cosine":
        sched = optax.cosine_decay_schedule(lr, decay_steps, alpha=0.01)
    elif optim_cfg.schedule == "exponential":
        sched = optax.exponential_decay(lr, transition_steps=decay_steps,
                                        decay_rate=float(optim_cfg.decay))
    else:
        raise ConfigError(f"optim.schedule={optim_cfg.schedule!r}: must be one of "
                          f"{schema.SCHEDULES}")
    if warmup > 0:
        sched = optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), sched], [warmup])
    parts = []
    if float(optim_cfg.clip_norm) > 0:
        parts.append(optax.clip_by_global_norm(float(optim_cfg.clip_norm)))
    parts.append(optax.adam(sched, b1=float(optim_cfg.b1), b2=float(optim_cfg.b2)))
    return optax.chain(*parts), sched


def make_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh with axis ``"data"`` over ``devices`` (default: all devices, all processes)."""
    return jax.sharding.Mesh(np.asarray(devices if devices is not None else jax.devices()),
                             ("data",))


class Steps(NamedTuple):
    """The jit-compiled steps of :func:`make_steps`."""

    train_step: Callable  # (state, batch) -> (state, loss, grad_norm)
    train_step_at: Callable  # (state, Streams, epoch_idx, b) -> the same
    eval_step: Callable  # (state, x, y) -> geodesic loss
    eval_step_at: Callable  # (state, Streams, idx) -> geodesic loss of the windows idx


def make_steps(graphdef, sigma_inv, tx, mesh: jax.sharding.Mesh | None = None, *,
               extension: Extension | None = None, layout: Layout | None = None,
               loss: str = "geodesic", nll_start_step: int = 0) -> Steps:
    """Jit-compiled training and evaluation steps (data-parallel over ``mesh``'s "data").

    ``train_step(state, batch)`` is one optimizer step of :class:`TrainState` ``state`` on a
    :class:`Batch`, with dropout key ``fold_in(state.rng, state.step)``; it returns ``(state,
    loss, grad_norm)``. The loss is :func:`pidio_jax.losses.geodesic_loss` of the model's
    output (the ``extension``'s :meth:`Extension.forward`) plus its extra terms; with ``loss=
    "nll"`` (a model with the covariance head) it is :func:`pidio_jax.losses.nll_loss` from
    global step ``nll_start_step`` on and the geodesic loss before it.
    ``train_step_at(state, streams, epoch_idx, b)`` is the same step on batch ``b`` of the
    epoch's (steps, B) index array ``epoch_idx``, gathered on the device(s) from ``streams``
    (the training :class:`Streams`, resident for the run: no host transfer per step; windows
    of ``layout``, :func:`gather_batch`). The batch is sharded over the mesh's devices, the
    state replicated; one device is the same code path. ``eval_step(state, x, y)`` is the
    geodesic loss alone (dropout off), comparable across models; ``eval_step_at(state,
    streams, idx)`` the same on the windows ``idx`` (B,) gathered from ``streams``.
    """
    mesh = mesh if mesh is not None else make_mesh()
    sharded = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data"))
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())

    if loss not in schema.LOSSES:
        raise ConfigError(f"loss={loss!r}: must be one of {schema.LOSSES}")
    nll = loss == "nll"

    def train_loss(params, model_state, batch, key, step):
        model = nnx.merge(graphdef, params["model"], model_state)
        with_sigma = model.uncertainty == "diagonal"
        if extension is None:
            out, terms = model(batch.x, deterministic=False, rngs=key,
                               log_sigma=with_sigma), ()
        else:
            out, terms = extension.forward(model, params, batch, key)
        xi, log_sigma = out if with_sigma else (out, None)
        if nll:
            value = jnp.where(step >= nll_start_step,
                              losses.nll_loss(xi, log_sigma, batch.y),
                              losses.geodesic_loss(xi, batch.y, sigma_inv))
        else:
            value = losses.geodesic_loss(xi, batch.y, sigma_inv)
        for term in terms:
            value = value + term
        return value

    def step(state: TrainState, batch: Batch):
        batch = jax.tree.map(lambda a: jax.lax.with_sharding_constraint(a, sharded), batch)
        key = jax.random.fold_in(state.rng, state.step)
        loss, grads = jax.value_and_grad(train_loss)(state.params, state.model_state, batch,
                                                     key, state.step)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        new = state._replace(step=state.step + 1, opt_state=opt_state,
                             params=optax.apply_updates(state.params, updates))
        return new, loss, optax.tree.norm(grads)

    def gather(streams, idx):
        if layout is None:
            raise ValueError("make_steps(..., layout=None): the gathered steps need the "
                             "Layout of the streams")
        return gather_batch(streams, layout, idx)

    def step_at(state: TrainState, streams: Streams, epoch_idx, b):
        idx = jax.lax.dynamic_index_in_dim(epoch_idx, b, keepdims=False)
        return step(state, gather(streams, idx))

    def eval_loss(state: TrainState, x, y):
        model = nnx.merge(graphdef, state.params["model"], state.model_state)
        return losses.geodesic_loss(model(x, deterministic=True), y, sigma_inv)

    def eval_at(state: TrainState, streams: Streams, idx):
        batch = gather(streams, idx)
        return eval_loss(state, batch.x, batch.y)

    return Steps(jax.jit(step, out_shardings=repl), jax.jit(step_at, out_shardings=repl),
                 jax.jit(eval_loss), jax.jit(eval_at))


def evaluate_loss(eval_step_at, state: TrainState, streams: Streams, n: int,
                  batch_size: int) -> float:
    """Mean geodesic loss over the ``n`` windows of ``streams`` (last batch smaller), each
    batch gathered on the device."""
    total = 0.0
    for s in range(0, n, batch_size):
        idx = np.arange(s, min(s + batch_size, n), dtype=np.int32)
        total += float(eval_step_at(state, streams, idx)) * idx.size
    return total / max(n, 1)


class Clock:
    """Throughput bookkeeping of the logged training rates."""

    def __init__(self):
        self.run_t0 = self.win_t0 = time.time()
        self.run_steps = self.win_steps = 0

    def tick(self) -> None:
        self.run_steps += 1
        self.win_steps += 1

    def rates(self, batch_size: int) -> tuple[float, float]:
        """(windows/s since the last call, windows/s since the start); restarts the window."""
        now = time.time()
        rate = self.win_steps * batch_size / max(now - self.win_t0, 1e-9)
        mean_rate = self.run_steps * batch_size / max(now - self.run_t0, 1e-9)
        self.win_t0, self.win_steps = now, 0
        return rate, mean_rate


def format_duration(s: float) -> str:
    """``H:MM:SS`` of ``s`` seconds ("?" when not finite)."""
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"
