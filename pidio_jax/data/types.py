"""Core data types shared by every data source (synthetic, KITTI raw, OxIOD)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


class DataFormatError(ValueError):
    """A data file is missing or malformed.

    The message always names the file and, where one applies, the 1-based line number, e.g.
    ``"/data/oxts/timestamps.txt, line 17: timestamp goes backwards (...)"``.

    Attributes:
      path: the offending file or folder.
      line: 1-based line number, or None when the problem is not tied to a line.
    """

    def __init__(self, path: Any, line: int | None, message: str):
        self.path = str(path)
        self.line = line
        where = self.path if line is None else f"{self.path}, line {line}"
        super().__init__(f"{where}: {message}")


@dataclasses.dataclass(frozen=True)
class ImuSequence:
    """One contiguous IMU recording with ground truth at the IMU rate.

    Attributes:
      name: unique name, e.g. ``"drive_05"``, ``"kitti_07"``, ``"handheld/data1/imu2"``.
      t: (N,) float64 timestamps in seconds (relative to the sequence start for synthetic and
        OxIOD data; relative to the drive's first extract timestamp for KITTI).
      gyro: (N, 3) float64 body angular rate, rad/s.
      acc: (N, 3) float64 body-frame specific force (gravity included; a level sensor at
        rest reads about +9.81 m/s^2 on its upward axis), m/s^2.
      rot: (N, 3, 3) float64 ground-truth world-from-body rotation (world z up, gravity
        (0, 0, -9.80665) m/s^2 in the world frame).
      pos: (N, 3) float64 ground-truth body position in the world frame, m.
      vel: (N, 3) float64 world-frame velocity, m/s, or None when the source has none.
      meta: dict with at least ``domain`` ("driving" | "handheld"), ``rate_hz``, ``units``,
        ``source`` (e.g. "synthetic", "kitti_raw", "oxiod") and ``files`` (list of source
        paths, empty for synthetic data).

    Arrays are float64 so that positions of kilometre-scale trajectories keep millimetre
    precision; :func:`pidio_jax.data.make_windows` produces the float32 model inputs.
    """

    name: str
    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    rot: np.ndarray
    pos: np.ndarray
    vel: np.ndarray | None
    meta: dict

    def __post_init__(self):
        n = self.t.shape[0]
        shapes = {"gyro": (n, 3), "acc": (n, 3), "rot": (n, 3, 3), "pos": (n, 3)}
        if self.vel is not None:
            shapes["vel"] = (n, 3)
        for key, shape in shapes.items():
            got = getattr(self, key).shape
            if got != shape:
                raise ValueError(f"ImuSequence {self.name!r}: {key} has shape {got}, want {shape}")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Duration in seconds (last minus first timestamp)."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0

    def slice(self, start: int, stop: int, name: str | None = None) -> ImuSequence:
        """Sub-sequence of samples [start, stop) (times are kept, not re-based)."""
        sl = slice(start, stop)
        return ImuSequence(
            name=name or self.name,
            t=self.t[sl],
            gyro=self.gyro[sl],
            acc=self.acc[sl],
            rot=self.rot[sl],
            pos=self.pos[sl],
            vel=None if self.vel is None else self.vel[sl],
            meta={
                k: (v[sl] if isinstance(v, np.ndarray) and v.shape[:1] == self.t.shape else v)
                for k, v in self.meta.items()
            },
        )


@dataclasses.dataclass(frozen=True)
class Windows:
    """Fixed-length windows cut from a list of sequences, stored as flat streams.

    Each sample is stored once: the split's sequences end to end as float32 streams (T
    samples), the PI features and labels once per distinct chunk start (U chunks, the odometry
    steps the windows hold), and per window only where it starts. W windows of ``window``
    samples hold S = window // chunk steps each; step k of window w is chunk
    ``first_chunk[w] + k * chunk_step`` (or ``chunk_table[w, k]`` where the windows' chunks do
    not follow one step, see :func:`pidio_jax.data.make_windows`).

    Attributes:
      imu: (T, 6) float32 samples [gyro xyz rad/s, acc xyz m/s^2] of the sequences end to end.
      dt: (T,) float32 s, ``dt[g] = t[g + 1] - t[g]`` within a sequence (a sequence's last
        sample repeats its previous interval).
      pi_forster: (U, 9) float32 Forster PI features [so3_log(dR), dv, dp] of each chunk.
      pi_accurate: (U, 9) float32 accurate PI features, same layout.
      label_se3: (U, 4, 4) float32 relative pose T*_a^-1 T*_b of each chunk, T*_a and T*_b the
        ground-truth poses at its first sample and at the sample after its last.
      label_log: (U, 6) float32 se3_log(label_se3), ordered [rho (m), phi (rad)].
      label_pi: (U, 6) float32 preintegration targets [dv* (m/s), dp* (m)] of each chunk: what
        noise-free, calibrated samples preintegrate to, from the true rotation, velocity and
        position at the chunk's ends (:func:`pidio_jax.data.windows.preintegration_targets`).
      gstart: (W,) int64 first sample of each window in the streams.
      first_chunk: (W,) int32 each window's first chunk (row of the per-chunk arrays).
      chunk_step: rows between a window's consecutive chunks; 0 when ``chunk_table`` holds them.
      chunk_table: (W, S) int32 the chunks of each window when they follow no single step,
        else None.
      seq_index: (W,) int32 index into ``sequence_names``.
      start: (W,) int64 index of the window's first sample in its sequence.
      sequence_names: names of the sequences the windows were cut from.
      window: samples per window.
      chunk: samples per chunk (odometry step).

    The per-window arrays (:meth:`window_raw`, :meth:`window_dt`, :meth:`per_window`,
    :meth:`inputs`) are gathered from the streams when asked for, for the windows of ``index``:
    for small data, tests, plots and batch-by-batch evaluation. Training gathers its batches on
    the device from the same streams (:mod:`pidio_jax.steps`).
    """

    imu: np.ndarray
    dt: np.ndarray
    pi_forster: np.ndarray
    pi_accurate: np.ndarray
    label_se3: np.ndarray
    label_log: np.ndarray
    label_pi: np.ndarray
    gstart: np.ndarray
    first_chunk: np.ndarray
    chunk_step: int
    chunk_table: np.ndarray | None
    seq_index: np.ndarray
    start: np.ndarray
    sequence_names: tuple
    window: int
    chunk: int

    #: The per-chunk arrays, gathered per window by :meth:`per_window`.
    CHUNK_ARRAYS = ("pi_forster", "pi_accurate", "label_se3", "label_log", "label_pi")

    def __len__(self) -> int:
        return int(self.gstart.shape[0])

    @property
    def steps(self) -> int:
        """S, the odometry steps (chunks) per window."""
        return self.window // self.chunk

    def _index(self, index) -> np.ndarray:
        return np.arange(len(self)) if index is None else np.asarray(index)

    def sample_index(self, index=None) -> np.ndarray:
        """(W', window) int64 stream rows of the samples of the windows ``index`` (all)."""
        return (self.gstart[self._index(index)][:, None]
                + np.arange(self.window, dtype=np.int64)[None])

    def chunk_index(self, index=None) -> np.ndarray:
        """(W', S) int64 rows of the per-chunk arrays of the windows ``index`` (all)."""
        i = self._index(index)
        if self.chunk_table is not None:
            return self.chunk_table[i].astype(np.int64)
        return (self.first_chunk[i].astype(np.int64)[:, None]
                + self.chunk_step * np.arange(self.steps, dtype=np.int64)[None])

    def window_raw(self, index=None) -> np.ndarray:
        """(W', window, 6) float32 raw samples of the windows ``index`` (all), gathered."""
        return self.imu[self.sample_index(index)]

    def window_dt(self, index=None) -> np.ndarray:
        """(W', window) float32 s sample intervals of the windows ``index`` (all), gathered."""
        return self.dt[self.sample_index(index)]

    def per_window(self, name: str, index=None) -> np.ndarray:
        """(W', S, ...) a per-chunk array (one of :attr:`CHUNK_ARRAYS`) at the chunks of the
        windows ``index`` (all), gathered."""
        if name not in self.CHUNK_ARRAYS:
            raise ValueError(f"unknown per-chunk array {name!r}; expected one of "
                             f"{self.CHUNK_ARRAYS}")
        return getattr(self, name)[self.chunk_index(index)]

    def inputs(self, mode: str, *, pi_layer: bool = False, index=None) -> np.ndarray:
        """Model inputs for ``mode`` in {"raw", "forster", "accurate"} of the windows ``index``
        (all), gathered: (W', window, 6) raw, (W', S, 9) PI features, or with ``pi_layer``
        (end-to-end PI-Net, which computes its features itself) (W', window, 7) raw samples and
        intervals [gyro, acc, dt]."""
        if pi_layer:
            if mode == "raw":
                raise ValueError("pi_layer needs a PI mode ('forster' or 'accurate')")
            rows = self.sample_index(index)
            return np.concatenate([self.imu[rows], self.dt[rows][..., None]], -1)
        if mode == "raw":
            return self.window_raw(index)
        if mode not in ("forster", "accurate"):
            raise ValueError(f"unknown input mode {mode!r}; expected one of "
                             "['accurate', 'forster', 'raw']")
        return self.per_window(f"pi_{mode}", index)

    def input_view(self, mode: str, *, pi_layer: bool = False) -> WindowInputs:
        """The inputs of :meth:`inputs`, gathered only for the windows a caller slices."""
        return WindowInputs(self, mode, pi_layer)


class WindowInputs:
    """A lazy (W, ...) array of a :class:`Windows`' model inputs: ``view[a:b]`` (or an index
    array) gathers those windows' inputs (:meth:`Windows.inputs`); ``shape`` and ``len`` are
    the whole array's. Lets batch loops run over a split without materialising its windows."""

    def __init__(self, windows: Windows, mode: str, pi_layer: bool = False):
        self.windows, self.mode, self.pi_layer = windows, mode, pi_layer
        first = windows.inputs(mode, pi_layer=pi_layer, index=np.zeros(0, np.int64))
        self.shape = (len(windows), *first.shape[1:])
        self.dtype = first.dtype

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key) -> np.ndarray:
        idx = np.arange(len(self))[key] if isinstance(key, slice) else np.asarray(key)
        return self.windows.inputs(self.mode, pi_layer=self.pi_layer, index=idx)

    def __array__(self, dtype=None, copy=None):
        x = self[:]
        return x if dtype is None else x.astype(dtype)
