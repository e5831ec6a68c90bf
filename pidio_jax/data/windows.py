"""Windowed datasets: raw inputs, PI features, relative-pose labels, covariance, batching."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence

import numpy as np

from pidio_jax import lie
from pidio_jax.data import _cache
from pidio_jax.data.types import ImuSequence, Windows

log = logging.getLogger(__name__)

_VERSION = 2  # 2: label_pi (the truth's preintegrated velocity and position change)
_CACHED = ("pi_forster", "pi_accurate", "label_se3", "label_log", "label_pi", "seq_index",
           "start")
_PI_BLOCK = 65536  # chunks per pi_features call (bounds peak memory; results are identical)
#: The modules whose code computes the cached arrays (with what they import: lie, constants,
#: types; see :func:`pidio_jax.data._cache.code_digest`). The readers and the synthetic
#: generator shape the sequences, whose arrays the key hashes.
CODE_MODULES = ("pidio_jax.data.windows", "pidio_jax.preintegration")


def window_starts(n: int, window: int, stride: int) -> np.ndarray:
    """First-sample indices of the windows of a sequence of n samples.

    A window starting at s uses samples s .. s+window-1 as inputs and the poses at
    s, s+chunk, ..., s+window as label endpoints, so s + window <= n - 1.
    """
    if n <= window:
        return np.zeros(0, np.int64)
    return np.arange(0, n - window, stride, dtype=np.int64)


@lie.numpy64(2, 1, 2, 1)
def _relative_pose_and_log(rot_a, pos_a, rot_b, pos_b):
    """(T_a^-1 T_b, its se3_log) of world-from-body poses, float64 (see lie.relative_pose)."""
    rel = lie.relative_pose(rot_a, pos_a, rot_b, pos_b)
    return rel, lie.se3_log(rel)


def sequence_velocity(seq: ImuSequence) -> np.ndarray:
    """(N, 3) float64 world-frame velocity (m/s) of a sequence: its own ``vel`` where the source
    has one (synthetic truth, KITTI oxts, EuRoC), else central differences of the positions at
    the sequence's own timestamps (``np.gradient``: exact for positions quadratic in time,
    one-sided at the ends), e.g. for OxIOD's Vicon poses."""
    if seq.vel is not None:
        return np.asarray(seq.vel, np.float64)
    if len(seq) < 2:
        return np.zeros((len(seq), 3))
    return np.gradient(np.asarray(seq.pos, np.float64), np.asarray(seq.t, np.float64), axis=0,
                       edge_order=2 if len(seq) > 2 else 1)


def preintegration_targets(
    rot_i: np.ndarray, pos_i: np.ndarray, vel_i: np.ndarray, pos_j: np.ndarray,
    vel_j: np.ndarray, dt_ij: np.ndarray, gravity=None,
) -> np.ndarray:
    """What noise-free, calibrated IMU samples preintegrate to between two true states.

    Forster et al. (2017), eqs. (33): ``dv* = R_i^T (v_j - v_i - g dt_ij)`` and ``dp* = R_i^T
    (p_j - p_i - v_i dt_ij - g dt_ij^2 / 2)``, with world-from-body ``R_i``, world position ``p``
    (m), world velocity ``v`` (m/s), world gravity ``g`` (default ``(0, 0, -9.80665)``) and the
    interval ``dt_ij`` (s). These are the velocity and position parts of the PI features of
    the interval, in the body frame at ``i``, with the initial velocity and gravity removed.

    Args:
      rot_i: (..., 3, 3); pos_i, vel_i, pos_j, vel_j: (..., 3); dt_ij: (...).

    Returns:
      (..., 6) float64 ``[dv*, dp*]``.
    """
    from pidio_jax import constants

    g = np.array((0.0, 0.0, -constants.STANDARD_GRAVITY) if gravity is None else gravity,
                 np.float64)
    dt = np.asarray(dt_ij, np.float64)[..., None]
    dv_w = vel_j - vel_i - g * dt
    dp_w = pos_j - pos_i - vel_i * dt - 0.5 * g * dt * dt
    rt = np.swapaxes(np.asarray(rot_i, np.float64), -1, -2)
    return np.concatenate([np.einsum("...ij,...j->...i", rt, dv_w),
                           np.einsum("...ij,...j->...i", rt, dp_w)], -1)


def _pi_features_blocks(
    gyro: np.ndarray, acc: np.ndarray, dt: np.ndarray, method: str
) -> np.ndarray:
    """pi_features over (U, chunk, 3) chunks, in blocks; returns (U, 9) float32."""
    from pidio_jax.preintegration import pi_features  # lazy: jax is imported only when needed

    out = np.empty((gyro.shape[0], 9), np.float32)
    for a in range(0, gyro.shape[0], _PI_BLOCK):
        b = min(a + _PI_BLOCK, gyro.shape[0])
        f = pi_features(gyro[a:b], acc[a:b], dt[a:b], chunk=gyro.shape[1], method=method)
        out[a:b] = np.asarray(f)[:, 0, :]
    return out


