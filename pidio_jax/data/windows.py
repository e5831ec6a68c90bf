"""Windowed datasets as flat streams: raw samples, per-chunk PI features and relative-pose labels,
window starts; streaming statistics, covariance, batching."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence

import numpy as np

from pidio_jax import lie
from pidio_jax.data import _cache
from pidio_jax.data.types import ImuSequence, Windows

log = logging.getLogger(__name__)

_VERSION = 3  # the cached layout: per-chunk arrays (label_pi included)
_CACHED = ("pi_forster", "pi_accurate", "label_se3", "label_log", "label_pi", "chunk_start")
_PI_BLOCK = 65536  # chunks per pi_features call (bounds peak memory; results are identical)
_LABEL_BLOCK = 4 * 65536  # chunks per label block (a multiple of lie.numpy64's 65536)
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


def _pi_features_blocks(imu32: np.ndarray, dt32: np.ndarray, first: np.ndarray, chunk: int,
                        method: str) -> np.ndarray:
    """pi_features of the chunks starting at stream rows ``first`` (U,), gathered from the
    streams in blocks of :data:`_PI_BLOCK` chunks; returns (U, 9) float32."""
    from pidio_jax.preintegration import pi_features  # lazy: jax is imported only when needed

    out = np.empty((first.shape[0], 9), np.float32)
    for a in range(0, first.shape[0], _PI_BLOCK):
        b = min(a + _PI_BLOCK, first.shape[0])
        cidx = first[a:b, None] + np.arange(chunk)[None]
        f = pi_features(imu32[cidx, :3], imu32[cidx, 3:], dt32[cidx], chunk=chunk,
                        method=method)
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
    """Cut windows from sequences and compute labels and PI features, once per chunk.

    Windows of ``window`` samples start every ``stride`` samples in each sequence (see
    :func:`window_starts`); each holds S = window // chunk odometry steps. Step i of the window
    starting at s is the chunk of samples s + i c .. s + (i+1) c - 1, with the label
    ``T*_{s+i c}^-1 T*_{s+(i+1) c}`` (float64 math, stored float32) and its log ``[rho, phi]``
    (same convention as :func:`pidio_jax.lie.se3_log`).

    Nothing is stored per window but where it starts (:class:`Windows`): the samples go into
    float32 streams (the sequences end to end), and features and labels are computed once for
    every distinct chunk start. PI features depend only on the chunk's samples (preintegration
    restarts at each step), so one vectorised :func:`pidio_jax.pi_features` call per method
    (in blocks of 65536 chunks) over the distinct chunks equals calling it on each window's
    raw samples. A window's chunks are ``first_chunk + k * chunk_step`` whenever every window
    of every sequence follows the same step, checked here: step 1 when ``stride`` is a multiple
    of ``chunk`` (the chunks of a sequence are then every chunk-th sample), step chunk // stride
    when ``stride`` divides ``chunk`` and every sequence holds at least that many windows;
    otherwise ``chunk_table`` lists each window's chunks.

    Args:
      seqs: sequences (ImuSequence).
      window: samples per window (multiple of ``chunk``).
      chunk: samples per odometry step.
      stride: samples between window starts (10 for training, 200 for evaluation).
      cache_dir: if given, the per-chunk features and labels are cached in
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
    imu32, dt32 = _streams(seqs, offsets)
    chunk_start, first_chunk, chunk_step, chunk_table = _chunk_layout(
        seqs, offsets, seq_index, start, steps, chunk)
    layout = dict(imu=imu32, dt=dt32, gstart=gstart, first_chunk=first_chunk,
                  chunk_step=chunk_step, chunk_table=chunk_table, seq_index=seq_index,
                  start=start, sequence_names=names, window=window, chunk=chunk)

    path = key = None
    if cache_dir:
        name_key = _windows_key(seqs, names, window, chunk, stride)
        path = os.path.join(cache_dir, f"windows_{name_key}.npz")
        key = _cache.stamped_key(name_key, CODE_MODULES)
        z = _cache.load_npz_checked(path, key, _CACHED, _cache_check(chunk_start))
        if z is not None:
            z.pop("chunk_start")
            return Windows(**layout, **z)
    out = _features_and_labels(seqs, offsets, chunk_start, chunk, imu32, dt32)
    if path:
        _cache.save_npz_atomic(path, key, {**out, "chunk_start": chunk_start})
    return Windows(**layout, **out)


