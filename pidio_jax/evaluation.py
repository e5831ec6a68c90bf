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
driving domains, ``plots/segment_errors.png`` (error against segment length).
"""

from __future__ import annotations

import json
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from absl import logging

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
    io = _io()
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
            io["write_kitti_poses"](path, poses)
            files.append(path)
        if domain == "driving":
            res, curve = _kitti(pred, gt)
            seg_curves[seq.name] = curve
        else:
            res = _oxiod(rel_pred, rel_gt)
        per_seq[seq.name] = res
        path = os.path.join(plot_dir, f"trajectory_{safe}.png")
        io["plot_trajectory"](path, pred, gt, f"{seq.name} ({mode})")
        files.append(path)
    if domain == "driving" and seg_curves:
        path = os.path.join(plot_dir, "segment_errors.png")
        io["plot_segment_errors"](path, seg_curves, f"{d.source} ({mode})")
        files.append(path)

    keys = DRIVING_METRICS if domain == "driving" else HANDHELD_METRICS
    average = {k: _nanmean([r[k] for r in per_seq.values()]) for k in keys}
    results = {"sequences": per_seq, "average": average, "domain": domain, "mode": mode,
               "source": d.source, "step": info["step"], "checkpoint": which}
    json_path = os.path.join(workdir, "results.json")
    md_path = os.path.join(workdir, "results.md")
    results["files"] = files + [json_path, md_path]
    io["write_results"](json_path, md_path, results)
    return results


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


# ------------------------------------------------------------------------------- file output


def _io() -> dict:
    """Writers from pidio_jax.evaluation_io when available, else the local fallbacks."""
    table = {
        "write_kitti_poses": _write_kitti_poses,
        "write_results": _write_results,
        "plot_trajectory": _plot_trajectory,
        "plot_segment_errors": _plot_segment_errors,
    }
    try:
        from pidio_jax import evaluation_io  # noqa: F401
    except ImportError:
        return table
    # Only the pose writer has a signature fixed by the KITTI format; the rest stay local until
    # the evaluation_io API is settled (see the report in the commit history).
    if hasattr(evaluation_io, "write_kitti_poses"):
        table["write_kitti_poses"] = evaluation_io.write_kitti_poses
    return table


def _write_kitti_poses(path: str, poses: np.ndarray) -> None:
    np.savetxt(path, np.asarray(poses)[:, :3, :4].reshape(-1, 12), fmt="%.9e")


def results_markdown(results: dict) -> str:
    """A one-model table: a row per test sequence and an average row."""
    keys = list(results["average"])
    head = "| sequence | " + " | ".join(METRIC_LABELS.get(k, k) for k in keys) + " |"
    lines = [f"# {results.get('source', '')} - {results.get('mode', '')} "
             f"(checkpoint {results.get('checkpoint', '')}, step {results.get('step', '')})", "",
             head, "|" + "---|" * (len(keys) + 1)]
    for name, r in results["sequences"].items():
        lines.append(f"| {name} | " + " | ".join(f"{r[k]:.4g}" for k in keys) + " |")
    lines.append("| **average** | " + " | ".join(f"{results['average'][k]:.4g}" for k in keys) + " |")
    return "\n".join(lines) + "\n"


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


def _write_results(json_path: str, md_path: str, results: dict) -> None:
    with open(json_path, "w") as f:
        json.dump(_json_safe(results), f, indent=2)
        f.write("\n")
    with open(md_path, "w") as f:
        f.write(results_markdown(results))


def _plot_trajectory(path: str, pred: np.ndarray, gt: np.ndarray, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(gt[:, 0, 3], gt[:, 1, 3], "k-", label="ground truth")
    ax.plot(pred[:, 0, 3], pred[:, 1, 3], "r-", label="predicted")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_segment_errors(path: str, curves: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    for name, curve in curves.items():
        if not curve:
            continue
        lengths = sorted(curve, key=float)
        a.plot([float(L) for L in lengths], [curve[L][0] for L in lengths], "o-", label=name)
        b.plot([float(L) for L in lengths], [curve[L][1] for L in lengths], "o-", label=name)
    a.set_xlabel("segment length (m)")
    a.set_ylabel("t_rel (%)")
    b.set_xlabel("segment length (m)")
    b.set_ylabel("r_rel (deg/m)")
    if any(curves.values()):
        a.legend(fontsize=7)
    else:
        a.text(0.5, 0.5, "no segment fits\n(sequences < 100 m)", ha="center",
               transform=a.transAxes)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
