"""Test-set evaluation of a trained workdir: ``evaluate(workdir) -> results``.

For each test sequence the model predicts the relative poses of consecutive non-overlapping
windows (stride = window = 200 samples), ``T_i = Exp(xi_i)``, which are chained into a 10 Hz
trajectory starting at the identity; the ground truth is the chain of the labels of the same
windows (that is ``T*_0^-1 T*_k``). Metrics:

- driving domains (synthetic_driving, kitti): :func:`pidio_jax.metrics.kitti_relative_error`
  (KITTI devkit t_rel in %, r_rel in deg/m);
- handheld domains (synthetic_handheld, oxiod): :func:`pidio_jax.metrics.oxiod_displacement_error`
  (per 200-sample window, |displacement error| / |true displacement|, averaged, in %).

Files written into ``workdir`` (``<seq>`` is the sequence name with ``/`` replaced by ``_``):
``trajectories/<seq>_pred.txt`` and ``trajectories/<seq>_gt.txt`` (KITTI pose format, 12
numbers a line), ``results.json`` (``{"sequences": {name: {metric: value}}, "average": {...}}``),
``results.md``, ``plots/trajectory_<seq>.png`` (top-down, predicted vs ground truth) and, for
driving domains, ``plots/segment_errors.png`` (error against segment length), all through
:mod:`pidio_jax.evaluation_io`; the run metadata (domain, mode, source, checkpoint, step), which
``results.json`` may not hold, goes to ``evaluation_meta.json`` and the title of ``results.md``.
"""

from __future__ import annotations

import json
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from absl import logging

from pidio_jax import evaluation_io
from pidio_jax import lie
from pidio_jax import metrics
from pidio_jax import training

DRIVING_METRICS = ("t_rel", "r_rel")
HANDHELD_METRICS = ("disp_err",)
METRIC_LABELS = {"t_rel": "t_rel (%)", "r_rel": "r_rel (deg/m)", "disp_err": "disp. err. (%)"}


def _domain(config) -> str:
    d = config.data
    if "domain" in d:
        return d.domain
    return "driving" if d.source in ("synthetic_driving", "kitti") else "handheld"


def make_predict_fn(model, batch_size: int = 256) -> Callable[[np.ndarray], np.ndarray]:
    """``predict(inputs (W, T, C)) -> relative poses (W, S, 4, 4)`` float64, jit-compiled."""
    from flax import nnx

    graphdef, state = nnx.split(model)

    @jax.jit
    def fwd(state, x):
        m = nnx.merge(graphdef, state)
        return lie.se3_exp(m(x, deterministic=True))

    def predict(x: np.ndarray) -> np.ndarray:
        out = [np.asarray(fwd(state, jnp.asarray(x[s : s + batch_size])), np.float64)
               for s in range(0, x.shape[0], batch_size)]
        return np.concatenate(out, 0)

    return predict


def _chain(rel: np.ndarray) -> np.ndarray:
    """(N, 4, 4) relative poses -> (N + 1, 4, 4) absolute poses starting at the identity."""
    return np.asarray(metrics.chain_relative_poses(rel), np.float64)


