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

A recording may hold the IMU alone, as a deployed robot records it: a bag with no topic of a
truth type (:data:`pidio_jax.data.rosbag.TRUTH_TYPES`), a ``NAME.csv`` without its
``NAME.tum``, an EuRoC folder without ``state_groundtruth_estimate0/``, an OxIOD ``imuN.csv``
without its ``viN.csv``. Its parts have no truth (``rot`` and ``pos`` None). The IMU is read
with the options of the model's recordings (topic, receive times, ROS distribution, the units'
``acc_scale`` and ``gyro_scale``, or those of the recording's own units sidecar
``NAME.units.json``, :func:`pidio_jax.data.recordings.read_units`), checked as the recording
readers check it (finite, stamps distinct, |w| <= :data:`~pidio_jax.data.parsing.MAX_GYRO`
rad/s, |a| <= :data:`~pidio_jax.data.parsing.MAX_ACC` m/s^2) and split where a sample interval
is longer than ``max_bridge_s`` and twice the median interval (one warning). With a model
trained on recordings (``recording_options`` given), a ``.csv`` that ``auto`` takes for a plain
CSV is read as a recording: in the recordings' units.
"""

from __future__ import annotations

import dataclasses
import os
import types
import warnings

import numpy as np

from pidio_jax.constants import STANDARD_GRAVITY
from pidio_jax.data import euroc, formats, kitti, oxiod, parsing, plain_csv, recordings, rosbag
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
        if fmt == "csv" and recording_options is not None and path.lower().endswith(".csv"):
            fmt = "recording"  # a recording's CSV without its truth, in the recordings' units
    if fmt == "recording":  # the recording's units sidecar wins, as in a training folder
        opts = recordings.options_for(path, recording_options or {"max_bridge_s": max_gap_s})
        alone = _imu_alone(path, opts)
        if alone == "euroc":
            return _read_euroc(path)
        if alone is not None:
            return _read_imu_alone(path, alone, opts)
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


def _imu_alone(path: str, opts: dict) -> str | None:
    """"csv", "bag" or "euroc" when the recording at ``path`` holds the IMU alone (module
    docstring), else None (a recording with truth, or one :func:`read_recording` refuses)."""
    fmt = formats.detect_format(path)
    if fmt == "csv" and path.lower().endswith(".csv"):
        return "csv"
    if fmt == "euroc":
        seq_dir = os.path.dirname(os.path.normpath(path)) if os.path.basename(
            os.path.normpath(path)) == "mav0" else path
        truth = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0", "data.csv")
        return None if os.path.isfile(truth) else "euroc"
    if fmt in ("ros1", "ros2"):
        topics = rosbag.list_topics(path, ros_distro=opts.get("ros_distro",
                                                             rosbag.DEFAULT_ROS_DISTRO))
        truth = [n for n, i in topics.items() if i.msgtype in rosbag.TRUTH_TYPES and i.count]
        return None if truth else "bag"
    return None


def _read_imu_alone(path: str, kind: str, opts: dict) -> list[Part]:
    """The parts of a recording that holds the IMU alone (``kind`` "csv" or "bag"), in the
    units of ``opts`` (``acc_scale``, ``gyro_scale``)."""
    max_gap_s = float(opts.get("max_bridge_s", recordings.DEFAULT_MAX_BRIDGE_S))
    gs, acs = float(opts.get("gyro_scale", 1.0)), float(opts.get("acc_scale", 1.0))
    if kind == "csv":
        return [Part(t - t[0], gyro * gs, acc * acs, t0=float(t[0]))
                for t, gyro, acc in plain_csv.read_plain_csv_parts(path, max_gap_s, gyro_scale=gs,
                                                                   acc_scale=acs)]
    t_ns, gyro, acc, where = _read_bag_imu(path, opts)
    gyro, acc = gyro * gs, acc * acs
    dt = np.diff(t_ns)
    limit_ns = max(max_gap_s * 1e9, 2.0 * float(np.median(dt)))
    gaps = np.flatnonzero(dt > limit_ns)
    if gaps.size:
        k = int(gaps[0])
        warnings.warn(f"{path}: {where}, message {k + 2}: {gaps.size} time gap(s) over "
                      f"{limit_ns * 1e-9:g} s (the first {dt[k] * 1e-9:.6g} s); the recording "
                      f"is split there into {gaps.size + 1} parts", stacklevel=3)
    cuts = [0, *(int(g) + 1 for g in gaps), t_ns.size]
    t0 = int(t_ns[0])
    return [Part((t_ns[a:b] - t0).astype(np.float64) * 1e-9, gyro[a:b], acc[a:b], t0=t0 * 1e-9)
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _read_bag_imu(path: str, opts: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The IMU stream of a bag without truth (:func:`pidio_jax.data.rosbag.read_bag_imu` with
    the model's options)."""
    return rosbag.read_bag_imu(
        path, imu_topic=opts.get("imu_topic"),
        use_receive_time=bool(opts.get("use_receive_time", False)),
        ros_distro=opts.get("ros_distro", rosbag.DEFAULT_ROS_DISTRO),
        gyro_scale=float(opts.get("gyro_scale", 1.0)), acc_scale=float(opts.get("acc_scale", 1.0)))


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
