"""Reader and writer of IMU and ground-truth streams in ROS 1 bags and ROS 2 bag folders.

A ROS 1 bag is one ``NAME.bag`` file; a ROS 2 bag is a folder ``NAME/`` holding
``metadata.yaml`` and its storage files (sqlite3 ``.db3`` or ``.mcap``), or a bare ``NAME.mcap``
file (an mcap file holds its own topics and counts; a bare ``.db3`` does not in every
distribution, and needs its folder). A special file (a FIFO in place of a storage file) is
refused before anything is opened. Both are read with
`rosbags <https://gitlab.com/ternaris/rosbags>`_ (pure Python, no ROS install), messages
deserialised with the type definitions stored in the bag. A ROS 2 bag recorded before Jazzy
stores none (``metadata.yaml`` versions 4 to 8, sqlite3 without ``message_definitions``, mcap
channels without a schema or with an empty one): its types are taken from the standard
definitions of a ROS 2 distribution (``ros_distro``, :data:`ROS_DISTROS`, default
:data:`DEFAULT_ROS_DISTRO`), for each type the bag does not define.

Streams:

* IMU: a ``sensor_msgs/msg/Imu`` topic (``angular_velocity`` rad/s, ``linear_acceleration``
  m/s^2 with gravity included, the ROS convention).
* Truth: a ``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/PoseWithCovarianceStamped``,
  ``nav_msgs/msg/Odometry`` or ``geometry_msgs/msg/TransformStamped`` topic, the
  world-from-body pose of the tracked body (position m, orientation quaternion).

Other topics are ignored. Times are the message header stamps (``use_receive_time=True``: the
bag's receive times), integer nanoseconds. Every problem raises
:class:`~pidio_jax.data.types.DataFormatError`, one line naming the bag and, where one
applies, the topic.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import types
import warnings
from collections.abc import Mapping

import numpy as np

from pidio_jax import constants
from pidio_jax.data.parsing import (
    MAX_ACC,
    MAX_GYRO,
    MAX_POSITION,
    MIN_QUAT_NORM,
    check_clock,
    check_rows,
    check_times,
    require_regular,
)
from pidio_jax.data.types import DataFormatError

IMU_TYPE = "sensor_msgs/msg/Imu"
#: Truth message types, with the attribute path of their pose
#: (``position``/``orientation`` or ``translation``/``rotation``).
TRUTH_TYPES = types.MappingProxyType({
    "geometry_msgs/msg/PoseStamped": ("pose",),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose"),
    "nav_msgs/msg/Odometry": ("pose", "pose"),
    "geometry_msgs/msg/TransformStamped": ("transform",),
})
#: Storage of :func:`write_bag`: a ROS 1 bag file, or a ROS 2 bag folder in sqlite3 or mcap.
STORAGES = ("ros1", "sqlite3", "mcap")
#: ROS 2 distributions whose standard message definitions read a bag that stores none (the
#: ``rosbags.typesys.Stores`` ``ROS2_<NAME>`` stores). A ROS 1 bag always stores its own.
ROS_DISTROS = constants.ROS_DISTROS
DEFAULT_ROS_DISTRO = "humble"


def check_ros_distro(value) -> str:
    """``value`` when it is one of :data:`ROS_DISTROS`.

    Raises:
      ValueError: one line naming the value and the distributions.
    """
    if value not in ROS_DISTROS:
        raise ValueError(f"ros_distro={value!r}: want one of {', '.join(ROS_DISTROS)} (the ROS 2 "
                         "distribution whose message definitions read a bag that stores none)")
    return value


def _typestore(ros_distro: str):
    """rosbags' typestore of the standard definitions of ROS 2 ``ros_distro``."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores[f"ROS2_{check_ros_distro(ros_distro).upper()}"])