def make_windows(
    seqs: Sequence[ImuSequence],
    *,
    window: int = 200,
    chunk: int = 10,
    stride: int = 10,
    cache_dir: str | None = None,
) -> Windows:
    """Cut windows from sequences and compute labels and PI features.

    Windows of ``window`` samples start every ``stride`` samples in each sequence (see
    :func:`window_starts`); each holds S = window // chunk odometry steps. Step i of the window
    starting at s has the label ``T*_{s+i c}^-1 T*_{s+(i+1) c}`` (float64 math, stored float32)
    and its log ``[rho, phi]`` (same convention as :func:`pidio_jax.lie.se3_log`).

    PI features depend only on the chunk's samples (preintegration restarts at each step), so
    they are computed once for every distinct chunk start with one vectorised
    :func:`pidio_jax.pi_features` call per method (in blocks of 65536 chunks) and gathered into
    the windows; this equals calling ``pi_features`` on each window's raw samples.

    Args:
      seqs: sequences (ImuSequence).
      window: samples per window (multiple of ``chunk``).
      chunk: samples per odometry step.
      stride: samples between window starts (10 for training, 200 for evaluation).
      cache_dir: if given, features and labels are cached in
        ``<cache_dir>/windows_<hash>.npz``, named by a digest of the sequences' arrays and the
        window settings; the key stored inside also covers the package version and the code
        of :data:`CODE_MODULES` and what they import (:func:`pidio_jax.data._cache.stamped_key`),
        so a file written by other code, or an invalid or partial file, is rebuilt.

    Returns:
      :class:`Windows` (see its docstring for shapes and units).
    """
    if window % chunk:
        raise ValueError(f"window={window} must be a multiple of chunk={chunk}")
    steps = window // chunk
    names = tuple(s.name for s in seqs)
    offsets, seq_index, start = _window_layout(seqs, window, stride)
    gstart = offsets[seq_index] + start  # global first-sample index
    w = start.size
    imu32, tcat, dtcat = _concat_inputs(seqs, offsets)
    idx = gstart[:, None] + np.arange(window)[None]
    raw = imu32[idx] if w else np.zeros((0, window, 6), np.float32)
    dt = dtcat.astype(np.float32)[idx] if w else np.zeros((0, window), np.float32)

    path = key = None
    if cache_dir:
        name_key = _windows_key(seqs, names, window, chunk, stride)
        path = os.path.join(cache_dir, f"windows_{name_key}.npz")
        key = _cache.stamped_key(name_key, CODE_MODULES)
        z = _cache.load_npz_checked(path, key, _CACHED, _cache_check(w, steps, seq_index, start))
        if z is not None:
            return Windows(raw=raw, dt=dt, sequence_names=names, **z)
    out = _features_and_labels(seqs, gstart, steps, chunk, imu32, tcat, dtcat)
    out.update(seq_index=seq_index, start=start)
    if path:
        _cache.save_npz_atomic(path, key, out)
    return Windows(raw=raw, dt=dt, sequence_names=names, **out)


