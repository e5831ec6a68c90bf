"""Reader of OxIOD: the synchronised IMU and Vicon files ``<domain>/data<k>/syn/{imu,vi}<j>.csv``.

Every format problem raises :class:`~pidio_jax.data.types.DataFormatError` naming the file and
(where one applies) the 1-based line (the strict parsing and the physical bounds of
:mod:`pidio_jax.data.parsing`, an infinite-norm quaternion, no usable sample). The defects real
files have are repaired with a warning naming the file and lines: Vicon dropouts (short runs of
repeated poses bridged by interpolation; zero poses and longer dropouts split the recording)
and the Vicon-to-IMU frame rotation and time offset (estimated and removed). See
``docs/datasets_defects.md``.
"""

from __future__ import annotations

import glob
import math
import os
import re
import warnings

import numpy as np

from pidio_jax import lie
from pidio_jax.constants import STANDARD_GRAVITY, UNITS
from pidio_jax.data.parsing import (
    MAX_ACC,
    MAX_GYRO,
    MAX_POSITION,
    MIN_QUAT_NORM,
    check_bounds,
    parse_numeric_table,
)
from pidio_jax.data.sensors import HANDHELD_NOISE
from pidio_jax.data.splits import OXIOD_HANDHELD_TEST
from pidio_jax.data.types import DataFormatError, ImuSequence
from pidio_jax.registry import Rate, Source
from pidio_jax.schema import Field, is_bool

_OXIOD_IMU_FIELDS = ("time", "roll", "pitch", "yaw", "wx", "wy", "wz", "gx", "gy", "gz", "ux",
                     "uy", "uz", "mx", "my", "mz")
#: The columns of an OxIOD ``imuN.csv``.
OXIOD_IMU_FIELDS = _OXIOD_IMU_FIELDS
_OXIOD_VI_FIELDS = ("time", "header", "tx", "ty", "tz", "qx", "qy", "qz", "qw")


def oxiod_specific_force(gravity_g: np.ndarray, user_acc_g: np.ndarray) -> np.ndarray:
    """Specific force (m/s^2) from iOS CoreMotion gravity and userAcceleration (both in g).

    CoreMotion reports gravity pointing down in the device frame (a phone lying flat, screen
    up: gravity = (0, 0, -1) g) and userAcceleration with the same sign, so the accelerometer's
    specific force is ``-(gravity + userAcceleration) * STANDARD_GRAVITY`` (9.80665 m/s^2;
    +9.8 m/s^2 along +z when flat and still).
    """
    return -(np.asarray(gravity_g) + np.asarray(user_acc_g)) * STANDARD_GRAVITY


#: Median gyro-vs-Vicon rate residual (rad/s) above which the alignment warns (real handheld
#: recordings: 0.5-0.6 rad/s unaligned, 0.06-0.1 rad/s aligned).
OXIOD_RESIDUAL_WARN = 0.2
#: Lags searched by :func:`estimate_vicon_alignment`, in samples either side (100 ms at 100 Hz;
#: the offsets measured on real files are up to about 40 ms).
OXIOD_MAX_LAG = 10
_MIN_SPREAD = 0.05  # rad/s: rms Vicon rate along its 2nd principal axis needed for a fit


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the True runs of a (N,) bool array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


def _line_ranges(runs: list[tuple[int, int]], limit: int = 5) -> str:
    """'lines 13-15, 40' (1-based) for 0-based [start, stop) row ranges."""
    parts = [f"{a + 1}" if b - a == 1 else f"{a + 1}-{b}" for a, b in runs[:limit]]
    more = f" and {len(runs) - limit} more" if len(runs) > limit else ""
    return ("line " if len(runs) == 1 and runs[0][1] - runs[0][0] == 1 else "lines ") + (
        ", ".join(parts) + more)


