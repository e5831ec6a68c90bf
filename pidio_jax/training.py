"""Training loop: ``train_and_evaluate(config, workdir)`` (flax-examples style).

The workdir's files and lock belong to :mod:`pidio_jax.workdir`, the checkpoint format to
:mod:`pidio_jax.checkpoint`, one step (:class:`pidio_jax.steps.TrainState`, ``train_step(state,
batch)``, the optimizer) to :mod:`pidio_jax.steps`, the arrays to :func:`pidio_jax.data.
training_arrays`. This module runs the loop: setup (:func:`_setup`), restore (:func:`_restore`),
the epochs (:func:`_train_epoch`), their evaluation (:func:`_evaluate_epoch`) and checkpoint
(:func:`_save`). An :class:`pidio_jax.steps.Extension` passed to :func:`train_and_evaluate` adds
its own trained state, loss terms and optimizer (the end-to-end PI-Net's calibration).

Order of a run, so that a failure before training leaves the workdir as it found it: the config
is validated; the workdir is locked (:class:`pidio_jax.workdir.WorkdirLock`: a busy workdir is
refused before any data loads) and an existing workdir's saved config is compared with the new
one; the data is loaded and the batch checked against the devices; the newest checkpoint that
restores is restored (damaged ones are skipped with a warning); only then is ``config.json``
written (atomically), and training starts. A workdir this run created is removed again when the
run fails before writing ``config.json``. After the last epoch the fixed Σ of the validation
residuals of the checkpoint ``config.eval_checkpoint`` names is stored in the workdir
(:func:`pidio_jax.uncertainty.store_after_training`).

Divergence. A non-finite loss or gradient stops the run with
:class:`pidio_jax.errors.DivergenceError` (step, epoch and what was non-finite), checked at
every logging step and at the end of each epoch, before its checkpoint: no checkpoint is written
after it. A non-finite validation loss stops the run the same way, so "best" is always chosen
among finite losses.

Reproducibility. The shuffling of epoch e is :func:`pidio_jax.data.batch_iterator` of (seed, e),
a pure function; the dropout key of global step s is ``fold_in(key(seed), s)``. A run killed at
any point restarts from its latest checkpoint (an epoch boundary) and recomputes the epochs after
it identically, so it ends with bitwise the same parameters as an uninterrupted run on the same
machine. ``config.stop_after_steps`` (> 0) stops a run after that many global steps, as a kill
would.

Early stopping. With ``config.early_stopping_patience`` = P > 0 the run ends after P epochs in a
row without a strictly lower validation loss; its state comes from the epoch records of
``metrics.jsonl`` up to the restored checkpoint (:func:`early_stopping_state`), so an interrupted
run stops at the same epoch as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from absl import logging
from flax import nnx

from pidio_jax import checkpoint as ckpt
from pidio_jax import data, distributed, fileio, hostmem, losses, models, schema, steps
from pidio_jax import uncertainty as unc
from pidio_jax import workdir as wd
from pidio_jax.data import manifest
from pidio_jax.errors import ConfigError, DivergenceError, WorkdirError
from pidio_jax.workdir import early_stopping_state


def _batches(num: int, batch_size: int, seed: int, epoch: int) -> Iterator[np.ndarray]:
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


def _divergence(step, epoch, num_epochs, what, last_good, config) -> DivergenceError:
    saved = (f"the last checkpoint (step {last_good}) is intact" if last_good is not None
             else "no checkpoint was written")
    return DivergenceError(
        f"training diverged at step {step} (epoch {epoch + 1}/{num_epochs}): {what}. Stopped "
        f"without saving; {saved}. Try a lower learning rate (optim.lr={config.optim.lr:g}) "
        "or gradient clipping (optim.clip_norm)."
    )


# -------------------------------------------------------------------------------- the loop


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str, *,
                       extension: steps.Extension | None = None,
                       accept_changed_data: bool = False) -> dict:
    """Trains the model of ``config`` in ``workdir`` (resuming from its newest good checkpoint).

    Args:
      config: experiment config (see ``experiments/configs/common.py``), checked by
        :func:`pidio_jax.schema.validate`.
      workdir: output folder (created and locked before the data loads; removed again when
        this run created it and fails before writing ``config.json``).
      extension: a :class:`pidio_jax.steps.Extension`, or None; the end-to-end PI-Net
        (``model.pi_layer``) needs ``pidio_jax.calibration.extension_for(config)``.
      accept_changed_data: resume although the data differs from the workdir's record of it
        (:mod:`pidio_jax.data.manifest`; kept in its ``accepted`` list); otherwise refused.

    A finished run (:func:`pidio_jax.checkpoint.finished_run`) returns at once, its data not
    loaded and nothing compiled (``history`` empty, no ``params``).

    Returns:
      dict with ``params`` (the final ``nnx.State`` of the model's parameters), ``step``,
      ``epoch`` (the last finished epoch, -1 if none), ``history`` (per-epoch train/val losses
      of this invocation), ``best_step`` (lowest finite validation loss), ``sigma`` (the loss
      Σ), ``stopped_by`` (``"stop_after_steps"``, ``"early_stopping"`` (now or in an earlier
      invocation) or None), and the extension's :meth:`pidio_jax.steps.Extension.results`.

    Raises:
      ConfigError, DataRootError, DataFormatError, WorkdirError (incl. ConfigMismatchError):
        user errors, raised before anything is written to the workdir.
      DivergenceError: a non-finite loss, gradient or validation loss.
    """
    ckpt.take_init_from_rate(config, workdir)  # fine-tuning: recordings at the source's rate
    load_state = data.new_load_state(config.data)  # what the resolve reads, the load takes
    measure_later = data.take_saved_rate(config.data, wd.saved_data_block(workdir))
    if not measure_later:  # a measured rate (recordings) before the check
        data.resolve(config.data, load_state)
    schema.validate(config)
    if bool(config.model.pi_layer) and extension is None:
        raise ConfigError("model.pi_layer=True (the end-to-end PI-Net) trains its calibration "
                          "through an extension: pass extension=pidio_jax.calibration."
                          "extension_for(config)")
    primary = distributed.is_primary()
    distributed.barrier("pidio_jax:start")  # every process sees the workdir as it was
    existed = os.path.isdir(workdir)
    lock = wd.WorkdirLock(workdir)
    if primary:  # a busy workdir is refused before any data loads
        if not existed:
            os.makedirs(workdir, exist_ok=True)
        try:
            lock.acquire()
        except BaseException:
            _remove_if_created(workdir, existed)
            raise
    try:
        if existed:
            wd.check_saved_config(workdir)  # the checks evaluate, predict and export make
            plan = wd.plan_config(config, workdir, allow_fresh=not wd.has_checkpoints(workdir))
        else:
            plan = wd.ConfigPlan(workdir, wd.config_to_dict(config), None, [])
        done = ckpt.finished_run(workdir, config) if existed and not plan.changed else None
        if done is not None and unc.stored_sigma(workdir, done["eval_step"]) is not None:
            logging.info("%s is finished (step %d, epoch %d/%d); nothing to do", workdir,
                         done["step"], done["epoch"] + 1, int(config.num_epochs))
            return done
        if measure_later:  # not finished: the files' own rate, as a fresh run measures it
            config.data.rate_hz = 0
            data.resolve(config.data, load_state)
            schema.validate(config)
            plan = wd.plan_config(config, workdir, allow_fresh=not wd.has_checkpoints(workdir))
        init = _init_from(config, workdir)
        t0 = time.time()
        arrays = data.training_arrays(config, load_state)
        load_state = None  # what the resolve read is released with the sequences
        plan.after.append(manifest.for_training(workdir, arrays["manifest"], resuming=existed and
                                                wd.has_checkpoints(workdir),
                                                accept=accept_changed_data))
        hostmem.release_free_memory()  # the float64 sequences, released by now
        logging.info("data %s: %d train windows, %d val windows, inputs %s (%.1fs)",
                     config.data.source, arrays["train_index"].size, arrays["val_index"].size,
                     arrays["train"].input_view(config.mode,
                                                pi_layer=bool(config.model.pi_layer)).shape[1:],
                     time.time() - t0)
        distributed.barrier("pidio_jax:workdir")
        out = _train(config, workdir, plan, arrays, extension, init)
        unc.store_after_training(workdir, config, arrays)  # every model's fixed Σ
        return out
    except Exception as e:
        if wd.is_disk_full(e):
            raise WorkdirError(wd.disk_full_message(e, workdir)) from None
        raise
    finally:
        if primary:
            lock.release()
            _remove_if_created(workdir, existed)


def _init_from(config, workdir: str) -> dict | None:
    """The checkpoint ``config.init_from`` names (:func:`pidio_jax.checkpoint.init_from`),
    loaded and checked against the model of ``config``; None without ``init_from`` or when
    ``workdir`` holds checkpoints (a resumed run continues from its own)."""
    spec = config.get("init_from", "")
    if not spec:
        return None
    if wd.has_checkpoints(workdir):
        logging.info("init_from=%s ignored: resuming from this workdir's own checkpoints", spec)
        return None
    return ckpt.init_from(spec, config, nnx.state(ckpt.build_model(config), nnx.Param))


def _remove_if_created(workdir: str, existed: bool) -> None:
    """Removes ``workdir`` when this run created it and wrote no ``config.json`` into it."""
    if not existed and not os.path.exists(os.path.join(workdir, wd.CONFIG_FILE)):
        shutil.rmtree(workdir, ignore_errors=True)


def _batch_size(config, n_train: int, n_dev: int) -> int:
    """The training batch (at most the windows), a multiple of the devices."""
    batch_size = min(int(config.batch_size), n_train)
    if batch_size % n_dev:
        raise ConfigError(f"batch_size={batch_size} is not a multiple of the {n_dev} devices "
                          "it is sharded over")
    return batch_size


@dataclasses.dataclass
class _Run:
    """One training invocation (set up by :func:`_setup`)."""

    config: ml_collections.ConfigDict
    state: steps.TrainState
    stats: dict
    sigma: np.ndarray
    mesh: jax.sharding.Mesh
    schedule: optax.Schedule
    steps: steps.Steps
    train: steps.Streams  # the training windows' streams, on the device(s)
    val: steps.Streams  # the validation windows' streams, on the device(s)
    n_train: int
    n_val: int
    batch_size: int
    steps_per_epoch: int
    step: int = 0
    start_epoch: int = 0
    last_good: int | None = None


def _setup(config, arrays: dict, ext: steps.Extension | None, init: dict | None = None) -> _Run:
    """Model, loss Σ, optimizer, steps, state and device arrays of a run (nothing written).

    ``init`` (:func:`pidio_jax.checkpoint.init_from`) holds the parameters the model starts
    from (and, with ``config.init_from_normalization="source"``, its normalisation); the
    optimizer state is fresh either way.
    """
    mode, pi_layer = config.mode, bool(config.model.pi_layer)
    n_train, n_val = arrays["train_index"].size, arrays["val_index"].size
    mesh = steps.make_mesh()
    batch_size = _batch_size(config, n_train, mesh.devices.size)
    # from the streams, each sample or chunk weighted by the training windows that hold it
    moments = data.training_statistics(arrays["train"], arrays["train_index"], mode)
    stats = {k: moments[k] for k in models.NORM_KEYS}
    if init is not None and config.get("init_from_normalization", "source") == "source":
        stats = {k: np.asarray(init["norm"][k], np.float32) for k in models.NORM_KEYS}
    sigma_emp = np.asarray(moments["label_covariance"], np.float64)
    floor = float(config.sigma_floor)
    sigma = losses.regularized_covariance(sigma_emp, floor)
    logging.debug("label covariance eigenvalues %s; regularised (sigma_floor=%g) %s",
                 np.array2string(np.linalg.eigvalsh(sigma_emp), precision=3), floor,
                 np.array2string(np.linalg.eigvalsh(sigma), precision=3))
    sigma_inv = jnp.asarray(np.linalg.inv(sigma), jnp.float32)

    model = ckpt.build_model(config)
    model.set_normalization(*(stats[k] for k in models.NORM_KEYS))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    if init is not None:
        nnx.replace_by_pure_dict(params, init["params"])
        logging.info("initialised from %s step %d (normalisation: %s); optimizer state fresh, "
                     "step 0", init["workdir"], init["step"],
                     config.get("init_from_normalization", "source"))
    own, window_extras, chunk_extras = {}, {}, {}
    if ext is not None:
        own, window_extras, chunk_extras = ext.setup(steps.SetupContext(
            config, graphdef, params, other, arrays, sigma, np.linalg.inv(sigma)))
    trained = {"model": params, **own}
    steps_per_epoch = n_train // batch_size
    tx, schedule = steps.make_optimizer(config.optim, steps_per_epoch * int(config.num_epochs))
    if ext is not None:
        tx = ext.optimizer(tx)
    repl = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    state = steps.TrainState(np.uint32(0), trained, tx.init(trained),
                             jax.random.key(int(config.seed)), other)
    # the streams live on the device(s) for the whole run (every process holds them); steps
    # gather their batch's windows by index, each device only its shard of the batch
    train = steps.make_streams(arrays["train"], arrays["train_index"], mode, pi_layer=pi_layer,
                               chunk_extras=chunk_extras, window_extras=window_extras)
    val = steps.make_streams(arrays["val"], arrays["val_index"], mode, pi_layer=pi_layer)
    train, val = jax.device_put((train, val), repl)
    layout = steps.layout_for(arrays["train"], mode, pi_layer=pi_layer)  # val's is the same
    # the step counter too: left on the host, the first step would compile once for it and
    # once more for the replicated counter that step returns
    state = state._replace(**dict(zip(("step", "params", "opt_state", "model_state"),
                                      jax.device_put((state.step, state.params, state.opt_state,
                                                      state.model_state), repl), strict=True)))
    return _Run(config, state, stats, sigma, mesh, schedule,
                steps.make_steps(graphdef, sigma_inv, tx, mesh, extension=ext, layout=layout,
                                 loss=config.get("loss", "geodesic"),
                                 nll_start_step=steps_per_epoch * int(
                                     config.get("nll_warmup_epochs", 0))),
                train, val, n_train, n_val, batch_size, steps_per_epoch)


def _checkpoint(run: _Run, epoch: int) -> dict:
    """The checkpoint tree of the run's state (:func:`pidio_jax.checkpoint.checkpoint_tree`):
    the model's parameters as ``params``, the extension's state under its own names."""
    s = run.state
    own = {k: v for k, v in s.params.items() if k != "model"}
    return ckpt.checkpoint_tree(s.params["model"], s.opt_state, run.stats, run.sigma, run.step,
                                epoch, s.rng, own)


def _restore(run: _Run, workdir: str, plan: wd.ConfigPlan) -> tuple[float, int, int]:
    """Restores the newest good checkpoint into ``run`` (damaged ones quarantined).

    Returns:
      the early-stopping state (best validation loss, its epoch, epochs since it).
    """
    repl = jax.sharding.NamedSharding(run.mesh, jax.sharding.PartitionSpec())
    try:
        restored_step, restored, damaged = ckpt.find_checkpoint(
            workdir, ckpt.abstract_tree(_checkpoint(run, 0), repl), validate=ckpt.check_finite)
    except WorkdirError as e:
        if plan.changed:
            raise WorkdirError(f"{e}. With the changed config ({'; '.join(plan.diffs[:5])}) the "
                               "saved checkpoints do not fit; config.json is unchanged") from None
        raise WorkdirError(f"{e}. Nothing was changed in {workdir}; inspect the checkpoints or "
                           "use a new --workdir") from None
    if distributed.is_primary():
        ckpt.quarantine(workdir, {**ckpt.damaged_metrics(workdir), **damaged})
    state = early_stopping_state(
        wd.read_metrics(os.path.join(workdir, wd.METRICS_FILE)) if restored is not None else [],
        int(restored["meta"]["step"]) if restored is not None else 0)
    run.last_good = restored_step
    if restored is not None:
        params = {k: restored["params"] if k == "model" else restored[k]
                  for k in run.state.params}
        params, opt_state = jax.device_put((params, restored["opt_state"]), repl)
        run.step = int(restored["meta"]["step"])
        run.start_epoch = int(restored["meta"]["epoch"]) + 1
        run.state = run.state._replace(
            step=jax.device_put(np.uint32(run.step), repl), params=params, opt_state=opt_state,
            rng=jax.random.wrap_key_data(jnp.asarray(restored["meta"]["rng"])))
        logging.info("resumed from checkpoint step %d (epoch %d done)", restored_step,
                     run.start_epoch)
    return state


def _train(config, workdir: str, plan: wd.ConfigPlan, arrays: dict, ext: steps.Extension | None,
           init: dict | None = None) -> dict:
    run = _setup(config, arrays, ext, init)
    best_val, best_epoch, since_best = _restore(run, workdir, plan)
    distributed.barrier("pidio_jax:restored")
    mngr = ckpt.checkpoint_manager(workdir)
    if distributed.is_primary():  # only process 0 writes the workdir's own files
        plan.commit()
        fileio.write_json(os.path.join(workdir, wd.NORM_FILE),
                      {**run.stats, "sigma": run.sigma, "mode": config.mode})
        writer = wd.MetricWriter(workdir, run.step, num_devices=run.mesh.devices.size,
                                 num_processes=jax.process_count())
    else:
        writer = wd.NullWriter()
    if jax.process_count() == 1:  # a key array cannot be put on other processes' devices
        run.state = run.state._replace(rng=jax.device_put(
            run.state.rng, jax.sharding.NamedSharding(run.mesh, jax.sharding.PartitionSpec())))
    patience = int(config.get("early_stopping_patience", 0))
    num_epochs = int(config.num_epochs)
    history, stopped_by = [], None
    if patience > 0 and since_best >= patience:
        stopped_by = "early_stopping"
        logging.info("stopped early before (no lower validation loss for %d epochs after epoch "
                     "%d); nothing to do", since_best, best_epoch + 1)
    clock = steps.Clock()
    epoch = run.start_epoch - 1
    try:
        for ep in range(run.start_epoch, num_epochs if stopped_by is None else run.start_epoch):
            ep_t0 = time.time()
            ep_losses = _train_epoch(run, ep, writer, clock)
            train_time = time.time() - ep_t0
            if ep_losses is None:
                logging.info("stop_after_steps=%d reached at step %d; stopping",
                             int(config.stop_after_steps), run.step)
                stopped_by = "stop_after_steps"
                break
            epoch = ep
            record = _evaluate_epoch(run, ep, ep_losses, ep_t0, train_time)
            writer.write(run.step, "epoch", {k: record[k] for k in (
                "train_loss", "val_loss", "epoch_time_s", "train_time_s", "steps")}, epoch=ep)
            history.append({k: record[k] for k in ("epoch", "step", "train_loss", "val_loss")})
            _save(run, mngr, ep, record["val_loss"])
            if record["val_loss"] < best_val:
                best_val, best_epoch, since_best = record["val_loss"], ep, 0
            else:
                since_best += 1
            if patience > 0 and since_best >= patience:
                logging.info("early stopping after epoch %d/%d: no lower validation loss for %d "
                             "epochs (best %.4f at epoch %d)", ep + 1, num_epochs, patience,
                             best_val, best_epoch + 1)
                stopped_by = "early_stopping"
                break
    finally:
        writer.close()
    best = mngr.best_step()
    mngr.close()
    return {
        "params": run.state.params["model"],
        **(ext.results(run.state.params) if ext is not None else {}),
        "step": run.step,
        "epoch": epoch,
        "history": history,
        "best_step": best,
        "stopped_by": stopped_by,
        "sigma": run.sigma,
    }


def _train_epoch(run: _Run, epoch: int, writer, clock: steps.Clock) -> list | None:
    """The training steps of ``epoch``; their losses, or None when ``stop_after_steps`` cut it.

    Raises:
      DivergenceError: a non-finite loss or gradient (checked at each logging step).
    """
    config = run.config
    num_epochs, total_steps = int(config.num_epochs), run.steps_per_epoch * int(config.num_epochs)
    stop_after, log_every = int(config.stop_after_steps), int(config.log_every_steps)
    idx_sharding = jax.sharding.NamedSharding(run.mesh, jax.sharding.PartitionSpec(None, "data"))
    epoch_idx = jax.device_put(
        np.stack(list(_batches(run.n_train, run.batch_size, int(config.seed), epoch))).astype(
            np.int32), idx_sharding)
    ep_losses, pending, stopped = [], [], False
    for b in range(run.steps_per_epoch):
        if stop_after > 0 and run.step >= stop_after:
            stopped = True
            break
        run.state, loss, gnorm = run.steps.train_step_at(run.state, run.train, epoch_idx,
                                                         np.int32(b))
        run.step += 1
        clock.tick()
        pending.append((run.step, epoch, loss, gnorm))
        ep_losses.append(loss)
        if run.step % log_every == 0 or b == run.steps_per_epoch - 1:
            _check_finite_steps(run, pending)  # blocks: the timings are of finished steps
            pending = []
            rate, mean_rate = clock.rates(run.batch_size)
            left = (total_steps - run.step) * run.batch_size / max(mean_rate, 1e-9)
            loss_f, gnorm_f = float(loss), float(gnorm)
            logging.info("epoch %d/%d step %d/%d loss %.4f |g| %.3g %.0f windows/s ETA %s",
                         epoch + 1, num_epochs, run.step, total_steps, loss_f, gnorm_f, rate,
                         steps.format_duration(left))
            writer.write(run.step, "train", {"loss": loss_f, "grad_norm": gnorm_f,
                                             "lr": float(run.schedule(run.step)),
                                             "windows_per_s": rate}, epoch=epoch)
    _check_finite_steps(run, pending)
    return None if stopped else ep_losses


def _check_finite_steps(run: _Run, pending: list) -> None:
    bad = _first_nonfinite(pending)
    if bad is not None:
        what = f"loss {bad[2]:g}, gradient norm {bad[3]:g}"
        raise _divergence(bad[0], bad[1], int(run.config.num_epochs), what, run.last_good,
                          run.config)


def _evaluate_epoch(run: _Run, epoch: int, ep_losses: list, ep_t0: float,
                    train_time: float) -> dict:
    """The epoch's record: mean train loss, validation loss and times (logged).

    Raises:
      DivergenceError: a non-finite validation loss.
    """
    num_epochs = int(run.config.num_epochs)
    losses_ep = np.asarray(jax.device_get(ep_losses), np.float64)
    train_loss = float(losses_ep.mean()) if len(losses_ep) else float("nan")
    val_loss = steps.evaluate_loss(run.steps.eval_step_at, run.state, run.val, run.n_val,
                                   int(run.config.eval_batch_size))
    if not math.isfinite(val_loss):
        raise _divergence(run.step, epoch, num_epochs, f"validation loss {val_loss:g}",
                          run.last_good, run.config)
    ep_time = time.time() - ep_t0
    logging.info("epoch %d/%d done: train_loss %.4f val_loss %.4f (%.1fs, %.0f windows/s)",
                 epoch + 1, num_epochs, train_loss, val_loss, ep_time,
                 run.steps_per_epoch * run.batch_size / max(ep_time, 1e-9))
    return {"epoch": epoch, "step": run.step, "train_loss": train_loss, "val_loss": val_loss,
            "epoch_time_s": ep_time, "train_time_s": train_time, "steps": run.steps_per_epoch}


def _save(run: _Run, mngr, epoch: int, val_loss: float) -> None:
    """Writes the epoch's checkpoint (synchronously)."""
    import orbax.checkpoint as ocp

    with wd.quiet_stderr_on_error(mngr.close):
        mngr.save(run.step, args=ocp.args.StandardSave(_checkpoint(run, epoch)),
                  metrics={"val_loss": val_loss}, force=True)
        mngr.wait_until_finished()
    run.last_good = run.step