def is_ros2_bag(path: str | os.PathLike) -> bool:
    """True when ``path`` is a folder holding a ROS 2 ``metadata.yaml``."""
    return os.path.isdir(path) and os.path.isfile(os.path.join(path, "metadata.yaml"))


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _reader_errors() -> tuple[type[BaseException], ...]:
    """The exceptions rosbags (and the storages under it) raise for an unreadable bag."""
    import sqlite3
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2
    from rosbags.serde import SerdeError

    return (AnyReaderError, ReaderError1, ReaderError2, SerdeError, sqlite3.Error, struct.error,
            EOFError, OSError, KeyError, IndexError, UnicodeDecodeError, AssertionError)


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: its message type and number of messages."""

    msgtype: str
    count: int


@dataclasses.dataclass(frozen=True)
class BagStreams:
    """The IMU and truth streams read from a bag.

    Attributes:
      imu_t_ns: (N,) int64 IMU times, ns, increasing.
      gyro: (N, 3) float64 angular rate, rad/s.
      acc: (N, 3) float64 specific force, m/s^2.
      truth_t_ns: (M,) int64 truth times, ns, increasing.
      pos: (M, 3) float64 truth positions, m (world frame).
      quat_xyzw: (M, 4) float64 truth orientations (world-from-body), unit norm up to the
        stored precision.
      imu_topic, truth_topic: the topics read.
      topics: every topic of the bag.
      imu_reordered, truth_reordered: the messages of each stream that were out of time order
        (locally; sorted, see :func:`~pidio_jax.data.parsing.check_clock`).
    """

    imu_t_ns: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    truth_t_ns: np.ndarray
    pos: np.ndarray
    quat_xyzw: np.ndarray
    imu_topic: str
    truth_topic: str
    topics: dict
    imu_reordered: int = 0
    truth_reordered: int = 0


def _reader2_class():
    """rosbags' ROS 2 bag reader, reading the bags that store no definitions as rosbag2 wrote
    them before Jazzy: an empty stored definition (an mcap schema with no text, as the early
    mcap plugin writes for each type and later ones for unknown types) counts as none, so that
    the distribution's is taken for it; an mcap channel without a schema (schema id 0, which
    rosbags' mcap storage names ``__schemaless__``) has the type ``metadata.yaml`` gives its
    topic, so that its messages are found."""
    from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
    from rosbags.rosbag2 import Reader

    class _Reader2(Reader):
        def open(self) -> None:
            super().open()
            none = MessageDefinition(MessageDefinitionFormat.NONE, "")
            conns = self.connections  # the bag's list, which AnyReader reads
            conns[:] = [c._replace(msgdef=none) if not c.msgdef.data.strip() else c
                        for c in conns]
            types = {c.topic: c.msgtype for c in conns}
            for storage in getattr(self.storage, "storages", ()):
                own = storage.connections
                own[:] = [c._replace(msgtype=types.get(c.topic, c.msgtype))
                          if c.msgtype == "__schemaless__" else c for c in own]

    return _Reader2


def is_bare_mcap(path: str | os.PathLike) -> bool:
    """True when ``path`` is a file ``NAME.mcap``: a ROS 2 bag's mcap storage without its
    folder (the file holds its own topics, counts and, from Iron on, definitions)."""
    return os.fspath(path).lower().endswith(".mcap") and os.path.isfile(path)


def _require_regular_files(path: str) -> None:
    """Refuses a bag that is, or a ROS 2 bag folder that holds, a special file (a FIFO in
    place of a storage file), before rosbags opens anything."""
    require_regular(path)
    if os.path.isdir(path):
        for entry in sorted(os.listdir(path)):
            require_regular(os.path.join(path, entry))


def _open(path: str, ros_distro: str = DEFAULT_ROS_DISTRO):
    from rosbags.highlevel import AnyReader

    _require_regular_files(path)
    ros1 = path.endswith(".bag") and os.path.isfile(path)
    if not ros1 and not is_ros2_bag(path) and not is_bare_mcap(path):
        raise DataFormatError(path, None, "not a ROS 1 bag file (NAME.bag), a ROS 2 bag "
                              "folder (with metadata.yaml) or a ROS 2 mcap file (NAME.mcap)")
    if ros1:
        return AnyReader([pathlib.Path(path)])
    reader = AnyReader([pathlib.Path(path)], default_typestore=_typestore(ros_distro))
    reader.readers = [_reader2_class()(pathlib.Path(path))]
    return reader


def require_types(path: str, reader, topics: Mapping[str, str], ros_distro: str) -> None:
    """Completes an open reader's types with the distribution's for each type of ``topics``
    ({topic: msgtype}) the bag does not define (a bag defining some of its types only).

    Raises:
      DataFormatError: one line naming the topic and its type, which neither the bag nor ROS 2
        ``ros_distro`` defines.
    """
    known = reader.typestore.fielddefs
    missing = {t: m for t, m in topics.items() if m not in known}
    if not missing or not reader.is2:
        return
    default = _typestore(ros_distro).fielddefs
    for topic, msgtype in missing.items():
        if msgtype not in default:
            raise DataFormatError(path, None, f"topic {topic}: type {msgtype} has no definition "
                                  f"in the bag and is not a standard ROS 2 {ros_distro} type "
                                  "(set data.ros_distro, or record the bag with its message "
                                  "definitions)")
    reader.typestore.register({k: v for k, v in default.items() if k not in known})


def list_topics(path: str | os.PathLike, *,
                ros_distro: str = DEFAULT_ROS_DISTRO) -> dict[str, TopicInfo]:
    """The topics of a bag, by name.

    Raises:
      DataFormatError: the bag cannot be opened (missing, truncated, corrupt).
    """
    path = str(path)
    try:
        with _open(path, ros_distro) as reader:
            return _topics(reader)
    except _reader_errors() as err:
        raise DataFormatError(path, None, f"cannot read the bag (truncated or corrupt?): "
                              f"{_one_line(err)}") from None


def _topics(reader) -> dict[str, TopicInfo]:
    return {name: TopicInfo(info.msgtype or "?", int(info.msgcount))
            for name, info in sorted(reader.topics.items())}


def _candidates(topics: Mapping[str, TopicInfo], types) -> str:
    listed = [f"{name} ({info.msgtype}, {info.count} messages)" for name, info in topics.items()
              if info.msgtype in types]
    return ", ".join(listed) if listed else "none"


def _all_topics(topics: Mapping[str, TopicInfo]) -> str:
    return ", ".join(f"{n} ({i.msgtype}, {i.count})" for n, i in topics.items()) or "none"


def pick_topic(path: str, topics: Mapping[str, TopicInfo], types, requested: str | None,
               what: str, option: str) -> str:
    """The topic to read ``what`` ("IMU" or "truth") from.

    Args:
      path: the bag, for messages.
      topics: the bag's topics (:func:`list_topics`).
      types: the message types that fit.
      requested: the topic asked for, or None for the only topic of a fitting type.
      what: "IMU" or "truth", for messages.
      option: the option naming the topic ("imu_topic", "truth_topic"), for messages.

    Raises:
      DataFormatError: the requested topic is missing or of another type, or (``requested``
        None) no topic or several fit; the message lists the candidates with their types and
        message counts.
    """
    if requested is not None:
        if requested not in topics:
            raise DataFormatError(path, None, f"{option}={requested!r}: no such topic; "
                                  f"{what} candidates: {_candidates(topics, types)}")
        if topics[requested].msgtype not in types:
            raise DataFormatError(
                path, None, f"{option}={requested!r} is of type {topics[requested].msgtype}, "
                f"not {' or '.join(types)}; {what} candidates: {_candidates(topics, types)}")
        return requested
    fits = [name for name, info in topics.items() if info.msgtype in types and info.count > 0]
    if len(fits) == 1:
        return fits[0]
    if not fits:
        raise DataFormatError(path, None, f"no {what} topic (type {' or '.join(types)}) with "
                              f"messages; topics: {_all_topics(topics)}")
    raise DataFormatError(path, None, f"{len(fits)} {what} topics, set {option} to one of: "
                          f"{_candidates(topics, types)}")


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _values_of(msg, msgtype: str) -> tuple[float, ...]:
    """[gyro, acc] (6) of an Imu message, [position, quaternion x y z w] (7) of a truth one."""
    if msgtype == IMU_TYPE:
        w, a = msg.angular_velocity, msg.linear_acceleration
        return (w.x, w.y, w.z, a.x, a.y, a.z)
    obj = msg
    for attr in TRUTH_TYPES[msgtype]:
        obj = getattr(obj, attr)
    if hasattr(obj, "translation"):
        p, q = obj.translation, obj.rotation
    else:
        p, q = obj.position, obj.orientation
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


class _MessageError(Exception):
    """Message ``index`` (0-based, of its topic) cannot be deserialised."""

    def __init__(self, index: int, reason: str):
        super().__init__(index, reason)
        self.index, self.reason = index, reason


def _decode_each(reader, raws, msgtype: str) -> tuple[np.ndarray, np.ndarray]:
    """(header stamps (n,) int64 ns, values (n, 6 or 7) float64), message by message with the
    bag's type definitions.

    Raises:
      _MessageError: naming the first message that cannot be deserialised.
    """
    stamps, values = [], []
    errors = _reader_errors() + (ValueError, TypeError)
    for k, raw in enumerate(raws):
        try:
            msg = reader.deserialize(raw, msgtype)
        except errors as err:
            raise _MessageError(k, _one_line(err)) from None
        stamps.append(_stamp_ns(msg))
        values.append(_values_of(msg, msgtype))
    return np.asarray(stamps, np.int64), np.asarray(values, np.float64)


#: Doubles read by :func:`_decode_fixed` after the last string: (first, count) in float64s.
# orientation 4 + its covariance 9 first
_FIXED_FIELDS = types.MappingProxyType({IMU_TYPE: ((13, 3), (25, 3))})
_SECOND_STRING = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped")


def _u32(a: np.ndarray, at: int) -> np.ndarray:
    return a[:, at:at + 4].copy().view("<u4")[:, 0]


def _decode_fixed(raws, msgtype: str, ros1: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_decode_each` for messages that all have one layout (the same length and the
    same string lengths), from the serialised bytes as one array; None when they do not (or a
    ROS 2 message is not little-endian CDR).

    ROS 1: header ``seq u32, sec u32, nsec u32, frame_id (u32 length, bytes)``, then the
    fields packed. ROS 2 (CDR, after a 4-byte encapsulation header): ``sec i32, nanosec u32,
    frame_id (u32 length with the NUL, bytes)``, each field aligned to its size (4 for a
    length, 8 for a double) from the end of the encapsulation header.
    """
    n, size = len(raws), len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    a = np.frombuffer(b"".join(raws), np.uint8).reshape(n, size)
    base = 0 if ros1 else 4
    if not ros1 and not ((a[:, 0] == 0) & (a[:, 1] == 1)).all():
        return None

    def string_end(at: int) -> int | None:
        if not ros1:
            at = base + -(-(at - base) // 4) * 4
        if at + 4 > size:
            return None
        length = _u32(a, at)
        if (length != length[0]).any():
            return None
        return at + 4 + int(length[0])

    sec_at = 4 if ros1 else base
    sec = a[:, sec_at:sec_at + 4].copy().view("<u4" if ros1 else "<i4")[:, 0].astype(np.int64)
    nsec = _u32(a, sec_at + 4).astype(np.int64)
    at = string_end(sec_at + 8)
    if at is not None and msgtype in _SECOND_STRING:
        at = string_end(at)
    if at is None:
        return None
    if not ros1:
        at = base + -(-(at - base) // 8) * 8
    fields = _FIXED_FIELDS.get(msgtype, ((0, 7),))
    if at + 8 * max(first + count for first, count in fields) > size:
        return None
    cols = [a[:, at + 8 * first:at + 8 * (first + count)].copy().view("<f8")
            for first, count in fields]
    return sec * 1_000_000_000 + nsec, np.concatenate(cols, axis=1)


def _decode(reader, raws, msgtype: str, ros1: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_decode_fixed` where it applies and agrees with :func:`_decode_each` on the
    first, middle and last messages; else :func:`_decode_each`."""
    fast = _decode_fixed(raws, msgtype, ros1) if raws else None
    if fast is not None:
        probe = sorted({0, len(raws) // 2, len(raws) - 1})
        try:
            t, v = _decode_each(reader, [raws[i] for i in probe], msgtype)
        except _MessageError:
            t = v = None  # the full pass below names the message
        if t is not None and np.array_equal(t, fast[0][probe]) and np.array_equal(
                v, fast[1][probe], equal_nan=True):
            return fast
    return _decode_each(reader, raws, msgtype)


def _read_streams(path, reader, topics, use_receive_time):
    """{topic: (times (n,) int64 ns, values (n, 6 or 7) float64)} of the given topics (a
    {topic: msgtype} dict), in the bag's order.

    Raises:
      DataFormatError: naming the bag, the topic and the message that cannot be deserialised.
    """
    conns = [c for c in reader.connections if c.topic in topics]
    raws = {t: [] for t in topics}
    received = {t: [] for t in topics}
    for conn, receive_ns, raw in reader.messages(connections=conns):
        raws[conn.topic].append(bytes(raw))
        received[conn.topic].append(receive_ns)
    out = {}
    for topic, msgtype in topics.items():
        try:
            t, v = _decode(reader, raws[topic], msgtype, not reader.is2)
        except _MessageError as err:
            raise DataFormatError(path, None, f"topic {topic}, message {err.index + 1} (of "
                                  f"{len(raws[topic])}): cannot deserialise it ({err.reason}); "
                                  "truncated or corrupt bag?") from None
        if use_receive_time:
            t = np.asarray(received[topic], np.int64)
        out[topic] = (t, v)
    return out


def _ordered(path: str, topic: str, t_ns: np.ndarray, values: np.ndarray):
    """(times, values, count reordered): rows sorted by time, with a warning, when they were
    only locally out of order; an error when the clock jumps back
    (:func:`~pidio_jax.data.parsing.check_clock`) or two rows share a stamp."""
    steps = np.diff(t_ns)
    if (steps > 0).all():
        return t_ns, values, 0
    reordered = check_clock(path, t_ns, stream=f"topic {topic}")
    order = np.argsort(t_ns, kind="stable")
    ts = t_ns[order]
    same = np.flatnonzero(np.diff(ts) == 0)
    if same.size:
        k = int(same[0])
        raise DataFormatError(
            path, None, f"topic {topic}: {same.size} message(s) repeat the stamp of another "
            f"(first {int(ts[k])} ns = {ts[k] * 1e-9:.9f} s); a stream needs distinct times")
    back = int(np.count_nonzero(steps < 0))
    first = int(np.flatnonzero(steps < 0)[0]) + 1
    warnings.warn(f"{path}: topic {topic}: {back} message(s) out of time order (first: message "
                  f"{first + 1}); sorted by stamp", stacklevel=4)
    return ts, values[order], reordered


def _check_finite(path: str, topic: str, t_ns: np.ndarray, values: np.ndarray,
                  names: tuple[str, ...]) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        raise DataFormatError(
            path, None, f"topic {topic}, message {i + 1} (stamp {int(t_ns[i])} ns): "
            f"{names[j]} is {values[i, j]!r} ({int(bad.any(1).sum())} message(s) with NaN or "
            "infinite values)")


_IMU_FIELDS = ("angular_velocity.x", "angular_velocity.y", "angular_velocity.z",
               "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z")
_TRUTH_FIELDS = ("position.x", "position.y", "position.z", "orientation.x", "orientation.y",
                 "orientation.z", "orientation.w")


def _check_values(path, imu_name, imu_t, imu_v, truth_name, tr_t, tr_v,
                  scales=(1.0, 1.0)) -> None:
    """Finite values and the physical bounds of every reader
    (:data:`~pidio_jax.data.parsing.MAX_GYRO`, ``MAX_ACC`` of the samples times ``scales``
    (gyro, acc), ``MAX_POSITION``, the stamps' ``MAX_TIME_S`` and ``MAX_SPAN_S``), each message
    named by its 1-based index in the bag."""
    _check_imu_values(path, imu_name, imu_t, imu_v, scales)
    _check_finite(path, truth_name, tr_t, tr_v, _TRUTH_FIELDS)
    truth = {"item": "message", "stream": f"topic {truth_name}"}
    check_times(path, tr_t * 1e-9, name="stamp", **truth)
    check_rows(path, tr_v[:, 0:3], MAX_POSITION, _TRUTH_FIELDS[0:3], unit="m", norm=True,
               **truth)


def _check_imu_values(path, imu_name, imu_t, imu_v, scales=(1.0, 1.0)) -> None:
    """The IMU stream's part of :func:`_check_values`."""
    _check_finite(path, imu_name, imu_t, imu_v, _IMU_FIELDS)
    imu = {"item": "message", "stream": f"topic {imu_name}"}
    check_times(path, imu_t * 1e-9, name="stamp", **imu)
    for cols, scale, limit, unit, opt, hint in (
            (slice(0, 3), scales[0], MAX_GYRO, "rad/s", "gyro_scale", " (in deg/s? set "
             f"data.gyro_scale={np.pi / 180!r})"),
            (slice(3, 6), scales[1], MAX_ACC, "m/s^2", "acc_scale", " (in mg? set "
             f"data.acc_scale={constants.STANDARD_GRAVITY / 1000!r})")):
        names = _IMU_FIELDS[cols] if scale == 1.0 else tuple(
            f"{n} * {opt}" for n in _IMU_FIELDS[cols])
        check_rows(path, imu_v[:, cols] * scale, limit, names, unit=unit,
                   hint=hint if scale == 1.0 else "", **imu)


def read_bag_imu(path: str, *, imu_topic: str | None = None, use_receive_time: bool = False,
                 ros_distro: str = DEFAULT_ROS_DISTRO, gyro_scale: float = 1.0,
                 acc_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The IMU stream of a bag read without its truth (a deployed robot's bag may hold none),
    with the checks :func:`read_bag` makes of it (finite values, the physical bounds of the
    samples times the scales, the clock never jumping back).

    Returns:
      times (N,) int64 ns increasing, gyro and acc (N, 3) float64 as stored (unscaled), and
      "topic NAME".
    """
    try:
        with _open(path, ros_distro) as reader:
            name = pick_topic(path, _topics(reader), (IMU_TYPE,), imu_topic, "IMU", "imu_topic")
            require_types(path, reader, {name: IMU_TYPE}, ros_distro)
            t, v = _read_streams(path, reader, {name: IMU_TYPE}, bool(use_receive_time))[name]
    except _reader_errors() as err:
        raise DataFormatError(path, None, f"cannot read the bag (truncated or corrupt?): "
                              f"{_one_line(err)}") from None
    if len(t) < 2:
        raise DataFormatError(path, None, f"topic {name}: {len(t)} message(s), need at least 2")
    _check_imu_values(path, name, t, v, (gyro_scale, acc_scale))
    t, v, _ = _ordered(path, name, t, v)
    return t, v[:, 0:3], v[:, 3:6], f"topic {name}"


def read_bag(
    path: str | os.PathLike,
    *,
    imu_topic: str | None = None,
    truth_topic: str | None = None,
    use_receive_time: bool = False,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    gyro_scale: float = 1.0,
    acc_scale: float = 1.0,
) -> BagStreams:
    """Reads the IMU and truth streams of a ROS 1 bag or a ROS 2 bag folder.

    Args:
      path: ``NAME.bag`` (ROS 1), a ROS 2 bag folder (``metadata.yaml``; sqlite3 or mcap) or
        a bare ROS 2 ``NAME.mcap``.
      imu_topic: the ``sensor_msgs/msg/Imu`` topic (default: the only one).
      truth_topic: the truth topic, of a type of :data:`TRUTH_TYPES` (default: the only one).
      use_receive_time: take the bag's receive times instead of the header stamps.
      ros_distro: ROS 2 bags: the distribution (:data:`ROS_DISTROS`) whose standard message
        definitions read the types the bag does not define.
      gyro_scale, acc_scale: the factors of the samples to rad/s and m/s^2, for the physical
        bounds only (the streams are returned as stored).

    Returns:
      :class:`BagStreams`, both streams sorted by time.

    Raises:
      DataFormatError: (one line naming the bag, and the topic where there is one) the bag is
        missing, truncated or corrupt; no topic or several fit and none was named; a topic's
        type is defined neither by the bag nor by ``ros_distro``; a topic has no messages; a
        message holds NaN or inf or a value outside the physical bounds (:func:`_check_values`,
        naming the message and the field); two messages of a stream share a stamp; a stream's clock
        jumps back (:func:`~pidio_jax.data.parsing.check_clock`; streams only locally out of
        order are sorted, with a warning); a quaternion has zero norm.
    """
    path = os.fspath(path)
    try:
        with _open(path, ros_distro) as reader:
            topics = _topics(reader)
            imu_name = pick_topic(path, topics, (IMU_TYPE,), imu_topic, "IMU", "imu_topic")
            truth_name = pick_topic(path, topics, tuple(TRUTH_TYPES), truth_topic, "truth",
                                    "truth_topic")
            wanted = {imu_name: IMU_TYPE, truth_name: topics[truth_name].msgtype}
            require_types(path, reader, wanted, ros_distro)
            streams = _read_streams(path, reader, wanted, use_receive_time)
    except _reader_errors() as err:
        raise DataFormatError(path, None, f"cannot read the bag (truncated or corrupt?): "
                              f"{_one_line(err)}") from None
    (imu_t, imu_v), (tr_t, tr_v) = streams[imu_name], streams[truth_name]
    for t, topic in ((imu_t, imu_name), (tr_t, truth_name)):
        if len(t) < 2:
            raise DataFormatError(path, None, f"topic {topic}: {len(t)} message(s), need at "
                                  "least 2")
    _check_values(path, imu_name, imu_t, imu_v, truth_name, tr_t, tr_v,
                  (gyro_scale, acc_scale))
    imu_t, imu_v, imu_reordered = _ordered(path, imu_name, imu_t, imu_v)
    tr_t, tr_v, truth_reordered = _ordered(path, truth_name, tr_t, tr_v)
    qn = np.linalg.norm(tr_v[:, 3:7], axis=-1)
    if (qn < MIN_QUAT_NORM).any():
        i = int(np.flatnonzero(qn < MIN_QUAT_NORM)[0])
        raise DataFormatError(path, None, f"topic {truth_name}, message {i + 1}: orientation "
                              f"quaternion has norm {qn[i]:.3g} and cannot be normalised")
    return BagStreams(imu_t_ns=imu_t, gyro=imu_v[:, 0:3], acc=imu_v[:, 3:6], truth_t_ns=tr_t,
                      pos=tr_v[:, 0:3], quat_xyzw=tr_v[:, 3:7], imu_topic=imu_name,
                      truth_topic=truth_name, topics=topics, imu_reordered=imu_reordered,
                      truth_reordered=truth_reordered)


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Stream:
    """One topic to write with :func:`write_bag`.

    Attributes:
      topic: the topic name, e.g. ``"/imu"``.
      msgtype: :data:`IMU_TYPE` or one of :data:`TRUTH_TYPES`.
      t_ns: (M,) int64 header stamps, ns.
      values: (M, 6) [gyro rad/s, acc m/s^2] for IMU, (M, 7) [position m, quaternion x y z
        w] for truth.
      receive_ns: (M,) int64 receive times, ns (default: the stamps).
      frame_id: the header's frame_id, one for all messages or a sequence of M (default: the
        topic without its slashes).
    """

    topic: str
    msgtype: str
    t_ns: np.ndarray
    values: np.ndarray
    receive_ns: np.ndarray | None = None
    frame_id: str | tuple[str, ...] | None = None

    def frame(self, i: int) -> str:
        """The frame_id of message i."""
        if self.frame_id is None:
            return self.topic.strip("/")
        return self.frame_id if isinstance(self.frame_id, str) else self.frame_id[i]


def _build(ts, msgtype: str, t_ns: int, v, frame: str):
    types = ts.types
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    header_t = types["std_msgs/msg/Header"]
    if "seq" in header_t.__dataclass_fields__:
        header = header_t(seq=0, stamp=stamp, frame_id=frame)
    else:
        header = header_t(stamp=stamp, frame_id=frame)
    vec = types["geometry_msgs/msg/Vector3"]
    quat = types["geometry_msgs/msg/Quaternion"]
    zeros9, zeros36 = np.zeros(9), np.zeros(36)
    if msgtype == IMU_TYPE:
        return types[IMU_TYPE](
            header=header, orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.r_[-1.0, np.zeros(8)],  # orientation not given
            angular_velocity=vec(x=float(v[0]), y=float(v[1]), z=float(v[2])),
            angular_velocity_covariance=zeros9,
            linear_acceleration=vec(x=float(v[3]), y=float(v[4]), z=float(v[5])),
            linear_acceleration_covariance=zeros9)
    q = quat(x=float(v[3]), y=float(v[4]), z=float(v[5]), w=float(v[6]))
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tr = types["geometry_msgs/msg/Transform"](
            translation=vec(x=float(v[0]), y=float(v[1]), z=float(v[2])), rotation=q)
        return types[msgtype](header=header, child_frame_id="body", transform=tr)
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=float(v[2])),
        orientation=q)
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return types[msgtype](header=header, pose=pose)
    pwc = types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zeros36)
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        return types[msgtype](header=header, pose=pwc)
    if msgtype == "nav_msgs/msg/Odometry":
        twist = types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0),
                                                   angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=zeros36)
        return types[msgtype](header=header, child_frame_id="body", pose=pwc, twist=twist)
    raise ValueError(f"unsupported message type {msgtype!r}")


def write_bag(path: str | os.PathLike, streams, *, storage: str = "ros1",
              compression: str | None = None) -> None:
    """Writes streams as a ROS 1 bag (``storage="ros1"``, a file) or a ROS 2 bag folder
    (``"sqlite3"`` or ``"mcap"``), with rosbags' writers and the ROS 1 Noetic / ROS 2 Humble
    message definitions; messages are written in receive-time order.

    Args:
      path: the file (ROS 1) or folder (ROS 2) to create; it must not exist.
      streams: :class:`Stream` objects, one per topic.
      storage: one of :data:`STORAGES`.
      compression: None, or ``"bz2"`` / ``"lz4"`` chunks (ROS 1), ``"zstd"`` messages (ROS 2).
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    if storage not in STORAGES:
        raise ValueError(f"storage={storage!r}; expected one of {STORAGES}")
    path = pathlib.Path(path)
    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    allowed = ("bz2", "lz4") if ros1 else ("zstd",)
    if compression is not None and compression not in allowed:
        raise ValueError(f"compression={compression!r} for {storage}; expected None or one of "
                         f"{allowed}")
    if ros1:
        writer = Writer1(path)
        if compression:
            writer.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
    else:
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        writer = Writer2(path, version=9, storage_plugin=plugin)
        if compression:
            writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    queue = []
    for k, s in enumerate(streams):
        t_ns = np.asarray(s.t_ns, np.int64)
        recv = t_ns if s.receive_ns is None else np.asarray(s.receive_ns, np.int64)
        queue += [(int(r), k, i) for i, r in enumerate(recv)]
    queue.sort()
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        conns = [writer.add_connection(s.topic, s.msgtype, typestore=ts) for s in streams]
        for recv, k, i in queue:
            s = streams[k]
            msg = _build(ts, s.msgtype, int(s.t_ns[i]), s.values[i], s.frame(i))
            writer.write(conns[k], recv, serialize(msg, s.msgtype))