def _vicon_zero_rows(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: vi rows with a zero quaternion, or an all-zero translation away from the
    origin (see :func:`vicon_dropouts`)."""
    trans = vi[:, 2:5]
    bad = np.linalg.norm(vi[:, 5:9], axis=-1) < MIN_QUAT_NORM
    for a, b in _runs(np.all(trans == 0.0, axis=-1)):
        # a run of exact zeros is a dropout when the pose jumps there: the rows around it are
        # more than 1 cm from the origin (a recording may start at the origin)
        around = [trans[i] for i in (a - 1, b) if 0 <= i < len(trans)]
        if around and all(np.linalg.norm(x) > 0.01 for x in around):
            bad[a:b] = True
    return bad


def _vicon_repeated_rows(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: vi rows whose pose (translation and quaternion) equals the previous row's."""
    pose = vi[:, 2:9]
    rep = np.zeros(len(vi), bool)
    rep[1:] = np.all(pose[1:] == pose[:-1], axis=-1)
    return rep


def vicon_dropouts(vi: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of an OxIOD vi table (N, 9) that are Vicon tracking losses.

    A dropout row has a quaternion of norm below 1e-3 (Vicon writes zeros), an all-zero
    translation with the rows around it more than 1 cm from the origin, or a pose (translation
    and quaternion, 7 values) exactly equal to the previous row's (Vicon repeats its last pose
    while it has lost the object; a tracked object's pose changes in the printed digits every
    frame).
    """
    return _vicon_zero_rows(vi) | _vicon_repeated_rows(vi)


def bridgeable_dropouts(
    vi: np.ndarray, *, max_bridge_s: float = 0.2, rate_hz: float = 100.0
) -> list[tuple[int, int]]:
    """The Vicon dropouts of an OxIOD vi table (N, 9) that can be bridged by interpolation.

    A dropout (a run of rows flagged by :func:`vicon_dropouts`) is bridged when all its rows
    repeat the last tracked pose (no zero pose among them), it lasts at most ``max_bridge_s``
    seconds (``rows / rate_hz``) and a tracked row follows it (the row before it is the last
    tracked pose).

    Returns:
      [start, stop) 0-based row ranges.
    """
    zero, drop = _vicon_zero_rows(vi), vicon_dropouts(vi)
    most = int(math.floor(max_bridge_s * rate_hz + 1e-9))
    return [(a, b) for a, b in _runs(drop)
            if a > 0 and b < len(vi) and b - a <= most and not zero[a:b].any()]


def bridge_poses(
    rot: np.ndarray, pos: np.ndarray, runs: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate poses over the rows ``[a, b)`` of each run from the tracked rows a-1 and b.

    Row ``r`` gets ``u = (r - a + 1) / (b - a + 1)``, the rotation ``R_{a-1} Exp(u Log(R_{a-1}^T
    R_b))`` (slerp) and the position ``p_{a-1} + u (p_b - p_{a-1})``.

    Args:
      rot: (N, 3, 3) world-from-object rotations; pos: (N, 3) m.
      runs: [start, stop) row ranges with ``start >= 1`` and ``stop < N``.

    Returns:
      (rot, pos) copies with the runs' rows replaced.
    """
    rot, pos = np.array(rot, np.float64), np.array(pos, np.float64)
    for a, b in runs:
        u = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
        rel = lie.so3_log_f64(rot[a - 1].T @ rot[b])
        rot[a:b] = rot[a - 1] @ lie.so3_exp_f64(u[:, None] * rel[None])
        pos[a:b] = pos[a - 1] + u[:, None] * (pos[b] - pos[a - 1])
    return rot, pos


def _wahba(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimising sum |a_k - R b_k|^2 for (K, 3) vectors (Kabsch, SVD)."""
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def estimate_vicon_alignment(
    gyro: np.ndarray,
    rot_vicon: np.ndarray,
    good: np.ndarray | None = None,
    *,
    rate_hz: float = 100.0,
    max_lag: int = OXIOD_MAX_LAG,
) -> dict:
    """Constant IMU-to-Vicon-object rotation and time offset, from the angular rates.

    Model: the Vicon pose of IMU sample k is row ``k + lag`` and the IMU frame is rotated from
    the Vicon object frame by a constant ``R_vi``: ``R_wi(k) = R_wv(k + lag) R_vi``, so the gyro
    reads ``gyro_k = R_vi^T w_v(k + lag)`` with ``w_v(j) = so3_log(R_wv(j-1)^T R_wv(j+1)) *
    rate_hz / 2`` the object-frame rate implied by the Vicon orientations (central difference).
    For every lag in ``[-max_lag, max_lag]`` the least-squares rotation (Wahba's problem, solved
    by SVD) is fitted to the rate pairs; the lag with the smallest mean squared residual wins.

    Args:
      gyro: (N, 3) rad/s.
      rot_vicon: (M, 3, 3) world-from-object Vicon rotations, one per IMU period.
      good: optional (M,) bool, False for Vicon dropout rows (excluded from the fit).
      rate_hz: sample rate of both streams, Hz.
      max_lag: lags searched either side, samples.

    Returns:
      dict with ``rot_vicon_imu`` (3, 3) ndarray R_vi, ``angle_deg`` (its rotation angle),
      ``lag_samples`` (int), ``time_offset_s`` (lag / rate_hz: the Vicon rows are late by this),
      ``rate_residual_rad_s`` (median |gyro - R_vi^T w_v| at the chosen lag, rad/s),
      ``rate_residual_unaligned_rad_s`` (same with R_vi = I and lag 0), ``pairs`` (rate pairs
      used) and ``aligned`` (False when the Vicon rates do not span two axes, in which case
      R_vi = I, lag 0 and ``reason`` says why).
    """
    gyro = np.asarray(gyro, np.float64)
    m = rot_vicon.shape[0]
    good = np.ones(m, bool) if good is None else np.asarray(good, bool)
    w_v = np.zeros((m, 3))
    ok = np.zeros(m, bool)
    if m >= 3:
        rel = np.einsum("nji,njk->nik", rot_vicon[:-2], rot_vicon[2:])
        w_v[1:-1] = lie.so3_log_f64(rel) * (rate_hz / 2.0)
        ok[1:-1] = good[:-2] & good[1:-1] & good[2:]
    n = gyro.shape[0]

    def pairs(lag):
        k = np.arange(max(0, -lag), min(n, m - lag))
        k = k[ok[k + lag]]
        return gyro[k], w_v[k + lag]

    g0, v0 = pairs(0)
    unaligned = float(np.median(np.linalg.norm(g0 - v0, axis=-1))) if len(g0) else float("nan")
    out = {"rot_vicon_imu": np.eye(3), "angle_deg": 0.0, "lag_samples": 0, "time_offset_s": 0.0,
           "rate_residual_rad_s": unaligned, "rate_residual_unaligned_rad_s": unaligned,
           "pairs": int(len(g0)), "aligned": False}
    spread = np.sqrt(np.linalg.eigvalsh(v0.T @ v0 / max(len(v0), 1))) if len(v0) else np.zeros(3)
    if len(v0) < 10 or spread[1] < _MIN_SPREAD:
        out["reason"] = (f"the Vicon rotation rates do not span two axes (rms {spread[1]:.3g} "
                         f"rad/s along the second; {_MIN_SPREAD} needed) over {len(v0)} pairs")
        return out
    best = None
    for lag in range(-max_lag, max_lag + 1):
        g, v = pairs(lag)
        if len(g) < 10:
            continue
        r_iv = _wahba(g, v)
        res = np.linalg.norm(g - v @ r_iv.T, axis=-1)
        mse = float(np.mean(res**2))
        if best is None or mse < best[0]:
            best = (mse, lag, r_iv, float(np.median(res)), len(g))
    _, lag, r_iv, med, count = best
    r_vi = r_iv.T
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r_vi) - 1.0) / 2.0))))
    out.update(rot_vicon_imu=r_vi, angle_deg=angle, lag_samples=int(lag),
               time_offset_s=lag / rate_hz, rate_residual_rad_s=med, pairs=int(count),
               aligned=True)
    return out


def _read_oxiod_tables(imu_path: str, vi_path: str) -> tuple[np.ndarray, np.ndarray]:
    """The parsed, bounds-checked imu (N, 16) and vi (N, 9) tables, cut to a common length."""
    imu = parse_numeric_table(imu_path, 16, ",", _OXIOD_IMU_FIELDS)
    vi = parse_numeric_table(vi_path, 9, ",", _OXIOD_VI_FIELDS)
    check_bounds(imu_path, imu, range(4, 7), MAX_GYRO, _OXIOD_IMU_FIELDS, unit="rad/s")
    check_bounds(imu_path, imu, range(7, 13), MAX_ACC / STANDARD_GRAVITY, _OXIOD_IMU_FIELDS,
                 unit="g")
    check_bounds(vi_path, vi, range(2, 5), MAX_POSITION, _OXIOD_VI_FIELDS, unit="m", norm=True)
    with np.errstate(over="ignore"):  # a huge quaternion has norm inf: rejected below
        qnorm = np.linalg.norm(vi[:, 5:9], axis=-1)
    bad = np.nonzero(~np.isfinite(qnorm))[0]
    if bad.size:
        i = int(bad[0])
        raise DataFormatError(
            vi_path, i + 1,
            f"rotation quaternion (x y z w) {tuple(vi[i, 5:9].tolist())} has norm {qnorm[i]:.3g} "
            f"and cannot be normalised ({bad.size} such line(s))",
        )
    n = min(imu.shape[0], vi.shape[0])
    if imu.shape[0] != vi.shape[0]:
        warnings.warn(
            f"{imu_path} has {imu.shape[0]} rows but {vi_path} has {vi.shape[0]}; using {n}",
            stacklevel=3,
        )
    return imu[:n], vi[:n]


def _vicon_truth(
    vi_path: str, vi: np.ndarray, name: str, max_bridge_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vicon rotations (N, 3, 3) and positions (N, 3), dropouts bridged where they can be.

    Returns:
      (rot_v, pos_v, good, tracked): ``good`` (N,) marks the rows usable as truth (tracked or
      bridged), ``tracked`` the rows Vicon tracked (not a dropout).
    """
    drop = vicon_dropouts(vi)
    runs = bridgeable_dropouts(vi, max_bridge_s=max_bridge_s) if max_bridge_s > 0 else []
    quat = vi[:, 5:9].copy()
    quat[drop] = [0.0, 0.0, 0.0, 1.0]  # placeholders keep the arrays dense (bridged or unused)
    rot_v, pos_v = bridge_poses(lie.quat_xyzw_to_matrix_f64(quat), vi[:, 2:5], runs)
    good = ~drop
    for a, b in runs:
        good[a:b] = True
    if runs:
        frames = sum(b - a for a, b in runs)
        longest = max(b - a for a, b in runs)
        warnings.warn(
            f"{vi_path}, {_line_ranges(runs)}: {frames} repeated Vicon pose(s) in {len(runs)} "
            f"dropout(s) of at most {max_bridge_s:g} s bridged by interpolating the pose "
            f"(slerp rotation, linear position); longest {longest / 100.0:.2f} s",
            stacklevel=3,
        )
    if not good.all():
        warnings.warn(
            f"{vi_path}, {_line_ranges(_runs(~good))}: Vicon dropout (zero pose, or repeated "
            f"pose over {max_bridge_s:g} s), {int((~good).sum())} line(s) removed; {name} is "
            "split there",
            stacklevel=3,
        )
    return rot_v, pos_v, good, ~drop


def _oxiod_alignment(imu_path, vi_path, gyro, rot_v, tracked, align) -> dict:
    """The Vicon-to-IMU alignment estimate (see :func:`estimate_vicon_alignment`), fitted on the
    tracked rows only, with the warning when it cannot be fitted."""
    if not align:
        return {"aligned": False, "reason": "turned off (align=False)"}
    est = estimate_vicon_alignment(gyro, rot_v, tracked)
    if not est["aligned"]:
        warnings.warn(f"{vi_path}: Vicon-to-IMU alignment skipped: {est['reason']}",
                      stacklevel=3)
    elif est["rate_residual_rad_s"] > OXIOD_RESIDUAL_WARN:
        warnings.warn(
            f"{imu_path} / {vi_path}: after the Vicon-to-IMU alignment (rotation "
            f"{est['angle_deg']:.1f} deg, offset {est['time_offset_s'] * 1e3:.0f} ms) the median "
            f"gyro-vs-Vicon rate residual is {est['rate_residual_rad_s']:.3f} rad/s (over "
            f"{OXIOD_RESIDUAL_WARN}); the truth may not match the IMU",
            stacklevel=3,
        )
    return est


def _imu_frame_truth(est, rot_v, pos_v, good):
    """The Vicon truth on the IMU's rows and in its frame: for IMU row k, ``rot = R_wv(k + lag)
    R_vi`` and ``pos = p(k + lag)``.

    Returns:
      (rot (N, 3, 3), pos (N, 3), valid (N,) bool: the Vicon row is inside the file and usable,
      j (N,) the Vicon row used, clipped to the file).
    """
    n = rot_v.shape[0]
    lag = int(est.get("lag_samples", 0))
    r_vi = np.asarray(est.get("rot_vicon_imu", np.eye(3)))
    j = np.arange(n) + lag
    valid = (j >= 0) & (j < n)
    valid[valid] &= good[j[valid]]
    j = np.clip(j, 0, n - 1)
    return rot_v[j] @ r_vi, pos_v[j], valid, j


def read_oxiod_recording(
    imu_path: str,
    vi_path: str,
    *,
    name: str | None = None,
    domain: str = "handheld",
    align: bool = True,
    max_bridge_s: float = 0.2,
) -> list[ImuSequence]:
    """Read one OxIOD synchronised pair ``syn/imu<j>.csv`` + ``syn/vi<j>.csv``, repaired.

    imu (16 columns, no header): time, attitude roll pitch yaw, rotation rate xyz (rad/s),
    gravity xyz (g), user acceleration xyz (g), magnetic field xyz (uT).
    vi (9 columns): time, header (Vicon frame counter), translation xyz (m), rotation
    quaternion x y z w.

    The syn timestamps are unreliable, so the IMU time base is ``t = k / 100`` s for row k. If
    the two files differ in length the common prefix is used (warning naming both files).

    Repairs (each with one warning naming the file and lines):

    * Vicon dropouts (:func:`vicon_dropouts`): a run of repeated poses of at most
      ``max_bridge_s`` seconds (:func:`bridgeable_dropouts`) is bridged by slerp and linear
      interpolation (:func:`bridge_poses`); zero poses and longer dropouts are removed and split
      the recording into parts ``<name>_part<k>`` (parts under 2 samples are dropped).
    * ``align=True`` (default): the constant rotation between the phone's IMU frame and the
      Vicon object frame and the time offset between the streams are estimated from the angular
      rates of the tracked rows (:func:`estimate_vicon_alignment`), and the truth is expressed
      in the IMU frame on the IMU's time base: for IMU row k, ``rot = R_wv(k + lag) R_vi`` and
      ``pos = p(k + lag)`` (the Vicon object origin; no lever arm). IMU rows whose Vicon row is
      outside the file or removed are dropped. The estimate, the residual and the mean
      world-frame specific force are in ``meta["vicon_alignment"]``; a median rate residual
      over ``OXIOD_RESIDUAL_WARN`` rad/s, or too little rotation to fit, warns.
      ``align=False`` keeps the Vicon frame and rows as they are (``rot = R_wv(k)``).

    Args:
      imu_path, vi_path: the two files.
      name: sequence name (default: ``imu_path`` without its extension).
      domain: the OxIOD domain (``meta["domain"]``).
      align: estimate and remove the Vicon-to-IMU rotation and time offset.
      max_bridge_s: longest Vicon dropout bridged, seconds (0 bridges none).

    Raises:
      DataFormatError: naming the file and line for a malformed value (NaN/inf included), a
        value outside the physical bounds (:func:`check_bounds`), an infinite-norm quaternion,
        or when no usable sample is left.

    Returns:
      list of ImuSequence (one per part) with gyro = rotation rate,
      acc = :func:`oxiod_specific_force`, rot world-from-IMU (world z up), pos (m), vel None;
      ``meta["vi_lines"]`` holds the first and last 1-based vi line of each part.
    """
    imu, vi = _read_oxiod_tables(imu_path, vi_path)
    k = np.arange(imu.shape[0])
    name = name or os.path.splitext(imu_path)[0]
    rot_v, pos_v, good, tracked = _vicon_truth(vi_path, vi, name, max_bridge_s)
    gyro = imu[:, 4:7].copy()
    acc = oxiod_specific_force(imu[:, 7:10], imu[:, 10:13])
    est = _oxiod_alignment(imu_path, vi_path, gyro, rot_v, tracked, align)
    rot, pos, valid, j = _imu_frame_truth(est, rot_v, pos_v, good)
    meta_align = {key: (v.tolist() if isinstance(v, np.ndarray) else v) for key, v in est.items()}
    if valid.any():
        f_world = np.einsum("nij,nj->ni", rot[valid], acc[valid]).mean(0)
        meta_align["mean_world_specific_force"] = f_world.tolist()
    runs = [(a, b) for a, b in _runs(valid) if b - a >= 2]
    if not runs:
        raise DataFormatError(vi_path, None, "no usable sample left (Vicon dropouts)")
    meta = {"domain": domain, "source": "oxiod", "rate_hz": 100.0,
            "units": {u: v for u, v in UNITS.items() if u != "vel"},  # vel is None
            "files": [imu_path, vi_path], "vicon_alignment": meta_align}
    return [
        ImuSequence(
            name=name if len(runs) == 1 else f"{name}_part{p}",
            t=k[a:b] / 100.0, gyro=gyro[a:b], acc=acc[a:b], rot=rot[a:b],
            pos=pos[a:b].copy(), vel=None,
            meta={**meta, "units": dict(meta["units"]),
                  "vi_lines": (int(j[a]) + 1, int(j[b - 1]) + 1),
                  "vicon_bridged": int(np.count_nonzero(~tracked[j[a:b]]))},
        )
        for p, (a, b) in enumerate(runs)
    ]


def read_oxiod_sequence(
    imu_path: str,
    vi_path: str,
    *,
    name: str | None = None,
    domain: str = "handheld",
    align: bool = True,
    max_bridge_s: float = 0.2,
) -> ImuSequence:
    """:func:`read_oxiod_recording` for a recording that stays in one piece.

    Raises:
      DataFormatError: naming the vi file when Vicon dropouts split the recording into several
        parts (use :func:`read_oxiod_recording` or :func:`load_oxiod` to get the parts).
    """
    parts = read_oxiod_recording(imu_path, vi_path, name=name, domain=domain, align=align,
                                 max_bridge_s=max_bridge_s)
    if len(parts) > 1:
        raise DataFormatError(
            vi_path, parts[0].meta["vi_lines"][1] + 1,
            f"Vicon dropouts split this recording into {len(parts)} parts; read it with "
            "read_oxiod_recording",
        )
    return parts[0]


def list_oxiod_sequences(root: str, domain: str = "handheld") -> list[tuple[str, int]]:
    """(data folder, sequence number) pairs found under ``<root>/<domain>/data*/syn/imu*.csv``."""
    base = os.path.join(root, domain)
    if not os.path.isdir(base):
        raise DataFormatError(base, None, "OxIOD domain folder not found")
    out = []
    for path in glob.glob(os.path.join(base, "data*", "syn", "imu*.csv")):
        m = re.search(r"(data\d+)[/\\]syn[/\\]imu(\d+)\.csv$", path)
        if m:
            out.append((m.group(1), int(m.group(2))))
    if not out:
        raise DataFormatError(base, None, "no data*/syn/imu*.csv files found")
    return sorted(out, key=lambda x: (int(x[0][4:]), x[1]))


def load_oxiod(
    root: str, items, domain: str = "handheld", *, align: bool = True,
    max_bridge_s: float = 0.2,
) -> list[ImuSequence]:
    """Read the given (data folder, sequence number) pairs of an OxIOD domain.

    Each recording is read by :func:`read_oxiod_recording` (Vicon dropouts up to
    ``max_bridge_s`` seconds are bridged, longer ones split it into parts; ``align`` turns the
    Vicon-to-IMU alignment on or off).

    Raises:
      DataFormatError: naming a missing folder or file.
    """
    out = []
    for folder, j in items:
        syn = os.path.join(root, domain, folder, "syn")
        if not os.path.isdir(syn):
            raise DataFormatError(syn, None, "OxIOD syn folder not found")
        out += read_oxiod_recording(
            os.path.join(syn, f"imu{j}.csv"),
            os.path.join(syn, f"vi{j}.csv"),
            name=f"{domain}/{folder}/imu{j}",
            domain=domain,
            align=align,
            max_bridge_s=max_bridge_s,
        )
    return out



# --------------------------------------------------------------------------------------------
# The oxiod data source (pidio_jax.data.sources)
# --------------------------------------------------------------------------------------------
def data_block(c) -> None:
    """The oxiod fields of a data config ``c``: the paper's handheld test recordings; an empty
    train split (every recording found on disk that is not a test or validation one); the
    Vicon-to-IMU alignment (``align_vicon``) is a field of :data:`SOURCE`."""
    c.splits.test = tuple(f"{d}/imu{j}" for d, j in OXIOD_HANDHELD_TEST)
    c.splits.train = ()  # empty: every sequence found on disk that is not a test one


def parse_oxiod_id(s: str) -> tuple[str, int]:
    """("data1", 2) of a recording id "data1/imu2"."""
    folder, imu = s.split("/")
    return folder, int(imu.replace("imu", ""))


def load(data_cfg, ids) -> dict[str, list[ImuSequence]]:
    """The recordings ``ids[split]`` ("data<k>/imu<j>") of each split of the OxIOD domain
    ``data_cfg.domain`` under ``data_cfg.root`` (:func:`load_oxiod`, with
    ``data_cfg.align_vicon`` and ``data_cfg.max_bridge_s``), as {"train": [...], "test": [...],
    "val": [...]}; an empty train split is every recording found
    (:func:`list_oxiod_sequences`) that is not a test or validation one."""
    test_ids = [parse_oxiod_id(s) for s in ids["test"]]
    val_items = [parse_oxiod_id(s) for s in ids["val"]]
    if ids["train"]:
        train_items = [parse_oxiod_id(s) for s in ids["train"]]
    else:
        found = list_oxiod_sequences(data_cfg.root, data_cfg.domain)
        train_items = [x for x in found if x not in test_ids and x not in val_items]
    kw = {"align": bool(data_cfg.get("align_vicon", True)),
          "max_bridge_s": float(data_cfg.get("max_bridge_s", 0.2))}
    return {"train": load_oxiod(data_cfg.root, train_items, data_cfg.domain, **kw),
            "test": load_oxiod(data_cfg.root, test_ids, data_cfg.domain, **kw),
            "val": load_oxiod(data_cfg.root, val_items, data_cfg.domain, **kw)}


#: The oxiod source (:class:`pidio_jax.registry.Source`). Its own field ``align_vicon``
#: estimates and removes the Vicon-to-IMU rotation and time offset per recording
#: (:func:`read_oxiod_recording`); False keeps the Vicon object frame as it is. Its configs
#: saved before truth dropouts were bridged read ``max_bridge_s`` 0 (split at every dropout),
#: which keeps their windows.
SOURCE = Source(
    "oxiod", "OxIOD: phone IMU with Vicon truth (100 Hz syn files)", "handheld",
    HANDHELD_NOISE, data_block, load, root_env="OXIOD_ROOT",
    root_what="OxIOD root (the folder holding the <domain>/data*/syn folders)",
    rate=Rate.fixed(100), since={"data.max_bridge_s": 0.0},
    fields=(Field("data.align_vicon", True, "True or False", is_bool,
                  "Estimate and remove the Vicon-to-IMU rotation and time offset.",
                  optional=True),))