def _window_layout(seqs, window: int, stride: int):
    """(offsets (len(seqs) + 1,) first global sample of each sequence, seq_index (W,) int32,
    start (W,) int64 first sample of each window in its sequence)."""
    lengths = np.array([len(s) for s in seqs], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    starts_per = [window_starts(int(n), window, stride) for n in lengths]
    seq_index = np.concatenate(
        [np.full(st.size, i, np.int32) for i, st in enumerate(starts_per)] + [np.zeros(0, np.int32)]
    )
    start = np.concatenate(starts_per + [np.zeros(0, np.int64)])
    return offsets, seq_index, start


def _sequence_chunks(start, steps: int, chunk: int):
    """(the sorted distinct chunk starts (U_s,) of one sequence's windows ``start`` (W_s,), the
    rows of each window's chunks among them (W_s, S) int64)."""
    k = chunk * np.arange(steps, dtype=np.int64)
    if not start.size:
        return np.zeros(0, np.int64), np.zeros((0, steps), np.int64)
    local = np.unique(start[:, None] + k[None])
    return local, np.searchsorted(local, start[:, None] + k[None])


def _chunk_layout(seqs, offsets, seq_index, start, steps: int, chunk: int):
    """The distinct chunks of the windows and each window's chunks, sequence by sequence.

    Returns:
      (chunk_start (U,) int64 first stream row of each distinct chunk, ascending; first_chunk
      (W,) int32; chunk_step (int, 0 when the table is needed); chunk_table (W, S) int32 or
      None).
    """
    bounds = np.concatenate([[0], np.cumsum(np.bincount(seq_index, minlength=len(seqs)))])
    starts, firsts, steps_seen, base = [], [], set(), 0
    for i in range(len(seqs)):
        local, rows = _sequence_chunks(start[bounds[i] : bounds[i + 1]], steps, chunk)
        starts.append(offsets[i] + local)
        firsts.append((base + rows[:, 0]).astype(np.int32) if steps else rows[:, :0])
        if rows.shape[0] and steps > 1:
            step = int(rows[0, 1] - rows[0, 0])
            follows = np.array_equal(rows, rows[:, :1] + step * np.arange(steps)[None])
            steps_seen.add(step if follows else 0)
        base += local.size
    chunk_start = np.concatenate(starts + [np.zeros(0, np.int64)])
    first = np.concatenate(firsts + [np.zeros(0, np.int32)]).astype(np.int32)
    if len(steps_seen) <= 1 and 0 not in steps_seen:
        return chunk_start, first, (steps_seen.pop() if steps_seen else 1), None
    table, base = np.empty((first.size, steps), np.int32), 0  # no single step: every row
    for i in range(len(seqs)):
        local, rows = _sequence_chunks(start[bounds[i] : bounds[i + 1]], steps, chunk)
        table[bounds[i] : bounds[i + 1]] = base + rows
        base += local.size
    return chunk_start, first, 0, table


def _streams(seqs, offsets):
    """The sequences' samples end to end: imu (T, 6) float32 [gyro, acc] and dt (T,) float32 s
    (each sample's step to the next, computed in float64; a sequence's last repeats its
    previous)."""
    total = int(offsets[-1])
    imu = np.empty((total, 6), np.float32)
    dt = np.zeros(total, np.float32)
    for i, s in enumerate(seqs):
        a, b = int(offsets[i]), int(offsets[i + 1])
        imu[a:b, :3] = s.gyro
        imu[a:b, 3:] = s.acc
        if b - a > 1:
            d = np.diff(np.asarray(s.t, np.float64))
            dt[a : b - 1] = d
            dt[b - 1] = d[-1]
    return imu, dt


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


def _cache_check(chunk_start: np.ndarray):
    """The content check of a loaded windows cache file (shapes, chunks, finite values)."""
    u = chunk_start.shape[0]

    def check(z):
        return (
            z["pi_forster"].shape == (u, 9)
            and z["pi_accurate"].shape == (u, 9)
            and z["label_se3"].shape == (u, 4, 4)
            and z["label_log"].shape == (u, 6)
            and z["label_pi"].shape == (u, 6)
            and np.array_equal(z["chunk_start"], chunk_start)
            and all(np.isfinite(z[k]).all() for k in ("pi_forster", "pi_accurate", "label_log",
                                                    "label_pi"))
        )

    return check


def _label_blocks(u: int) -> list[tuple[int, int]]:
    """[lo, hi) blocks of :data:`_LABEL_BLOCK` chunks; a last block of at most 8192 chunks
    joins the one before, so that :func:`pidio_jax.lie.numpy64` splits every block as it
    splits the whole (its blocks of 65536 start at multiples of 65536 either way)."""
    edges = list(range(0, u, _LABEL_BLOCK)) + [u]
    if len(edges) > 2 and edges[-1] - edges[-2] <= 8192:
        del edges[-2]
    return list(zip(edges[:-1], edges[1:], strict=True))


class _Velocity:
    """:func:`sequence_velocity` of sequence i, the last one computed kept (the blocks visit
    the sequences in order)."""

    def __init__(self, seqs):
        self.seqs, self.i, self.vel = seqs, -1, None

    def __call__(self, i: int) -> np.ndarray:
        if i != self.i:
            self.i, self.vel = i, sequence_velocity(self.seqs[i])
        return self.vel


def _truth_at(seqs, offsets, rows: np.ndarray, velocity: _Velocity):
    """The truth at the stream rows ``rows`` (N,), ascending: rotation (N, 3, 3), position,
    velocity (N, 3) and time (N,), float64, gathered sequence by sequence."""
    n = rows.shape[0]
    rot, pos, vel, t = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    seq_of = np.searchsorted(offsets, rows, side="right") - 1
    cuts = np.flatnonzero(np.diff(seq_of)) + 1
    for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [n]]), strict=True):
        if a == b:
            continue
        s, local = seqs[seq_of[a]], rows[a:b] - offsets[seq_of[a]]
        rot[a:b], pos[a:b] = np.asarray(s.rot)[local], np.asarray(s.pos)[local]
        vel[a:b], t[a:b] = velocity(seq_of[a])[local], np.asarray(s.t, np.float64)[local]
    return rot, pos, vel, t


