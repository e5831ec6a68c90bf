"""Reading speed of the KITTI raw reader on a generated drive of the size of odometry sequence 00,
or (``--mode=recordings``) of :func:`pidio_jax.data.recordings.read_recording` per format.

    python -m experiments.benchmark_readers [--samples=45700] [--repeats=5] [--workdir=/tmp/x]
    python -m experiments.benchmark_readers --mode=recordings [--minutes=5] [--hour_bag=true]

Writes a 100 Hz extract ``2011_10_03/2011_10_03_drive_0027_extract`` (``--samples`` OXTS data
files and ``timestamps.txt``, with the timestamp defects measured on the real drive: 5 backward
steps of -50 ms and 9 gaps over 0.1 s, the longest 1.92 s), reads it once to bring the files into
the OS cache, then times ``--repeats`` reads of :func:`pidio_jax.data.kitti.read_kitti_raw_drive`
and of ``load_kitti_odometry_sequence(root, "00")`` and prints a markdown table (median, min and
max seconds). Target: a drive of 45,700 files reads in under 10 s.

The writer (:func:`write_kitti_extract`) and the defect pattern (:func:`kitti_defect_times`) are
also the fixtures of ``tests/test_data_readers_defects.py``.

``--mode=recordings`` writes one recording of ``--minutes`` of 200 Hz IMU with 100 Hz
``PoseStamped`` truth (a 60 s noisy synthetic handheld sequence repeated on one clock) as a ROS 1
bag, ROS 2 sqlite3 and mcap bags, CSV + TUM and an EuRoC folder, reads each once to warm the OS
cache (and XLA), times ``--repeats`` reads and prints a markdown table of IMU samples per second
(median read); with ``--hour_bag`` it also writes one hour of the same data as a ROS 1 bag and
an mcap bag and times one read of each.
"""

from __future__ import annotations

import datetime
import logging
import os
import shutil
import statistics
import tempfile
import time
import warnings

import numpy as np
from absl import app, flags

from experiments import cli

FLAGS = flags.FLAGS


def _define_flags() -> None:
    """The command line's flags, defined when the module runs as the main only: its fixture
    builders are imported by other code, beside mains that define ``--workdir`` too."""
    flags.DEFINE_integer("samples", 45700, "OXTS samples (data files) of the generated drive.")
    flags.DEFINE_integer("repeats", 5, "Timed reads (after one untimed read that warms the "
                         "cache).")
    flags.DEFINE_string("workdir", "", "Where to write the drive (default: a temporary folder).")
    flags.DEFINE_enum("mode", "kitti", ["kitti", "recordings"], "What to time: the KITTI "
                      "reader, or read_recording on each recording format.")
    flags.DEFINE_float("minutes", 5.0, "recordings: minutes of 200 Hz IMU per format.")
    flags.DEFINE_bool("hour_bag", True, "recordings: also time one read of an hour of 200 Hz "
                      "data from a ROS 1 bag and an mcap bag.")

#: Start of the generated drives' clock (the date of 2011_10_03_drive_0027).
T0 = datetime.datetime(2011, 10, 3, 12, 55, 34)
#: Gaps (s) of the drive-0027 pattern: 9 gaps over 0.1 s, the longest 1.92 s.
GAPS_0027 = (0.15, 0.32, 1.92, 0.12, 0.51, 0.2, 0.87, 0.11, 0.43)


