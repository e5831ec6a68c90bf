"""Training loop: ``train_and_evaluate(config, workdir)`` (flax-examples style).

What lands in ``workdir``:

- ``config.json``: the resolved config. Rerunning on a workdir whose config differs (outside the
  run-control fields in :data:`RUN_CONTROL_FIELDS`) raises :class:`ConfigMismatchError`, unless
  ``config.allow_config_change=True``, in which case the new config is saved and the old one is
  kept as ``config.<n>.json``.
- ``checkpoints/<step>/``: Orbax checkpoints of parameters, normalisation statistics, Σ, optimizer
  state, RNG key, epoch and step, written at the end of every epoch after the validation pass.
  The preservation policy keeps the latest checkpoint and the best one by validation loss.
- ``normalization.json``: the input/output statistics and Σ in readable form (also inside every
  checkpoint, where :func:`load_model` finds them).
- ``metrics.jsonl`` (one JSON object a line: step, epoch, split, values) and TensorBoard event
  files under ``tensorboard/`` (tensorboardX, no TensorFlow).

Reproducibility. The shuffling of epoch e is :func:`pidio_jax.data.batch_iterator` of (seed, e),
a pure function; the dropout key of global step s is ``fold_in(key(seed), s)``. A run killed at
any point restarts from its latest checkpoint (an epoch boundary) and recomputes the epochs after
it identically, so it ends with bitwise the same parameters as an uninterrupted run on the same
machine. ``config.stop_after_steps`` (> 0) stops a run early after that many global steps, as a
kill would (it is a run-control field, used by the tests).
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Iterator

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import orbax.checkpoint as ocp
from absl import logging
from flax import nnx

from pidio_jax import losses
from pidio_jax import models

#: Config fields that may change between a run and its resumption without an error.
RUN_CONTROL_FIELDS = (
    "num_epochs",
    "stop_after_steps",
    "log_every_steps",
    "allow_config_change",
)

CHECKPOINT_DIR = "checkpoints"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
NORM_FILE = "normalization.json"


class ConfigMismatchError(RuntimeError):
    """The workdir holds a run with a different config."""


# ----------------------------------------------------------------------------------- config I/O


def config_to_dict(config) -> dict:
    """Plain JSON-able dict of a ConfigDict (tuples become lists)."""
    if isinstance(config, ml_collections.ConfigDict):
        config = config.to_dict()
    return json.loads(json.dumps(config, default=_json_default))


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def _strip_run_control(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in RUN_CONTROL_FIELDS}


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: {a!r} -> {b!r}"]


def save_or_check_config(config, workdir: str) -> None:
    """Writes workdir/config.json, or checks it against an existing one (see module doc)."""
    path = os.path.join(workdir, CONFIG_FILE)
    new = config_to_dict(config)
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        diffs = _diff(_strip_run_control(old), _strip_run_control(new))
        if not diffs:
            if old != new:
                _write_json(path, new)
            return
        if not new.get("allow_config_change", False):
            raise ConfigMismatchError(
                f"{path} holds a different config; refusing to resume or overwrite. Differences "
                f"(old -> new): {'; '.join(diffs[:20])}. Use a new --workdir, or pass "
                "--config.allow_config_change=True to resume from the existing checkpoints with "
                "the new config (the old config is kept as config.<n>.json)."
            )
        n = 1
        while os.path.exists(os.path.join(workdir, f"config.{n}.json")):
            n += 1
        os.rename(path, os.path.join(workdir, f"config.{n}.json"))
        logging.warning("config changed (%s); old config kept as config.%d.json", diffs, n)
    _write_json(path, new)


def _write_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=_json_default)
        f.write("\n")
    os.replace(tmp, path)


def load_config(workdir: str) -> ml_collections.ConfigDict:
    """The resolved config saved by :func:`train_and_evaluate` in ``workdir``."""
    with open(os.path.join(workdir, CONFIG_FILE)) as f:
        return ml_collections.ConfigDict(json.load(f))


# ------------------------------------------------------------------------------------- writers


def _import_summary_writer():
    """tensorboardX.SummaryWriter, also where an installed but broken torch (a missing shared
    library raises OSError, which tensorboardX's optional ``import torch`` does not catch) would
    make the import fail: then torch is hidden while tensorboardX is imported (scalars need no
    torch) and the module table is restored afterwards."""
    import sys

    try:
        from tensorboardX import SummaryWriter

        return SummaryWriter
    except OSError as err:
        logging.warning("tensorboardX import failed (%s); retrying without torch", err)
    for name in [m for m in sys.modules if m == "tensorboardX" or m.startswith("tensorboardX.")]:
        del sys.modules[name]
    had = "torch" in sys.modules
    saved = sys.modules.get("torch")
    sys.modules["torch"] = None  # makes ``import torch`` raise ImportError
    try:
        from tensorboardX import SummaryWriter
    finally:
        if had:
            sys.modules["torch"] = saved
        else:
            del sys.modules["torch"]
    return SummaryWriter


class MetricWriter:
    """Scalars to metrics.jsonl and TensorBoard (tensorboardX)."""

    def __init__(self, workdir: str, resume_step: int):
        self.path = os.path.join(workdir, METRICS_FILE)
        # Drop lines written after the checkpoint we resume from (they will be recomputed).
        if os.path.exists(self.path):
            with open(self.path) as f:
                lines = [ln for ln in f if ln.strip()]
            keep = [ln for ln in lines if json.loads(ln).get("step", 0) <= resume_step]
            if len(keep) != len(lines):
                with open(self.path + ".tmp", "w") as f:
                    f.writelines(keep)
                os.replace(self.path + ".tmp", self.path)
        self._file = open(self.path, "a")
        try:
            SummaryWriter = _import_summary_writer()
            self._tb = SummaryWriter(os.path.join(workdir, "tensorboard"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            logging.warning("tensorboardX not installed; no TensorBoard events")
            self._tb = None

    def write(self, step: int, split: str, values: dict, **extra) -> None:
        record = {"step": int(step), "split": split, **extra}
        record.update({k: float(v) for k, v in values.items()})
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(f"{split}/{k}", float(v), int(step))

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


# ------------------------------------------------------------------------------------ the data


def load_windows(config) -> dict:
    """Windows of the train / val / test splits (``pidio_jax.data``), by the config's data block."""
    from pidio_jax import data

    d = config.data
    splits = data.load_splits(d)
    cache = d.get("cache_dir", None)
    out = {}
    for split, stride in (("train", d.stride_train), ("val", d.get("stride_val", d.stride_eval))):
        if not splits[split]:
            raise ValueError(f"the {split!r} split of data source {d.source!r} is empty")
        out[split] = data.make_windows(
            splits[split], window=d.window, chunk=d.chunk, stride=stride, cache_dir=cache
        )
    out["sequences"] = splits
    return out


def _subset(n: int, limit: int, seed: int) -> np.ndarray:
    """Deterministic subset of ``limit`` indices of range(n) (all when limit <= 0)."""
    if limit is None or limit <= 0 or limit >= n:
        return np.arange(n)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    return np.sort(rng.choice(n, size=limit, replace=False))


def normalization_stats(inputs: np.ndarray, label_log: np.ndarray) -> dict:
    """Per-channel mean/std of the inputs and per-component mean/std of the se(3) labels."""
    x = inputs.reshape(-1, inputs.shape[-1]).astype(np.float64)
    y = label_log.reshape(-1, 6).astype(np.float64)
    return {
        "input_mean": x.mean(0),
        "input_std": np.maximum(x.std(0), 1e-6),
        "output_mean": y.mean(0),
        "output_std": np.maximum(y.std(0), 1e-6),
    }


def regularized_covariance(sigma: np.ndarray, floor: float) -> np.ndarray:
    """Σ of the loss: the empirical label covariance with a per-block variance floor.

    The empirical covariance of synthetic (and KITTI) labels is close to singular: lateral and
    vertical translation and pitch/roll per 0.1 s step vary by 1e-4 m / 1e-4 rad while forward
    translation varies by ~0.5 m and yaw by ~1e-2 rad (condition number ~1e7). With Σ⁻¹ as is,
    the loss is dominated by components whose label variance is below what the IMU can resolve,
    and the forward distance and heading, which decide the trajectory error, get almost no
    weight. We add ``floor * tr(Σ_block) / 3`` to the diagonal of the translation block and of
    the rotation block (each block in its own unit), i.e. no component gets a variance below a
    fraction ``floor`` of its block's mean variance. ``floor = 0`` keeps Σ (plus a 1e-9 guard
    against exact singularity).
    """
    sigma = np.asarray(sigma, np.float64)
    reg = 1e-9 * np.trace(sigma) / 6 * np.eye(6)
    if floor > 0:
        d = np.zeros(6)
        d[:3] = floor * np.trace(sigma[:3, :3]) / 3
        d[3:] = floor * np.trace(sigma[3:, 3:]) / 3
        reg = reg + np.diag(d)
    return sigma + reg


# ------------------------------------------------------------------------------- optimisation


def make_optimizer(optim_cfg, total_steps: int) -> optax.GradientTransformation:
    """Adam with an optional schedule ("constant" | "cosine" | "exponential") and clipping."""
    lr = float(optim_cfg.lr)
    schedule = optim_cfg.get("schedule", "constant")
    warmup = int(optim_cfg.get("warmup_steps", 0))
    if schedule == "constant":
        sched = optax.constant_schedule(lr)
    elif schedule == "cosine":
        sched = optax.cosine_decay_schedule(lr, max(total_steps - warmup, 1), alpha=0.01)
    elif schedule == "exponential":
        sched = optax.exponential_decay(
            lr, transition_steps=max(total_steps - warmup, 1), decay_rate=optim_cfg.get("decay", 0.1)
        )
    else:
        raise ValueError(f"unknown schedule {schedule!r}")
    if warmup > 0:
        sched = optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), sched], [warmup])
    parts = []
    clip = float(optim_cfg.get("clip_norm", 0.0) or 0.0)
    if clip > 0:
        parts.append(optax.clip_by_global_norm(clip))
    parts.append(
        optax.adam(sched, b1=optim_cfg.get("b1", 0.9), b2=optim_cfg.get("b2", 0.999))
    )
    return optax.chain(*parts), sched


