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
    """Fixed-length windows cut from a list of sequences, with labels and PI features.

    W windows of ``window`` samples, S = window // chunk odometry steps each.

    Attributes:
      raw: (W, window, 6) float32, columns [gyro xyz rad/s, acc xyz m/s^2].
      dt: (W, window) float32 seconds, dt[w, k] = t[start + k + 1] - t[start + k].
      pi_forster: (W, S, 9) float32 Forster PI features [so3_log(dR), dv, dp] per step.
      pi_accurate: (W, S, 9) float32 accurate PI features, same layout.
      label_se3: (W, S, 4, 4) float32 relative poses T*_i^-1 T*_{i+1}, T*_i the ground-truth
        pose at sample start + i * chunk.
      label_log: (W, S, 6) float32 se3_log(label_se3), ordered [rho (m), phi (rad)].
      label_pi: (W, S, 6) float32 preintegration targets [dv* (m/s), dp* (m)] of each step:
        what noise-free, calibrated samples preintegrate to, from the true rotation, velocity
        and position at the step's ends (:func:`pidio_jax.data.windows.preintegration_targets`).
      seq_index: (W,) int32 index into ``sequence_names``.
      start: (W,) int64 index of the window's first sample in its sequence.
      sequence_names: names of the sequences the windows were cut from.
    """

    raw: np.ndarray
    dt: np.ndarray
    pi_forster: np.ndarray
    pi_accurate: np.ndarray
    label_se3: np.ndarray
    label_log: np.ndarray
    label_pi: np.ndarray
    seq_index: np.ndarray
    start: np.ndarray
    sequence_names: tuple

    def __len__(self) -> int:
        return int(self.raw.shape[0])

    def inputs(self, mode: str, *, pi_layer: bool = False, index=None) -> np.ndarray:
        """Model inputs for ``mode`` in {"raw", "forster", "accurate"}: (W, window, 6) raw,
        (W, S, 9) PI features, or with ``pi_layer`` (end-to-end PI-Net, which computes its
        features itself) (W, window, 7) raw samples and intervals [gyro, acc, dt]. ``index``
        (an index array) selects windows before anything is copied."""
        if pi_layer:
            if mode == "raw":
                raise ValueError("pi_layer needs a PI mode ('forster' or 'accurate')")
            sel = slice(None) if index is None else index
            return np.concatenate([self.raw[sel], self.dt[sel][..., None].astype(self.raw.dtype)],
                                  -1)
        table = {"raw": self.raw, "forster": self.pi_forster, "accurate": self.pi_accurate}
        if mode not in table:
            raise ValueError(f"unknown input mode {mode!r}; expected one of {sorted(table)}")
        return table[mode] if index is None else table[mode][index]

    def training_inputs(self, mode: str, *, pi_layer: bool = False,
                        index=None) -> tuple[np.ndarray, np.ndarray]:
        """(model inputs, the inputs the normalisation statistics come from), float32.

        The two are the same array (:meth:`inputs`) except for the end-to-end PI-Net
        (``pi_layer``), whose inputs are raw windows (W, window, 7) and whose LSTM sees PI
        features: its statistics come from the windows' fixed PI features (W, S, 9), the
        features of the identity calibration, which its untrained layer computes.
        """
        x = np.ascontiguousarray(self.inputs(mode, pi_layer=pi_layer, index=index), np.float32)
        stats = np.asarray(self.inputs(mode, index=index), np.float32) if pi_layer else x
        return x, stats
