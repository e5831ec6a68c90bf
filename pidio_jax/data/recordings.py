"""A user's own recordings: ROS 1 bags, ROS 2 bag folders, CSV + TUM pairs and EuRoC folders.

One recording is one of:

* ``NAME.bag``: a ROS 1 bag (:mod:`pidio_jax.data.rosbag`);
* ``NAME/`` holding ``metadata.yaml``: a ROS 2 bag (sqlite3 or mcap storage); ``NAME.mcap``:
  a bare ROS 2 mcap file;
* ``NAME.csv`` + ``NAME.tum``: a plain IMU CSV and its TUM truth (:mod:`pidio_jax.data.tum`);
* ``NAME/mav0/``: the EuRoC / ASL layout (``imu0/data.csv`` and
  ``state_groundtruth_estimate0/data.csv``, read by :func:`pidio_jax.data.euroc.parse_asl_csv`).

:func:`read_recording` turns one into :class:`~pidio_jax.data.types.ImuSequence` parts, in
these steps:

1. The IMU samples are scaled: ``gyro * gyro_scale`` (rad/s), ``acc * acc_scale`` (m/s^2).
2. ``truth_time_offset_s`` is added to the truth's times (puts them on the IMU's clock).
3. The truth must cover at least half of the IMU's time span (:data:`MIN_TRUTH_COVER`); IMU
   samples outside it are dropped (one log line gives how many).
4. Truth dropouts (steps over 1.5 times the truth's median step) up to ``max_bridge_s`` are
   bridged by the interpolation; IMU samples inside a longer one are dropped and the recording
   is split there (and at IMU gaps over ``max_bridge_s``) into parts ``<name>_part<k>``; parts
   under 2 samples are dropped. A warning names each kind.
5. The truth is interpolated to each IMU timestamp (:func:`interpolate_poses`: slerp for the
   rotation, linear for the position) and moved to the IMU's frame: with ``imu_from_truth =
   (q, t)`` the transform ``T_IT`` mapping a point's coordinates in the tracked body's frame to
   the IMU's (``p_I = R(q) p_T + t``), the IMU's pose is ``T_WI = T_WT T_IT^-1``.
6. The rate is measured (1 / the median IMU step of the kept samples); ``rate_hz``, when given,
   must agree within 1 % (:data:`~pidio_jax.data.parsing.RATE_TOLERANCE`). Each sample keeps
   its own time (jitter is kept in ``t``).
7. Units: the mean ``|acc|`` must lie in :data:`ACC_NORM_RANGE_G` times g, and the gyro's
   rotation over 0.2 s windows must be :data:`GYRO_RATIO_RANGE` times the truth's (when the
   truth turns at least :data:`GYRO_CHECK_MIN_ANGLE` rad in all; else the 99th percentile of
   ``|gyro|`` must stay under :data:`GYRO_FULL_SCALE`).

Each part has ``t`` (N,) s from the recording's first kept IMU sample (``meta["t0_ns"]`` its
stamp), ``gyro``/``acc`` (N, 3), ``rot`` (N, 3, 3) world-from-IMU, ``pos`` (N, 3) m, ``vel``
None (velocity comes from the positions, see
:func:`pidio_jax.data.windows.sequence_velocity`); ``meta`` holds ``domain`` and ``source``
("recording"), ``format``, ``rate_hz``, ``measured_rate_hz``, ``truth_rate_hz``, ``units``,
``files``, ``imu_topic``/``truth_topic`` (None but for bags), ``dropped_outside_truth``
(before, after), ``dropped_in_gaps`` (samples inside the truth's span dropped: in truth
dropouts over ``max_bridge_s``, or in parts under 2 samples), the dropout counts,
``imu_out_of_order`` (IMU samples locally out of time order, sorted or dropped), ``part`` (k,
parts), ``mean_acc_norm`` (m/s^2), ``gyro_truth_ratio`` (None when unchecked) and ``options``.
Every problem is a :class:`~pidio_jax.data.types.DataFormatError`, one line naming the file
(and the topic of a bag): the readers' (:func:`pidio_jax.data.rosbag.read_bag`,
:func:`pidio_jax.data.tum.read_csv_tum`, :func:`pidio_jax.data.euroc.read_asl_tables`); not a
recording; truth covering under half of the IMU's span; a truth step over ``max_bridge_s``; no
part left; a rate other than ``rate_hz``; a units check failing (the message gives the measured
value and the likely cause).

:func:`list_recordings` lists the recordings of a folder, named by their stems. The recordings
data source (:func:`resolve`, :func:`load`, :func:`describe`) reads every recording of
``data.root``; what one load has read and logged is a :class:`LoadLog` of that load.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import types
import warnings

import numpy as np

from pidio_jax import lie
from pidio_jax import resample as rs
from pidio_jax.constants import STANDARD_GRAVITY, UNITS
from pidio_jax.data import euroc, formats, manifest, parsing, rosbag, tum
from pidio_jax.data.sensors import HANDHELD_NOISE
from pidio_jax.data.types import DataFormatError, ImuSequence
from pidio_jax.registry import Rate, Source
from pidio_jax.schema import Field, is_bool, is_str, num_finite, num_gt, one_of

log = logging.getLogger(__name__)

#: Formats of :func:`list_recordings` / :func:`recording_format`.
FORMATS = ("ros1", "ros2", "csv_tum", "euroc")
#: Longest truth dropout (and IMU gap) bridged by default, s.
DEFAULT_MAX_BRIDGE_S = 0.2
#: Least fraction of the IMU's time span the truth must cover.
MIN_TRUTH_COVER = 0.5
#: Accepted mean |acc| of a recording, in g (outside: gravity removed, or wrong units).
ACC_NORM_RANGE_G = (0.5, 2.0)
#: Accepted ratio of the gyro's rotation to the truth's (outside: deg/s, or wrong units).
GYRO_RATIO_RANGE = (0.5, 2.0)
#: Least rotation of the truth (rad, summed over 0.2 s windows) for the gyro check to run.
GYRO_CHECK_MIN_ANGLE = 1.0
#: Largest |gyro| (rad/s; 2000 deg/s, the full scale of MEMS gyros) the 99th percentile may
#: reach when the truth turns too little for the ratio check.
GYRO_FULL_SCALE = 2000.0 * math.pi / 180.0
_DEG = math.pi / 180.0
#: The arrays of a part whose content digest tells two recordings' IMU samples apart
#: (:func:`check_unique`).
IMU_DIGEST_ARRAYS = ("t", "gyro", "acc")


def recording_format(path: str | os.PathLike) -> str | None:
    """The format (one of :data:`FORMATS`) of the recording at ``path``
    (:func:`pidio_jax.data.formats.detect_format`), or None when it is not one. A CSV counts
    whether or not its TUM file is there (:func:`read_recording` says)."""
    fmt = formats.detect_format(path)
    if fmt in ("csv", "oxiod") and os.fspath(path).lower().endswith(".csv"):
        return "csv_tum"  # its TUM file is missing
    return fmt if fmt in FORMATS else None


def list_recordings(root: str | os.PathLike,
                    load_log: LoadLog | None = None) -> list[tuple[str, str, str]]:
    """The recordings in a folder, sorted by name.

    Every entry of ``root`` that is a recording (see the module docstring) is one, named by
    its stem; ``NAME.tum`` files go with their CSV. Every other entry is named once (per
    ``load_log``) in a warning ``<path>: <reason>; skipped`` and kept in ``load_log.skipped``
    (:func:`skip_reason`: hidden, a link to nothing, a special file, a folder that is not a
    recording, a file of no recording format, a TUM file without its CSV).

    Args:
      root: the folder.
      load_log: the load's :class:`LoadLog` (default: a new one).

    Returns:
      ``[(name, path, format)]`` with format one of :data:`FORMATS`.

    Raises:
      DataFormatError: naming the folder when it is missing or holds no recording, or two
        recordings share a name; naming a CSV that has no TUM file beside it, an entry that is
        meant as a recording and cannot be one (:func:`skip_reason`).
    """
    root = os.fspath(root)
    load_log = LoadLog() if load_log is None else load_log
    if not os.path.isdir(root):
        raise DataFormatError(root, None, "recordings folder not found")
    found: dict[str, tuple[str, str]] = {}
    for entry in sorted(os.listdir(root)):
        path = os.path.join(root, entry)
        fmt = None if entry.startswith(".") else recording_format(path)
        if fmt is None:
            reason = skip_reason(path)
            if reason is not None and ("skipped", path) not in load_log.said:
                load_log.said.add(("skipped", path))
                load_log.skipped[path] = reason
                warnings.warn(f"{path}: {reason}; skipped", stacklevel=2)
            continue
        if fmt == "csv_tum":
            parsing.require_regular(tum.tum_path_for(path))
            if not os.path.isfile(tum.tum_path_for(path)):
                raise DataFormatError(path, None, f"no truth file {tum.tum_path_for(path)} "
                                      "beside it (a recording is NAME.csv + NAME.tum)")
        name = os.path.splitext(entry)[0] if os.path.isfile(path) else entry
        if name in found:
            raise DataFormatError(root, None, f"two recordings named {name!r}: "
                                  f"{found[name][0]} and {path}")
        found[name] = (path, fmt)
    if not found:
        raise DataFormatError(root, None, "no recordings (want NAME.bag, a ROS 2 bag folder "
                              "NAME/ with metadata.yaml, NAME.mcap, NAME.csv + NAME.tum, or "
                              "NAME/mav0/)")
    return [(name, path, fmt) for name, (path, fmt) in sorted(found.items())]


#: Extensions of the files that are (part of) a recording: a special file of one is refused.
_RECORDING_EXTENSIONS = (".bag", ".mcap", ".db3", ".csv", ".tum")


def skip_reason(path: str) -> str | None:
    """Why an entry of a recordings folder that is not a recording is skipped (None: it is
    part of one, a ``NAME.tum`` beside its ``NAME.csv``).

    Raises:
      DataFormatError: the entry is meant as a recording and cannot be read as one: a special
        file (a FIFO, socket or device: refused before any open) with a recording's extension,
        a bare ROS 2 ``.db3`` or a folder of ROS 2 storage files without ``metadata.yaml``.
    """
    base = os.path.basename(path)
    ext = os.path.splitext(base)[1].lower()
    if base.startswith("."):
        return "hidden (its name starts with '.')"
    if os.path.islink(path) and not os.path.exists(path):
        return f"a link to {os.readlink(path)}, which does not exist"
    kind = parsing.special_kind(path)
    if kind is not None:
        if ext in _RECORDING_EXTENSIONS:
            parsing.require_regular(path)
        return f"{kind}, not a regular file (never opened)"
    no_metadata = ("metadata.yaml is missing: a ROS 2 bag is its folder with metadata.yaml "
                   "(`ros2 bag reindex` writes it); a bare .mcap file reads as it is")
    if os.path.isdir(path):
        storage = sorted(e for e in os.listdir(path) if e.lower().endswith((".db3", ".mcap")))
        if storage:
            raise DataFormatError(path, None, f"a folder of ROS 2 storage files "
                                  f"({', '.join(storage[:3])}) but {no_metadata}")
        return "a folder that is not a recording (no metadata.yaml, no mav0/)"
    if ext == ".db3":
        raise DataFormatError(path, None, f"a bare ROS 2 sqlite3 file; {no_metadata}")
    if base.endswith(UNITS_SUFFIX):
        stem = path[: -len(UNITS_SUFFIX)]
        mine = [stem + e for e in ("", ".bag", ".mcap", ".csv")]
        return None if any(recording_format(p) for p in mine) else (
            "a units file without its recording")
    if ext == ".tum":
        csv = os.path.splitext(path)[0] + ".csv"
        return None if os.path.isfile(csv) else f"a TUM truth file without {csv} beside it"
    return ("not a recording format (want NAME.bag, a ROS 2 bag folder, NAME.mcap, NAME.csv "
            "+ NAME.tum, or NAME/mav0/)")


def interpolate_poses(truth_t_ns, rot, pos, t_ns) -> tuple[np.ndarray, np.ndarray]:
    """Poses at the times ``t_ns`` from poses at ``truth_t_ns``, which must bracket them.

    With ``truth_t_ns[j] <= t < truth_t_ns[j + 1]`` and ``u`` the fraction of that step:
    ``R = R_j Exp(u Log(R_j^T R_{j+1}))`` (slerp) and ``p = p_j + u (p_{j+1} - p_j)``.

    Args:
      truth_t_ns: (M,) int64 increasing truth times, ns (M >= 2).
      rot: (M, 3, 3) rotations; pos: (M, 3) positions.
      t_ns: (N,) int64 times inside ``[truth_t_ns[0], truth_t_ns[-1]]``.

    Returns:
      (rot (N, 3, 3), pos (N, 3)) float64.
    """
    tt = np.asarray(truth_t_ns, np.int64)
    t_ns = np.asarray(t_ns, np.int64)
    j = np.clip(np.searchsorted(tt, t_ns, side="right") - 1, 0, tt.size - 2)
    u = ((t_ns - tt[j]).astype(np.float64) / (tt[j + 1] - tt[j]).astype(np.float64))[:, None]
    rel = np.einsum("nji,njk->nik", rot[j], rot[j + 1])
    out_rot = rot[j] @ lie.so3_exp_f64(u * lie.so3_log_f64(rel))
    out_pos = pos[j] + u * (pos[j + 1] - pos[j])
    return out_rot, out_pos


# --------------------------------------------------------------------------------------------
# The formats' raw streams
# --------------------------------------------------------------------------------------------
def _seconds_to_ns(t: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t, np.float64) * 1e9).astype(np.int64)


def _read_streams(path: str, fmt: str, imu_topic, truth_topic, use_receive_time,
                  ros_distro=rosbag.DEFAULT_ROS_DISTRO, scales=(1.0, 1.0)) -> dict:
    """The IMU and truth streams of one recording: imu_t_ns (N,), gyro, acc (N, 3), truth_t_ns
    (M,), pos (M, 3), quat_xyzw (M, 4), files, truth_where (names the truth in messages) and
    the topics (bags only); the samples times ``scales`` (gyro, acc) are bounded."""
    if fmt in ("ros1", "ros2"):
        s = rosbag.read_bag(path, imu_topic=imu_topic, truth_topic=truth_topic,
                            use_receive_time=use_receive_time, ros_distro=ros_distro,
                            gyro_scale=scales[0], acc_scale=scales[1])
        return {"imu_t_ns": s.imu_t_ns, "gyro": s.gyro, "acc": s.acc,
                "truth_t_ns": s.truth_t_ns, "pos": s.pos, "quat_xyzw": s.quat_xyzw,
                "files": [path], "imu_where": f"{path}: topic {s.imu_topic}",
                "truth_where": f"{path}: topic {s.truth_topic}",
                "imu_topic": s.imu_topic, "truth_topic": s.truth_topic,
                "topics": {k: (v.msgtype, v.count) for k, v in s.topics.items()},
                "imu_out_of_order": s.imu_reordered}
    _no_topics(path, fmt, imu_topic, truth_topic, use_receive_time)
    if fmt == "csv_tum":
        t, gyro, acc, tt, pos, quat = tum.read_csv_tum(path, gyro_scale=scales[0],
                                                       acc_scale=scales[1])
        tum_path = tum.tum_path_for(path)
        return {"imu_t_ns": _seconds_to_ns(t), "gyro": gyro, "acc": acc,
                "truth_t_ns": _seconds_to_ns(tt), "pos": pos, "quat_xyzw": quat,
                "files": [path, tum_path], "imu_where": path, "truth_where": tum_path}
    return _read_euroc_streams(path, scales)


def _no_topics(path, fmt, imu_topic, truth_topic, use_receive_time) -> None:
    for opt, value in (("imu_topic", imu_topic), ("truth_topic", truth_topic),
                       ("use_receive_time", use_receive_time or None)):
        if value is not None:
            raise DataFormatError(path, None, f"{opt}={value!r} applies to bags only; this is "
                                  f"a {fmt} recording")


def _read_euroc_streams(path: str, scales=(1.0, 1.0)) -> dict:
    seq_dir = os.path.dirname(os.path.normpath(path)) if os.path.basename(
        os.path.normpath(path)) == "mav0" else path
    a = euroc.read_asl_tables(seq_dir, scales=scales)
    keep = a.keep
    parsing.check_clock(a.imu_path, a.imu_t_ns, item="line", first=a.imu_head + 1)
    return {"imu_t_ns": a.imu_t_ns[keep], "gyro": a.imu[keep, 0:3], "acc": a.imu[keep, 3:6],
            "truth_t_ns": a.truth_t_ns, "pos": a.truth[:, 0:3],
            "quat_xyzw": a.truth[:, [4, 5, 6, 3]], "files": [a.imu_path, a.truth_path],
            "imu_where": a.imu_path, "truth_where": a.truth_path,
            "imu_out_of_order": int(np.count_nonzero(~keep))}


# --------------------------------------------------------------------------------------------
# From streams to sequences
# --------------------------------------------------------------------------------------------
def _check_options(acc_scale, gyro_scale, max_bridge_s, rate_hz, imu_from_truth,
                   ros_distro=rosbag.DEFAULT_ROS_DISTRO):
    rosbag.check_ros_distro(ros_distro)
    for opt, v in (("acc_scale", acc_scale), ("gyro_scale", gyro_scale)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{opt}={v!r}: want a positive number")
    if not (math.isfinite(max_bridge_s) and max_bridge_s >= 0):
        raise ValueError(f"max_bridge_s={max_bridge_s!r}: want a number >= 0 (seconds)")
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz={rate_hz!r}: want a positive number (Hz) or None")
    if imu_from_truth is None:
        return None
    try:
        q, t = imu_from_truth
        q = np.asarray(q, np.float64).reshape(4)
        t = np.asarray(t, np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"imu_from_truth={imu_from_truth!r}: want (quaternion x y z w, "
                         "translation x y z m)") from None
    finite = np.isfinite(q).all() and np.isfinite(t).all()
    if not finite or np.linalg.norm(q) < parsing.MIN_QUAT_NORM:
        raise ValueError(f"imu_from_truth={imu_from_truth!r}: want a finite nonzero quaternion "
                         "and a finite translation")
    return lie.quat_xyzw_to_matrix_f64(q), t


def _split_points(where, ti, tt, max_bridge_ns) -> tuple[np.ndarray, np.ndarray, dict]:
    """Which IMU samples fall inside a truth dropout over the bridge limit, the segment of each
    sample (a truth dropout or an IMU gap over the limit starts a new one), and the counts."""
    steps = np.diff(tt)
    med = float(np.median(steps))
    if med > max_bridge_ns:
        raise DataFormatError(where, None, f"the truth's median step {med * 1e-9:.3g} s is "
                              f"longer than max_bridge_s={max_bridge_ns * 1e-9:g} s; raise "
                              "max_bridge_s")
    long = steps > max_bridge_ns
    dropout = steps > 1.5 * med
    j = np.clip(np.searchsorted(tt, ti, side="right") - 1, 0, tt.size - 2)
    in_gap = long[j] & (ti > tt[j]) & (ti < tt[j + 1])
    gap_ends = tt[1:][long]
    seg = np.searchsorted(gap_ends, ti, side="right")
    imu_gap = np.zeros(ti.size, np.int64)
    imu_gap[1:] = np.cumsum(np.diff(ti) > max_bridge_ns)
    counts = {"truth_dropouts_bridged": int(np.count_nonzero(dropout & ~long)),
              "truth_dropouts_split": int(np.count_nonzero(long)),
              "imu_gaps_split": int(imu_gap[-1]),
              "longest_bridged_s": float(steps[dropout & ~long].max() * 1e-9)
              if (dropout & ~long).any() else 0.0}
    return in_gap, seg * (ti.size + 1) + imu_gap, counts


def _parts(valid: np.ndarray, seg: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of valid samples of one segment, of at least 2 samples."""
    cut = np.ones(valid.size + 1, bool)
    cut[1:-1] = (valid[1:] != valid[:-1]) | (seg[1:] != seg[:-1])
    bounds = np.flatnonzero(cut)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)
            if valid[a] and b - a >= 2]


