"""Training loop: ``train_and_evaluate(config, workdir)`` (flax-examples style).

The workdir's files, lock and checkpoints belong to :mod:`pidio_jax.workdir`; the modelling
choices to :mod:`pidio_jax.models` (input/output normalisation) and :mod:`pidio_jax.losses`
(the loss Σ). This module validates the config, prepares the data, and runs the loop.

Order of a run, so that a failure before training leaves the workdir as it found it:

1. the config is validated (:func:`validate_config`);
2. an existing workdir is locked (:class:`pidio_jax.workdir.WorkdirLock`) and its saved config is
   compared with the new one (nothing written);
3. the data is loaded (nothing written);
4. the workdir is created if needed and locked, the newest checkpoint that restores is
   restored (damaged ones are skipped with a warning);
5. only then is ``config.json`` written (atomically), and training starts.

Divergence. A non-finite loss or gradient stops the run with
:class:`pidio_jax.errors.DivergenceError` (step, epoch and what was non-finite), checked at
every logging step and at the end of each epoch, before its checkpoint: no checkpoint is written
after it. A non-finite validation loss stops the run the same way, so "best" is always chosen
among finite losses.

Reproducibility. The shuffling of epoch e is :func:`pidio_jax.data.batch_iterator` of (seed, e),
a pure function; the dropout key of global step s is ``fold_in(key(seed), s)``. A run killed at
any point restarts from its latest checkpoint (an epoch boundary) and recomputes the epochs after
it identically, so it ends with bitwise the same parameters as an uninterrupted run on the same
machine. ``config.stop_after_steps`` (> 0) stops a run early after that many global steps, as a
kill would (it is a run-control field, used by the tests).

Early stopping. With ``config.early_stopping_patience`` = P > 0 the run ends after P epochs in a
row without a strictly lower validation loss. Its state is derived from the epoch records of
``metrics.jsonl`` up to the restored checkpoint (:func:`early_stopping_state`), so an interrupted
run stops at the same epoch as an uninterrupted one, and rerunning a run that stopped early does
nothing.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from absl import logging
from flax import nnx

from pidio_jax import distributed, layers, losses, models
from pidio_jax import workdir as wd
from pidio_jax.errors import ConfigError, DivergenceError, WorkdirError

# --------------------------------------------------------------------------------- the config

SCHEDULES = ("constant", "cosine", "exponential")
#: Optimizers of a learned calibration (``optim.calib_optimizer``): Adam, or the gradient step
#: preconditioned by the inverse Gauss-Newton matrix of the consistency terms.
CALIB_OPTIMIZERS = ("adam", "gauss_newton")


def validate_config(config) -> None:
    """Raises :class:`ConfigError` naming the first field that is missing or out of range
    (:func:`pidio_jax.schema.validate`)."""
    from pidio_jax import schema

    schema.validate(config)


# ----------------------------------------------------------------------------------- the data


def load_windows(config) -> dict:
    """Windows of the train / val splits and the sequences of all splits (``pidio_jax.data``)."""
    from pidio_jax import data

    d = config.data
    splits = data.load_splits(d)
    cache = d.cache_dir or None
    out = {}
    for split, stride in (("train", d.stride_train), ("val", d.stride_eval)):
        if not splits[split]:
            raise ConfigError(f"the {split!r} split of data source {d.source!r} is empty")
        out[split] = data.make_windows(
            splits[split], window=d.window, chunk=d.chunk, stride=stride, cache_dir=cache
        )
    out["sequences"] = splits
    return out


def _subset(n: int, limit: int, seed: int) -> np.ndarray:
    """Deterministic subset of ``limit`` indices of range(n) (all when limit <= 0)."""
    if limit <= 0 or limit >= n:
        return np.arange(n)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    return np.sort(rng.choice(n, size=limit, replace=False))


def training_arrays(config) -> dict:
    """Model inputs and labels of the (subset) train and val windows, float32 numpy.

    ``x_stats`` are the inputs the normalisation statistics come from: the training inputs,
    except for the end-to-end PI-Net (``model.pi_layer``), whose inputs are raw windows and
    whose LSTM sees PI features: there they are the training windows' fixed PI features (the
    features of the identity calibration, which the untrained layer computes). With
    ``optim.calib_velocity_weight`` > 0, ``pi_train`` holds the training windows' preintegration
    targets (``Windows.label_pi``, (W, S, 6)); with ``optim.calib_sequence_biases``,
    ``seq_train`` (W,) int32 the training windows' recording and ``num_sequences`` the number
    of training recordings.
    """
    windows = load_windows(config)
    seed, mode = int(config.seed), config.mode
    pi_layer = bool(config.model.pi_layer)
    out = {}
    for split, limit, s in (("train", config.max_train_windows, seed),
                            ("val", config.max_val_windows, seed + 1)):
        w = windows[split]
        idx = _subset(w.raw.shape[0], int(limit), s)
        out[f"x_{split}"] = np.ascontiguousarray(w.inputs(mode, pi_layer=pi_layer, index=idx),
                                                 np.float32)
        out[f"y_{split}"] = np.ascontiguousarray(w.label_se3[idx], np.float32)
        if split == "train":
            out["label_log"] = np.asarray(w.label_log[idx])
            out["x_stats"] = (np.asarray(w.inputs(mode, index=idx), np.float32) if pi_layer
                              else out["x_train"])
            if pi_layer and float(config.optim.get("calib_velocity_weight", 0.0)) > 0:
                out["pi_train"] = np.ascontiguousarray(w.label_pi[idx], np.float32)
            if pi_layer and bool(config.optim.get("calib_sequence_biases", False)):
                out["seq_train"] = np.asarray(w.seq_index[idx], np.int32)
                out["num_sequences"] = len(w.sequence_names)
    return out


# ------------------------------------------------------------------------------- optimisation


#: Training windows the calibration's Gauss-Newton matrix is computed over (a fixed subset).
GN_WINDOWS = 2048


def make_optimizer(
    optim_cfg, total_steps: int, *, calibration: bool = False, preconditioner=None
) -> tuple[optax.GradientTransformation, optax.Schedule]:
    """Adam with a schedule ("constant" | "cosine" | "exponential"), warm-up and clipping.

    With ``calibration`` (a model holding a learnable ``PIFeatures`` calibration), its
    parameters get their own constant-rate Adam (``optim.calib_lr``) with decoupled decay
    towards the identity (``optim.calib_weight_decay``), :func:`pidio_jax.layers.
    calibration_optimizer`; clipping and the schedule apply to the other parameters. A
    ``preconditioner`` (``optim.calib_optimizer="gauss_newton"``: the inverse of
    :func:`calibration_curvature`) replaces the calibration's Adam by the preconditioned
    gradient step (and the training then fits the calibration by the consistency terms alone,
    :func:`make_steps`' ``odometry_calibrates``).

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
        raise ConfigError(f"optim.schedule={optim_cfg.schedule!r}: must be one of {SCHEDULES}")
    if warmup > 0:
        sched = optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), sched], [warmup])
    parts = []
    if float(optim_cfg.clip_norm) > 0:
        parts.append(optax.clip_by_global_norm(float(optim_cfg.clip_norm)))
    parts.append(optax.adam(sched, b1=float(optim_cfg.b1), b2=float(optim_cfg.b2)))
    tx = optax.chain(*parts)
    if calibration:
        tx = layers.calibration_optimizer(
            tx, lr=float(optim_cfg.calib_lr), weight_decay=float(optim_cfg.calib_weight_decay),
            b1=float(optim_cfg.b1), b2=float(optim_cfg.b2), preconditioner=preconditioner)
    return tx, sched


