"""Evaluation metrics: KITTI odometry relative errors, the OxIOD displacement error, and the
trajectory errors ATE / RTE (TUM RGB-D, RoNIN).

Float64 numpy (evaluation is not differentiated and runs once per sequence); rigid-transform
inverses are :func:`pidio_jax.lie.se3_inverse`, evaluated in float64 on all segments at once.

KITTI (``kitti_relative_error``) follows the official odometry devkit, ``evaluate_odometry.cpp``
(``trajectoryDistances``, ``lastFrameFromSegmentLength``, ``calcSequenceErrors``,
``rotationError``, ``translationError``), which the paper uses through the DF-VO port:

- ``dist[i]``: ground-truth path length from frame 0 to frame i (``dist[0] = 0``);
- first frames ``0, step_size, 2 step_size, ...`` (``step_size = 10``, one second at 10 Hz);
- for each length ``len`` in 100, 200, ..., 800 m the last frame is the first frame ``i >= first``
  with ``dist[i] > dist[first] + len`` (strictly); segments without one are skipped;
- ``pose_delta_gt = inv(gt[first]) gt[last]``, ``pose_delta_result = inv(pred[first]) pred[last]``,
  ``pose_error = inv(pose_delta_result) pose_delta_gt``;
- ``r_err = acos(clip((trace(R_E) - 1) / 2, -1, 1)) / len``, ``t_err = |t_E| / len``;
- the sequence errors are the means over all segments of all lengths, reported as
  ``t_rel = 100 t_err`` (%) and ``r_rel = r_err 180 / pi`` (deg/m).

Differences from the C++ devkit: distances and poses are float64 here (the devkit stores path
lengths in ``float``, which can move a segment end by one frame on long sequences), and the
per-length averages are returned for every length with at least one segment (the devkit's
error-vs-length plots drop lengths with fewer than 3 segments; ``per_length_count`` lets the
caller apply that rule).

OxIOD (``oxiod_displacement_error``), as the paper describes it: the predicted relative poses of
each 200-sample window are composed into one end-to-end pose, and the error of its translation
(the window's displacement) against the ground-truth displacement is divided by the
ground-truth displacement length.

ATE and RTE (``ate``, ``rte_time``, ``rte_distance``) compare whole trajectories, in metres:

- ``ate``: absolute trajectory error, the RMSE of the positions after the rigid (SE(3), no scale)
  least-squares alignment of the predicted positions to the ground truth (Horn / Umeyama), as
  ``evo_ape tum gt.tum pred.tum -a`` (evo's APE, translation part, aligned without scale);
- ``rte_time``: RoNIN's relative trajectory error, the RMSE over all start times of the
  position drift over a fixed time (60 s) after aligning the starting pose;
- ``rte_distance``: the same over a fixed ground-truth path length (100 m), for driving.

Calibration of a predicted covariance (``nees``, ``coverage``, ``expected_coverage``): the
normalised estimation error squared ``e^T Σ^-1 e`` of each residual ``e`` (its mean is the
dimension, 6 for an se(3) step, when the residuals are drawn from N(0, Σ)) and, per component,
the share of residuals within ``n`` standard deviations, ``|e_k| <= n σ_k`` (``erf(n / √2)``
when calibrated: 68.3, 95.4 and 99.7 % for n = 1, 2, 3).

References:
  Geiger, Lenz, Urtasun, "Are we ready for autonomous driving? The KITTI vision benchmark
  suite", CVPR 2012; devkit ``devkit_odometry/cpp/evaluate_odometry.cpp``.
  Zhan et al., DF-VO, ``tools/evaluation/odometry/kitti_odometry.py``.
  Sturm, Engelhard, Endres, Burgard, Cremers, "A benchmark for the evaluation of RGB-D SLAM
  systems", IROS 2012 (ATE, RPE).
  Umeyama, "Least-squares estimation of transformation parameters between two point
  patterns", IEEE PAMI 1991; Horn, "Closed-form solution of absolute orientation using unit
  quaternions", JOSA A 1987.
  Herath, Yan, Furukawa, "RoNIN: Robust neural inertial navigation in the wild", ICRA 2020
  (RTE; ``source/metric.py``).
  Grupp, evo, https://github.com/MichaelGrupp/evo (``evo_ape``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pidio_jax import lie

__all__ = [
    "KITTI_LENGTHS",
    "KITTI_STEP_SIZE",
    "OXIOD_MIN_LENGTH",
    "RTE_DELTA_S",
    "RTE_DELTA_M",
    "ate",
    "rte_time",
    "rte_distance",
    "umeyama_alignment",
    "chain_relative_poses",
    "check_poses",
    "kitti_relative_error",
    "mean_displacement_error",
    "oxiod_displacement_error",
    "trajectory_distances",
    "last_frame_from_segment_length",
    "nees",
    "coverage",
    "expected_coverage",
    "COVERAGE_LEVELS",
]

#: Segment lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
#: Frames between consecutive segment starts in the devkit (one second at 10 Hz).
KITTI_STEP_SIZE = 10
#: Windows whose ground-truth displacement is shorter than this (m) get no OxIOD error: the
#: normalised error of a near-zero displacement (standing still) is dominated by noise.
OXIOD_MIN_LENGTH = 0.1
#: RoNIN's RTE horizon (s).
RTE_DELTA_S = 60.0
#: Path length (m) of the distance-based RTE (the shortest KITTI segment).
RTE_DELTA_M = 100.0
#: The standard deviations at which :func:`coverage` is reported.
COVERAGE_LEVELS = (1.0, 2.0, 3.0)


def check_poses(poses, name: str = "poses", *, finite: bool = True) -> np.ndarray:
    """``poses`` as a float64 (N, 4, 4) array.

    Args:
      poses: array-like of N 4x4 poses.
      name: the argument's name in the error messages.
      finite: also reject NaN and inf entries.

    Raises:
      ValueError: if the shape is not (N, 4, 4), or (with ``finite``) an entry is not finite.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (N, 4, 4), got {poses.shape}")
    if finite and not np.all(np.isfinite(poses)):
        raise ValueError(f"{name} contains non-finite values")
    return poses


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) of (N, 4, 4) poses: dist[0] = 0, dist[i] = sum of |dt|."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def last_frame_from_segment_length(dist: np.ndarray, first_frame: int, length: float) -> int:
    """First frame i >= first_frame with dist[i] > dist[first_frame] + length, or -1."""
    beyond = np.nonzero(dist[first_frame:] > dist[first_frame] + length)[0]
    return int(first_frame + beyond[0]) if beyond.size else -1