def evaluate(workdir: str, *, which: str | None = None) -> dict:
    """Evaluates the best (or ``which``) checkpoint of ``workdir`` on its test split.

    Args:
      workdir: a workdir written by :func:`pidio_jax.training.train_and_evaluate`.
      which: "best", "latest" or a step; default the config's ``eval_checkpoint`` ("best").

    Returns:
      ``{"sequences": {name: {metric: value}}, "average": {metric: value}, "domain": ...,
      "mode": ..., "step": ..., "files": [...]}``; also written to ``workdir/results.json``.
    """
    from pidio_jax import data

    config = training.load_config(workdir)
    which = which or config.get("eval_checkpoint", "best")
    model, info = training.load_model(workdir, which=which)
    predict = make_predict_fn(model, int(config.get("eval_batch_size", 256)))
    domain = _domain(config)
    mode = config.mode
    d = config.data
    tests = data.load_splits(d)["test"]
    if not tests:
        raise ValueError(f"data source {d.source!r} has an empty test split")

    traj_dir = os.path.join(workdir, "trajectories")
    plot_dir = os.path.join(workdir, "plots")
    os.makedirs(traj_dir, exist_ok=True)
    os.makedirs(plot_dir, exist_ok=True)
    per_seq, files, seg_curves = {}, [], {}
    for seq in tests:
        w = data.make_windows([seq], window=d.window, chunk=d.chunk, stride=d.window,
                              cache_dir=d.get("cache_dir", None) or None)
        if len(w) == 0:
            continue
        order = np.argsort(w.start)
        rel_pred = predict(np.asarray(w.inputs(mode))[order])  # (W, S, 4, 4)
        rel_gt = np.asarray(w.label_se3, np.float64)[order]
        pred = _chain(rel_pred.reshape(-1, 4, 4))
        gt = _chain(rel_gt.reshape(-1, 4, 4))
        safe = seq.name.replace("/", "_")
        for kind, poses in (("pred", pred), ("gt", gt)):
            path = os.path.join(traj_dir, f"{safe}_{kind}.txt")
            evaluation_io.write_kitti_poses(path, poses)
            files.append(path)
        if domain == "driving":
            res, curve = _kitti(pred, gt)
            seg_curves[seq.name] = curve
        else:
            res = _oxiod(rel_pred, rel_gt)
        per_seq[seq.name] = res
        path = os.path.join(plot_dir, f"trajectory_{safe}.png")
        evaluation_io.plot_trajectory(path, pred, gt, f"{seq.name} ({mode})")
        files.append(path)
    if domain == "driving" and seg_curves:
        path = os.path.join(plot_dir, "segment_errors.png")
        title = f"{d.source} ({mode})"
        if not any(seg_curves.values()):
            title += ": no segment fits (sequences < 100 m)"
        evaluation_io.plot_segment_errors(path, seg_curves, title)
        files.append(path)

    keys = DRIVING_METRICS if domain == "driving" else HANDHELD_METRICS
    average = {k: _nanmean([r[k] for r in per_seq.values()]) for k in keys}
    meta = {"domain": domain, "mode": mode, "source": d.source, "step": info["step"],
            "checkpoint": which}
    json_path, md_path = evaluation_io.write_results(
        workdir, {"sequences": per_seq, "average": average}, title=results_title(meta),
        labels=METRIC_LABELS)
    meta_path = os.path.join(workdir, META_FILE)
    with open(meta_path, "w") as f:
        json.dump(_json_safe(meta), f, indent=2)
        f.write("\n")
    return {"sequences": per_seq, "average": average, **meta,
            "files": files + [json_path, md_path, meta_path]}


META_FILE = "evaluation_meta.json"


def results_title(meta: dict) -> str:
    """Heading of results.md: source, mode, checkpoint and step."""
    return (f"{meta.get('source', '')} - {meta.get('mode', '')} "
            f"(checkpoint {meta.get('checkpoint', '')}, step {meta.get('step', '')})")


def results_markdown(results: dict) -> str:
    """The results.md table of an :func:`evaluate` result (a row per sequence, the average)."""
    return evaluation_io.format_results_markdown(
        {"sequences": results["sequences"], "average": results["average"]},
        title=results_title(results), labels=METRIC_LABELS)


# --------------------------------------------------------------------------------- metrics


def _nanmean(values) -> float:
    v = np.asarray(values, np.float64)
    return float(v[np.isfinite(v)].mean()) if np.isfinite(v).any() else float("nan")


def _kitti(pred: np.ndarray, gt: np.ndarray) -> tuple[dict, dict]:
    """KITTI devkit errors; NaN when the sequence is shorter than the shortest segment."""
    try:
        out = metrics.kitti_relative_error(pred, gt)
    except ValueError as e:
        if "no KITTI segment fits" not in str(e):
            raise
        logging.warning("%s", e)
        return {"t_rel": float("nan"), "r_rel": float("nan")}, {}
    curve = {float(k): (float(v[0]), float(v[1])) for k, v in out.get("per_length", {}).items()}
    return {"t_rel": float(out["t_rel"]), "r_rel": float(out["r_rel"])}, curve


def _oxiod(rel_pred: np.ndarray, rel_gt: np.ndarray) -> dict:
    """Mean over the sequence's windows of the normalised displacement error (%)."""
    err = np.asarray(metrics.oxiod_displacement_error(rel_pred, rel_gt), np.float64)
    ok = np.isfinite(err)
    return {"disp_err": float(err[ok].mean()) if ok.any() else float("nan")}


# ------------------------------------------------------------------------------------ helpers


def _json_safe(obj):
    """NaN/inf -> None (strict JSON), numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