def _check_acc(where: str, acc: np.ndarray) -> float:
    """The mean |acc| (m/s^2), or a DataFormatError when it is outside ``ACC_NORM_RANGE_G``.

    The likely cause: about 1 with a spread (std / mean) under 0.3, as gravity gives at any
    scale: units of g; under the range otherwise: gravity removed (its |acc| spreads from 0);
    about 1000 with that spread: units of mg."""
    norm = np.linalg.norm(acc, axis=-1)
    mean = float(norm.mean())
    steady = float(norm.std()) < 0.3 * mean
    lo, hi = ACC_NORM_RANGE_G
    if lo * STANDARD_GRAVITY <= mean <= hi * STANDARD_GRAVITY:
        return mean
    if 0.7 <= mean <= 1.4 and steady:
        cause = f"in units of g (set acc_scale={STANDARD_GRAVITY})"
    elif mean < lo * STANDARD_GRAVITY:
        cause = ("gravity removed (linear acceleration); the specific force with gravity "
                 "included is needed, as sensor_msgs/Imu defines it")
    elif 700 <= mean <= 1400 and steady:
        cause = f"in units of mg (set acc_scale={STANDARD_GRAVITY / 1000})"
    else:
        cause = "wrong units (set acc_scale)"
    raise DataFormatError(where, None, f"mean |acc| is {mean:.4g} m/s^2, outside "
                          f"[{lo:g} g, {hi:g} g]; likely {cause}")


