"""Test-set evaluation of a trained workdir: ``evaluate(workdir) -> results``.

For each test sequence the model predicts the relative poses of consecutive non-overlapping
windows (stride = window = 200 samples), ``T_i = Exp(xi_i)``, which are chained into a 10 Hz
trajectory starting at the identity; the ground truth is the chain of the labels of the same
windows (that is ``T*_0^-1 T*_k``). Metrics:

- driving domains (synthetic_driving, kitti): :func:`pidio_jax.metrics.kitti_relative_error`
  (KITTI devkit t_rel in %, r_rel in deg/m);
- handheld domains (synthetic_handheld, oxiod): :func:`pidio_jax.metrics.oxiod_displacement_error`
  (per 200-sample window, |displacement error| / |true displacement|, averaged, in %);
- both: the trajectory errors :func:`pidio_jax.metrics.ate` (``ate``, m, after rigid
  alignment) and :func:`pidio_jax.metrics.rte_time` (``rte_60s``, m, RoNIN's RTE over 60 s),
  and for driving :func:`pidio_jax.metrics.rte_distance` (``rte_100m``, m over 100 m driven).
  Handheld domains have the same chained 10 Hz trajectories as driving (their paper metric
  uses only the per-window displacements), so ATE and RTE are computed on those. A sequence
  shorter than a horizon has NaN there (``null`` in results.json, "n/a" in results.md) and is
  left out of that average.

- every model: the calibration of the covariance of its steps (the covariance head's
  prediction, or the fixed Σ of its validation residuals, :mod:`pidio_jax.uncertainty`), the
  mean NEES of the test steps and the per-component share of residuals within 1, 2 and 3 σ
  (``results.json``'s ``"uncertainty"``, :func:`pidio_jax.uncertainty.calibration_report`).

Each trajectory pose k is at the time of its sample, ``seq.t[start + k * chunk]`` (s). The
KITTI files start at the identity (the devkit's convention); the TUM files hold the same
trajectories moved rigidly onto the true pose of the first sample, ``T*_0 T_k``, i.e. in the
sequence's world frame (z up), so their x-y plane is horizontal for every domain (a phone's
first body frame is not level) and their timestamps are the sequence's. ATE and RTE are
invariant to that common rigid motion.

Files written into ``workdir`` (``<seq>`` is the sequence name with ``/`` replaced by ``_``):
``trajectories/<seq>_pred.txt`` and ``trajectories/<seq>_gt.txt`` (KITTI pose format, 12
numbers a line), ``trajectories/<seq>_pred.tum`` and ``<seq>_gt.tum`` (TUM format with the
timestamps, ``timestamp tx ty tz qx qy qz qw``, for ``evo_ape tum``), ``results.json``
(``{"sequences": {name: {metric: value}}, "average": {...}}``),
``results.md`` (the table, each metric's definition under it, :data:`METRIC_DEFINITIONS`),
``plots/trajectory_<seq>.png`` (top-down, the prediction rigidly aligned to the ground truth as
the ATE aligns it, the ATE in its legend) and, for driving domains,
``plots/segment_errors.png`` (error against segment length), and ``plots/calibration.png``
(the observed against the expected coverage of the steps' Σ), all through
:mod:`pidio_jax.evaluation_io`; the run metadata (domain, mode, source, checkpoint, step), which
``results.json`` may not hold, goes to ``evaluation_meta.json`` and the title of ``results.md``.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

from pidio_jax import calibration as calib
from pidio_jax import checkpoint as ckpt
from pidio_jax import distributed, evaluation_io, fileio, lie, metrics
from pidio_jax import uncertainty as unc
from pidio_jax import workdir as wd
from pidio_jax.errors import ConfigError

#: Trajectory errors of every domain (metres); ``rte_100m`` is for driving only.
TRAJECTORY_METRICS = ("ate", "rte_60s", "rte_100m")
DRIVING_METRICS = ("t_rel", "r_rel", "ate", "rte_60s", "rte_100m")
HANDHELD_METRICS = ("disp_err", "ate", "rte_60s")
#: What each metric is, printed under every table of them (results.md, the evaluate command).
METRIC_DEFINITIONS = {
    "t_rel": "KITTI devkit translation error: end-position error of every segment of 100, 200, "
             "..., 800 m of the true path (a start every 10 poses) over its length, averaged, %",
    "r_rel": "KITTI devkit rotation error of the same segments over their length, deg/m",
    "disp_err": "displacement error: |predicted - true displacement| over |true displacement| "
                "of each non-overlapping window (2 s), averaged over the windows that move "
                f"at least {metrics.OXIOD_MIN_LENGTH:g} m, %",
    "ate": "absolute trajectory error: RMSE of the positions after the rigid alignment (SE(3) "
           "Umeyama, no scale) of the whole prediction to the truth, m; the trajectory plots "
           "show that alignment",
    "rte_60s": f"relative trajectory error over {metrics.RTE_DELTA_S:g} s: RMSE over every "
               "start of the position error after that time, the prediction's start pose set "
               "to the truth's, m",
    "rte_100m": f"relative trajectory error over {metrics.RTE_DELTA_M:g} m of the true path, as "
                "the RTE over time, m",
}
METRIC_LABELS = {"t_rel": "t_rel (%)", "r_rel": "r_rel (deg/m)", "disp_err": "disp. err. (%)",
                 "ate": "ATE (m)", "rte_60s": "RTE 60 s (m)", "rte_100m": "RTE 100 m (m)"}


def make_predict_fn(model, batch_size: int = 256, *, log_sigma: bool = False
                    ) -> Callable[[np.ndarray], np.ndarray]:
    """``predict(inputs (W, T, C)) -> relative poses (W, S, 4, 4)`` float64, jit-compiled, in
    batches of ``batch_size`` windows; ``inputs`` is an array or a lazy one that gathers the
    windows a batch slices (:meth:`pidio_jax.data.Windows.input_view`). With ``log_sigma`` (a
    model with the covariance head) ``predict`` returns the pair (poses, log σ (W, S, 6))."""
    from flax import nnx

    graphdef, state = nnx.split(model)

    @jax.jit
    def fwd(state, x):
        m = nnx.merge(graphdef, state)
        if log_sigma:
            xi, ls = m(x, deterministic=True, log_sigma=True)
            return lie.se3_exp(xi), ls
        return lie.se3_exp(m(x, deterministic=True))

    def predict(x: np.ndarray) -> np.ndarray:
        # every call has the shape of a full batch (the last one zero-padded): one compilation
        # for all sequences, whatever their number of windows
        n, out = x.shape[0], []
        for s in range(0, n, batch_size):
            xb = np.asarray(x[s : s + batch_size])
            pad = batch_size - xb.shape[0]
            if pad:
                xb = np.concatenate([xb, np.zeros((pad, *xb.shape[1:]), xb.dtype)])
            res = jax.tree.map(lambda a, k=batch_size - pad: np.asarray(a, np.float64)[:k],
                               fwd(state, jnp.asarray(xb)))
            out.append(res)
        if log_sigma:
            return tuple(np.concatenate([o[i] for o in out], 0) for i in range(2))
        return np.concatenate(out, 0)

    return predict


def evaluate(workdir: str, *, which: str | None = None, write: bool | None = None,
             accept_changed_data: bool = False) -> dict:
    """Evaluates the best (or ``which``) checkpoint of ``workdir`` on its test split.

    Args:
      workdir: a workdir written by :func:`pidio_jax.training.train_and_evaluate`.
      which: "best", "latest" or a step; default the config's ``eval_checkpoint`` ("best").
        A damaged best/latest checkpoint falls back to the newest one that restores (with a
        warning); an explicit step is used as is.
      write: write the evaluation files; default only in the primary process of a
        multi-process run (every process must call this: the checkpoint restore is collective).

    The data are cached in the current environment's cache folder
    (:func:`pidio_jax.fileio.environment_cache_dir`), whatever ``config.json`` records.

    The data are checked first against the workdir's record of what it trained on
    (:func:`pidio_jax.data.manifest.check`): a recording that changed, vanished or moved
    between splits raises :class:`pidio_jax.errors.DataChangedError` before anything is
    written; with ``accept_changed_data`` the differences are logged and kept in the results
    as ``"data_changed"`` (a list of phrases; results.json and a line of results.md).

    Returns:
      ``{"sequences": {name: {metric: value}}, "average": {metric: value}, "domain": ...,``
      ``"mode": ..., "step": ..., "files": [...]}`` and, for an end-to-end PI-Net, the learned
      ``"calibration"`` (:func:`pidio_jax.calibration.calibration_report`); also written to
      ``workdir/results.json``.
    """
    from pidio_jax import data
    from pidio_jax.data import manifest

    config = wd.load_valid_config(workdir)
    # where data is cached is the current environment's choice, not the saved config's
    config.data.cache_dir = fileio.environment_cache_dir()
    write = distributed.is_primary() if write is None else bool(write)
    which = str(which or config.eval_checkpoint)
    model, info = ckpt.load_model(workdir, which=which)
    splits = data.load_splits(config.data)  # checked before anything is written
    changed = manifest.check(workdir, manifest.describe(splits, config.data),
                             accept=accept_changed_data, record=write)
    head = model.uncertainty == "diagonal"
    predict = make_predict_fn(model, int(config.eval_batch_size), log_sigma=head)
    mode = config.mode
    covariance = {"source": "head"} if head else {
        "source": "fixed", "step": info["step"],
        "sigma": unc.fixed_sigma(workdir, model, info["step"], config, write=write)}
    calibration = None
    if model.pi_layer:  # the train split holds the planted device
        calibration = calib.calibration_report(model.pi, config, train=splits["train"])
    return evaluate_predictor(
        lambda w: predict(w.input_view(mode, pi_layer=model.pi_layer)), config, workdir,
        checkpoint=which, step=info["step"], write=write, calibration=calibration,
        splits=splits, covariance=covariance, data_changed=changed)


def evaluate_predictor(
    predict: Callable, config, out_dir: str, *, checkpoint: str = "", step: int = -1,
    write: bool | None = None, calibration: dict | None = None, splits: dict | None = None,
    covariance: dict | None = None, data_changed: list[str] | None = None,
) -> dict:
    """Runs ``predict`` on the test split of ``config`` and writes the evaluation files.

    Args:
      predict: ``predict(windows) -> (W, S, 4, 4)`` relative poses of the windows (a
        :class:`pidio_jax.data.Windows` of one test sequence, in time order).
      config: a training config (its ``data`` block and ``mode``).
      out_dir: where trajectories/, plots/, results.json/.md and evaluation_meta.json go.
      checkpoint, step: recorded in the metadata.
      write: write the files (default: in the primary process only); otherwise only compute
        the metrics (``files`` is then empty).
      calibration: a :func:`pidio_jax.calibration.calibration_report` (end-to-end PI-Net),
        reported as ``"calibration"`` in the results and results.json and as a section of
        results.md.
      splits: the :func:`pidio_jax.data.load_splits` of ``config.data`` if already loaded.
      covariance: the covariance of the predicted steps, scored as ``"uncertainty"``
        (:func:`pidio_jax.uncertainty.calibration_report`) in the results, results.json, a
        section of results.md and ``plots/calibration.png``: ``{"source": "head"}`` (then
        ``predict`` returns the pair (poses, log σ (W, S, 6))) or ``{"source": "fixed",
        "step": the checkpoint, "sigma": (6, 6)}``; None: not scored.
      data_changed: the accepted differences from the workdir's data record
        (:func:`pidio_jax.data.manifest.check`), kept as ``"data_changed"`` in the results
        when not empty.

    Returns:
      as :func:`evaluate`.
    """
    from pidio_jax import data

    mode = config.mode
    d = config.data
    driving = d.domain == "driving"
    tests = (splits if splits is not None else data.load_splits(d))["test"]
    if not tests:
        raise ConfigError(f"data source {d.source!r} has an empty test split")

    write = distributed.is_primary() if write is None else bool(write)
    traj_dir = os.path.join(out_dir, "trajectories")
    plot_dir = os.path.join(out_dir, "plots")
    if write:
        fileio.ensure_dir(traj_dir)
        fileio.ensure_dir(plot_dir)
    per_seq, files, seg_curves, scored = {}, [], {}, {}
    for seq in tests:
        w = data.make_windows([seq], window=d.window, chunk=d.chunk, stride=d.window,
                              cache_dir=d.cache_dir or None)
        if len(w) == 0:
            continue
        res, curve, score, written = _evaluate_sequence(
            predict, seq, w, config, traj_dir if write else None, plot_dir, covariance)
        per_seq[seq.name] = res
        files += written
        if curve is not None:
            seg_curves[seq.name] = curve
        if score is not None:
            scored[seq.name] = score
    if driving and seg_curves and write:
        path = os.path.join(plot_dir, "segment_errors.png")
        title = f"{d.source} ({mode})"
        if not any(seg_curves.values()):
            title += ": no segment fits (sequences < 100 m)"
        evaluation_io.plot_segment_errors(path, seg_curves, title)
        files.append(path)

    keys = DRIVING_METRICS if driving else HANDHELD_METRICS
    average = {k: _nanmean([r[k] for r in per_seq.values()]) for k in keys}
    meta = {"domain": d.source, "mode": mode, "step": step, "checkpoint": checkpoint}
    report = None
    if scored:
        report = unc.calibration_report(scored, source=covariance["source"],
                                        step=covariance.get("step"))
    if write:
        files += _write_results(out_dir, plot_dir, per_seq, average, meta, calibration, report,
                                data_changed)
    out = {"sequences": per_seq, "average": average, **meta, "files": files}
    if calibration is not None:
        out["calibration"] = calibration
    if report is not None:
        out["uncertainty"] = report
    if data_changed:
        out["data_changed"] = list(data_changed)
    return out


def _evaluate_sequence(predict, seq, w, config, traj_dir, plot_dir, covariance):
    """One test sequence of :func:`evaluate_predictor`: its metrics, its segment-error curve
    (driving, else None), its scored step residuals and covariances (None when
    ``covariance`` is None) and the files written (none when ``traj_dir`` is None)."""
    d, mode = config.data, config.mode
    driving = d.domain == "driving"
    # make_windows keeps a sequence's windows in time order (starts every d.window samples)
    out = predict(w)
    out, log_sigma = out if covariance and covariance["source"] == "head" else (out, None)
    rel_pred, pred = chain_windows(out)  # (W, S, 4, 4), (W * S + 1, 4, 4)
    rel_gt, gt = chain_windows(w.per_window("label_se3"))
    score = None
    if covariance is not None:
        cov = (covariance["sigma"] if log_sigma is None else
               _diag(np.exp(2.0 * np.asarray(log_sigma, np.float64).reshape(-1, 6))))
        score = (unc.step_residuals(rel_pred, rel_gt), cov)
    times = trajectory_times(seq, w.start, d.window, d.chunk)
    start = start_pose(seq, int(w.start[0]))
    safe = seq.name.replace("/", "_")
    files = []
    for kind, poses in (("pred", pred), ("gt", gt)) if traj_dir is not None else ():
        path = os.path.join(traj_dir, f"{safe}_{kind}.txt")
        evaluation_io.write_kitti_poses(path, poses)
        tum = os.path.join(traj_dir, f"{safe}_{kind}.tum")
        evaluation_io.write_tum(tum, times, start @ poses)
        files += [path, tum]
    curve = None
    if driving:
        res, curve = _kitti(pred, gt)
    else:
        res = {"disp_err": _disp_err(rel_pred, rel_gt)}
    res.update(trajectory_errors(pred, gt, times, driving=driving))
    if traj_dir is not None:
        path = os.path.join(plot_dir, f"trajectory_{safe}.png")
        evaluation_io.plot_trajectory(path, pred, gt, f"{seq.name} ({mode})", align=True,
                                      ate=res["ate"])
        files.append(path)
    return res, curve, score, files


def _write_results(out_dir, plot_dir, per_seq, average, meta, calibration, report,
                   data_changed) -> list[str]:
    """results.json, results.md, evaluation_meta.json and the uncertainty's plot of
    :func:`evaluate_predictor`; the paths written."""
    files = []
    extra = {} if calibration is None else {"calibration": calibration}
    text = "" if calibration is None else calib.calibration_markdown(calibration)
    if data_changed:
        extra["data_changed"] = list(data_changed)
        text += ("\nEvaluated on data that differs from what the model trained on "
                 "(accepted with --accept_changed_data): " + "; ".join(data_changed) + ".\n")
    if report is not None:
        extra["uncertainty"] = report
        text += evaluation_io.uncertainty_markdown(report)
        path = os.path.join(plot_dir, "calibration.png")
        evaluation_io.plot_coverage(path, report["curve"], f"{meta['domain']} ({meta['mode']}): "
                                    "Σ " + ("of the head" if report["source"] == "head"
                                            else "fixed"))
        files.append(path)
    json_path, md_path = evaluation_io.write_results(
        out_dir, {"sequences": per_seq, "average": average}, title=results_title(meta),
        labels=METRIC_LABELS, extra=extra, extra_markdown=text, definitions=METRIC_DEFINITIONS)
    meta_path = os.path.join(out_dir, META_FILE)
    fileio.write_json(meta_path, meta)
    return files + [json_path, md_path, meta_path]


META_FILE = "evaluation_meta.json"


def results_title(meta: dict) -> str:
    """Heading of results.md: source, mode, checkpoint and step."""
    return (f"{meta.get('domain', '')} - {meta.get('mode', '')} "
            f"(checkpoint {meta.get('checkpoint', '')}, step {meta.get('step', '')})")


def results_markdown(results: dict) -> str:
    """The results.md table of an :func:`evaluate` result (a row per sequence, the average),
    and its uncertainty section when it has one."""
    text = evaluation_io.format_results_markdown(
        {"sequences": results["sequences"], "average": results["average"]},
        title=results_title(results), labels=METRIC_LABELS, definitions=METRIC_DEFINITIONS)
    if results.get("uncertainty") is not None:
        text += evaluation_io.uncertainty_markdown(results["uncertainty"])
    return text


def files_written(results: dict) -> str:
    """The lines ``wrote <path>`` of the files an :func:`evaluate` result lists (its
    ``files``), the trajectories grouped by folder; "" when it wrote none."""
    files = list(results.get("files") or [])
    traj = [f for f in files if os.path.basename(os.path.dirname(f)) == "trajectories"]
    lines = [f"wrote {f}" for f in files if f not in traj]
    if traj:
        lines.insert(0, f"wrote {len(traj)} trajectory files (KITTI .txt, TUM .tum) in "
                     f"{os.path.dirname(traj[0])}: " + ", ".join(os.path.basename(f)
                                                                  for f in traj))
    return "\n".join(lines)


# --------------------------------------------------------------------------------- metrics


def trajectory_times(seq, starts, window: int, chunk: int) -> np.ndarray:
    """Times (s) of the chained trajectory's poses: ``seq.t`` at the first sample of every step
    of the windows starting at ``starts`` (consecutive, ``window`` samples apart), then at the
    last window's end sample; (len(starts) * window // chunk + 1,) float64."""
    starts = np.asarray(starts, np.int64)
    idx = (starts[:, None] + np.arange(0, window, chunk)[None]).reshape(-1)
    idx = np.concatenate([idx, starts[-1:] + window])
    return np.asarray(seq.t, np.float64)[idx]