def make_steps(graphdef, sigma_inv, tx):
    """Jit-compiled ``train_step(params, other, opt_state, x, y, key)`` and ``eval_step``."""

    def loss_fn(params, other, x, y, key, deterministic):
        model = nnx.merge(graphdef, params, other)
        xi = model(x, deterministic=deterministic, rngs=key)
        return losses.geodesic_loss(xi, y, sigma_inv)

    @jax.jit
    def train_step(params, other, opt_state, x, y, key):
        loss, grads = jax.value_and_grad(loss_fn)(params, other, x, y, key, False)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return params, opt_state, loss, optax.tree.norm(grads)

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


# ------------------------------------------------------------------------------ checkpointing


def checkpoint_manager(workdir: str, *, read_only: bool = False) -> ocp.CheckpointManager:
    """Orbax manager of workdir/checkpoints: keeps the latest and the best (lowest val_loss)."""
    pp = ocp.checkpoint_managers
    options = ocp.CheckpointManagerOptions(
        best_fn=lambda m: m["val_loss"],
        best_mode="min",
        preservation_policy=pp.AnyPreservationPolicy(
            [
                pp.LatestN(n=1),
                pp.BestN(get_metric_fn=lambda m: m["val_loss"], reverse=True, n=1),
            ]
        ),
        read_only=read_only,
        create=not read_only,
    )
    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(workdir, CHECKPOINT_DIR)), options=options
    )