def _gyro_ratio(t_ns: np.ndarray, gyro: np.ndarray, rot: np.ndarray, rate_hz: float):
    """(gyro rotation, truth rotation) summed over 0.2 s windows, rad: the norms of the
    integrated gyro and of the truth's relative rotation over each window."""
    m = max(1, int(round(0.2 * rate_hz)))
    starts = np.arange(0, t_ns.size - m, m)
    if not starts.size:
        return 0.0, 0.0
    dt = np.diff(t_ns).astype(np.float64) * 1e-9
    wdt = np.concatenate([[np.zeros(3)], np.cumsum(gyro[:-1] * dt[:, None], axis=0)])
    g = np.linalg.norm(wdt[starts + m] - wdt[starts], axis=-1)
    rel = np.einsum("nji,njk->nik", rot[starts], rot[starts + m])
    a = np.linalg.norm(lie.so3_log_f64(rel), axis=-1)
    return float(g.sum()), float(a.sum())


def _check_gyro(where: str, gyro_angle: float, truth_angle: float,
                gyro: np.ndarray) -> float | None:
    """The ratio of the gyro's rotation to the truth's (None when the truth turns under
    ``GYRO_CHECK_MIN_ANGLE``), or a DataFormatError when it is outside ``GYRO_RATIO_RANGE``;
    without the ratio, a DataFormatError when the 99th percentile of |gyro| (rad/s, (N, 3)
    ``gyro``) is over ``GYRO_FULL_SCALE``."""
    if truth_angle < GYRO_CHECK_MIN_ANGLE:
        p99 = float(np.percentile(np.linalg.norm(gyro, axis=-1), 99))
        if p99 > GYRO_FULL_SCALE:
            raise DataFormatError(where, None, f"99th percentile of |gyro| is {p99:.4g} rad/s, "
                                  f"over {GYRO_FULL_SCALE / _DEG:.0f} deg/s (the full scale of "
                                  f"MEMS gyros); likely in deg/s (set gyro_scale={_DEG!r})")
        return None
    ratio = gyro_angle / truth_angle
    lo, hi = GYRO_RATIO_RANGE
    if lo <= ratio <= hi:
        return ratio
    if 1 / (3 * _DEG) <= ratio <= 3 / _DEG:
        cause = f"in deg/s (set gyro_scale={_DEG!r})"
    else:
        cause = ("wrong units (set gyro_scale), or truth that does not belong to this IMU "
                 "(topic, clock)")
    raise DataFormatError(where, None, f"the gyro turns {ratio:.4g} times as far as the truth "
                          f"({gyro_angle:.4g} rad against {truth_angle:.4g} rad), outside "
                          f"[{lo:g}, {hi:g}]; likely {cause}")


