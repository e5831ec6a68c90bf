"""The checkpoint format: what a checkpoint holds, writing, reading, and the model it rebuilds.

A training workdir's ``checkpoints/<step>/`` are Orbax checkpoints, one per finished epoch,
of the tree :func:`checkpoint_tree` builds:

- ``params``: the model's parameters (an ``nnx.State`` of ``nnx.Param``);
- ``opt_state``: the optax state of the trained tree;
- ``norm``: the input/output normalisation (``models.NORM_KEYS``) and the loss Σ ``sigma``;
- ``meta``: ``step``, ``epoch`` (the finished epoch) and ``rng`` (the key data of the run's
  base key);
- the extra state a training extension checkpoints (for example the per-recording bias
  offsets of the learned calibration, ``sequence_biases``).

Checkpoints are portable across device and process counts: arrays are always restored with a
target tree whose shardings are those of the current devices (replicated over them), never
with the shardings recorded when they were written. A checkpoint that cannot be restored for
another reason is damaged: it is skipped with a warning and, when a run resumes, moved to
``damaged_checkpoints/`` (:func:`quarantine`).

``checkpoints/``, its step folders and ``damaged_checkpoints/`` are never followed as symbolic
links: a planted link there is refused with a :class:`pidio_jax.errors.WorkdirError` naming it
(:func:`checkpoint_dir`), so no step is written into, restored from or deleted in another
folder.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
from absl import logging

from pidio_jax import fileio, pretrained
from pidio_jax.errors import WorkdirError
from pidio_jax.workdir import (
    CHECKPOINT_DIR,
    DAMAGED_DIR,
    METRICS_FILE,
    _one_line,
    early_stopping_state,
    is_disk_full,
    load_valid_config,
    quiet_stderr_on_error,
    read_metrics,
    saved_data_block,
)

# ------------------------------------------------------------------------------ the format


def build_model(config):
    """The untrained model of ``config`` (parameters initialised from ``config.seed``)."""
    from pidio_jax import models

    d = config.data
    return models.create_model(config.mode, config.model, window=d.window, chunk=d.chunk,
                               seed=config.seed)


def checkpoint_tree(params, opt_state, stats, sigma, step, epoch, key, extra=None) -> dict:
    """The pytree saved in every checkpoint (see the module docstring).

    Args:
      params: the model's parameters.
      opt_state: the optimizer state.
      stats: normalisation statistics {name: array} (``models.NORM_KEYS``).
      sigma: (6, 6) the loss Σ.
      step, epoch: the global step and the finished epoch.
      key: the run's base PRNG key.
      extra: further entries {name: pytree} (a training extension's state).
    """
    norm = {k: np.asarray(v, np.float32) for k, v in stats.items()}
    norm["sigma"] = np.asarray(sigma, np.float64)
    return {
        **(extra or {}),
        "params": params,
        "opt_state": opt_state,
        "norm": norm,
        "meta": {
            "step": np.asarray(step, np.int64),
            "epoch": np.asarray(epoch, np.int64),
            "rng": np.asarray(jax.random.key_data(key)),
        },
    }


def replicated_sharding(devices=None) -> jax.sharding.NamedSharding:
    """Sharding that replicates an array over ``devices`` (default: all devices, all
    processes): how every restored array is placed."""
    mesh = jax.sharding.Mesh(np.asarray(devices if devices is not None else jax.devices()),
                             ("data",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def abstract_tree(tree, sharding: jax.sharding.Sharding | None = None):
    """The restore target of ``tree``: ``jax.ShapeDtypeStruct`` leaves; jax arrays get
    ``sharding`` (default :func:`replicated_sharding`), numpy leaves stay host arrays."""
    sharding = sharding if sharding is not None else replicated_sharding()

    def leaf(x):
        if isinstance(x, jax.Array):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
        return ocp.utils.to_shape_dtype_struct(x)

    return jax.tree.map(leaf, tree)


def _saved_target(path: str, sharding: jax.sharding.Sharding | None):
    """Restore target of the checkpoint at ``path`` from its own metadata: its jax arrays
    placed by ``sharding`` on the current devices (whatever devices wrote them)."""
    sharding = sharding if sharding is not None else replicated_sharding()
    # the item's own tree metadata (``<step>/default/_METADATA``), read by its handler: a
    # Checkpointer's ``metadata`` would also look for step metadata inside the item folder
    # (it is one level up, ``<step>/_CHECKPOINT_METADATA``) and warn that it does not exist
    handler = ocp.StandardCheckpointHandler()
    with quiet_stderr_on_error(handler.close):
        meta = handler.metadata(pathlib.Path(path))
    handler.close()
    meta = getattr(meta, "tree", meta)

    def leaf(m):
        shape, dtype = getattr(m, "shape", None), getattr(m, "dtype", None)
        if shape is None or dtype is None:
            return m
        if getattr(m, "sharding", None) is not None or "Array" in type(m).__name__:
            return jax.ShapeDtypeStruct(tuple(shape), dtype, sharding=sharding)
        return np.zeros(shape, dtype)

    return jax.tree.map(leaf, meta, is_leaf=lambda m: hasattr(m, "shape"))


def is_topology_mismatch(e: BaseException) -> bool:
    """Whether ``e`` says a checkpoint was written on other devices (not that it is damaged)."""
    text = str(e).lower()
    return "topology mismatch" in text or ("sharding" in text and "device" in text)


# ---------------------------------------------------------------------------- writing, reading


def _val_loss(metrics: dict) -> float:
    """Best-checkpoint key: a non-finite validation loss never wins."""
    v = float((metrics or {}).get("val_loss", math.inf))
    return v if math.isfinite(v) else math.inf



def checkpoint_dir(workdir: str) -> str:
    """``workdir/checkpoints``, checked not to be a symbolic link, nor any step folder in it.

    Raises:
      WorkdirError: naming the link.
    """
    folder = os.path.join(workdir, CHECKPOINT_DIR)
    fileio.refuse_symlink(folder)
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if name.isdigit():
                fileio.refuse_symlink(os.path.join(folder, name))
    return folder


def checkpoint_manager(workdir: str) -> ocp.CheckpointManager:
    """Orbax manager of workdir/checkpoints: keeps the latest two and the best (lowest finite
    val_loss). Saves are synchronous (each is waited for anyway, and errors surface at once)."""
    pp = ocp.checkpoint_managers
    options = ocp.CheckpointManagerOptions(
        best_fn=_val_loss,
        best_mode="min",
        preservation_policy=pp.AnyPreservationPolicy(
            [pp.LatestN(n=2), pp.BestN(get_metric_fn=_val_loss, reverse=True, n=1)]
        ),
        create=True,
        enable_async_checkpointing=False,
    )
    return ocp.CheckpointManager(os.path.abspath(checkpoint_dir(workdir)), options=options)



def checkpoint_steps(workdir: str) -> list[int]:
    """Steps of the checkpoints in ``workdir/checkpoints``, ascending (WorkdirError for a
    symbolic link there, :func:`checkpoint_dir`)."""
    folder = checkpoint_dir(workdir)
    if not os.path.isdir(folder):
        return []
    return sorted(int(n) for n in os.listdir(folder)
                  if n.isdigit() and os.path.isdir(os.path.join(folder, n)))



def step_metrics(workdir: str, step: int) -> dict:
    """The metrics saved with checkpoint ``step`` (``{"val_loss": ...}``); ValueError if damaged
    (a symbolic link there included: it is not followed)."""
    path = os.path.join(workdir, CHECKPOINT_DIR, str(step), "metrics", "metrics")
    try:
        with fileio.open_read(path) as f:
            d = json.loads(f.read().decode())
    except (OSError, ValueError, WorkdirError) as e:
        raise ValueError(f"metrics file {path}: {_one_line(e)}") from None
    if not isinstance(d, dict):
        raise ValueError(f"metrics file {path}: not an object")
    return d



def best_step(workdir: str) -> int | None:
    """Step of the lowest finite validation loss among the readable checkpoints."""
    scored = []
    for s in checkpoint_steps(workdir):
        try:
            v = _val_loss(step_metrics(workdir, s))
        except ValueError:
            continue
        if math.isfinite(v):
            scored.append((v, s))
    return min(scored)[1] if scored else None



def finished_run(workdir: str, config) -> dict | None:
    """What a rerun of a finished training returns, read from the files alone (no data, no
    model): ``{"step", "epoch", "best_step", "stopped_by", "history": [], "eval_step"}``
    (``eval_step`` the checkpoint ``config.eval_checkpoint`` names), or None when the run is
    not finished by ``config`` (fewer epochs than ``num_epochs`` and not stopped early by its
    ``early_stopping_patience``), or its latest checkpoint does not restore or has no readable
    metrics or no epoch record in ``metrics.jsonl`` (then the full resume decides: it sets a
    damaged checkpoint aside and trains from the one before)."""
    done = checkpoint_steps(workdir)
    if not done:
        return None
    last = done[-1]
    try:
        step_metrics(workdir, last)
        records = read_metrics(os.path.join(workdir, METRICS_FILE))
    except (ValueError, WorkdirError):
        return None
    epoch = next((int(r["epoch"]) for r in records if r.get("split") == "epoch"
                  and r.get("step") == last and "epoch" in r), None)
    if epoch is None:
        return None
    patience = int(config.get("early_stopping_patience", 0))
    stopped = patience > 0 and early_stopping_state(records, last)[2] >= patience
    if epoch + 1 < int(config.num_epochs) and not stopped:
        return None
    best, which = best_step(workdir), str(config.eval_checkpoint)
    eval_step = best if which == "best" else last if which == "latest" else int(which)
    if eval_step is None:
        return None
    try:  # the arrays alone, on the host: no model is built, nothing is compiled
        restore_step(workdir, last)
    except Exception:  # noqa: BLE001 - any failure to restore is a damaged checkpoint
        return None
    return {"step": last, "epoch": epoch, "best_step": best, "history": [],
            "stopped_by": "early_stopping" if stopped else None, "eval_step": eval_step}


def restore_step(workdir: str, step: int, target=None, *, sharding=None):
    """The tree saved at ``step``, its arrays on the current devices.

    Args:
      workdir: a training workdir.
      step: the checkpoint's step.
      target: abstract tree (:func:`abstract_tree`) to restore into; default: the saved tree's
        own structure, its jax arrays placed by ``sharding``.
      sharding: placement of the arrays without a ``target`` (default: replicated over all
        devices, :func:`replicated_sharding`).
    """
    path = os.path.abspath(os.path.join(workdir, CHECKPOINT_DIR, str(step), "default"))
    if target is None:
        target = _saved_target(path, sharding)
    ckptr = ocp.StandardCheckpointer()
    with quiet_stderr_on_error(ckptr.close):
        out = ckptr.restore(path, target)
    ckptr.close()
    return out



def find_checkpoint(
    workdir: str,
    target=None,
    *,
    step: int | None = None,
    prefer: int | None = None,
    validate: Callable[[Any], None] | None = None,
    skip: dict[int, str] | None = None,
) -> tuple[int | None, Any, dict[int, str]]:
    """Restores ``step``, or the newest checkpoint that restores and validates.

    Args:
      workdir: a training workdir.
      target: abstract pytree (shapes and dtypes) of the saved tree, or None (as saved).
      step: a step to restore (no fallback: a damaged one raises WorkdirError).
      prefer: a step to try first (e.g. the best one) before the newest-first fallback.
      validate: optional check of a restored tree; raising rejects it.
      skip: {step: reason} of checkpoints already known to be damaged (without ``step``): each
        is warned about as a failed one and not tried.

    Without ``step`` the steps are tried newest first (``prefer`` first of all), with a warning
    naming each step that fails and why; one whose metrics file is damaged fails too.

    Returns:
      (step, restored tree, {damaged step: reason}); (None, None, {...}) when there is no
      checkpoint at all.

    Raises:
      WorkdirError: ``step`` is missing or damaged, or checkpoints exist and none restores.
    """
    steps = sorted(checkpoint_steps(workdir), reverse=True)
    folder = os.path.join(workdir, CHECKPOINT_DIR)
    if step is not None:
        if step not in steps:
            raise WorkdirError(f"no checkpoint of step {step} in {folder} "
                               f"(steps: {sorted(steps)})")
        steps = [step]
    elif prefer is not None and prefer in steps:
        steps = [prefer] + [s for s in steps if s != prefer]
    bad: dict[int, str] = {}
    if step is None:
        for s, reason in sorted((skip or {}).items(), reverse=True):
            if s in steps:
                steps.remove(s)
                bad[s] = reason
                logging.warning("checkpoint step %d in %s cannot be restored (%s)", s, folder,
                                reason)
    for s in steps:
        try:
            step_metrics(workdir, s)
            restored = restore_step(workdir, s, target)
            if validate is not None:
                validate(restored)
        except Exception as e:  # any other failure to read is a damaged checkpoint
            if is_disk_full(e):
                raise
            if "tree structures do not match" in str(e):
                raise WorkdirError(
                    f"checkpoint step {s} in {folder} holds another tree than this run saves "
                    "(a checkpoint of an older layout, or of another model); it is not damaged. "
                    "evaluate, predict and init_from read it; to train on from it, use a new "
                    f"--workdir with --config.init_from={workdir}:{s}") from None
            if is_topology_mismatch(e):
                raise WorkdirError(f"checkpoint step {s} in {folder} does not fit the "
                                   f"{jax.device_count()} devices of this run "
                                   f"({_one_line(e)}); it is not damaged") from None
            bad[s] = _one_line(e)
            logging.warning("checkpoint step %d in %s cannot be restored (%s)", s, folder, bad[s])
            continue
        if bad:
            logging.warning("using checkpoint step %d instead", s)
        return s, restored, bad
    if not steps and not bad:
        return None, None, bad
    raise WorkdirError(f"no checkpoint in {folder} restores: "
                       + "; ".join(f"step {s}: {r}" for s, r in bad.items()))



def damaged_metrics(workdir: str) -> dict[int, str]:
    """{step: reason} of the checkpoints whose metrics file cannot be read."""
    out = {}
    for s in checkpoint_steps(workdir):
        try:
            step_metrics(workdir, s)
        except ValueError as e:
            out[s] = str(e)
    return out



def quarantine(workdir: str, damaged: dict[int, str]) -> None:
    """Moves damaged checkpoints to ``workdir/damaged_checkpoints/<step>`` (kept, not deleted),
    so that Orbax never reads them and a new save of that step does not collide.

    Raises:
      WorkdirError: ``damaged_checkpoints`` is a symbolic link or not a folder.
    """
    for s, reason in sorted(damaged.items()):
        src = os.path.join(workdir, CHECKPOINT_DIR, str(s))
        if not os.path.isdir(src):
            continue
        dst_dir = fileio.ensure_dir(os.path.join(workdir, DAMAGED_DIR))
        dst = os.path.join(dst_dir, str(s))
        n = 1
        while os.path.lexists(dst):
            dst = os.path.join(dst_dir, f"{s}.{n}")
            n += 1
        os.replace(src, dst)
        logging.warning("moved the damaged checkpoint step %d to %s (%s)", s, dst, reason)



# ---------------------------------------------------------------------------------- the model


def load_model(workdir: str, *, which: str | int = "best"):
    """Model with parameters and normalisation from a checkpoint in ``workdir``.

    Args:
      workdir: a training workdir.
      which: "best" (lowest validation loss; falls back to the newest checkpoint that restores
        when the best one is damaged, or when a checkpoint's metrics are damaged so that it may
        have been the best, with a warning naming it and the step used), "latest" (the newest
        that restores), or a step number (that step only).

    Returns:
      (model, info) with info = {"step", "epoch", "sigma" (6, 6), "norm" (the normalisation
      statistics {name: array}, ``models.NORM_KEYS``), "config"}.

    Raises:
      WorkdirError: no config, no checkpoint, the asked step is missing or damaged, or no
        checkpoint restores.
      ConfigError: ``config.json`` breaks the schema (:func:`pidio_jax.workdir.
        load_valid_config`), naming the file and the field.
    """
    from flax import nnx

    from pidio_jax import models

    config = load_valid_config(workdir)
    model = build_model(config)
    params = nnx.state(model, nnx.Param)
    expected = _tree_shapes(nnx.to_pure_dict(params))

    def validate(tree):
        got = _tree_shapes(_unwrap_values(tree["params"]))
        if got != expected:
            raise ValueError("parameter shapes differ from the model of config.json")
        check_finite(tree)

    if which == "best":
        # a checkpoint whose metrics are damaged may have been the best: it is named, as a
        # failed restore is, and the step used instead is said
        step, restored, _ = find_checkpoint(workdir, prefer=best_step(workdir),
                                            validate=validate, skip=damaged_metrics(workdir))
    elif which == "latest":
        step, restored, _ = find_checkpoint(workdir, validate=validate)
    elif str(which).isdigit():
        step, restored, _ = find_checkpoint(workdir, step=int(which), validate=validate)
    else:
        raise WorkdirError(f"checkpoint {which!r}: expected 'best', 'latest' or a step number")
    if restored is None:
        raise WorkdirError(f"no checkpoint in {os.path.join(workdir, CHECKPOINT_DIR)}: train "
                           "into this workdir first")
    nnx.replace_by_pure_dict(params, jax.tree.map(np.asarray, _unwrap_values(restored["params"])))
    nnx.update(model, params)
    norm = restored["norm"]
    model.set_normalization(*(np.asarray(norm[k]) for k in models.NORM_KEYS))
    return model, {
        "step": int(step),
        "epoch": int(np.asarray(restored["meta"]["epoch"])),
        "sigma": np.asarray(norm["sigma"]),
        "norm": {k: np.asarray(norm[k]) for k in models.NORM_KEYS},
        "config": config,
    }


# ------------------------------------------------------------------- starting from a checkpoint

#: The covariance head's parameters (``model.uncertainty="diagonal"``): a source without them
#: initialises every other parameter, :func:`init_from`.
HEAD = "log_sigma"


def parse_init_from(spec: str) -> tuple[str, str]:
    """``"W"`` or ``"W:best|latest|N"`` (``config.init_from``) -> (workdir, which)."""
    path, sep, which = spec.rpartition(":")
    if sep and path and (which in ("best", "latest") or which.isdigit()):
        return path, which
    return spec, "best"


def take_init_from_rate(config, workdir: str) -> None:
    """Fine-tuning at the source model's rate: for ``config.init_from`` and a data block whose
    ``data.resample_hz`` is 0 (the recordings source), sets it to the rate the source model
    was trained at (its saved ``data.rate_hz``), so that recordings at another rate are
    resampled to it when they load (one log line says so); a ``workdir`` that already holds
    a run keeps the value it saved. Nothing otherwise (no ``init_from``, a data block without
    the field, or a value set by the user: -1 never resamples).

    Raises:
      WorkdirError: the source is not a workdir with a valid config.
    """
    spec = config.get("init_from", "")
    if not spec or "resample_hz" not in config.data or int(config.data.resample_hz) != 0:
        return
    saved = saved_data_block(workdir) or {}
    if int(saved.get("resample_hz", 0) or 0) > 0:
        config.data.resample_hz = int(saved["resample_hz"])
        return
    source = pretrained.resolve(parse_init_from(spec)[0])
    try:
        rate = int(load_valid_config(source).data.rate_hz)
    except WorkdirError as e:
        raise WorkdirError(f"config.init_from={spec!r}: {e}") from None
    config.data.resample_hz = rate
    logging.info("config.init_from=%s: a model at %d Hz; recordings at another rate are "
                 "resampled to it (data.resample_hz=%d; -1: never)", spec, rate, rate)


def init_from(spec: str, config, params) -> dict:
    """The parameters and normalisation of another workdir's checkpoint, for a new run.

    Args:
      spec: ``config.init_from``: a workdir ``W``, optionally ``W:best``, ``W:latest`` or
        ``W:<step>`` (default best); ``W`` may be ``pretrained:NAME``, a model shipped in the
        package (:func:`pidio_jax.pretrained.resolve`).
      config: the new run's config (its ``model`` fields name a shape mismatch's cause).
      params: the new model's parameters (``nnx.State``); their shapes are read, and the
        values of a covariance head the source lacks.

    Returns:
      a dict: ``"params"`` (a pure dict of the source's parameters, numpy, in the new
      model's structure), ``"norm"`` (``{name: array}``, :data:`pidio_jax.models.NORM_KEYS`),
      ``"workdir"`` and ``"step"``.

    Raises:
      WorkdirError: the source is not a training workdir, or its checkpoint does not restore.
      ConfigError: a parameter is missing or has another shape in the source (the first one
        is named, with the model fields that differ); the covariance head (:data:`HEAD`) may
        be missing from the source as a whole, and then keeps the values in ``params``.
    """
    from flax import nnx

    from pidio_jax.errors import ConfigError

    source, which = parse_init_from(spec)
    try:
        source = pretrained.resolve(source)
        model, info = load_model(source, which=which)
    except WorkdirError as e:
        raise WorkdirError(f"config.init_from={spec!r}: {e}") from None
    src_rate, rate = int(info["config"].data.rate_hz), int(config.data.rate_hz)
    if src_rate != rate:  # a PI-Net's steps are 0.1 s at any rate; an IO-Net's samples are not
        logging.warning("config.init_from=%s: the source model was trained at %d Hz, this run's "
                        "data are at %d Hz and not resampled to it%s", spec, src_rate, rate,
                        " (data.resample_hz=-1)" if "resample_hz" in config.data else "")
    source_params = nnx.to_pure_dict(nnx.state(model, nnx.Param))
    got = _path_shapes(source_params)
    want = _path_shapes(nnx.to_pure_dict(params))
    # a source without the covariance head fine-tunes into a model with it: the head keeps
    # the new model's initialisation
    fresh = {p for p in want if p.split("/")[0] == HEAD and not any(
        g.split("/")[0] == HEAD for g in got)}
    for path, shape in want.items():
        if path in fresh:
            continue
        if got.get(path) != shape:
            src = "missing" if path not in got else f"shape {got[path]}"
            fields = _model_diffs(info["config"].model.to_dict(), config.model.to_dict())
            raise ConfigError(
                f"config.init_from={spec!r}: parameter {path} is {src} in the source (step "
                f"{info['step']}) but has shape {shape} in this model"
                + (f" (model fields differ: {'; '.join(fields)})" if fields else ""))
    extra = sorted(set(got) - set(want))
    if extra:
        raise ConfigError(f"config.init_from={spec!r}: parameter {extra[0]} of the source (step "
                          f"{info['step']}) is not in this model")
    if fresh:
        source_params[HEAD] = nnx.to_pure_dict(params)[HEAD]
        logging.info("config.init_from=%s: the source has no covariance head; the head (%s) "
                     "starts from its initialisation", spec, ", ".join(sorted(fresh)))
    return {"params": jax.tree.map(np.asarray, source_params),
            "norm": info["norm"], "workdir": source, "step": info["step"]}


def _path_shapes(tree) -> dict[str, tuple]:
    """{"a/b/c": shape} of the leaves of a nested dict, in its order."""
    return {"/".join(str(getattr(k, "key", k)) for k in path): tuple(np.shape(x))
            for path, x in jax.tree_util.tree_leaves_with_path(tree)}


def _model_diffs(a: dict, b: dict) -> list[str]:
    return [f"model.{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]



def _unwrap_values(tree):
    """A saved ``nnx.State`` as a pure dict: ``{"kernel": {"value": x}}`` -> ``{"kernel": x}``."""
    if isinstance(tree, dict):
        if set(tree) == {"value"}:
            return tree["value"]
        return {k: _unwrap_values(v) for k, v in tree.items()}
    return tree



def check_finite(tree) -> None:
    """Raises ValueError naming up to three floating leaves of ``tree`` with NaN or inf (a
    restored checkpoint that holds them is rejected like a damaged one)."""
    bad = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(tree)
           if np.issubdtype(np.asarray(x).dtype, np.floating) and not np.isfinite(x).all()]
    if bad:
        raise ValueError(f"non-finite values in {', '.join(bad[:3])}")



def _tree_shapes(tree) -> dict:
    """{path: shape} of a nested dict of arrays (keys as strings)."""
    if isinstance(tree, dict):
        return {f"{k}/{p}": s for k, v in tree.items() for p, s in _tree_shapes(v).items()}
    return {"": tuple(np.shape(tree))}