def _offset_samples(x, offsets, seq, seq_w):
    """Raw window samples (B, N, 7) minus their recording's centred bias offsets (gyro, acc)."""
    b = jnp.concatenate([offsets["gyro_sequence_bias"], offsets["acc_sequence_bias"]], -1)
    b = b - seq_w @ b  # (K, 6): the shared bias stays the layer's own
    return x.at[..., :6].add(-b[seq][:, None, :])


def calibration_curvature(
    graphdef, params, other, x, *, sigma_inv, rotation_weight: float = 0.0,
    velocity_weight: float = 0.0, velocity_metric=None, seq=None, sequence_weights=None,
    batch: int | None = None,
) -> np.ndarray:
    """Gauss-Newton matrix of the calibration's consistency terms, at ``params``.

    The train loss's consistency terms are ``mean_w sum_s r^T W r`` with ``r`` the rotation
    residual (:func:`pidio_jax.losses.rotation_consistency`, weight ``rotation_weight`` times the
    rotation block of ``sigma_inv``) and the velocity/position residual (:func:`pidio_jax.
    losses.velocity_consistency`, ``velocity_weight`` times ``velocity_metric``). Their
    Gauss-Newton matrix ``H = 2 mean_w sum_s J^T W J`` over the windows ``x`` (``J`` the
    Jacobian of the residual by the calibration; for the rotation that of ``Log dR``, exact at
    zero residual) is the curvature the calibration's least-squares problem has; its inverse
    makes the calibration's gradient step a Gauss-Newton step (``optim.calib_optimizer=
    "gauss_newton"``). Adam instead moves every parameter at about its learning rate, which
    is slow along the valley where a bias trades against a scale-misalignment (gravity seen at
    a similar attitude in most windows).

    Args:
      graphdef, params, other: the split end-to-end model; ``params`` as the train step's
        (with per-recording offsets, the pair (model params, offsets)).
      x: (W, window, 7) raw training windows.
      seq, sequence_weights: the windows' recording (W,) and the recordings' weights (K,), with
        per-recording offsets.
      batch: windows per Jacobian evaluation (default: 32768 // P, at least 8, at most 256,
        so that the P forward passes of ``jax.jacfwd`` fit in memory with many recordings).

    Returns:
      (P, P) float64, P the calibration's scalars in ``ravel_pytree`` order of the
      calibration leaves (:func:`pidio_jax.layers.calibration_labels`) of ``params``.
    """
    from jax.flatten_util import ravel_pytree

    leaves, treedef = jax.tree.flatten(params)
    labels = treedef.flatten_up_to(layers.calibration_labels(params))
    idx = [i for i, lab in enumerate(labels) if lab == "calibration"]
    flat0, unravel = ravel_pytree([leaves[i] for i in idx])
    whiten = []
    if rotation_weight:
        whiten.append((slice(0, 3), np.linalg.cholesky(
            rotation_weight * np.asarray(sigma_inv, np.float64)[3:, 3:])))
    if velocity_weight:
        whiten.append((slice(3, 9), np.linalg.cholesky(
            velocity_weight * np.asarray(velocity_metric, np.float64))))
    if not whiten:
        raise ValueError("calibration_curvature needs a consistency term (a weight > 0)")
    seq_w = None if sequence_weights is None else jnp.asarray(sequence_weights, jnp.float32)

    def residual(flat, xb, sb):
        out = list(leaves)
        for i, v in zip(idx, unravel(flat), strict=True):
            out[i] = v
        p = treedef.unflatten(out)
        if seq_w is not None:
            p, offsets = p
            xb = _offset_samples(xb, offsets, sb, seq_w)
        f = nnx.merge(graphdef, p, other).pi_features(xb)
        return jnp.concatenate([f[..., s] @ jnp.asarray(w, f.dtype) for s, w in whiten],
                               -1).reshape(-1)

    if batch is None:
        batch = int(np.clip(32768 // flat0.size, 8, 256))
    jac = jax.jit(jax.jacfwd(residual))
    h = np.zeros((flat0.size, flat0.size))
    n = x.shape[0]
    for a in range(0, n, batch):
        sb = None if seq is None else jnp.asarray(seq[a : a + batch])
        j = np.asarray(jac(flat0, jnp.asarray(x[a : a + batch]), sb), np.float64)
        h += j.T @ j
    return 2.0 * h / max(n, 1)


def make_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh with axis ``"data"`` over ``devices`` (default: all devices, all processes)."""
    return jax.sharding.Mesh(np.asarray(devices if devices is not None else jax.devices()),
                             ("data",))


def make_steps(graphdef, sigma_inv, tx, mesh: jax.sharding.Mesh | None = None, *,
               rotation_weight: float = 0.0, velocity_weight: float = 0.0,
               velocity_metric=None, sequence_weights=None, odometry_calibrates: bool = True):
    """Jit-compiled ``train_step`` and ``eval_step`` (data-parallel over ``mesh``'s "data").

    ``rotation_weight`` > 0 (end-to-end PI-Net only) adds ``rotation_weight`` times
    :func:`pidio_jax.losses.rotation_consistency` of the layer's rotation features to the train
    loss; ``velocity_weight`` > 0 adds ``velocity_weight`` times
    :func:`pidio_jax.losses.velocity_consistency` of its velocity and position features against
    the windows' preintegration targets under ``velocity_metric`` (6, 6): then the training
    labels ``y_all`` are the pair ``(label_se3 (W, S, 4, 4), label_pi (W, S, 6))``. The eval
    step's loss is the geodesic loss alone, comparable across models.

    ``sequence_weights`` (K,) (each training recording's share of the training windows) turns
    on per-recording bias offsets: the step's ``params`` are then the pair ``(model params,
    {"gyro_sequence_bias": (K, 3), "acc_sequence_bias": (K, 3)})`` and the labels end with the
    windows' recording index (W,) int32. The offsets, centred (their ``sequence_weights``-
    weighted mean is removed, so that the layer's own biases stay the shared ones), are
    subtracted from the raw samples of the features the consistency terms see; the LSTM sees
    the features of the shared calibration, as at test time. A recording's turn-on bias then
    no longer pulls the shared calibration (with gravity seen at a different attitude in each
    recording, an unmodelled per-recording bias is absorbed by the shared scale-misalignment).

    ``odometry_calibrates=False`` stops the odometry loss's gradient at the layer's features:
    the calibration is then fit by the consistency terms alone (as the Gauss-Newton
    preconditioner of ``optim.calib_optimizer="gauss_newton"``, their curvature, assumes), the
    LSTM learns on the features of the current calibration.

    ``train_step(params, other, opt_state, x_all, y_all, epoch_idx, b, base_key, step)`` gathers
    batch ``b`` of the epoch's (steps, B) index array ``epoch_idx`` from the training arrays that
    live on the device(s) (no host transfer per step), with dropout key
    ``fold_in(base_key, step)``, and returns ``(params, opt_state, loss, grad_norm)``. The batch
    is sharded over the mesh's devices, parameters and optimizer state are replicated; one
    device is the same code path. The loop checks loss and gradient norm for finiteness.
    """
    mesh = mesh if mesh is not None else make_mesh()
    batch = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data"))
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())

    if velocity_weight and velocity_metric is None:
        raise ValueError("velocity_weight > 0 needs velocity_metric (6, 6)")
    metric = None if velocity_metric is None else jnp.asarray(velocity_metric, jnp.float32)
    seq_w = None if sequence_weights is None else jnp.asarray(sequence_weights, jnp.float32)
    if seq_w is not None and not (rotation_weight or velocity_weight):
        raise ValueError("sequence_weights (per-recording bias offsets) need a consistency term")

    def loss_fn(params, other, x, y, key, deterministic):
        if seq_w is not None:
            params, offsets = params
        model = nnx.merge(graphdef, params, other)
        if not (rotation_weight or velocity_weight) or deterministic:
            xi = model(x, deterministic=deterministic, rngs=key)
            return losses.geodesic_loss(xi, y, sigma_inv)
        y, *rest = y if isinstance(y, tuple) else (y,)
        y_pi = rest.pop(0) if velocity_weight else None
        feats = model.pi_features(x)
        xi = model.head(model.features(feats if odometry_calibrates
                                       else jax.lax.stop_gradient(feats)),
                        deterministic=False, rngs=key)
        loss = losses.geodesic_loss(xi, y, sigma_inv)
        if seq_w is not None:
            feats = model.pi_features(_offset_samples(x, offsets, rest.pop(0), seq_w))
        if rotation_weight:
            loss = loss + rotation_weight * losses.rotation_consistency(feats[..., :3], y,
                                                                        sigma_inv)
        if velocity_weight:
            loss = loss + velocity_weight * losses.velocity_consistency(feats[..., 3:], y_pi,
                                                                        metric)
        return loss

    @functools.partial(jax.jit, out_shardings=repl)
    def train_step(params, other, opt_state, x_all, y_all, epoch_idx, b, base_key, step):
        idx = jax.lax.dynamic_index_in_dim(epoch_idx, b, keepdims=False)
        x = jax.lax.with_sharding_constraint(jnp.take(x_all, idx, axis=0), batch)
        y = jax.tree.map(lambda a: jax.lax.with_sharding_constraint(jnp.take(a, idx, axis=0),
                                                                    batch), y_all)
        key = jax.random.fold_in(base_key, step)
        loss, grads = jax.value_and_grad(loss_fn)(params, other, x, y, key, False)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, optax.tree.norm(grads)

    @jax.jit
    def eval_step(params, other, x, y):
        return loss_fn(params, other, x, y, None, True)

    return train_step, eval_step


def evaluate_loss(eval_step, params, other, inputs, labels, batch_size: int) -> float:
    """Mean geodesic loss over a whole split (last batch smaller)."""
    total, n = 0.0, inputs.shape[0]
    for s in range(0, n, batch_size):
        x, y = inputs[s : s + batch_size], labels[s : s + batch_size]
        total += float(eval_step(params, other, x, y)) * x.shape[0]
    return total / max(n, 1)


# ------------------------------------------------------------------------------------ the model


def build_model(config) -> models.IONet:
    """The untrained model of ``config`` (parameters initialised from ``config.seed``)."""
    d = config.data
    return models.create_model(config.mode, config.model, window=d.window, chunk=d.chunk,
                               seed=config.seed)


def checkpoint_tree(params, opt_state, stats, sigma, step, epoch, key) -> dict:
    """The pytree saved in every checkpoint. ``params`` is the model's, or the pair (model's,
    per-recording bias offsets) of a training with ``optim.calib_sequence_biases``, whose
    offsets are saved as ``"sequence_biases"``."""
    norm = {k: np.asarray(v, np.float32) for k, v in stats.items()}
    norm["sigma"] = np.asarray(sigma, np.float64)
    extra = {}
    if isinstance(params, tuple):
        params, extra = params[0], {"sequence_biases": params[1]}
    return {
        **extra,
        "params": params,
        "opt_state": opt_state,
        "norm": norm,
        "meta": {
            "step": np.asarray(step, np.int64),
            "epoch": np.asarray(epoch, np.int64),
            "rng": np.asarray(jax.random.key_data(key)),
        },
    }


def _abstract(tree):
    import orbax.checkpoint as ocp

    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


# -------------------------------------------------------------------------------- the loop


def _batches(num: int, batch_size: int, seed: int, epoch: int) -> Iterator[np.ndarray]:
    from pidio_jax import data

    return data.batch_iterator(
        num, batch_size, seed=seed, epoch=epoch, shuffle=True, drop_remainder=True
    )


def _first_nonfinite(pending: list) -> tuple | None:
    """The first (step, epoch, loss, grad_norm) of ``pending`` with a non-finite value."""
    if not pending:
        return None
    vals = np.asarray(jax.device_get([(p[2], p[3]) for p in pending]), np.float64)
    bad = np.flatnonzero(~np.isfinite(vals).all(axis=1))
    if not len(bad):
        return None
    i = int(bad[0])
    return pending[i][0], pending[i][1], float(vals[i, 0]), float(vals[i, 1])


def early_stopping_state(records: list[dict], step: int) -> tuple[float, int, int]:
    """(best validation loss, its epoch, epochs since it) of the epoch records up to ``step``.

    ``records`` are the rows of ``metrics.jsonl``; an epoch improves on the best when its
    validation loss is strictly lower. With no epoch yet: (inf, -1, 0).
    """
    best, best_epoch, since = math.inf, -1, 0
    for r in records:
        if r.get("split") == "epoch" and r.get("step", 0) <= step and "val_loss" in r:
            if r["val_loss"] < best:
                best, best_epoch, since = r["val_loss"], int(r.get("epoch", -1)), 0
            else:
                since += 1
    return best, best_epoch, since


def _divergence(step, epoch, num_epochs, what, last_good, config) -> DivergenceError:
    saved = (f"the last checkpoint (step {last_good}) is intact" if last_good is not None
             else "no checkpoint was written")
    return DivergenceError(
        f"training diverged at step {step} (epoch {epoch + 1}/{num_epochs}): {what}. Stopped "
        f"without saving; {saved}. Try a lower learning rate (optim.lr={config.optim.lr:g}) "
        "or gradient clipping (optim.clip_norm)."
    )


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> dict:
    """Trains the model of ``config`` in ``workdir`` (resuming from its newest good checkpoint).

    Args:
      config: experiment config (see ``experiments/configs/common.py``), checked by
        :func:`validate_config`.
      workdir: output folder (created once the config and the data have loaded).

    Returns:
      dict with ``params`` (the final ``nnx.State`` of parameters), ``step``, ``epoch`` (the
      last finished epoch, -1 if none), ``history`` (per-epoch train/val losses of this
      invocation), ``best_step`` (lowest finite validation loss), ``sigma`` (the loss Σ) and
      ``stopped_early`` (``stop_after_steps`` reached) and ``early_stopped`` (early stopping,
      now or in an earlier invocation).

    Raises:
      ConfigError, DataRootError, DataFormatError, WorkdirError (incl. ConfigMismatchError):
        user errors, raised before anything is written to the workdir.
      DivergenceError: a non-finite loss, gradient or validation loss.
    """
    validate_config(config)
    primary = distributed.is_primary()
    distributed.barrier("pidio_jax:start")  # every process sees the workdir as it was
    existed = os.path.isdir(workdir)
    lock = wd.WorkdirLock(workdir)
    if existed and primary:
        lock.acquire()
    try:
        if existed:
            plan = wd.plan_config(config, workdir, allow_fresh=not wd.has_checkpoints(workdir))
        else:
            plan = wd.ConfigPlan(workdir, wd.config_to_dict(config), None, [])
        t0 = time.time()
        arrays = training_arrays(config)
        logging.info("data %s: %d train windows, %d val windows, inputs %s (%.1fs)",
                     config.data.source, arrays["x_train"].shape[0], arrays["x_val"].shape[0],
                     arrays["x_train"].shape[1:], time.time() - t0)
        if not existed and primary:
            os.makedirs(workdir, exist_ok=True)
            lock.acquire()
        distributed.barrier("pidio_jax:workdir")
        try:
            return _train(config, workdir, plan, arrays)
        except Exception as e:
            if wd.is_disk_full(e):
                raise WorkdirError(f"no space left on device while writing to "
                                   f"{os.path.abspath(workdir)}") from None
            raise
    finally:
        if primary:
            lock.release()


def _train(config, workdir: str, plan: wd.ConfigPlan, arrays: dict) -> dict:
    from pidio_jax import data

    seed, mode = int(config.seed), config.mode
    x_train, y_train, x_val, y_val = (arrays[k] for k in ("x_train", "y_train", "x_val", "y_val"))
    n_train = x_train.shape[0]
    stats = models.normalization_stats(arrays["x_stats"], arrays["label_log"])
    sigma_emp = np.asarray(data.label_covariance(arrays["label_log"]), np.float64)
    floor = float(config.sigma_floor)
    sigma = losses.regularized_covariance(sigma_emp, floor)
    logging.info("label covariance eigenvalues %s; regularised (sigma_floor=%g) %s",
                 np.array2string(np.linalg.eigvalsh(sigma_emp), precision=3), floor,
                 np.array2string(np.linalg.eigvalsh(sigma), precision=3))
    sigma_inv = jnp.asarray(np.linalg.inv(sigma), jnp.float32)

    model = build_model(config)
    model.set_normalization(*(stats[k] for k in models.NORM_KEYS))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    mesh = make_mesh()
    n_dev = mesh.devices.size
    batch_size = min(int(config.batch_size), n_train)
    if batch_size % n_dev:
        raise ConfigError(f"batch_size={batch_size} is not a multiple of the {n_dev} devices "
                          "it is sharded over")
    steps_per_epoch = n_train // batch_size
    num_epochs = int(config.num_epochs)
    total_steps = steps_per_epoch * num_epochs
    pi_layer = bool(config.model.pi_layer)
    velocity_weight = float(config.optim.calib_velocity_weight) if pi_layer else 0.0
    velocity_metric = None
    if velocity_weight:
        # the targets' covariance, regularised as the loss's (a floor per block: dv, dp)
        pi_cov = np.cov(arrays["pi_train"].reshape(-1, 6).astype(np.float64), rowvar=False)
        velocity_metric = np.linalg.inv(losses.regularized_covariance(pi_cov, floor))
        y_train = (y_train, arrays["pi_train"])
    seq_weights = None
    if pi_layer and bool(config.optim.calib_sequence_biases):
        k = int(arrays["num_sequences"])
        seq_weights = np.bincount(arrays["seq_train"], minlength=k) / len(arrays["seq_train"])
        params = (params, {name: jnp.zeros((k, 3), jnp.float32)
                           for name in layers.SEQUENCE_BIAS_PARAMS})
        y_train = (*(y_train if isinstance(y_train, tuple) else (y_train,)), arrays["seq_train"])
    rotation_weight = float(config.optim.calib_rotation_weight) if pi_layer else 0.0
    preconditioner = None
    if pi_layer and config.optim.calib_optimizer == "gauss_newton":
        t0 = time.time()
        sel = _subset(n_train, GN_WINDOWS, seed + 2)
        h = calibration_curvature(
            graphdef, params, other, x_train[sel], sigma_inv=np.linalg.inv(sigma),
            rotation_weight=rotation_weight, velocity_weight=velocity_weight,
            velocity_metric=velocity_metric, sequence_weights=seq_weights,
            seq=None if seq_weights is None else arrays["seq_train"][sel])
        damping = float(config.optim.calib_gn_damping) * np.trace(h) / h.shape[0]
        preconditioner = np.linalg.inv(h + damping * np.eye(h.shape[0]))
        ev = np.linalg.eigvalsh(h)
        logging.info("calibration Gauss-Newton matrix over %d windows: %d parameters, eigenvalues "
                     "%.3g .. %.3g, damping %.3g (%.1fs)", sel.size, h.shape[0], ev[0], ev[-1],
                     damping, time.time() - t0)
    tx, schedule = make_optimizer(config.optim, total_steps, calibration=pi_layer,
                                  preconditioner=preconditioner)
    opt_state = tx.init(params)
    base_key = jax.random.key(seed)
    train_step, eval_step = make_steps(
        graphdef, sigma_inv, tx, mesh,
        rotation_weight=rotation_weight, velocity_weight=velocity_weight,
        velocity_metric=velocity_metric,
        sequence_weights=seq_weights, odometry_calibrates=preconditioner is None)
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    idx_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(None, "data"))
    # the windows live on the device(s) for the whole run (every process holds them); steps
    # gather their batch by index, each device only its shard of it
    x_all, y_all, x_val, y_val = jax.device_put((x_train, y_train, x_val, y_val), repl)
    params, other, opt_state = jax.device_put((params, other, opt_state), repl)
    primary = distributed.is_primary()

    # ---- resume (before anything is written); restored arrays come back replicated
    step, start_epoch = 0, 0
    template = checkpoint_tree(params, opt_state, stats, sigma, 0, 0, base_key)
    try:
        restored_step, restored, damaged = wd.find_checkpoint(
            workdir, _abstract(template), validate=wd.check_finite)
    except WorkdirError as e:
        if plan.changed:
            raise WorkdirError(f"{e}. With the changed config ({'; '.join(plan.diffs[:5])}) the "
                               "saved checkpoints do not fit; config.json is unchanged") from None
        raise WorkdirError(f"{e}. Nothing was changed in {workdir}; inspect the checkpoints or "
                           "use a new --workdir") from None
    if primary:
        wd.quarantine(workdir, {**wd.damaged_metrics(workdir), **damaged})
    patience = int(config.get("early_stopping_patience", 0))
    best_val, best_epoch, since_best = early_stopping_state(
        wd.read_metrics(os.path.join(workdir, wd.METRICS_FILE)) if restored is not None else [],
        int(restored["meta"]["step"]) if restored is not None else 0)
    distributed.barrier("pidio_jax:restored")
    mngr = wd.checkpoint_manager(workdir)
    if restored is not None:
        params, opt_state = restored["params"], restored["opt_state"]
        if seq_weights is not None:
            params = (params, restored["sequence_biases"])
        params, opt_state = jax.device_put((params, opt_state), repl)
        step = int(restored["meta"]["step"])
        start_epoch = int(restored["meta"]["epoch"]) + 1
        base_key = jax.random.wrap_key_data(jnp.asarray(restored["meta"]["rng"]))
        logging.info("resumed from checkpoint step %d (epoch %d done)", restored_step,
                     start_epoch)
    last_good = restored_step
    if primary:  # only process 0 writes the workdir's own files
        plan.commit()
        wd.write_json(os.path.join(workdir, wd.NORM_FILE),
                      {**stats, "sigma": sigma, "mode": mode})
        writer = wd.MetricWriter(workdir, step, num_devices=n_dev,
                                 num_processes=jax.process_count())
    else:
        writer = wd.NullWriter()
    if jax.process_count() == 1:  # a key array cannot be put on other processes' devices
        base_key = jax.device_put(base_key, repl)

    stop_after = int(config.stop_after_steps)
    log_every = int(config.log_every_steps)
    eval_bs = int(config.eval_batch_size)
    history, stopped, early = [], False, patience > 0 and since_best >= patience
    if early:
        logging.info("stopped early before (no lower validation loss for %d epochs after epoch "
                     "%d); nothing to do", since_best, best_epoch + 1)
    run_t0, run_steps = time.time(), 0
    win_t0, win_steps = time.time(), 0
    epoch = start_epoch - 1
    try:
        for epoch in range(start_epoch, num_epochs if not early else start_epoch):
            ep_t0, ep_losses, pending = time.time(), [], []
            epoch_idx = jax.device_put(
                np.stack(list(_batches(n_train, batch_size, seed, epoch))).astype(np.int32),
                idx_sharding)
            for b in range(steps_per_epoch):
                if stop_after > 0 and step >= stop_after:
                    stopped = True
                    break
                params, opt_state, loss, gnorm = train_step(
                    params, other, opt_state, x_all, y_all, epoch_idx, np.int32(b), base_key,
                    np.uint32(step))
                step += 1
                run_steps += 1
                win_steps += 1
                pending.append((step, epoch, loss, gnorm))
                ep_losses.append(loss)
                if step % log_every == 0 or b == steps_per_epoch - 1:
                    bad = _first_nonfinite(pending)  # blocks: the timings are of finished steps
                    pending = []
                    if bad is not None:
                        what = f"loss {bad[2]:g}, gradient norm {bad[3]:g}"
                        raise _divergence(bad[0], bad[1], num_epochs, what, last_good, config)
                    now = time.time()
                    rate = win_steps * batch_size / max(now - win_t0, 1e-9)
                    mean_rate = run_steps * batch_size / max(now - run_t0, 1e-9)
                    left = (total_steps - step) * batch_size / max(mean_rate, 1e-9)
                    win_t0, win_steps = now, 0
                    loss_f, gnorm_f = float(loss), float(gnorm)
                    logging.info(
                        "epoch %d/%d step %d/%d loss %.4f |g| %.3g %.0f windows/s ETA %s",
                        epoch + 1, num_epochs, step, total_steps, loss_f, gnorm_f, rate,
                        _fmt_time(left),
                    )
                    writer.write(step, "train", {"loss": loss_f, "grad_norm": gnorm_f,
                                                 "lr": float(schedule(step)),
                                                 "windows_per_s": rate}, epoch=epoch)
            bad = _first_nonfinite(pending)
            if bad is not None:
                what = f"loss {bad[2]:g}, gradient norm {bad[3]:g}"
                raise _divergence(bad[0], bad[1], num_epochs, what, last_good, config)
            train_time = time.time() - ep_t0  # the steps (all finished: their losses are read)
            if stopped:
                logging.info("stop_after_steps=%d reached at step %d; stopping", stop_after,
                             step)
                epoch -= 1
                break
            losses_ep = np.asarray(jax.device_get(ep_losses), np.float64)
            train_loss = float(losses_ep.mean()) if len(losses_ep) else float("nan")
            val_loss = evaluate_loss(eval_step, params, other, x_val, y_val, eval_bs)
            if not math.isfinite(val_loss):
                raise _divergence(step, epoch, num_epochs, f"validation loss {val_loss:g}",
                                  last_good, config)
            ep_time = time.time() - ep_t0
            logging.info(
                "epoch %d/%d done: train_loss %.4f val_loss %.4f (%.1fs, %.0f windows/s)",
                epoch + 1, num_epochs, train_loss, val_loss, ep_time,
                steps_per_epoch * batch_size / max(ep_time, 1e-9),
            )
            writer.write(step, "epoch", {"train_loss": train_loss, "val_loss": val_loss,
                                         "epoch_time_s": ep_time, "train_time_s": train_time,
                                         "steps": steps_per_epoch}, epoch=epoch)
            history.append({"epoch": epoch, "step": step, "train_loss": train_loss,
                            "val_loss": val_loss})
            ckpt = checkpoint_tree(params, opt_state, stats, sigma, step, epoch, base_key)
            with wd.quiet_stderr_on_error(mngr.close):
                mngr.save(step, args=_save_args(ckpt), metrics={"val_loss": val_loss},
                          force=True)
                mngr.wait_until_finished()
            last_good = step
            if val_loss < best_val:
                best_val, best_epoch, since_best = val_loss, epoch, 0
            else:
                since_best += 1
            if patience > 0 and since_best >= patience:
                logging.info("early stopping after epoch %d/%d: no lower validation loss for %d "
                             "epochs (best %.4f at epoch %d)", epoch + 1, num_epochs, patience,
                             best_val, best_epoch + 1)
                early = True
                break
    finally:
        writer.close()
    best = mngr.best_step()
    mngr.close()
    return {
        "params": params[0] if seq_weights is not None else params,
        "sequence_biases": params[1] if seq_weights is not None else None,
        "step": step,
        "epoch": epoch,
        "history": history,
        "best_step": best,
        "stopped_early": stopped,
        "early_stopped": early,
        "sigma": sigma,
    }


def _save_args(tree):
    import orbax.checkpoint as ocp

    return ocp.args.StandardSave(tree)


def _fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"