def read_recording(
    path: str | os.PathLike,
    *,
    imu_topic: str | None = None,
    truth_topic: str | None = None,
    use_receive_time: bool = False,
    ros_distro: str = rosbag.DEFAULT_ROS_DISTRO,
    imu_from_truth=None,
    truth_time_offset_s: float = 0.0,
    max_bridge_s: float = DEFAULT_MAX_BRIDGE_S,
    acc_scale: float = 1.0,
    gyro_scale: float = 1.0,
    rate_hz: float | None = None,
    name: str | None = None,
) -> list[ImuSequence]:
    """Reads the recording at ``path`` (module docstring: the formats, the steps and the
    parts' fields) as the parts of ground-truthed IMU data it holds.

    Args:
      imu_topic, truth_topic: bags: the ``sensor_msgs/msg/Imu`` topic and the truth topic
        (:data:`pidio_jax.data.rosbag.TRUTH_TYPES`; default: the only one of each).
      use_receive_time: bags: the bag's receive times instead of the header stamps.
      ros_distro: ROS 2 bags: the distribution (:data:`pidio_jax.data.rosbag.ROS_DISTROS`)
        whose standard message definitions read the types a bag does not store.
      imu_from_truth: None (the truth tracks the IMU), or ``(quaternion (x, y, z, w),
        translation (x, y, z) m)`` of ``T_IT`` (step 5).
      truth_time_offset_s, max_bridge_s: added to the truth's times; longest dropout bridged (s).
      acc_scale, gyro_scale: factors to m/s^2 (9.80665 for g) and rad/s (pi / 180 for deg/s).
      rate_hz, name: the expected IMU rate, Hz (default: the measured one); the recording's
        name (default: the stem of ``path``).

    Returns:
      list of :class:`ImuSequence`, one per part.

    Raises:
      DataFormatError: one line naming the file (and a bag's topic); see the module docstring.
      ValueError: an option out of range.
    """
    path = os.fspath(path)
    frame = _check_options(acc_scale, gyro_scale, max_bridge_s, rate_hz, imu_from_truth,
                           ros_distro)
    fmt = _format_of(path)
    name = _name_of(path, fmt) if name is None else name
    s = _read_streams(path, fmt, imu_topic, truth_topic, use_receive_time, ros_distro,
                      (gyro_scale, acc_scale))
    ti, tt = _checked_times(s, truth_time_offset_s)
    gyro = np.asarray(s["gyro"], np.float64) * gyro_scale
    acc = np.asarray(s["acc"], np.float64) * acc_scale
    cut = _cut(path, name, s["truth_where"], ti, tt, max_bridge_s)
    rot, pos = _imu_poses(s, tt, ti, cut.keep, frame)
    measured = _measured_rate(s["imu_where"], ti, cut.runs, rate_hz)
    angles = [_gyro_ratio(ti[a:b], gyro[a:b], rot[a:b], measured) for a, b in cut.runs]
    meta = _meta(fmt, s, tt, cut, rate_hz, measured, {
        "mean_acc_norm": _check_acc(s["imu_where"], acc[cut.keep]),
        "gyro_truth_ratio": _check_gyro(s["imu_where"], sum(g for g, _ in angles),
                                        sum(a for _, a in angles), gyro[cut.keep]),
        "options": _options_meta(imu_from_truth, truth_time_offset_s, max_bridge_s, acc_scale,
                                 gyro_scale, use_receive_time, ros_distro)})
    return _sequences(name, ti, gyro, acc, rot, pos, cut.runs, meta)


def _options_meta(imu_from_truth, truth_time_offset_s, max_bridge_s, acc_scale, gyro_scale,
                  use_receive_time, ros_distro) -> dict:
    """``meta["options"]``: the options a recording was read with, as JSON values."""
    return {"imu_from_truth": None if imu_from_truth is None else
            [np.asarray(x, np.float64).tolist() for x in imu_from_truth],
            "truth_time_offset_s": float(truth_time_offset_s),
            "max_bridge_s": float(max_bridge_s), "acc_scale": float(acc_scale),
            "gyro_scale": float(gyro_scale), "use_receive_time": bool(use_receive_time),
            "ros_distro": ros_distro}


def _sequences(name, ti, gyro, acc, rot, pos, runs, meta) -> list[ImuSequence]:
    """One :class:`ImuSequence` per part ``[a, b)`` of ``runs``."""
    return [ImuSequence(name=name if len(runs) == 1 else f"{name}_part{k}",
                        t=(ti[a:b] - meta["t0_ns"]).astype(np.float64) * 1e-9,
                        gyro=gyro[a:b].copy(), acc=acc[a:b].copy(), rot=rot[a:b].copy(),
                        pos=pos[a:b].copy(), vel=None,
                        meta={**meta, "units": {u: v for u, v in UNITS.items() if u != "vel"},
                              "part": (k, len(runs))})
            for k, (a, b) in enumerate(runs)]