def kitti_defect_times(
    n: int, backward: int, gaps: tuple[float, ...] = (), step: float = -0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Timestamps (s, from 0) of a 100 Hz drive of ``n`` samples with planted defects.

    ``backward`` backward steps (the clock jumps by ``step`` s and runs on at 100 Hz) and one gap
    per entry of ``gaps`` (the clock jumps forward by that many seconds), spread evenly over the
    drive and never at the same sample.

    Returns:
      (times (n,), backward_at (backward,) indices of the samples after each backward step,
      gaps_at (len(gaps),) indices of the samples after each gap).
    """
    events = backward + len(gaps)
    at = np.linspace(0, n, events + 2)[1:-1].astype(int)
    kinds = ["b"] * backward + ["g"] * len(gaps)
    order = np.random.default_rng(0).permutation(events)
    kinds = [kinds[i] for i in order]
    dt = np.full(n, 0.01)
    dt[0] = 0.0
    gap_list = list(gaps)
    for i, k in zip(at, kinds, strict=True):
        dt[i] = step if k == "b" else gap_list.pop(0)
    b_at = np.array([i for i, k in zip(at, kinds, strict=True) if k == "b"], np.int64)
    g_at = np.array([i for i, k in zip(at, kinds, strict=True) if k == "g"], np.int64)
    return np.cumsum(dt), b_at, g_at


def oxts_row(i: int) -> np.ndarray:
    """The 30 OXTS values of sample i of a generated drive (a slow straight drive north-east)."""
    v = np.zeros(30)
    v[0], v[1], v[2] = 49.0 + 1e-7 * i, 8.4 + 2e-7 * i, 110.0 + 0.001 * i
    v[3:6] = [0.01, -0.02, 0.3 + 1e-4 * i]
    v[6:11] = [1.0, 2.0, 2.2, 0.0, 0.1]
    v[11:14] = [0.2, -0.1, 9.81]
    v[17:20] = [0.001, -0.002, 0.05]
    v[23:30] = [0.05, 0.02, 4, 10, 5, 5, 6]
    return v


def write_kitti_extract(root: str, date: str, drive: str, times: np.ndarray) -> str:
    """Write ``<root>/<date>/<date>_drive_<drive>_extract/oxts/{timestamps.txt,data/*.txt}``.

    Args:
      times: (N,) seconds after :data:`T0`, one per sample (written as KITTI's
        ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn``, microsecond resolution).

    Returns:
      the drive folder.
    """
    drive_dir = os.path.join(root, date, f"{date}_drive_{drive}_extract")
    data = os.path.join(drive_dir, "oxts", "data")
    os.makedirs(data, exist_ok=True)
    with open(os.path.join(drive_dir, "oxts", "timestamps.txt"), "w") as f:
        for t in times:
            ts = T0 + datetime.timedelta(microseconds=int(round(float(t) * 1e6)))
            f.write(ts.strftime("%Y-%m-%d %H:%M:%S.%f") + "000\n")
    for i in range(len(times)):
        v = oxts_row(i)
        with open(os.path.join(data, f"{i:010d}.txt"), "w") as f:
            f.write(" ".join(repr(float(x)) for x in v) + "\n")
    return drive_dir


def _time(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def recording_arrays(seconds: float, rate_hz: int = 200, truth_every: int = 2, seed: int = 0):
    """IMU and truth arrays of ``seconds`` of data: a 60 s noisy synthetic handheld sequence at
    ``rate_hz`` repeated on one clock (starting at 1000 s), truth every ``truth_every`` samples.

    Returns:
      (t_ns (N,) int64, gyro (N, 3), acc (N, 3), truth_t_ns (M,), pos (M, 3), quat_xyzw (M, 4)).
    """
    from pidio_jax import lie
    from pidio_jax.data import synthetic

    base = synthetic.simulate_sequence("handheld", 60.0, rate_hz=rate_hz, seed=seed)
    n = int(round(seconds * rate_hz))
    idx = np.arange(n) % len(base)
    t_ns = 1_000_000_000_000 + np.arange(n, dtype=np.int64) * (1_000_000_000 // rate_hz)
    quat = lie.matrix_to_quat_xyzw_f64(base.rot)
    sel = np.arange(0, n, truth_every)
    return (t_ns, base.gyro[idx], base.acc[idx], t_ns[sel], base.pos[idx[sel]],
            quat[idx[sel]])


def write_recording(fmt: str, base: str, arrays) -> str:
    """Writes ``arrays`` (:func:`recording_arrays`) as one recording; returns its path."""
    from pidio_jax.data import rosbag, tum

    t_ns, gyro, acc, tt, pos, quat = arrays
    if fmt in rosbag.STORAGES:
        path = base + ".bag" if fmt == "ros1" else base
        rosbag.write_bag(path, [
            rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns, np.column_stack([gyro, acc])),
            rosbag.Stream("/truth", "geometry_msgs/msg/PoseStamped", tt,
                          np.column_stack([pos, quat]))], storage=fmt)
        return path
    if fmt == "csv_tum":
        tum.write_csv_tum(base + ".csv", t_ns * 1e-9, gyro, acc, tt * 1e-9, pos, quat)
        return base + ".csv"
    imu_dir, gt_dir = (os.path.join(base, "mav0", d) for d in ("imu0",
                                                               "state_groundtruth_estimate0"))
    os.makedirs(imu_dir)
    os.makedirs(gt_dir)
    imu = np.column_stack([t_ns.astype(np.float64), gyro, acc])
    np.savetxt(os.path.join(imu_dir, "data.csv"), imu, fmt=["%d"] + ["%.17g"] * 6,
               delimiter=",", header="timestamp,wx,wy,wz,ax,ay,az")
    gt = np.column_stack([tt.astype(np.float64), pos, quat[:, [3, 0, 1, 2]],
                          np.zeros((len(tt), 9))])
    np.savetxt(os.path.join(gt_dir, "data.csv"), gt, fmt=["%d"] + ["%.17g"] * 16,
               delimiter=",", header="timestamp,px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,"
               "bay,baz")
    return base


def recordings_main(root: str) -> None:
    """The ``--mode=recordings`` benchmark (see the module docstring)."""
    from pidio_jax.data import recordings

    logging.getLogger(recordings.__name__).setLevel(logging.WARNING)  # the dropped-sample line
    arrays = recording_arrays(FLAGS.minutes * 60.0)
    n = len(arrays[0])
    rows = []
    for fmt in ("ros1", "sqlite3", "mcap", "csv_tum", "euroc"):
        t0 = time.perf_counter()
        path = write_recording(fmt, os.path.join(root, f"rec_{fmt}"), arrays)
        t_write = time.perf_counter() - t0
        recordings.read_recording(path)  # warms the OS cache (and XLA)
        s = _time(lambda p=path: recordings.read_recording(p), FLAGS.repeats)
        rows.append((fmt, statistics.median(s), min(s), max(s), t_write))
    cpu = cli.cpu_name()
    print(f"read_recording on {n} IMU samples ({FLAGS.minutes:g} min at 200 Hz, PoseStamped "
          f"truth at 100 Hz), files in the OS cache, {FLAGS.repeats} repeats; machine: {cpu}, "
          f"{os.cpu_count()} cores visible\n")
    print("| format | IMU samples/s (median) | median s | min s | max s | written in s |")
    print("|---|---|---|---|---|---|")
    for fmt, med, lo, hi, wr in rows:
        print(f"| {fmt} | {n / med:,.0f} | {med:.2f} | {lo:.2f} | {hi:.2f} | {wr:.1f} |")
    if FLAGS.hour_bag:
        hour = recording_arrays(3600.0)
        print(f"\nOne hour at 200 Hz ({len(hour[0])} IMU samples, {len(hour[3])} truth poses), "
              "one read each, files in the OS cache:\n")
        print("| bag | read_recording s | IMU samples/s | written in s | size MB |")
        print("|---|---|---|---|---|")
        for fmt in ("ros1", "mcap"):
            t0 = time.perf_counter()
            path = write_recording(fmt, os.path.join(root, f"hour_{fmt}"), hour)
            t_write = time.perf_counter() - t0
            size = (os.path.getsize(path) if os.path.isfile(path) else
                    sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path)))
            with open(path if os.path.isfile(path) else os.path.join(
                    path, next(f for f in os.listdir(path) if f.endswith(".mcap"))), "rb") as f:
                while f.read(1 << 24):  # into the OS cache
                    pass
            (t,) = _time(lambda p=path: recordings.read_recording(p), 1)
            print(f"| {fmt} | {t:.1f} | {len(hour[0]) / t:,.0f} | {t_write:.0f} | "
                  f"{size / 1e6:.0f} |")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    from pidio_jax.data import kitti

    if FLAGS.mode == "recordings":
        root = FLAGS.workdir or tempfile.mkdtemp(prefix="pidio_bench_recordings_")
        try:
            recordings_main(root)
        finally:
            if not FLAGS.workdir:
                shutil.rmtree(root, ignore_errors=True)
        return

    root = FLAGS.workdir or tempfile.mkdtemp(prefix="pidio_bench_readers_")
    made = not FLAGS.workdir
    try:
        times, _, _ = kitti_defect_times(FLAGS.samples, 5, GAPS_0027)
        t0 = time.perf_counter()
        drive = write_kitti_extract(root, "2011_10_03", "0027", times)
        t_write = time.perf_counter() - t0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            parts = kitti.read_kitti_raw_drive(drive)  # warms the OS cache (and XLA)
            rows = []
            for label, fn in [
                ("read_kitti_raw_drive(<drive>)", lambda: kitti.read_kitti_raw_drive(drive)),
                ('load_kitti_odometry_sequence(root, "00")',
                 lambda: kitti.load_kitti_odometry_sequence(root, "00")),
            ]:
                s = _time(fn, FLAGS.repeats)
                rows.append((label, statistics.median(s), min(s), max(s)))
        cpu = cli.cpu_name()
        print(f"KITTI extract of {FLAGS.samples} OXTS files ({len(parts)} parts after the "
              f"defect repairs, {sum(len(p) for p in parts)} samples kept), files in the OS "
              f"cache, {FLAGS.repeats} repeats; written in {t_write:.1f} s; machine: {cpu}, "
              f"{os.cpu_count()} cores visible\n")
        print("| call | median s | min s | max s |")
        print("|---|---|---|---|")
        for label, med, lo, hi in rows:
            print(f"| `{label}` | {med:.2f} | {lo:.2f} | {hi:.2f} |")
    finally:
        if made:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    _define_flags()
    app.run(main)
