"""A whole recording of any format as the contiguous parts a model predicts over
(``experiments.predict``), its format told by :func:`pidio_jax.data.formats.detect_format`.

Formats (the names of ``predict --format``):

- ``euroc``: an EuRoC/ASL folder holding ``mav0/imu0/data.csv`` (truth from
  ``mav0/state_groundtruth_estimate0/data.csv`` when present);
- ``oxiod``: an OxIOD ``imuN.csv`` (truth from the ``viN.csv`` beside it when present);
- ``kitti``: a KITTI raw extract drive folder (``oxts/``, truth from the OXTS poses);
- ``csv``: a plain CSV ``t,wx,wy,wz,ax,ay,az`` (s, rad/s, m/s^2; header optional; no truth);
- ``recording``: a ROS 1 bag ``NAME.bag``, a ROS 2 bag folder (``metadata.yaml``) or a plain
  CSV with its truth ``NAME.tum`` beside it (:func:`pidio_jax.data.recordings.read_recording`).
"""

from __future__ import annotations

import dataclasses
import os
import types

import numpy as np

from pidio_jax.constants import STANDARD_GRAVITY
from pidio_jax.data import euroc, formats, kitti, oxiod, parsing, plain_csv, recordings
from pidio_jax.data.types import DataFormatError

#: The input formats of :func:`read_input` ("auto": :func:`detect_format`).
INPUT_FORMATS = ("auto", "euroc", "oxiod", "kitti", "csv", "recording")
#: :func:`pidio_jax.data.formats.detect_format`'s formats as input formats.
_AS_INPUT = types.MappingProxyType({
    "ros1": "recording", "ros2": "recording", "csv_tum": "recording", "euroc": "euroc",
    "kitti": "kitti", "oxiod": "oxiod", "csv": "csv"})


@dataclasses.dataclass
class Part:
    """One contiguous piece of a recording: t (M,) s, gyro, acc (M, 3); rot (M, 3, 3) and pos
    (M, 3) world-from-body truth or None; ``t0`` (s) added to ``t`` for the written clock;
    ``driving`` for KITTI (the errors' driving segments)."""

    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    rot: np.ndarray | None = None
    pos: np.ndarray | None = None
    t0: float = 0.0
    driving: bool = False


def detect_format(path: str) -> str:
    """The input format (one of :data:`INPUT_FORMATS` but "auto") of ``path``.

    Raises:
      DataFormatError: nothing at ``path``, or a folder of none of the layouts.
    """
    fmt = formats.detect_format(path)
    if fmt is not None:
        return _AS_INPUT[fmt]
    if os.path.isdir(path):
        raise DataFormatError(path, None, "a folder that is neither EuRoC/ASL (mav0/imu0/"
                              "data.csv), a KITTI extract drive (oxts/) nor a ROS 2 bag "
                              "(metadata.yaml); set the format")
    raise DataFormatError(path, None, "no such file or folder")


def _seq_part(seq, *, t0=0.0, driving=False) -> Part:
    return Part(np.asarray(seq.t), np.asarray(seq.gyro), np.asarray(seq.acc),
                np.asarray(seq.rot), np.asarray(seq.pos), t0=t0, driving=driving)


def read_input(path: str, fmt: str = "auto", max_gap_s: float = 0.2,
               recording_options: dict | None = None) -> list[Part]:
    """The parts of a recording (module docstring).

    Args:
      path: the recording.
      fmt: one of :data:`INPUT_FORMATS`.
      max_gap_s: the longest sample interval kept inside a part of a plain CSV, s (a model's
        ``data.max_bridge_s``).
      recording_options: the keywords of :func:`pidio_jax.data.recordings.read_recording` for
        ``fmt="recording"`` (default: ``max_bridge_s=max_gap_s``).

    Raises:
      DataFormatError: the readers' errors, naming the file.
      ValueError: an unknown ``fmt``.
    """
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt == "recording":
        opts = recording_options or {"max_bridge_s": max_gap_s}
        return [_seq_part(s, t0=float(s.meta["t0_ns"]) * 1e-9)
                for s in recordings.read_recording(path, **opts)]
    if fmt == "csv":
        return [Part(t, gyro, acc) for t, gyro, acc in plain_csv.read_plain_csv_parts(
            path, max_gap_s)]
    if fmt == "kitti":
        return [_seq_part(s, driving=True) for s in kitti.read_kitti_raw_drive(path)]
    if fmt == "oxiod":
        return _read_oxiod(path)
    if fmt == "euroc":
        return _read_euroc(path)
    raise ValueError(f"format {fmt!r}: want one of {INPUT_FORMATS}")


def _read_oxiod(path: str) -> list[Part]:
    vi = os.path.join(os.path.dirname(path), "vi" + os.path.basename(path)[3:])
    if os.path.isfile(vi):
        return [_seq_part(s) for s in oxiod.read_oxiod_recording(path, vi)]
    names = oxiod.OXIOD_IMU_FIELDS
    imu = parsing.parse_numeric_table(path, 16, ",", names)
    parsing.check_bounds(path, imu, range(4, 7), parsing.MAX_GYRO, names, unit="rad/s")
    parsing.check_bounds(path, imu, range(7, 13), parsing.MAX_ACC / STANDARD_GRAVITY, names,
                         unit="g")
    t = np.arange(imu.shape[0]) / 100.0  # OxIOD's time base (the reader's): k / 100 s
    return [Part(t, imu[:, 4:7], oxiod.oxiod_specific_force(imu[:, 7:10], imu[:, 10:13]))]


def _read_euroc(path: str) -> list[Part]:
    if os.path.isfile(os.path.join(path, "mav0", "state_groundtruth_estimate0", "data.csv")):
        seq = euroc.read_euroc_sequence(path)
        return [_seq_part(seq, t0=float(seq.meta["t0_ns"]) * 1e-9)]
    a = euroc.read_asl_tables(path, truth=False)
    ts, imu = a.imu_t_ns[a.keep], a.imu[a.keep]
    return [Part((ts - ts[0]).astype(np.float64) * 1e-9, imu[:, :3], imu[:, 3:],
                 t0=float(ts[0]) * 1e-9)]