def _format_of(path: str) -> str:
    """The recording format of ``path``, or the DataFormatError that it is none."""
    fmt = recording_format(path)
    if fmt is not None:
        return fmt
    if os.path.isdir(path):
        raise DataFormatError(path, None, "not a recording (a ROS 2 bag folder with "
                              "metadata.yaml, or NAME/mav0/); for a folder of recordings "
                              "use list_recordings")
    what = "no such file or folder" if not os.path.exists(path) else "not a recording"
    raise DataFormatError(path, None, f"{what} (want NAME.bag, a ROS 2 bag folder, "
                          "NAME.csv + NAME.tum, or NAME/mav0/)")


def _name_of(path: str, fmt: str) -> str:
    """A recording's default name: the stem of its file or folder (``NAME`` of
    ``NAME/mav0``)."""
    base = os.path.basename(os.path.normpath(path))
    if fmt == "euroc" and base == "mav0":
        base = os.path.basename(os.path.dirname(os.path.normpath(path)))
    return os.path.splitext(base)[0] if os.path.isfile(path) else base


def _checked_times(s: dict, truth_time_offset_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The IMU's and the truth's times (ns, int64), the truth's on the IMU's clock; each of at
    least 2 increasing times."""
    ti = np.asarray(s["imu_t_ns"], np.int64)
    tt = np.asarray(s["truth_t_ns"], np.int64) + int(round(truth_time_offset_s * 1e9))
    for t, where in ((ti, s["imu_where"]), (tt, s["truth_where"])):
        if t.size < 2 or (np.diff(t) <= 0).any():
            raise DataFormatError(where, None, "fewer than 2 samples, or times that do not "
                                  "increase at nanosecond resolution")
    return ti, tt


@dataclasses.dataclass(frozen=True)
class _Cut:
    """The IMU samples a recording keeps: ``runs`` [start, stop) of its parts, ``keep`` their
    indices, ``before`` / ``after`` the samples outside the truth's span, ``inside`` the count
    inside it, ``counts`` the dropouts and gaps (:func:`_split_points`)."""

    runs: list
    keep: np.ndarray
    before: int
    after: int
    inside: int
    counts: dict


def _cut(path, name, truth_where, ti, tt, max_bridge_s) -> _Cut:
    """Steps 3 and 4 of the module docstring: the truth's cover, the samples outside it, the
    dropouts bridged and the parts split (with their log line and warnings)."""
    span = float(ti[-1] - ti[0])
    cover = float(min(ti[-1], tt[-1]) - max(ti[0], tt[0]))
    if cover < MIN_TRUTH_COVER * span:
        raise DataFormatError(
            truth_where, None, f"the truth covers {max(cover, 0.0) * 1e-9:.3f} s of the "
            f"IMU's {span * 1e-9:.3f} s ({max(cover, 0.0) / span:.0%}), less than "
            f"{MIN_TRUTH_COVER:.0%}; wrong truth topic or clock (truth_time_offset_s)?")
    inside = (ti >= tt[0]) & (ti <= tt[-1])
    before = int(np.count_nonzero(ti < tt[0]))
    after = int(np.count_nonzero(ti > tt[-1]))
    if before or after:
        log.info("%s: %d IMU sample(s) outside the truth's time span dropped (%d before it, %d "
                 "after)", path, before + after, before, after)
    in_gap, seg, counts = _split_points(truth_where, ti, tt, max_bridge_s * 1e9)
    runs = _parts(inside & ~in_gap, seg)
    if not runs:
        raise DataFormatError(truth_where, None, "no part of 2 or more IMU samples left "
                              "inside the truth")
    if counts["truth_dropouts_bridged"]:
        warnings.warn(f"{truth_where}: {counts['truth_dropouts_bridged']} truth "
                      f"dropout(s) of at most {max_bridge_s:g} s bridged by interpolation "
                      f"(longest {counts['longest_bridged_s']:.3f} s)", stacklevel=3)
    if counts["truth_dropouts_split"] or counts["imu_gaps_split"]:
        warnings.warn(f"{path}: {counts['truth_dropouts_split']} truth dropout(s) and "
                      f"{counts['imu_gaps_split']} IMU gap(s) over max_bridge_s={max_bridge_s:g}"
                      f" s; {name} split into {len(runs)} part(s)", stacklevel=3)
    keep = np.concatenate([np.arange(a, b) for a, b in runs])
    return _Cut(runs, keep, before, after, int(np.count_nonzero(inside)), counts)


def _imu_poses(s, tt, ti, keep, frame) -> tuple[np.ndarray, np.ndarray]:
    """Step 5: the IMU's poses (N, 3, 3) and (N, 3) at every IMU sample (zero where not kept),
    interpolated from the truth and moved to the IMU's frame."""
    rot_t = lie.quat_xyzw_to_matrix_f64(np.asarray(s["quat_xyzw"], np.float64))
    rot, pos = interpolate_poses(tt, rot_t, np.asarray(s["pos"], np.float64), ti[keep])
    if frame is not None:
        r_it, t_it = frame
        t_ti = -r_it.T @ t_it  # the IMU's origin in the tracked body's frame
        pos = pos + rot @ t_ti
        rot = rot @ r_it.T
    full_rot = np.zeros((ti.size, 3, 3))
    full_pos = np.zeros((ti.size, 3))
    full_rot[keep], full_pos[keep] = rot, pos
    return full_rot, full_pos


def _measured_rate(imu_where: str, ti: np.ndarray, runs, rate_hz: float | None) -> float:
    """Step 6: 1 / the median IMU step inside the parts, Hz; it must be ``rate_hz`` (within
    :data:`~pidio_jax.data.parsing.RATE_TOLERANCE`) when that is given."""
    steps = np.concatenate([np.diff(ti[a:b]) for a, b in runs])
    measured = 1e9 / float(np.median(steps))
    if rate_hz is not None and abs(measured / rate_hz - 1.0) > parsing.RATE_TOLERANCE:
        raise DataFormatError(imu_where, None, f"IMU rate {measured:.4g} Hz (median step "
                              f"{np.median(steps) * 1e-9:.6g} s) is not rate_hz={rate_hz:g} Hz "
                              "(1 % tolerance)")
    return measured


def _meta(fmt, s, tt, cut: _Cut, rate_hz, measured, checks: dict) -> dict:
    """The ``meta`` the parts of a recording share (module docstring)."""
    meta = {
        "domain": "recording", "source": "recording", "format": fmt,
        "rate_hz": float(rate_hz if rate_hz is not None else measured),
        "measured_rate_hz": measured,
        "truth_rate_hz": 1e9 / float(np.median(np.diff(tt))),
        "files": list(s["files"]), "t0_ns": int(np.asarray(s["imu_t_ns"])[cut.runs[0][0]]),
        "imu_topic": s.get("imu_topic"), "truth_topic": s.get("truth_topic"),
        "dropped_outside_truth": (cut.before, cut.after),
        "dropped_in_gaps": cut.inside - int(cut.keep.size),
        "truth_dropouts_bridged": cut.counts["truth_dropouts_bridged"],
        "truth_dropouts_split": cut.counts["truth_dropouts_split"],
        "imu_gaps_split": cut.counts["imu_gaps_split"],
        "imu_out_of_order": int(s.get("imu_out_of_order", 0)),
        "mean_acc_norm": checks["mean_acc_norm"], "gyro_truth_ratio": checks["gyro_truth_ratio"],
        "options": checks["options"],
    }
    if "topics" in s:
        meta["topics"] = s["topics"]
    return meta


# --------------------------------------------------------------------------------------------
# The recordings data source (pidio_jax.data.sources): every recording of data.root
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class LoadLog:
    """What one load of the recordings source has read and said, passed through its
    :func:`resolve`, :func:`load` and :func:`split_names` calls (a call without one makes its
    own, so that nothing is shared between loads).

    Attributes:
      read: {(path, mtime, size, options): parts} of the recordings :func:`resolve` read to
        measure the rate, taken (and removed) by the :func:`load` given the same log, so that
        each file is read once in the load.
      said: the default-split log lines and skipped entries already given in the load.
      skipped: {path: reason} of the entries of ``data.root`` that are not recordings
        (:func:`list_recordings`).
      resampled: {part name: measured rate, Hz} of the parts resampled to
        ``data.resample_hz`` (:func:`resampled`).
    """

    read: dict = dataclasses.field(default_factory=dict)
    said: set = dataclasses.field(default_factory=set)
    skipped: dict = dataclasses.field(default_factory=dict)
    resampled: dict = dataclasses.field(default_factory=dict)


def data_block(c) -> None:
    """The recordings splits of a data config ``c``: empty (:func:`split_names`: every
    recording but the last trains, the last tests). The rate is measured when they load
    (``rate_hz`` 0 until :func:`resolve`); the bag topics, the truth's frame and clock and the
    units are the fields of :data:`SOURCE`."""
    c.splits.train = ()
    c.splits.test = ()


def options(data_cfg) -> dict:
    """The keyword options of :func:`read_recording` that a data config sets."""
    frame = tuple(float(x) for x in data_cfg.get("imu_from_truth", ()) or ())
    return dict(imu_topic=data_cfg.get("imu_topic", "") or None,
                truth_topic=data_cfg.get("truth_topic", "") or None,
                use_receive_time=bool(data_cfg.get("use_receive_time", False)),
                ros_distro=str(data_cfg.get("ros_distro", rosbag.DEFAULT_ROS_DISTRO)),
                imu_from_truth=(frame[:4], frame[4:]) if frame else None,
                truth_time_offset_s=float(data_cfg.get("truth_time_offset_s", 0.0)),
                max_bridge_s=float(data_cfg.get("max_bridge_s", DEFAULT_MAX_BRIDGE_S)),
                acc_scale=float(data_cfg.get("acc_scale", 1.0)),
                gyro_scale=float(data_cfg.get("gyro_scale", 1.0)))


def _key(path: str, opts: dict) -> tuple:
    st = os.stat(path)
    return path, st.st_mtime_ns, st.st_size, repr(sorted(opts.items()))


#: The sidecar file of a recording that declares its units: ``NAME.units.json`` beside
#: ``NAME.bag``, ``NAME.mcap``, ``NAME.csv`` or the folder ``NAME/``.
UNITS_SUFFIX = ".units.json"
#: The units a sidecar may declare, with their factors to rad/s and m/s^2.
GYRO_UNITS = types.MappingProxyType({"rad/s": 1.0, "deg/s": _DEG})
ACC_UNITS = types.MappingProxyType({"m/s^2": 1.0, "g": STANDARD_GRAVITY,
                                    "mg": STANDARD_GRAVITY / 1000.0})


def units_path_for(path: str | os.PathLike) -> str:
    """The units sidecar of the recording at ``path`` (:data:`UNITS_SUFFIX`)."""
    path = os.path.normpath(os.fspath(path))
    return (os.path.splitext(path)[0] if os.path.isfile(path) else path) + UNITS_SUFFIX


def read_units(path: str | os.PathLike) -> dict | None:
    """The units the sidecar of the recording at ``path`` declares, as
    ``{"gyro_scale": .., "acc_scale": .., "gyro": unit, "acc": unit}``; None without one.

    A sidecar is a JSON object ``{"gyro": "deg/s", "acc": "g"}`` (either key may be left
    out: rad/s, m/s^2), units of :data:`GYRO_UNITS` and :data:`ACC_UNITS`.

    Raises:
      DataFormatError: naming the sidecar: not JSON, not such an object, or an unknown unit.
    """
    import json

    side = units_path_for(path)
    if not os.path.lexists(side):
        return None
    parsing.require_regular(side)
    want = (f"want a JSON object like {{\"gyro\": \"deg/s\", \"acc\": \"g\"}} (gyro: "
            f"{', '.join(GYRO_UNITS)}; acc: {', '.join(ACC_UNITS)})")
    try:
        with open(side, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DataFormatError(side, None, f"cannot read it ({err}); {want}") from None
    if not isinstance(d, dict) or set(d) - {"gyro", "acc"}:
        raise DataFormatError(side, None, want)
    gyro, acc = d.get("gyro", "rad/s"), d.get("acc", "m/s^2")
    if gyro not in GYRO_UNITS or acc not in ACC_UNITS:
        bad = gyro if gyro not in GYRO_UNITS else acc
        raise DataFormatError(side, None, f"unknown unit {bad!r}; {want}")
    return {"gyro_scale": GYRO_UNITS[gyro], "acc_scale": ACC_UNITS[acc], "gyro": gyro,
            "acc": acc}


def options_for(path: str, opts: dict) -> dict:
    """The options of the recording at ``path``: ``opts`` with the scales of its units sidecar
    (:func:`read_units`) when it has one (the sidecar wins over ``data.acc_scale`` /
    ``data.gyro_scale``)."""
    units = read_units(path)
    if units is None:
        return opts
    return {**opts, "gyro_scale": units["gyro_scale"], "acc_scale": units["acc_scale"]}


def units_of(meta: dict) -> str:
    """The units a recording was read in (its parts' ``meta["options"]`` scales), e.g.
    ``"deg/s, g"``; a scale of no named unit is printed as a factor."""
    o = meta["options"]
    names = []
    for scale, table, base in ((o["gyro_scale"], GYRO_UNITS, "rad/s"),
                               (o["acc_scale"], ACC_UNITS, "m/s^2")):
        named = [u for u, f in table.items() if math.isclose(f, scale, rel_tol=1e-12)]
        names.append(named[0] if named else f"{scale:g} {base}")
    return ", ".join(names)


def _read(path: str, name: str, opts: dict, rate_hz, load_log: LoadLog,
          resample_hz: int = 0) -> list[ImuSequence]:
    opts = options_for(path, opts)
    key = _key(path, opts)
    parts = load_log.read.pop(key, None)
    if parts is None:
        parts = read_recording(path, name=name, rate_hz=None if resample_hz > 0 else rate_hz,
                               **opts)
    elif rate_hz is not None and resample_hz <= 0:  # read while measuring: the run's rate
        read_recording_rate_check(parts, rate_hz)
    return resampled(parts, resample_hz, load_log) if resample_hz > 0 else parts


def resample_rate(data_cfg) -> int:
    """``data.resample_hz`` of a recordings data block: > 0, the rate its recordings are
    resampled to (those more than 1 % off it); 0 or -1, none resampled (absent: -1)."""
    return int(data_cfg.get("resample_hz", -1))


def resampled(parts: list[ImuSequence], rate_hz: int, load_log: LoadLog) -> list[ImuSequence]:
    """The parts of one recording at ``rate_hz``: those whose measured rate is more than
    :data:`~pidio_jax.data.parsing.RATE_TOLERANCE` off it resampled by
    :func:`pidio_jax.resample.resample_sequence` (the IMU averaged over each new interval,
    the truth interpolated), the others as they are; each resampled one is counted in
    ``load_log.resampled`` ({name: measured rate}) for the load's log line."""
    out = []
    for p in parts:
        measured = float(p.meta["measured_rate_hz"])
        if not rs.needs_resampling(measured, rate_hz):
            out.append(p)
            continue
        try:
            out.append(rs.resample_sequence(p, rate_hz))
        except rs.ResampleError as e:
            raise DataFormatError(p.meta["files"][0], None, f"cannot be resampled to "
                                  f"data.resample_hz={rate_hz}: {e}") from None
        load_log.resampled[p.name] = measured
    return out


def _say_resampled(load_log: LoadLog, rate_hz: int, n: int) -> None:
    if load_log.resampled and ("resampled", rate_hz) not in load_log.said:
        load_log.said.add(("resampled", rate_hz))
        log.info("recordings: %d of %d part(s) resampled from %s to data.resample_hz=%d Hz "
                 "(the mean over each new interval, pidio_jax.resample)",
                 len(load_log.resampled), n, rs.rates_text(load_log.resampled.values()), rate_hz)


def read_recording_rate_check(parts: list[ImuSequence], rate_hz: float) -> None:
    """Raises DataFormatError when a recording's measured rate is not ``rate_hz`` (1 %)."""
    measured = float(parts[0].meta["measured_rate_hz"])
    if abs(measured / float(rate_hz) - 1.0) > parsing.RATE_TOLERANCE:
        raise DataFormatError(parts[0].meta["files"][0], None, f"IMU rate {measured:.4g} Hz is "
                              f"not data.rate_hz={rate_hz:g} Hz (1 % tolerance)")


def split_names(names: list[str], splits: dict,
                load_log: LoadLog | None = None) -> dict[str, list[str]]:
    """The recording names of each split from the ``data.splits`` names.

    A split entry is a recording's name, matched literally (no pattern, no prefix: ``a[1]``
    is the recording ``a[1]``, never ``a1``).

    Args:
      names: the recordings' names, sorted.
      splits: {"train": (...), "test": (...), "val": (...)}; empty train and test: every
        recording but the last trains and the last tests (logged once per ``load_log``).
      load_log: the load's :class:`LoadLog` (default: a new one).

    Returns:
      {split: [name, ...]} in the order of ``names``.

    Raises:
      ConfigError: an entry that names no recording, a recording in two splits, or a folder
        of one recording with the default splits.
    """
    from pidio_jax.errors import ConfigError

    if not splits["train"] and not splits["test"]:
        if len(names) < 2:
            raise ConfigError(f"config field data.splits: one recording ({names[0]}) cannot "
                              "be both trained and tested on; add recordings or set "
                              "data.splits.train and data.splits.test")
        said = ("train", tuple(names))
        load_log = LoadLog() if load_log is None else load_log
        if said not in load_log.said:
            load_log.said.add(said)
            log.info("recordings: training on %d (%s), testing on the last (%s); set "
                     "data.splits.train / test to choose", len(names) - 1,
                     ", ".join(names[:-1]), names[-1])
        splits = {**splits, "train": tuple(names[:-1]), "test": (names[-1],)}
    known = set(names)
    out = {}
    for split in ("train", "test", "val"):
        for entry in splits[split]:
            if entry not in known:
                raise ConfigError(f"config field data.splits.{split}: {entry!r} is not the "
                                  f"name of a recording (names match exactly; recordings: "
                                  f"{', '.join(names)})")
        out[split] = [n for n in names if n in set(splits[split])]
    for a, b in (("train", "test"), ("train", "val"), ("val", "test")):
        both = set(out[a]) & set(out[b])
        if both:
            raise ConfigError(f"config field data.splits: {', '.join(sorted(both))} in both "
                              f"{a} and {b}")
    return out


def check_unique(named_parts: dict[str, list[ImuSequence]], root: str) -> None:
    """Refuses two recordings that hold the same IMU samples (a copy under another name or
    format: a bag and its mcap copy), whatever their splits.

    The samples of a part are compared by their content digest
    (:func:`pidio_jax.data.manifest.digest` of :data:`IMU_DIGEST_ARRAYS`).

    Args:
      named_parts: {recording name: its parts (:func:`read_recording`)}.
      root: the recordings folder, for the message.

    Raises:
      DataFormatError: one line naming both recordings (and their files).
    """
    seen: dict[str, str] = {}
    for name, parts in named_parts.items():
        for part in parts:
            key = manifest.digest(part, IMU_DIGEST_ARRAYS)
            other = seen.setdefault(key, name)
            if other != name:
                files = {n: named_parts[n][0].meta.get("files", ["?"])[0] for n in (other, name)}
                raise DataFormatError(
                    root, None, f"recordings {other!r} ({files[other]}) and {name!r} "
                    f"({files[name]}) hold the same IMU samples (sha256 {key[:12]}); one "
                    "recording under two names would train and test on itself: remove the "
                    "copy")


def resolve(data_cfg, load_log: LoadLog | None = None) -> None:
    """Sets ``data_cfg.rate_hz`` to the recordings' measured rate when it is 0 (rounded to a
    whole Hz; window, chunk and strides follow it: 2 s / 0.1 s at that rate), after checking
    that every recording of ``data.root`` agrees within 1 %. The recordings read are kept in
    ``load_log`` (default: a new one) for the :func:`load` given it.

    Raises:
      DataFormatError: a recording cannot be read, or the folder holds none.
      ConfigError: the recordings' rates differ by more than 1 % (naming the odd ones).
    """
    from pidio_jax.errors import ConfigError

    target = resample_rate(data_cfg)
    if target > 0:  # resampled on load: the run's rate, whatever the files' rates are
        if int(data_cfg.rate_hz) not in (0, target):
            raise ConfigError(f"config field data.rate_hz={data_cfg.rate_hz}: the recordings "
                              f"are resampled to data.resample_hz={target}; leave data.rate_hz "
                              "0 (or set it to the same rate)")
        data_cfg.rate_hz = target
        return
    if int(data_cfg.rate_hz) != 0:
        return
    load_log = LoadLog() if load_log is None else load_log
    opts = options(data_cfg)
    found = {name: path for name, path, _ in list_recordings(data_cfg.root, load_log)}
    chosen = split_names(list(found), _ids(data_cfg), load_log)
    rates = {}
    for name in [n for n in found if any(n in chosen[s] for s in chosen)]:
        path = found[name]
        own = options_for(path, opts)
        parts = read_recording(path, name=name, **own)
        load_log.read[_key(path, own)] = parts
        rates[name] = float(parts[0].meta["measured_rate_hz"])
    median = float(np.median(list(rates.values())))
    odd = {n: r for n, r in rates.items() if abs(r / median - 1.0) > parsing.RATE_TOLERANCE}
    if odd:
        raise ConfigError(
            f"config field data.rate_hz: the recordings of {data_cfg.root} are not at one rate "
            f"(median {median:.4g} Hz; " + ", ".join(f"{n} {r:.4g} Hz" for n, r in odd.items())
            + "); put recordings of one rate in a folder, or set data.splits to a subset")
    data_cfg.rate_hz = int(round(median))
    log.info("recordings: IMU rate %.4g Hz measured (data.rate_hz=%d: window %s, chunk %s "
             "samples)", median, data_cfg.rate_hz, data_cfg.window, data_cfg.chunk)


def _ids(data_cfg) -> dict:
    s = data_cfg.splits
    return {k: tuple(s.get(k, ()) or ()) for k in ("train", "test", "val")}


def load(data_cfg, ids, load_log: LoadLog | None = None) -> dict[str, list[ImuSequence]]:
    """The parts of the recordings of each split (:func:`split_names` of ``ids``) under
    ``data_cfg.root``, read with the config's options (:func:`options`) at ``data.rate_hz``;
    those :func:`resolve` read into ``load_log`` are taken from it (default: a new log, every
    recording read). Two recordings of the splits holding the same IMU samples are refused
    (:func:`check_unique`)."""
    load_log = LoadLog() if load_log is None else load_log
    found = {name: path for name, path, _ in list_recordings(data_cfg.root, load_log)}
    chosen = split_names(list(found), ids, load_log)
    opts, rate, target = options(data_cfg), float(data_cfg.rate_hz), resample_rate(data_cfg)
    try:
        read = {n: _read(found[n], n, opts, rate, load_log, target) for n in found
                if any(n in chosen[s] for s in chosen)}
    finally:
        load_log.read.clear()
    _say_resampled(load_log, target, sum(map(len, read.values())))
    check_unique(read, str(data_cfg.root))
    return {split: [p for n in chosen[split] for p in read[n]]
            for split in ("train", "test", "val")}


def describe(data_cfg, load_log: LoadLog | None = None) -> list[dict]:
    """One row per recording of ``data_cfg.root`` (``experiments.describe_data``): ``name``,
    ``format``, ``duration_s`` (of its kept parts), ``imu_rate_hz`` / ``truth_rate_hz``
    (measured), ``topics`` (IMU, truth; bags only), ``dropped`` (IMU samples outside the
    truth's span and in long dropouts), ``bridged`` (truth dropouts bridged), ``split_at``
    (dropouts and IMU gaps it was split at), ``parts``, ``split`` ("train", "val", "test"
    or "unused", by ``data.splits``) and ``out_of_order`` (IMU samples locally out of time
    order: sorted in a bag, dropped in an EuRoC folder; a clock jump back is an error,
    :func:`~pidio_jax.data.parsing.check_clock`), ``units`` (:func:`units_of`: those of
    its sidecar, :func:`read_units`, or of the config) and ``same_samples`` (the other
    recordings holding the same IMU samples, which training refuses: :func:`check_unique`).
    The entries skipped are kept in ``load_log.skipped`` (:func:`list_recordings`)."""
    load_log = LoadLog() if load_log is None else load_log
    found = list_recordings(data_cfg.root, load_log)
    chosen = split_names([n for n, _, _ in found], _ids(data_cfg), load_log)
    opts = options(data_cfg)
    rows, holders = [], {}
    for name, path, fmt in found:
        parts = read_recording(path, name=name, **options_for(path, opts))
        for part in parts:
            holders.setdefault(manifest.digest(part, IMU_DIGEST_ARRAYS), set()).add(name)
        m = parts[0].meta
        topics = ", ".join(t for t in (m.get("imu_topic"), m.get("truth_topic")) if t) or "-"
        where = [s for s in ("train", "val", "test") if name in chosen[s]]
        rows.append({
            "name": name, "format": fmt,
            "duration_s": float(sum(p.duration for p in parts)),
            "imu_rate_hz": float(m["measured_rate_hz"]),
            "truth_rate_hz": float(m["truth_rate_hz"]), "topics": topics,
            "dropped": int(sum(m["dropped_outside_truth"]) + m["dropped_in_gaps"]),
            "bridged": int(m["truth_dropouts_bridged"]),
            "split_at": int(m["truth_dropouts_split"] + m["imu_gaps_split"]),
            "parts": len(parts), "split": "+".join(where) or "unused",
            "out_of_order": int(m["imu_out_of_order"]), "units": units_of(m),
        })
    for row in rows:
        row["same_samples"] = sorted(set().union(*(h for h in holders.values()
                                                    if row["name"] in h)) - {row["name"]})
    return rows


def _check_resample_hz(v, get) -> bool:
    return (not isinstance(v, bool) and isinstance(v, (int, float)) and int(v) == v
            and (int(v) in (-1, 0) or 10 <= int(v) <= 10000))


def _check_imu_from_truth(v, get) -> bool:
    if not isinstance(v, (list, tuple)):
        return False
    if not v:
        return True
    vals = [float(x) for x in v if not isinstance(x, bool)]
    return (len(vals) == 7 == len(v) and all(math.isfinite(x) for x in vals)
            and sum(x * x for x in vals[:4]) > 1e-12)


#: The recordings source (:class:`pidio_jax.registry.Source`): every recording of
#: ``data.root`` at the rate measured from them (:func:`resolve`), read with the options of
#: its own fields (:func:`options`).
SOURCE = Source(
    "recordings", "your own recordings: every ROS 1 bag, ROS 2 bag folder, CSV + TUM pair and "
    "EuRoC-layout folder of data.root, at their measured rate", "handheld", HANDHELD_NOISE,
    data_block, load, root_env="PIDIO_RECORDINGS",
    root_what="recordings folder (holding NAME.bag, ROS 2 bag folders, NAME.csv + NAME.tum or "
    "NAME/mav0/)", resolve=resolve, load_state=LoadLog, rate=Rate.measured(),
    fields=(
        Field("data.imu_topic", "", "a string", is_str,
              "The bags' sensor_msgs/msg/Imu topic ('': the only one).", optional=True),
        Field("data.truth_topic", "", "a string", is_str,
              "The bags' truth topic ('': the only pose, odometry or transform one).",
              optional=True),
        Field("data.use_receive_time", False, "True or False", is_bool,
              "The bags' receive times instead of the header stamps.", optional=True),
        Field("data.imu_from_truth", (),
              "empty, or 7 finite numbers (qx, qy, qz, qw, tx, ty, tz) with a non-zero "
              "quaternion", _check_imu_from_truth,
              "T_IT, the tracked body's frame in the IMU's (empty: the truth tracks the IMU).",
              optional=True),
        Field("data.truth_time_offset_s", 0.0, "a finite number", num_finite,
              "Added to the truth's times, s.", optional=True),
        Field("data.acc_scale", 1.0, "a finite number > 0", num_gt(0),
              "Accelerometer samples times this are m/s^2 (9.80665 for g).", optional=True),
        Field("data.gyro_scale", 1.0, "a finite number > 0", num_gt(0),
              "Gyro samples times this are rad/s (pi/180 for deg/s).", optional=True),
        Field("data.ros_distro", rosbag.DEFAULT_ROS_DISTRO,
              f"a ROS 2 distribution of rosbags' type stores, one of {rosbag.ROS_DISTROS}",
              one_of(rosbag.ROS_DISTROS),
              "The message types of ROS 2 bags that store no definitions (Humble and earlier).",
              since="humble"),
        Field("data.resample_hz", 0, "an integer: -1, 0, or a rate from 10 to 10000 Hz",
              _check_resample_hz,
              "Recordings more than 1 % off this rate are resampled to it, Hz "
              "(pidio_jax.resample); 0: none, but with init_from the source model's rate; "
              "-1: none.", since=-1),
    ))