def _norm_tree(stats: dict, sigma: np.ndarray) -> dict:
    tree = {k: np.asarray(v, np.float32) for k, v in stats.items()}
    tree["sigma"] = np.asarray(sigma, np.float64)
    return tree


def build_model(config, *, mode: str | None = None) -> models.IONet:
    d = config.data
    return models.create_model(
        mode or config.mode, config.model, window=d.window, chunk=d.chunk, seed=config.seed
    )


def load_model(workdir: str, *, which: str = "best") -> tuple[models.IONet, dict]:
    """Model with parameters and normalisation from a checkpoint in ``workdir``.

    Args:
      workdir: a training workdir.
      which: "best" (lowest validation loss), "latest", or a step number as a string.

    Returns:
      (model, info) with info = {"step", "epoch", "sigma" (6, 6), "config"}.
    """
    config = load_config(workdir)
    model = build_model(config)
    _, params, other = nnx.split(model, nnx.Param, ...)
    mngr = checkpoint_manager(workdir, read_only=True)
    step = {"best": mngr.best_step, "latest": mngr.latest_step}.get(which, lambda: int(which))()
    if step is None:
        raise FileNotFoundError(f"no checkpoint in {os.path.join(workdir, CHECKPOINT_DIR)}")
    tx, _ = make_optimizer(config.optim, 1)
    stats = {k: np.asarray(other[k][...]) for k in _NORM_KEYS}
    target = _checkpoint_tree(params, tx.init(params), stats, np.eye(6), 0, 0, jax.random.key(0))
    restored = mngr.restore(step, args=ocp.args.StandardRestore(_abstract(target)))
    nnx.update(model, restored["params"])
    norm = restored["norm"]
    model.set_normalization(*(np.asarray(norm[k]) for k in _NORM_KEYS))
    meta = restored["meta"]
    mngr.close()
    return model, {
        "step": int(step),
        "epoch": int(np.asarray(meta["epoch"])),
        "sigma": np.asarray(norm["sigma"]),
        "config": config,
    }