def _features_and_labels(seqs, offsets, chunk_start, chunk: int, imu32, dt32) -> dict:
    """PI features (both methods) and labels of every distinct chunk: arrays of shape (U, ...)
    (see :class:`Windows`). The truth at the chunks' ends is gathered from the sequences in
    blocks of chunks (:func:`_label_blocks`), so no float64 copy of the sequences is made."""
    u = chunk_start.shape[0]
    out = {"label_se3": np.empty((u, 4, 4), np.float32),
           "label_log": np.empty((u, 6), np.float32),
           "label_pi": np.empty((u, 6), np.float32)}
    velocity = _Velocity(seqs)
    for lo, hi in _label_blocks(u):
        rot_a, pos_a, vel_a, t_a = _truth_at(seqs, offsets, chunk_start[lo:hi], velocity)
        rot_b, pos_b, vel_b, t_b = _truth_at(seqs, offsets, chunk_start[lo:hi] + chunk,
                                             velocity)
        rel, rel_log = _relative_pose_and_log(rot_a, pos_a, rot_b, pos_b)
        out["label_se3"][lo:hi] = rel
        out["label_log"][lo:hi] = rel_log
        out["label_pi"][lo:hi] = preintegration_targets(rot_a, pos_a, vel_a, pos_b, vel_b,
                                                        t_b - t_a)
    for method in ("forster", "accurate"):
        out[f"pi_{method}"] = (_pi_features_blocks(imu32, dt32, chunk_start, chunk, method)
                               if u else np.zeros((0, 9), np.float32))
    return out