def _window_layout(seqs, window: int, stride: int):
    """(offsets (len(seqs) + 1,) first global sample of each sequence, seq_index (W,) int32,
    start (W,) int64 first sample of each window in its sequence)."""
    lengths = np.array([len(s) for s in seqs], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    starts_per = [window_starts(int(n), window, stride) for n in lengths]
    seq_index = np.concatenate(
        [np.full(st.size, i, np.int32) for i, st in enumerate(starts_per)] + [np.zeros(0, np.int32)]
    )
    start = np.concatenate(starts_per + [np.zeros(0, np.int64)])
    return offsets, seq_index, start


def _concat(seqs, attr):
    return np.concatenate([getattr(s, attr) for s in seqs]) if seqs else np.zeros((0, 3))


def _concat_inputs(seqs, offsets):
    """The sequences' samples end to end: imu32 (T, 6) float32 [gyro, acc], t (T,) float64 s and
    dt (T,) float64 s (each sample's step to the next; a sequence's last repeats its previous)."""
    gyro, acc = _concat(seqs, "gyro"), _concat(seqs, "acc")
    tcat = np.concatenate([s.t for s in seqs]) if seqs else np.zeros(0)
    dtcat = np.zeros_like(tcat)
    for i in range(len(seqs)):
        a, b = offsets[i], offsets[i + 1]
        if b - a > 1:
            dtcat[a : b - 1] = np.diff(tcat[a:b])
            dtcat[b - 1] = dtcat[b - 2]
    return np.concatenate([gyro, acc], axis=-1).astype(np.float32), tcat, dtcat


def _windows_key(seqs, names, window: int, chunk: int, stride: int) -> str:
    """The hash in a windows cache file's name: the sequences' arrays and the window settings."""
    return _cache.config_hash(
        {
            "v": _VERSION,
            "data": _cache.array_digest(
                [x for s in seqs for x in (s.t, s.gyro, s.acc, s.rot, s.pos)
                 + ((s.vel,) if s.vel is not None else ())]
            ),
            "vel": [s.vel is not None for s in seqs],
            "names": names,
            "window": window,
            "chunk": chunk,
            "stride": stride,
        }
    )


def _cache_check(w: int, steps: int, seq_index: np.ndarray, start: np.ndarray):
    """The content check of a loaded windows cache file (shapes, layout, finite values)."""

    def check(z):
        return (
            z["pi_forster"].shape == (w, steps, 9)
            and z["pi_accurate"].shape == (w, steps, 9)
            and z["label_se3"].shape == (w, steps, 4, 4)
            and z["label_log"].shape == (w, steps, 6)
            and z["label_pi"].shape == (w, steps, 6)
            and np.array_equal(z["seq_index"], seq_index)
            and np.array_equal(z["start"], start)
            and all(np.isfinite(z[k]).all() for k in ("pi_forster", "pi_accurate", "label_log",
                                                    "label_pi"))
        )

    return check


def _features_and_labels(seqs, gstart, steps: int, chunk: int, imu32, tcat, dtcat) -> dict:
    """PI features (both methods) and labels of every window step, computed once per distinct
    chunk start and gathered: arrays of shape (W, steps, ...) (see :class:`Windows`)."""
    w = gstart.size
    chunk_idx = gstart[:, None] + chunk * np.arange(steps)[None]  # (W, S) global chunk starts
    uniq, inverse = np.unique(chunk_idx, return_inverse=True)
    inverse = inverse.reshape(w, steps)
    cidx = uniq[:, None] + np.arange(chunk)[None]
    rot, pos = _concat(seqs, "rot"), _concat(seqs, "pos")
    ends = uniq + chunk
    rel, rel_log = _relative_pose_and_log(rot[uniq], pos[uniq], rot[ends], pos[ends])
    vel = (np.concatenate([sequence_velocity(s) for s in seqs]) if seqs else np.zeros((0, 3)))
    target = preintegration_targets(rot[uniq], pos[uniq], vel[uniq], pos[ends], vel[ends],
                                    tcat[ends] - tcat[uniq])
    g32, a32, d32 = imu32[cidx, :3], imu32[cidx, 3:], dtcat.astype(np.float32)[cidx]
    if w:
        pf = _pi_features_blocks(g32, a32, d32, "forster")
        pa = _pi_features_blocks(g32, a32, d32, "accurate")
    else:
        pf = pa = np.zeros((0, 9), np.float32)
    return {
        "pi_forster": pf[inverse],
        "pi_accurate": pa[inverse],
        "label_se3": rel.astype(np.float32)[inverse],
        "label_log": rel_log.astype(np.float32)[inverse],
        "label_pi": target.astype(np.float32)[inverse],
    }


def label_covariance(label_log: np.ndarray) -> np.ndarray:
    """Empirical covariance (6, 6) float64 of label log vectors (W, S, 6) over all steps.

    Uses the unbiased estimator (divides by W*S - 1) around the empirical mean.
    """
    x = np.asarray(label_log, np.float64).reshape(-1, 6)
    if x.shape[0] < 2:
        raise ValueError("label_covariance needs at least 2 steps")
    return np.cov(x, rowvar=False)


def batch_iterator(
    num: int,
    batch_size: int,
    *,
    seed: int,
    epoch: int,
    shuffle: bool = True,
    drop_remainder: bool = True,
) -> Iterator[np.ndarray]:
    """Yield int64 index arrays covering range(num) in batches.

    The permutation is a pure function of (seed, epoch): ``default_rng([seed, epoch])``.

    Args:
      num: number of examples.
      batch_size: indices per batch.
      seed: shuffle seed.
      epoch: epoch number (a different permutation per epoch).
      shuffle: if False, indices are in order.
      drop_remainder: drop the last partial batch.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    order = (
        np.random.default_rng([int(seed), int(epoch)]).permutation(num)
        if shuffle
        else np.arange(num, dtype=np.int64)
    ).astype(np.int64)
    stop = (num // batch_size) * batch_size if drop_remainder else num
    for a in range(0, stop, batch_size):
        yield order[a : a + batch_size]


def split_validation(
    seqs: Sequence[ImuSequence], fraction: float, *, min_samples: int = 201
) -> tuple[list, list]:
    """Split each sequence in time: the first (1 - fraction) for training, the tail for validation.

    The cut is contiguous, so no training window overlaps a validation window. Tails shorter
    than ``min_samples`` (default 201: one 2 s window and its end pose at 100 Hz;
    :func:`pidio_jax.data.load_splits` passes 2 s at the data rate, plus one) are not made.
    Validation pieces are named ``<name>/val``.
    """
    train, val = [], []
    for s in seqs:
        n = len(s)
        cut = int(round(n * (1.0 - fraction)))
        if fraction <= 0 or n - cut < min_samples:
            train.append(s)
            continue
        train.append(s.slice(0, cut))
        val.append(s.slice(cut, n, name=f"{s.name}/val"))
    return train, val