def chain_windows(rel) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory of consecutive windows' relative poses, as :func:`evaluate` chains them.

    Args:
      rel: (W, S, 4, 4) relative poses of the S steps of W consecutive windows, in time order.

    Returns:
      ``(rel, poses)``: the steps in float64 with rotations projected onto SO(3), (W, S, 4, 4),
      and their chain from the identity, (W * S + 1, 4, 4) float64 (pose k at the start of step
      k, the last at the end of the last window).
    """
    rel = _on_se3(rel)
    return rel, np.asarray(metrics.chain_relative_poses(rel.reshape(-1, 4, 4)), np.float64)


def start_pose(seq, index: int) -> np.ndarray:
    """(4, 4) true world-from-body pose of sample ``index`` of ``seq`` (rotation on SO(3)): the
    pose :func:`evaluate` moves a predicted trajectory onto for its TUM files."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(seq.rot[index], np.float64)
    pose[:3, 3] = np.asarray(seq.pos[index], np.float64)
    return _on_se3(pose)


def trajectory_errors(pred: np.ndarray, gt: np.ndarray, times: np.ndarray, *,
                      driving: bool) -> dict:
    """``{"ate", "rte_60s"[, "rte_100m"]}`` (m) of a chained trajectory: NaN past a horizon, and
    all NaN (with a warning) for a prediction that is not finite."""
    if not (np.all(np.isfinite(pred)) and np.all(np.isfinite(gt))):
        logging.warning("non-finite predicted trajectory: ATE and RTE are NaN")
        keys = TRAJECTORY_METRICS if driving else TRAJECTORY_METRICS[:2]
        return dict.fromkeys(keys, float("nan"))
    out = {"ate": metrics.ate(pred, gt), "rte_60s": metrics.rte_time(pred, gt, times)}
    if driving:
        out["rte_100m"] = metrics.rte_distance(pred, gt)
    return out


def _on_se3(rel) -> np.ndarray:
    """(..., 4, 4) poses in float64 with rotations projected onto SO(3) (SVD).

    Float32 rotations are orthonormal only to ~1e-7; chained over a drive of thousands of steps
    the product drifts off SO(3), and the devkit's ``arccos((tr E - 1) / 2)`` turns that drift
    into a rotation error floor of ~6e-4 deg/m even for a perfect predictor."""
    rel = np.array(rel, np.float64)
    u, _, vt = np.linalg.svd(rel[..., :3, :3])
    rel[..., :3, :3] = u @ vt
    return rel


def _diag(variances: np.ndarray) -> np.ndarray:
    """(N, 6) variances -> (N, 6, 6) diagonal covariances."""
    return variances[:, :, None] * np.eye(variances.shape[-1])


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


def _disp_err(rel_pred: np.ndarray, rel_gt: np.ndarray) -> float:
    """Mean normalised displacement error of a sequence's windows (%); NaN when every window
    is too short to count (see :func:`pidio_jax.metrics.mean_displacement_error`)."""
    try:
        return metrics.mean_displacement_error(rel_pred, rel_gt)
    except ValueError as e:
        logging.warning("%s", e)
        return float("nan")