def kitti_relative_error(
    pred_poses: np.ndarray,
    gt_poses: np.ndarray,
    *,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step_size: int = KITTI_STEP_SIZE,
) -> dict:
    """KITTI odometry relative translation and rotation errors, as the official devkit.

    Args:
      pred_poses: (N, 4, 4) predicted poses (world-from-frame, translation in m).
      gt_poses: (N, 4, 4) ground-truth poses, frame-aligned with ``pred_poses``.
      lengths: segment lengths (m).
      step_size: frames between consecutive segment starts.

    Returns:
      dict with
        ``t_rel``: mean over segments of |t_E| / length, in percent;
        ``r_rel``: mean over segments of angle(R_E) / length, in deg/m;
        ``n_segments``: number of segments averaged;
        ``per_length``: {length: (t_rel %, r_rel deg/m)} for each length with a segment;
        ``per_length_count``: {length: number of segments};
        ``path_length``: ground-truth path length (m).

    Raises:
      ValueError: if the poses are not both (N, 4, 4) with the same N, contain non-finite
        values, or no segment fits (ground-truth path no longer than the shortest length).
    """
    pred = check_poses(pred_poses, "pred_poses")
    gt = check_poses(gt_poses, "gt_poses")
    if pred.shape != gt.shape:
        raise ValueError(
            f"pred_poses and gt_poses must have the same shape, got {pred.shape} and {gt.shape}"
        )
    if step_size < 1:
        raise ValueError(f"step_size must be >= 1, got {step_size}")
    lengths = [float(x) for x in lengths]
    dist = trajectory_distances(gt)

    firsts, lasts, seg_lengths = [], [], []
    for first in range(0, len(gt), step_size):
        for length in lengths:
            last = last_frame_from_segment_length(dist, first, length)
            if last == -1:
                continue
            firsts.append(first)
            lasts.append(last)
            seg_lengths.append(length)

    if not seg_lengths:
        raise ValueError(
            f"no KITTI segment fits: the ground-truth path is {dist[-1]:.3f} m long over "
            f"{len(gt)} frames, and the shortest segment needs more than {min(lengths):g} m"
        )
    firsts, lasts, seg_lengths = map(np.asarray, (firsts, lasts, seg_lengths))
    # All segments at once: the devkit's per-segment formulas on (n_segments, 4, 4) stacks.
    delta_gt = lie.se3_inverse_f64(gt[firsts]) @ gt[lasts]
    delta_pred = lie.se3_inverse_f64(pred[firsts]) @ pred[lasts]
    error = lie.se3_inverse_f64(delta_pred) @ delta_gt
    cos_angle = 0.5 * (error[:, 0, 0] + error[:, 1, 1] + error[:, 2, 2] - 1.0)
    r_errs = np.arccos(np.clip(cos_angle, -1.0, 1.0)) / seg_lengths
    t_errs = np.linalg.norm(error[:, :3, 3], axis=-1) / seg_lengths
    per_length, per_length_count = {}, {}
    for length in lengths:
        mask = seg_lengths == length
        if mask.any():
            per_length[length] = (
                float(100.0 * t_errs[mask].mean()),
                float(np.degrees(r_errs[mask].mean())),
            )
            per_length_count[length] = int(mask.sum())
    return {
        "t_rel": float(100.0 * t_errs.mean()),
        "r_rel": float(np.degrees(r_errs.mean())),
        "n_segments": int(seg_lengths.size),
        "per_length": per_length,
        "per_length_count": per_length_count,
        "path_length": float(dist[-1]),
    }


