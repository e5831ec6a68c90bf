"""Writers of one recording in each format :mod:`pidio_jax.data.recordings` reads (ROS 1 bag,
ROS 2 sqlite3 and mcap bags with rosbags' writers, CSV + TUM, EuRoC folder), from IMU and truth
arrays on a nanosecond clock."""

from __future__ import annotations

import numpy as np
import real_data_fixtures as rdf

from pidio_jax.data import rosbag, tum

#: Start of the written clocks, ns (1000 s: float seconds of a CSV keep whole nanoseconds).
T0_NS = 1_000_000_000_000
POSE = "geometry_msgs/msg/PoseStamped"
#: The formats :func:`write` writes (the ROS 2 storages by name).
FORMATS = ("ros1", "sqlite3", "mcap", "csv_tum", "euroc")


def stamps(seq) -> np.ndarray:
    """(N,) int64 ns: the sequence's times on the written clock (its grid is whole ns)."""
    return T0_NS + np.round(seq.t * 1e9).astype(np.int64)


def seconds(t_ns) -> np.ndarray:
    """Times in ns as the float seconds nearest to their decimal text, as a logger prints them."""
    return np.array([float(f"{n // 10**9}.{n % 10**9:09d}") for n in np.asarray(t_ns)])


def write(fmt, base, t_ns, gyro, acc, tt_ns, pos, quat, *, truth_type=POSE, imu_recv=None,
          truth_recv=None, imu_topic="/imu", truth_topic="/truth", extra=()) -> str:
    """Writes one recording in ``fmt`` at ``base`` (+ the format's suffix); returns its path."""
    if fmt in rosbag.STORAGES:
        path = f"{base}.bag" if fmt == "ros1" else str(base)
        streams = [rosbag.Stream(imu_topic, rosbag.IMU_TYPE, t_ns, np.column_stack([gyro, acc]),
                                 imu_recv),
                   rosbag.Stream(truth_topic, truth_type, tt_ns, np.column_stack([pos, quat]),
                                 truth_recv), *extra]
        rosbag.write_bag(path, streams, storage=fmt)
        return path
    if fmt == "csv_tum":
        path = f"{base}.csv"
        tum.write_csv_tum(path, seconds(t_ns), gyro, acc, seconds(tt_ns), pos, quat)
        return path
    assert fmt == "euroc"
    rdf.write_asl_tables(str(base), t_ns, gyro, acc, tt_ns, pos, quat)
    return str(base)


def write_seq(fmt, base, seq, **kw) -> str:
    """The sequence as a recording, truth at the IMU instants."""
    t_ns = stamps(seq)
    return write(fmt, base, t_ns, seq.gyro, seq.acc, t_ns, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot), **kw)