def sample_weights(w: Windows, index=None) -> np.ndarray:
    """(T,) int64 how many of the windows ``index`` (all) hold each stream sample (a
    difference array over the windows' first and one-past-last samples)."""
    g = w.gstart[np.arange(len(w)) if index is None else np.asarray(index)]
    diff = np.bincount(g, minlength=w.imu.shape[0] + 1)
    diff -= np.bincount(g + w.window, minlength=w.imu.shape[0] + 1)
    return np.cumsum(diff[:-1])


def chunk_weights(w: Windows, index=None) -> np.ndarray:
    """(U,) int64 how many of the windows ``index`` (all) hold each chunk."""
    i = np.arange(len(w)) if index is None else np.asarray(index)
    u = w.label_log.shape[0]
    if w.chunk_table is not None:
        return np.bincount(w.chunk_table[i].reshape(-1), minlength=u)
    first = w.first_chunk[i].astype(np.int64)
    out = np.zeros(u, np.int64)
    for k in range(w.steps):
        out += np.bincount(first + k * w.chunk_step, minlength=u)
    return out


def weighted_moments(x: np.ndarray, weights: np.ndarray, *, block: int = 1 << 20
                     ) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean (C,), second central moment matrix (C, C) (sum of weighted outer products of the
    deviations, not divided) and total weight of the rows of ``x`` (N, C), each row counted
    ``weights`` (N,) times; float64 accumulation in blocks of ``block`` rows (two passes: the
    mean, then the deviations). Equals the moments of the rows repeated, up to float64
    rounding."""
    x2 = x.reshape(x.shape[0], -1)
    n = int(weights.sum())
    s = np.zeros(x2.shape[1])
    for a in range(0, x2.shape[0], block):
        s += weights[a : a + block].astype(np.float64) @ x2[a : a + block].astype(np.float64)
    mean = s / max(n, 1)
    m2 = np.zeros((x2.shape[1], x2.shape[1]))
    for a in range(0, x2.shape[0], block):
        d = x2[a : a + block].astype(np.float64) - mean
        m2 += (d * weights[a : a + block, None]).T @ d
    return mean, m2, n


def training_statistics(w: Windows, index, mode: str) -> dict:
    """The normalisation statistics and label covariance of the training windows ``index``,
    from the streams (no window is materialised).

    Each stream sample (``mode`` "raw") or chunk (PI modes, and the labels) counts as many
    times as the selected windows hold it, so the results equal
    :func:`pidio_jax.models.normalization_stats` and :func:`label_covariance` of the
    materialised windows up to float64 rounding.

    Args:
      w: the training :class:`Windows`.
      index: (W',) the selected windows.
      mode: "raw" | "forster" | "accurate": the inputs the statistics are of (the end-to-end
        PI-Net's are of its mode's fixed PI features).

    Returns:
      dict of float64 ``input_mean``/``input_std`` (C,), ``output_mean``/``output_std`` (6,)
      (stds floored at 1e-6, as :func:`pidio_jax.models.normalization_stats`) and
      ``label_covariance`` (6, 6) (unbiased, as :func:`label_covariance`).
    """
    cw = chunk_weights(w, index)
    if mode == "raw":
        xm, xm2, xn = weighted_moments(w.imu, sample_weights(w, index))
    else:
        xm, xm2, xn = weighted_moments(getattr(w, f"pi_{mode}"), cw)
    ym, ym2, yn = weighted_moments(w.label_log, cw)
    if yn < 2:
        raise ValueError("label_covariance needs at least 2 steps")
    return {
        "input_mean": xm,
        "input_std": np.maximum(np.sqrt(np.diag(xm2) / max(xn, 1)), 1e-6),
        "output_mean": ym,
        "output_std": np.maximum(np.sqrt(np.diag(ym2) / yn), 1e-6),
        "label_covariance": ym2 / (yn - 1),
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