_NORM_KEYS = ("input_mean", "input_std", "output_mean", "output_std")


def _checkpoint_tree(params, opt_state, stats, sigma, step, epoch, key) -> dict:
    """The pytree saved in every checkpoint."""
    return {
        "params": params,
        "opt_state": opt_state,
        "norm": _norm_tree(stats, sigma),
        "meta": {
            "step": np.asarray(step, np.int64),
            "epoch": np.asarray(epoch, np.int64),
            "rng": np.asarray(jax.random.key_data(key)),
        },
    }


def _abstract(tree):
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


# -------------------------------------------------------------------------------- the loop


def _batches(num: int, batch_size: int, seed: int, epoch: int) -> Iterator[np.ndarray]:
    from pidio_jax import data

    return data.batch_iterator(
        num, batch_size, seed=seed, epoch=epoch, shuffle=True, drop_remainder=True
    )


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> dict:
    """Trains the model of ``config`` in ``workdir`` (resuming from its latest checkpoint).

    Args:
      config: experiment config (see ``experiments/configs/common.py``): fields ``mode``,
        ``seed``, ``data`` (the ``pidio_jax.data.get_data_config`` block), ``model``, ``optim``,
        ``batch_size``, ``num_epochs``, ``eval_batch_size``, ``max_train_windows``,
        ``log_every_steps``, ``stop_after_steps``, ``allow_config_change``.
      workdir: output folder (created if needed).

    Returns:
      dict with ``params`` (the final ``nnx.State`` of parameters), ``step``, ``epoch``,
      ``history`` (per-epoch train/val losses of this invocation), ``best_step``,
      ``best_val_loss`` and ``stopped_early``.
    """
    from pidio_jax import data

    os.makedirs(workdir, exist_ok=True)
    _quiet_orbax()
    save_or_check_config(config, workdir)
    seed = int(config.seed)
    mode = config.mode

    # ---- data
    t0 = time.time()
    windows = load_windows(config)
    train_w, val_w = windows["train"], windows["val"]
    idx = _subset(train_w.raw.shape[0], config.get("max_train_windows", -1), seed)
    x_train = np.ascontiguousarray(train_w.inputs(mode)[idx], np.float32)
    y_train = np.ascontiguousarray(train_w.label_se3[idx], np.float32)
    label_log = np.asarray(train_w.label_log[idx])
    vidx = _subset(val_w.raw.shape[0], config.get("max_val_windows", -1), seed + 1)
    x_val = np.ascontiguousarray(val_w.inputs(mode)[vidx], np.float32)
    y_val = np.ascontiguousarray(val_w.label_se3[vidx], np.float32)
    n_train = x_train.shape[0]
    logging.info(
        "data %s: %d train windows, %d val windows, inputs %s (%.1fs)",
        config.data.source, n_train, x_val.shape[0], x_train.shape[1:], time.time() - t0,
    )

    stats = normalization_stats(x_train, label_log)
    sigma_emp = np.asarray(data.label_covariance(label_log), np.float64)
    sigma = regularized_covariance(sigma_emp, float(config.get("sigma_floor", 0.0) or 0.0))
    logging.info("label covariance eigenvalues %s; regularised (sigma_floor=%g) %s",
                 np.array2string(np.linalg.eigvalsh(sigma_emp), precision=3),
                 float(config.get("sigma_floor", 0.0) or 0.0),
                 np.array2string(np.linalg.eigvalsh(sigma), precision=3))
    sigma_inv = jnp.asarray(np.linalg.inv(sigma), jnp.float32)
    _write_json(
        os.path.join(workdir, NORM_FILE),
        {**{k: np.asarray(v).tolist() for k, v in stats.items()}, "sigma": sigma.tolist(),
         "mode": mode},
    )

    # ---- model, optimizer
    model = build_model(config)
    model.set_normalization(*(stats[k] for k in _NORM_KEYS))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    batch_size = min(int(config.batch_size), n_train)
    steps_per_epoch = n_train // batch_size
    num_epochs = int(config.num_epochs)
    total_steps = steps_per_epoch * num_epochs
    tx, schedule = make_optimizer(config.optim, total_steps)
    opt_state = tx.init(params)
    base_key = jax.random.key(seed)
    train_step, eval_step = make_steps(graphdef, sigma_inv, tx)

    # ---- resume
    mngr = checkpoint_manager(workdir)
    step, start_epoch = 0, 0
    latest = mngr.latest_step()
    ckpt_template = _checkpoint_tree(params, opt_state, stats, sigma, 0, 0, base_key)
    if latest is not None:
        restored = mngr.restore(latest, args=ocp.args.StandardRestore(_abstract(ckpt_template)))
        params, opt_state = restored["params"], restored["opt_state"]
        step = int(restored["meta"]["step"])
        start_epoch = int(restored["meta"]["epoch"]) + 1
        base_key = jax.random.wrap_key_data(jnp.asarray(restored["meta"]["rng"]))
        logging.info("resumed from checkpoint step %d (epoch %d done)", step, start_epoch)
    writer = MetricWriter(workdir, step)

    stop_after = int(config.get("stop_after_steps", -1) or -1)
    log_every = max(int(config.get("log_every_steps", 50)), 1)
    eval_bs = int(config.get("eval_batch_size", 256))
    history, stopped = [], False
    run_t0, run_steps = time.time(), 0
    win_t0, win_steps = time.time(), 0
    for epoch in range(start_epoch, num_epochs):
        ep_t0, ep_losses = time.time(), []
        for b, batch_idx in enumerate(_batches(n_train, batch_size, seed, epoch)):
            if stop_after > 0 and step >= stop_after:
                stopped = True
                break
            key = jax.random.fold_in(base_key, step)
            params, opt_state, loss, gnorm = train_step(
                params, other, opt_state, x_train[batch_idx], y_train[batch_idx], key
            )
            step += 1
            run_steps += 1
            win_steps += 1
            ep_losses.append(loss)
            if step % log_every == 0 or b == steps_per_epoch - 1:
                loss_f = float(loss)  # blocks: the timings below are of finished steps
                now = time.time()
                rate = win_steps * batch_size / max(now - win_t0, 1e-9)  # since the last log
                mean_rate = run_steps * batch_size / max(now - run_t0, 1e-9)
                left = (total_steps - step) * batch_size / max(mean_rate, 1e-9)
                win_t0, win_steps = now, 0
                logging.info(
                    "epoch %d/%d step %d/%d loss %.4f |g| %.3g %.0f windows/s ETA %s",
                    epoch + 1, num_epochs, step, total_steps, loss_f, float(gnorm), rate,
                    _fmt_time(left),
                )
                writer.write(step, "train", {"loss": loss_f, "grad_norm": float(gnorm),
                                             "lr": float(schedule(step)),
                                             "windows_per_s": rate}, epoch=epoch)
        if stopped:
            logging.info("stop_after_steps=%d reached at step %d; stopping", stop_after, step)
            break
        train_loss = float(np.mean([float(v) for v in ep_losses])) if ep_losses else float("nan")
        val_loss = evaluate_loss(eval_step, params, other, x_val, y_val, eval_bs)
        ep_time = time.time() - ep_t0
        logging.info(
            "epoch %d/%d done: train_loss %.4f val_loss %.4f (%.1fs, %.0f windows/s)",
            epoch + 1, num_epochs, train_loss, val_loss, ep_time,
            steps_per_epoch * batch_size / max(ep_time, 1e-9),
        )
        writer.write(step, "epoch", {"train_loss": train_loss, "val_loss": val_loss,
                                     "epoch_time_s": ep_time}, epoch=epoch)
        history.append({"epoch": epoch, "step": step, "train_loss": train_loss,
                        "val_loss": val_loss})
        ckpt = _checkpoint_tree(params, opt_state, stats, sigma, step, epoch, base_key)
        mngr.save(step, args=ocp.args.StandardSave(ckpt),
                  metrics={"val_loss": float(val_loss)}, force=True)
        mngr.wait_until_finished()
    writer.close()
    best = mngr.best_step()
    mngr.close()
    return {
        "params": params,
        "step": step,
        "epoch": epoch if num_epochs > start_epoch else start_epoch - 1,
        "history": history,
        "best_step": best,
        "stopped_early": stopped,
        "sigma": sigma,
    }


class _DropOrbaxInfo:
    """absl-handler filter: hides Orbax's per-save INFO chatter (warnings still pass)."""

    def filter(self, record) -> bool:
        return record.levelno > 20 or "orbax" not in record.pathname


def _quiet_orbax() -> None:
    logger = logging.get_absl_logger()
    if not any(isinstance(f, _DropOrbaxInfo) for f in logger.filters):
        logger.addFilter(_DropOrbaxInfo())


def _fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"