def chain_relative_poses(rel: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
    """Chains relative poses into a trajectory: T_0 = initial (or I), T_{k+1} = T_k rel_k.

    Args:
      rel: (M, 4, 4) relative poses T_k^-1 T_{k+1}.
      initial: optional (4, 4) first pose; identity if None.

    Returns:
      (M + 1, 4, 4) float64 poses.
    """
    rel = np.asarray(rel, dtype=np.float64)
    if rel.ndim != 3 or rel.shape[1:] != (4, 4):
        raise ValueError(f"rel must have shape (M, 4, 4), got {rel.shape}")
    pose = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"initial must have shape (4, 4), got {pose.shape}")
    out = np.empty((rel.shape[0] + 1, 4, 4))
    out[0] = pose
    for k in range(rel.shape[0]):
        out[k + 1] = out[k] @ rel[k]
    return out


def _compose_windows(rel: np.ndarray) -> np.ndarray:
    """(W, S, 4, 4) -> (W, 4, 4): rel[:, 0] @ rel[:, 1] @ ... @ rel[:, S - 1]."""
    out = np.broadcast_to(np.eye(4), rel.shape[:1] + (4, 4)).copy()
    for k in range(rel.shape[1]):
        out = out @ rel[:, k]
    return out


def oxiod_displacement_error(
    pred_rel: np.ndarray, gt_rel: np.ndarray, *, min_length: float = OXIOD_MIN_LENGTH
) -> np.ndarray:
    """Per-window displacement error normalised by the displacement length (%).

    The S relative poses of each window are composed into the window's end-to-end pose
    (expressed in the window's first frame); its translation is the displacement d, and

    .. math:: e = 100 \\, |d_{pred} - d_{gt}| / |d_{gt}|.

    Args:
      pred_rel: (W, S, 4, 4) predicted relative poses per window and step.
      gt_rel: (W, S, 4, 4) ground-truth relative poses.
      min_length: windows whose ground-truth displacement is shorter than this (m) are
        excluded and get NaN (the ratio is meaningless when the device barely moves).

    Returns:
      (W,) float64 errors in percent, NaN for excluded windows.

    Raises:
      ValueError: if the shapes differ or are not (W, S, 4, 4).
    """
    pred = np.asarray(pred_rel, dtype=np.float64)
    gt = np.asarray(gt_rel, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[2:] != (4, 4):
        raise ValueError(f"pred_rel must have shape (W, S, 4, 4), got {pred.shape}")
    if pred.shape != gt.shape:
        raise ValueError(
            f"pred_rel and gt_rel must have the same shape, got {pred.shape} and {gt.shape}"
        )
    d_pred = _compose_windows(pred)[:, :3, 3]
    d_gt = _compose_windows(gt)[:, :3, 3]
    gt_len = np.linalg.norm(d_gt, axis=-1)
    keep = gt_len >= min_length
    err = np.full(gt_len.shape, np.nan)
    err[keep] = 100.0 * np.linalg.norm(d_pred - d_gt, axis=-1)[keep] / gt_len[keep]
    return err


def mean_displacement_error(
    pred_rel: np.ndarray, gt_rel: np.ndarray, *, min_length: float = OXIOD_MIN_LENGTH
) -> float:
    """Mean of :func:`oxiod_displacement_error` over the windows that are not excluded (%).

    Raises:
      ValueError: as :func:`oxiod_displacement_error`, or if every window is excluded.
    """
    err = oxiod_displacement_error(pred_rel, gt_rel, min_length=min_length)
    if not np.any(np.isfinite(err)):
        raise ValueError(
            f"all {err.size} windows have a ground-truth displacement below {min_length} m"
        )
    return float(np.nanmean(err))


# ------------------------------------------------------------------------- ATE and RTE


def _check_pair(pred_poses, gt_poses) -> tuple[np.ndarray, np.ndarray]:
    pred = check_poses(pred_poses, "pred_poses")
    gt = check_poses(gt_poses, "gt_poses")
    if pred.shape != gt.shape:
        raise ValueError(
            f"pred_poses and gt_poses must have the same shape, got {pred.shape} and {gt.shape}"
        )
    return pred, gt


def umeyama_alignment(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rigid transform (R, t), no scale, minimising sum_i |R src_i + t - dst_i|^2.

    Umeyama (1991), eqs. 34-43 with c = 1 (Horn's absolute orientation): with the centred
    points, Sigma = (1/N) sum (dst_i - mu_dst)(src_i - mu_src)^T = U D V^T, R = U S V^T with
    S = diag(1, 1, det(U) det(V)) (a rotation, never a reflection), t = mu_dst - R mu_src.

    Args:
      src: (N, 3) points (m), e.g. the predicted positions.
      dst: (N, 3) corresponding points (m), e.g. the ground-truth positions.

    Returns:
      (R (3, 3), t (3,)) float64. For degenerate point sets (N < 3, collinear points) the
      rotation about the degenerate axis is arbitrary but the residual is still the minimum.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    mu_src, mu_dst = src.mean(0), dst.mean(0)
    sigma = (dst - mu_dst).T @ (src - mu_src) / max(len(src), 1)
    u, _, vt = np.linalg.svd(sigma)
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[2, 2] = -1.0
    rot = u @ s @ vt
    return rot, mu_dst - rot @ mu_src


def ate(pred_poses, gt_poses) -> float:
    """Absolute trajectory error (m): RMSE of the positions after rigid alignment.

    .. math:: \\mathrm{ATE} = \\sqrt{\\tfrac1N \\sum_i |R p_i + t - g_i|^2},

    with (R, t) = :func:`umeyama_alignment` of the predicted positions p_i to the ground-truth
    positions g_i (SE(3): rotation and translation, no scale). Equal to evo's
    ``evo_ape tum gt.tum pred.tum -a`` (APE of the translation part, ``align(correct_scale=
    False)``), and to the TUM RGB-D benchmark's ATE (Sturm et al. 2012). Orientations are not
    used.

    Args:
      pred_poses: (N, 4, 4) predicted poses (world-from-body, translation in m).
      gt_poses: (N, 4, 4) ground-truth poses at the same times.

    Returns:
      ATE in metres (float).

    Raises:
      ValueError: if the poses are not both (N, 4, 4) with the same N >= 1, or not finite.
    """
    pred, gt = _check_pair(pred_poses, gt_poses)
    if len(pred) == 0:
        raise ValueError("ate needs at least one pose")
    p, g = pred[:, :3, 3], gt[:, :3, 3]
    rot, t = umeyama_alignment(p, g)
    return float(np.sqrt(np.mean(np.sum((p @ rot.T + t - g) ** 2, axis=-1))))


def _start_aligned_drift(pred: np.ndarray, gt: np.ndarray, first: np.ndarray,
                         last: np.ndarray) -> float:
    """RMSE over the pairs (i, j) of |R_pi^T (p_pj - p_pi) - R_gi^T (g_j - g_i)|, the position
    error at j after moving the prediction so that its pose at i is the ground truth's (the
    translation of TUM's RPE error inv(inv(G_i) G_j) inv(P_i) P_j, up to a rotation)."""
    d_pred = np.einsum("nji,nj->ni", pred[first, :3, :3],
                       pred[last, :3, 3] - pred[first, :3, 3])
    d_gt = np.einsum("nji,nj->ni", gt[first, :3, :3], gt[last, :3, 3] - gt[first, :3, 3])
    return float(np.sqrt(np.mean(np.sum((d_pred - d_gt) ** 2, axis=-1))))


def rte_time(pred_poses, gt_poses, timestamps, delta_s: float = RTE_DELTA_S) -> float:
    """Relative trajectory error over a fixed time (m), RoNIN's RTE.

    For every start index i whose horizon fits, the end index j is the first with
    ``t_j >= t_i + delta_s`` (to 1e-6 s); the prediction is moved rigidly so that its pose at i is
    the ground truth's, and the drift is the Euclidean distance between the two positions at j:

    .. math:: e_i = |R_{p,i}^T (p_j - p_i) - R_{g,i}^T (g_j - g_i)|, \\quad
              \\mathrm{RTE} = \\sqrt{\\mathrm{mean}_i\\, e_i^2}.

    Differences from RoNIN (Herath et al. 2020, ``source/metric.py``): RoNIN reports the
    drift of 2-D (horizontal) positions and aligns only the starting position (its trajectories
    share the device's world heading); here the drift is the 3-D norm and the whole starting
    pose is aligned (our predicted trajectories have their own heading). RoNIN scales the error
    of a sequence shorter than ``delta_s`` up to the horizon; here such a sequence gets NaN.

    Args:
      pred_poses: (N, 4, 4) predicted poses (world-from-body, translation in m).
      gt_poses: (N, 4, 4) ground-truth poses at the same times.
      timestamps: (N,) increasing times (s).
      delta_s: horizon (s), 60 by default.

    Returns:
      RTE in metres, or NaN when no start index has a pose ``delta_s`` later (a sequence
      shorter than the horizon).

    Raises:
      ValueError: for mismatched or non-(N, 4, 4) poses, non-finite values, timestamps not of
        shape (N,) or not increasing, or ``delta_s <= 0``.
    """
    pred, gt = _check_pair(pred_poses, gt_poses)
    t = np.asarray(timestamps, np.float64)
    if t.shape != pred.shape[:1]:
        raise ValueError(f"timestamps must have shape ({pred.shape[0]},), got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("timestamps must be finite and strictly increasing")
    if not delta_s > 0:
        raise ValueError(f"delta_s must be > 0, got {delta_s}")
    last = np.searchsorted(t, t + delta_s - 1e-6, side="left")
    first = np.nonzero(last < len(t))[0]
    if first.size == 0:
        return float("nan")
    return _start_aligned_drift(pred, gt, first, last[first])


def rte_distance(pred_poses, gt_poses, delta_m: float = RTE_DELTA_M) -> float:
    """Relative trajectory error over a fixed ground-truth path length (m), for driving.

    As :func:`rte_time` with the horizon measured along the ground-truth path: from every start
    frame i, the end frame j is the first with ``dist[j] > dist[i] + delta_m`` (the KITTI
    devkit's rule, :func:`last_frame_from_segment_length`, but every frame is a start), and
    the RMSE of the start-aligned drifts e_i is returned. Unlike ``t_rel`` the drift is not
    divided by the length: it is in metres per ``delta_m`` metres driven.

    Args:
      pred_poses: (N, 4, 4) predicted poses (translation in m).
      gt_poses: (N, 4, 4) ground-truth poses, frame-aligned with ``pred_poses``.
      delta_m: path length (m), 100 by default.

    Returns:
      RTE in metres, or NaN when the ground-truth path is not longer than ``delta_m``.

    Raises:
      ValueError: for mismatched or non-(N, 4, 4) poses, non-finite values or ``delta_m <= 0``.
    """
    pred, gt = _check_pair(pred_poses, gt_poses)
    if not delta_m > 0:
        raise ValueError(f"delta_m must be > 0, got {delta_m}")
    dist = trajectory_distances(gt)
    last = np.searchsorted(dist, dist + delta_m, side="right")
    first = np.nonzero(last < len(dist))[0]
    if first.size == 0:
        return float("nan")
    return _start_aligned_drift(pred, gt, first, last[first])


# ------------------------------------------------------------------------------ calibration


def nees(residuals, cov) -> np.ndarray:
    """Normalised estimation error squared ``e^T Σ^-1 e`` of each residual, float64.

    Args:
      residuals: (..., D) residuals ``e`` (for an se(3) step ``[rho (m), phi (rad)]``).
      cov: (..., D, D) symmetric positive-definite covariances in the units of ``e``, one per
        residual or broadcast against them (a single (D, D) for all).

    Returns:
      (...) non-negative NEES values.

    Raises:
      ValueError: a shape mismatch, or a covariance that is not positive definite.
    """
    e = np.asarray(residuals, np.float64)
    c = np.asarray(cov, np.float64)
    if e.ndim < 1 or c.shape[-2:] != (e.shape[-1], e.shape[-1]):
        raise ValueError(f"residuals (..., D) and cov (..., D, D) expected, got {e.shape} and "
                         f"{c.shape}")
    lead = np.broadcast_shapes(e.shape[:-1], c.shape[:-2])
    e = np.broadcast_to(e, lead + e.shape[-1:])
    c = np.broadcast_to(c, lead + c.shape[-2:])
    try:
        chol = np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        raise ValueError("cov is not positive definite") from None
    z = np.linalg.solve(chol, e[..., None])[..., 0]  # L z = e: e^T Σ^-1 e = |z|^2
    return np.sum(z * z, axis=-1)


def coverage(residuals, std, levels=COVERAGE_LEVELS) -> np.ndarray:
    """Share of residuals within ``n`` standard deviations, per component and level.

    Args:
      residuals: (N, D) residuals.
      std: (N, D) or (D,) their standard deviations (> 0), in the units of the residuals.
      levels: the multiples ``n`` of the standard deviation.

    Returns:
      (len(levels), D) float64 fractions in [0, 1]: ``mean_i(|e_ik| <= n std_ik)``.

    Raises:
      ValueError: no residual, a shape mismatch or a standard deviation <= 0.
    """
    e = np.asarray(residuals, np.float64)
    s = np.asarray(std, np.float64)
    if e.ndim != 2 or not len(e):
        raise ValueError(f"residuals must be (N, D) with N >= 1, got {e.shape}")
    s = np.broadcast_to(s, e.shape) if s.shape in (e.shape[1:], e.shape) else None
    if s is None:
        raise ValueError(f"std must be (N, D) or (D,) for residuals {e.shape}, got "
                         f"{np.shape(std)}")
    if not np.all(s > 0):
        raise ValueError("standard deviations must be > 0")
    ratio = np.abs(e) / s
    return np.stack([np.mean(ratio <= float(n), axis=0) for n in levels])


def expected_coverage(levels=COVERAGE_LEVELS) -> np.ndarray:
    """(len(levels),) share of a Gaussian within ``n`` standard deviations, ``erf(n / √2)``."""
    return np.asarray([math.erf(float(n) / math.sqrt(2.0)) for n in levels], np.float64)
