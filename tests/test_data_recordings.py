"""pidio_jax.data.recordings on recordings written from a synthetic sequence: the same sequence as
a ROS 1 bag, a ROS 2 bag (sqlite3 and mcap), CSV + TUM and an EuRoC folder reads back to the
generating samples and poses and to the same windows; the truth's interpolation, frame, clock
offset and dropouts against scipy's slerp and numpy; and each bad input named in one line."""

import dataclasses
import logging
import math
import os

import numpy as np
import pytest
import real_data_fixtures as rdf
from recording_fixtures import FORMATS, POSE, T0_NS, stamps, write, write_seq
from scipy.spatial.transform import Rotation, Slerp

from pidio_jax.data import make_windows, recordings, rosbag, synthetic, tum
from pidio_jax.data.recordings import list_recordings, read_recording
from pidio_jax.data.types import DataFormatError

G = 9.80665


@pytest.fixture(scope="module")
def seqs():
    """Noisy synthetic handheld sequences at 100 Hz (4 s) and 200 Hz (3 s)."""
    return {100: synthetic.simulate_sequence("handheld", 4.0, rate_hz=100, seed=3),
            200: synthetic.simulate_sequence("handheld", 3.0, rate_hz=200, seed=4)}


def one_line(err, *names):
    msg = str(err.value)
    assert "\n" not in msg, msg
    for n in names:
        assert str(n) in msg, (n, msg)
    return msg


# --------------------------------------------------------------------------------------------
# Every format reads back to the generating sequence
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [100, 200])
def test_every_format_reads_back_the_generating_sequence(tmp_path, seqs, rate):
    seq = seqs[rate]
    got = {}
    for fmt in FORMATS:
        path = write_seq(fmt, tmp_path / f"rec_{fmt}", seq)
        parts = read_recording(path)
        assert len(parts) == 1
        r = got[fmt] = parts[0]
        assert r.name == f"rec_{fmt}"
        assert r.meta["format"] == {"sqlite3": "ros2", "mcap": "ros2"}.get(fmt, fmt)
        assert r.meta["t0_ns"] == T0_NS and r.meta["dropped_outside_truth"] == (0, 0)
        assert r.meta["dropped_in_gaps"] == 0
        assert r.meta["rate_hz"] == pytest.approx(rate, rel=1e-9)
        assert r.vel is None and r.t.dtype == np.float64
        np.testing.assert_array_equal(r.gyro, seq.gyro)  # float64 in every format
        np.testing.assert_array_equal(r.acc, seq.acc)
        np.testing.assert_allclose(r.t, seq.t, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.rot, seq.rot, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)
    first = got["ros1"]
    for fmt, r in got.items():  # the same stamps and values give the same sequence, bit for bit
        for key in ("t", "gyro", "acc", "rot", "pos"):
            np.testing.assert_array_equal(getattr(r, key), getattr(first, key), err_msg=fmt)
    assert got["ros1"].meta["imu_topic"] == "/imu" and got["mcap"].meta["truth_topic"] == "/truth"
    assert got["csv_tum"].meta["imu_topic"] is None


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_every_format_gives_the_same_windows(tmp_path, seqs):
    seq = seqs[200]
    read = [dataclasses.replace(read_recording(write_seq(fmt, tmp_path / fmt, seq))[0], name=fmt)
            for fmt in FORMATS]
    # one call for all (the windows of a sequence do not depend on the others beside it)
    w = make_windows([dataclasses.replace(seq, vel=None, name="generated"), *read], window=200,
                     chunk=10, stride=50)
    per = [np.flatnonzero(w.seq_index == k) for k in range(len(FORMATS) + 1)]
    assert len(per[0]) > 0 and all(np.array_equal(p - p[0], per[0] - per[0][0]) for p in per)
    for key in ("raw", "dt", "pi_forster", "pi_accurate", "label_se3", "label_log", "label_pi",
                "start"):
        x = (w.window_raw() if key == "raw" else w.window_dt() if key == "dt"
             else w.start if key == "start" else w.per_window(key))
        for k, fmt in enumerate(FORMATS, 1):
            np.testing.assert_allclose(x[per[k]], x[per[0]], rtol=1e-5, atol=1e-6,
                                       err_msg=f"{fmt} {key}")
            np.testing.assert_array_equal(x[per[k]], x[per[1]], err_msg=f"{fmt} {key}")


@pytest.mark.parametrize("truth_type", list(rosbag.TRUTH_TYPES))
def test_each_truth_message_type(tmp_path, seqs, truth_type):
    seq = seqs[100]
    (r,) = read_recording(write_seq("ros1", tmp_path / "rec", seq, truth_type=truth_type))
    np.testing.assert_allclose(r.rot, seq.rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)


@pytest.mark.parametrize("storage", rosbag.STORAGES)
@pytest.mark.parametrize("truth_type", list(rosbag.TRUTH_TYPES))
def test_bytes_decoded_at_once_equal_messages_deserialised_one_by_one(tmp_path, seqs, storage,
                                                                     truth_type, monkeypatch):
    seq = seqs[100]
    path = write_seq(storage, tmp_path / "rec", seq, truth_type=truth_type)
    calls = []
    each = rosbag._decode_each
    monkeypatch.setattr(rosbag, "_decode_each", lambda r, raws, m: calls.append(len(raws))
                        or each(r, raws, m))
    fast = rosbag.read_bag(path)
    assert calls == [3, 3]  # the check of the first, middle and last messages only
    monkeypatch.setattr(rosbag, "_decode_fixed", lambda *a: None)
    slow = rosbag.read_bag(path)
    for key in ("imu_t_ns", "gyro", "acc", "truth_t_ns", "pos", "quat_xyzw"):
        np.testing.assert_array_equal(getattr(fast, key), getattr(slow, key), err_msg=key)
    np.testing.assert_array_equal(fast.gyro, seq.gyro)
    np.testing.assert_array_equal(fast.truth_t_ns, stamps(seq))


def test_a_wrong_decoding_of_the_bytes_is_not_used(tmp_path, seqs, monkeypatch):
    seq = seqs[100]
    path = write_seq("mcap", tmp_path / "rec", seq)
    fixed = rosbag._decode_fixed

    def off_by_one(raws, msgtype, ros1):  # as a layout misread by one double would be
        t, v = fixed(raws, msgtype, ros1)
        return t, np.roll(v, 1, axis=1)

    monkeypatch.setattr(rosbag, "_decode_fixed", off_by_one)
    got = rosbag.read_bag(path)
    np.testing.assert_array_equal(got.gyro, seq.gyro)
    np.testing.assert_array_equal(got.pos, seq.pos)


@pytest.mark.parametrize("storage", rosbag.STORAGES)
def test_messages_of_different_layouts(tmp_path, seqs, storage, monkeypatch):
    """Frame ids of different lengths: the messages are deserialised one by one."""
    seq = seqs[100]
    t_ns = stamps(seq)
    frames = tuple("imu" + "_link" * (k % 3) for k in range(len(seq)))
    extra = [rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns, np.column_stack([seq.gyro, seq.acc]),
                           frame_id=frames),
             rosbag.Stream("/truth", POSE, t_ns, np.column_stack(
                 [seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)]), frame_id=frames[::-1])]
    path = str(tmp_path / "rec") + (".bag" if storage == "ros1" else "")
    rosbag.write_bag(path, extra, storage=storage)
    calls = []
    each = rosbag._decode_each
    monkeypatch.setattr(rosbag, "_decode_each", lambda r, raws, m: calls.append(len(raws))
                        or each(r, raws, m))
    got = rosbag.read_bag(path)
    assert calls == [len(seq), len(seq)]
    np.testing.assert_array_equal(got.gyro, seq.gyro)
    np.testing.assert_array_equal(got.acc, seq.acc)
    np.testing.assert_array_equal(got.truth_t_ns, t_ns)
    np.testing.assert_array_equal(got.pos, seq.pos)


@pytest.mark.parametrize("storage, compression", [("ros1", "bz2"), ("ros1", "lz4"),
                                                  ("sqlite3", "zstd"), ("mcap", "zstd")])
def test_compressed_bags(tmp_path, seqs, storage, compression):
    seq = seqs[100]
    t_ns = stamps(seq)
    path = str(tmp_path / "rec") + (".bag" if storage == "ros1" else "")
    rosbag.write_bag(path, [
        rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns, np.column_stack([seq.gyro, seq.acc])),
        rosbag.Stream("/truth", POSE, t_ns, np.column_stack(
            [seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)]))], storage=storage,
        compression=compression)
    if storage == "ros1":
        assert f"compression={compression}".encode() in open(path, "rb").read()
    else:
        assert "compression_mode: message" in open(os.path.join(path, "metadata.yaml")).read()
    (r,) = read_recording(path)
    np.testing.assert_array_equal(r.gyro, seq.gyro)
    np.testing.assert_array_equal(r.acc, seq.acc)
    np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)


def test_other_topics_are_ignored_and_topics_are_chosen_by_name(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    other = rosbag.Stream("/imu_raw", rosbag.IMU_TYPE, t_ns[::2],
                          np.column_stack([seq.gyro, seq.acc])[::2] * 2)
    path = write_seq("mcap", tmp_path / "rec", seq, extra=[other])
    (r,) = read_recording(path, imu_topic="/imu")
    np.testing.assert_array_equal(r.gyro, seq.gyro)
    assert r.meta["topics"]["/imu_raw"] == (rosbag.IMU_TYPE, len(t_ns[::2]))


# --------------------------------------------------------------------------------------------
# Truth: interpolation, frame, clock, dropouts, span
# --------------------------------------------------------------------------------------------
def reference_poses(tt_ns, rot, pos, t_ns):
    """scipy slerp and numpy linear interpolation: the independent expectation."""
    x, q = np.asarray(tt_ns, np.float64), np.asarray(t_ns, np.float64)
    r = Slerp(x, Rotation.from_matrix(rot))(q).as_matrix()
    p = np.stack([np.interp(q, x, pos[:, i]) for i in range(3)], -1)
    return r, p


@pytest.mark.parametrize("fmt", ["mcap", "csv_tum", "euroc"])
def test_truth_interpolated_to_the_imu_times_by_slerp(tmp_path, seqs, fmt, caplog):
    seq = seqs[200]
    t_ns = stamps(seq)
    sel = np.arange(3, len(seq) - 2, 2)  # truth at 100 Hz, 5 ms after IMU sample 3, 5, ...
    tt = t_ns[sel] + 2_500_000  # ... 2.5 ms later still: never at an IMU instant
    tt[::7] -= 1_250_000  # and unevenly spaced
    path = write(fmt, tmp_path / "rec", t_ns, seq.gyro, seq.acc, tt, seq.pos[sel],
                 rdf.matrix_to_quat_xyzw(seq.rot[sel]))
    with caplog.at_level(logging.INFO, logger="pidio_jax.data.recordings"):
        (r,) = read_recording(path)
    inside = (t_ns >= tt[0]) & (t_ns <= tt[-1])
    rot, pos = reference_poses(tt, seq.rot[sel], seq.pos[sel], t_ns[inside])
    np.testing.assert_allclose(r.rot, rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.pos, pos, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.gyro, seq.gyro[inside])
    before, after = int(np.argmax(inside)), int((~inside[np.argmax(inside):]).sum())
    assert before > 0 and after > 0 and r.meta["dropped_outside_truth"] == (before, after)
    assert r.meta["t0_ns"] == t_ns[inside][0]
    np.testing.assert_allclose(r.t, (t_ns[inside] - t_ns[inside][0]) * 1e-9, atol=1e-12)
    lines = [m for m in caplog.messages if "outside the truth" in m]
    assert len(lines) == 1 and f"{before + after} IMU sample(s)" in lines[0]
    assert r.meta["truth_rate_hz"] == pytest.approx(100, rel=0.01)


def test_imu_from_truth_moves_the_pose_to_the_imu(tmp_path, seqs):
    seq = seqs[100]
    q_it = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_quat()  # x y z w
    t_it = np.array([0.12, -0.05, 0.30])
    r_it = Rotation.from_quat(q_it).as_matrix()
    # the tracked body (a marker): T_WT = T_WI T_IT
    rot_wt = seq.rot @ r_it
    pos_wt = seq.pos + seq.rot @ t_it
    t_ns = stamps(seq)
    path = write("sqlite3", tmp_path / "rec", t_ns, seq.gyro, seq.acc, t_ns, pos_wt,
                 rdf.matrix_to_quat_xyzw(rot_wt))
    (r,) = read_recording(path, imu_from_truth=(q_it, t_it))
    np.testing.assert_allclose(r.rot, seq.rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)
    (raw,) = read_recording(path)
    assert np.abs(raw.pos - seq.pos).max() > 0.1


def test_truth_time_offset_puts_the_truth_on_the_imu_clock(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    late = 250_000_000  # the truth's clock is 0.25 s behind the IMU's
    path = write("csv_tum", tmp_path / "rec", t_ns, seq.gyro, seq.acc, t_ns - late, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot))
    (r,) = read_recording(path, truth_time_offset_s=0.25)
    np.testing.assert_allclose(r.rot, seq.rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)
    (off,) = read_recording(path)  # without it: the last 0.25 s of IMU are outside the truth
    assert off.meta["dropped_outside_truth"] == (0, 25)


def test_truth_dropouts_bridged_or_split(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    short = (seq.t > 1.0) & (seq.t < 1.1)  # 9 messages missing: a 0.1 s step, bridged
    long = (seq.t > 2.0) & (seq.t < 2.5)  # 49 missing: 0.5 s, over max_bridge_s = 0.2 s
    keep = ~(short | long)
    path = write("ros1", tmp_path / "rec", t_ns, seq.gyro, seq.acc, t_ns[keep], seq.pos[keep],
                 rdf.matrix_to_quat_xyzw(seq.rot[keep]))
    with pytest.warns(UserWarning) as rec:
        parts = read_recording(path)
    msgs = [str(w.message) for w in rec]
    assert any("1 truth dropout(s) of at most 0.2 s bridged" in m for m in msgs), msgs
    assert any("1 truth dropout(s) and 0 IMU gap(s)" in m and "2 part(s)" in m for m in msgs)
    assert [p.name for p in parts] == ["rec_part0", "rec_part1"]
    used = ~long
    a = np.flatnonzero(used & (seq.t <= 2.0))
    b = np.flatnonzero(used & (seq.t >= 2.5))
    rot, pos = reference_poses(t_ns[keep], seq.rot[keep], seq.pos[keep], t_ns[used])
    got_rot = np.concatenate([p.rot for p in parts])
    got_pos = np.concatenate([p.pos for p in parts])
    np.testing.assert_allclose(got_rot, rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got_pos, pos, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(parts[0].gyro, seq.gyro[a])
    np.testing.assert_array_equal(parts[1].gyro, seq.gyro[b])
    np.testing.assert_allclose(parts[1].t, seq.t[b], atol=1e-12)  # one clock for the parts
    assert parts[0].meta["truth_dropouts_bridged"] == 1
    assert parts[0].meta["truth_dropouts_split"] == 1 and parts[1].meta["part"] == (1, 2)
    assert parts[0].meta["dropped_in_gaps"] == int(long.sum())
    with pytest.warns(UserWarning, match="2 truth dropout.s. of at most 0.6 s bridged"):
        (whole,) = read_recording(path, max_bridge_s=0.6)  # bridged too
    assert len(whole) == len(seq) and whole.meta["truth_dropouts_bridged"] == 2


def test_imu_gap_splits(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    keep = ~((seq.t > 1.5) & (seq.t < 1.8))  # 0.3 s without IMU samples
    path = write("csv_tum", tmp_path / "rec", t_ns[keep], seq.gyro[keep], seq.acc[keep], t_ns,
                 seq.pos, rdf.matrix_to_quat_xyzw(seq.rot))
    with pytest.warns(UserWarning, match="0 truth dropout.s. and 1 IMU gap"):
        parts = read_recording(path)
    assert [len(p) for p in parts] == [int((seq.t <= 1.5).sum()), int((seq.t >= 1.8).sum())]


def test_truth_covering_less_than_half_of_the_imu_span(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    sel = seq.t < 1.9  # of 3.99 s
    path = write("mcap", tmp_path / "rec", t_ns, seq.gyro, seq.acc, t_ns[sel], seq.pos[sel],
                 rdf.matrix_to_quat_xyzw(seq.rot[sel]))
    with pytest.raises(DataFormatError, match="less than 50%") as err:
        read_recording(path)
    one_line(err, path, "topic /truth", "1.890 s of the IMU's 3.990 s")
    sel = seq.t < 2.1  # just over half: read, samples after it dropped
    path = write("mcap", tmp_path / "rec2", t_ns, seq.gyro, seq.acc, t_ns[sel], seq.pos[sel],
                 rdf.matrix_to_quat_xyzw(seq.rot[sel]))
    (r,) = read_recording(path)
    assert len(r) == sel.sum()


# --------------------------------------------------------------------------------------------
# Rates and clocks
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["sqlite3", "csv_tum"])
def test_rate_measured_and_jitter_kept(tmp_path, seqs, fmt):
    seq = seqs[200]
    t_ns = stamps(seq)
    jit = t_ns + np.random.default_rng(0).integers(-1_000_000, 1_000_000, len(seq))  # +-1 ms
    jit[0], jit[-1] = t_ns[0], t_ns[-1]
    jit, t_ns = jit - T0_NS + 997, t_ns - T0_NS + 997  # a clock from 0: seconds 997e-9, ...
    path = write(fmt, tmp_path / "rec", jit, seq.gyro, seq.acc, t_ns, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot))
    (r,) = read_recording(path)
    assert r.meta["t0_ns"] == 997
    np.testing.assert_allclose(r.t, (jit - jit[0]) * 1e-9, rtol=0, atol=1e-12)
    assert r.meta["rate_hz"] == pytest.approx(1e9 / np.median(np.diff(jit)))
    assert r.meta["rate_hz"] == pytest.approx(200, rel=0.02)
    rot, pos = reference_poses(t_ns, seq.rot, seq.pos, jit)
    np.testing.assert_allclose(r.rot, rot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.pos, pos, rtol=0, atol=1e-9)


def test_rate_hz_must_agree_with_the_measured_rate(tmp_path, seqs):
    path = write_seq("csv_tum", tmp_path / "rec", seqs[100])
    (r,) = read_recording(path, rate_hz=100.5)
    assert r.meta["rate_hz"] == 100.5 and r.meta["measured_rate_hz"] == pytest.approx(100)
    with pytest.raises(DataFormatError, match="is not rate_hz=102 Hz") as err:
        read_recording(path, rate_hz=102)
    one_line(err, path, "IMU rate 100 Hz")


def test_receive_time_instead_of_header_stamps(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    zero = np.zeros(len(seq), np.int64)  # a driver that leaves the stamps empty
    path = write("ros1", tmp_path / "rec", zero, seq.gyro, seq.acc, zero, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot), imu_recv=t_ns + 7_000_000,
                 truth_recv=t_ns + 7_000_000)
    (r,) = read_recording(path, use_receive_time=True)
    assert r.meta["t0_ns"] == T0_NS + 7_000_000
    np.testing.assert_array_equal(r.gyro, seq.gyro)
    np.testing.assert_allclose(r.pos, seq.pos, rtol=0, atol=1e-9)
    with pytest.raises(DataFormatError, match="repeat the stamp") as err:
        read_recording(path)
    one_line(err, path, "topic /imu")


# --------------------------------------------------------------------------------------------
# Bad input: each a one-line error naming the file (and the topic)
# --------------------------------------------------------------------------------------------
def test_no_imu_topic(tmp_path, seqs):
    seq = seqs[100]
    path = str(tmp_path / "rec.bag")
    rosbag.write_bag(path, [rosbag.Stream("/truth", POSE, stamps(seq), np.column_stack(
        [seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)]))])
    with pytest.raises(DataFormatError, match="no IMU topic") as err:
        read_recording(path)
    one_line(err, path, f"/truth ({POSE}, {len(seq)})")


def test_an_imu_topic_without_messages_is_not_taken(tmp_path, seqs):
    """An empty Imu topic beside the one with messages: the one with messages is read; alone,
    it is no IMU topic."""
    seq = seqs[100]
    empty = rosbag.Stream("/imu_empty", rosbag.IMU_TYPE, np.zeros(0, np.int64), np.zeros((0, 6)))
    path = write_seq("mcap", tmp_path / "two", seq, extra=(empty,))
    assert rosbag.list_topics(path)["/imu_empty"].count == 0
    got = rosbag.read_bag(path)
    assert got.imu_topic == "/imu"
    np.testing.assert_array_equal(got.gyro, seq.gyro)
    t_ns = stamps(seq)
    only = str(tmp_path / "only")
    rosbag.write_bag(only, [empty, rosbag.Stream("/truth", POSE, t_ns, np.column_stack(
        [seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)]))], storage="sqlite3")
    with pytest.raises(DataFormatError) as e:
        rosbag.read_bag(only)
    one_line(e, "no IMU topic", "with messages", "/imu_empty (sensor_msgs/msg/Imu, 0)")


def test_no_truth_topic(tmp_path, seqs):
    seq = seqs[100]
    path = str(tmp_path / "rec")
    rosbag.write_bag(path, [rosbag.Stream("/imu", rosbag.IMU_TYPE, stamps(seq),
                                          np.column_stack([seq.gyro, seq.acc]))],
                     storage="mcap")
    with pytest.raises(DataFormatError, match="no truth topic") as err:
        read_recording(path)
    one_line(err, path, "/imu (sensor_msgs/msg/Imu")


def test_two_imu_topics_and_no_imu_topic_option(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    second = rosbag.Stream("/imu2", rosbag.IMU_TYPE, t_ns[:100],
                           np.column_stack([seq.gyro, seq.acc])[:100])
    path = write_seq("ros1", tmp_path / "rec", seq, extra=[second])
    with pytest.raises(DataFormatError, match="2 IMU topics, set imu_topic") as err:
        read_recording(path)
    one_line(err, path, f"/imu (sensor_msgs/msg/Imu, {len(seq)} messages)",
             "/imu2 (sensor_msgs/msg/Imu, 100 messages)")
    (r,) = read_recording(path, imu_topic="/imu")
    assert r.meta["imu_topic"] == "/imu"
    with pytest.raises(DataFormatError, match="imu_topic='/nope': no such topic") as err:
        read_recording(path, imu_topic="/nope")
    one_line(err, path, "/imu2")
    with pytest.raises(DataFormatError, match="is of type geometry_msgs/msg/PoseStamped"):
        read_recording(path, imu_topic="/truth")


def test_two_truth_topics(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    odom = rosbag.Stream("/odom", "nav_msgs/msg/Odometry", t_ns, np.column_stack(
        [seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)]))
    path = write_seq("sqlite3", tmp_path / "rec", seq, extra=[odom])
    with pytest.raises(DataFormatError, match="2 truth topics, set truth_topic") as err:
        read_recording(path)
    one_line(err, path, "/odom (nav_msgs/msg/Odometry", "/truth (geometry_msgs/msg/PoseStamped")
    (r,) = read_recording(path, truth_topic="/odom")
    assert r.meta["truth_topic"] == "/odom"


@pytest.mark.parametrize("storage", rosbag.STORAGES)
def test_shuffled_messages_sorted_with_a_warning(tmp_path, seqs, storage):
    seq = seqs[100]
    t_ns = stamps(seq)
    recv = t_ns.copy()
    recv[10:60:2], recv[11:60:2] = t_ns[11:60:2], t_ns[10:60:2]  # 25 pairs arrive swapped
    path = write_seq(storage, tmp_path / "rec", seq, imu_recv=recv)
    with pytest.warns(UserWarning, match="topic /imu: 25 message.s. out of time order"):
        (r,) = read_recording(path)
    np.testing.assert_array_equal(r.gyro, seq.gyro)
    np.testing.assert_allclose(r.t, seq.t, atol=1e-12)


def test_repeated_stamps_are_an_error(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    st = t_ns.copy()
    st[40] = st[39]
    path = write("mcap", tmp_path / "rec", t_ns, seq.gyro, seq.acc, st, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot), truth_recv=t_ns)
    with pytest.raises(DataFormatError, match="1 message.s. repeat the stamp") as err:
        read_recording(path)
    one_line(err, path, "topic /truth", str(int(st[39])))


@pytest.mark.parametrize("where, field", [("imu", "angular_velocity.y"),
                                          ("imu", "linear_acceleration.z"),
                                          ("truth", "position.x"), ("truth", "orientation.w")])
def test_nan_or_inf_in_a_message(tmp_path, seqs, where, field):
    seq = seqs[100]
    t_ns = stamps(seq)
    gyro, acc, pos = seq.gyro.copy(), seq.acc.copy(), seq.pos.copy()
    quat = rdf.matrix_to_quat_xyzw(seq.rot)
    {"angular_velocity.y": lambda: gyro.__setitem__((17, 1), np.nan),
     "linear_acceleration.z": lambda: acc.__setitem__((17, 2), np.inf),
     "position.x": lambda: pos.__setitem__((17, 0), -np.inf),
     "orientation.w": lambda: quat.__setitem__((17, 3), np.nan)}[field]()
    path = write("ros1", tmp_path / "rec", t_ns, gyro, acc, t_ns, pos, quat)
    with pytest.raises(DataFormatError, match="NaN or infinite") as err:
        read_recording(path)
    one_line(err, path, f"topic /{where}, message 18", field)


@pytest.mark.parametrize("storage", rosbag.STORAGES)
@pytest.mark.parametrize("cut", [0.5, 0.02])
def test_truncated_bag(tmp_path, seqs, storage, cut):
    path = write_seq(storage, tmp_path / "rec", seqs[100])
    data = path if storage == "ros1" else next(
        os.path.join(path, f) for f in os.listdir(path) if f != "metadata.yaml")
    size = os.path.getsize(data)
    with open(data, "r+b") as f:
        f.truncate(int(size * cut))
    with pytest.raises(DataFormatError, match="cannot read the bag") as err:
        read_recording(path)
    one_line(err, path)


def test_corrupt_bag(tmp_path):
    path = tmp_path / "junk.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 20)
    with pytest.raises(DataFormatError, match="cannot read the bag") as err:
        read_recording(path)
    one_line(err, path)
    folder = tmp_path / "junk2"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(DataFormatError, match="cannot read the bag") as err:
        read_recording(folder)
    one_line(err, folder)


@pytest.mark.parametrize("storage", rosbag.STORAGES)
def test_a_cut_message(tmp_path, seqs, storage):
    """A message whose bytes were cut short: named with its topic and index."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    seq = seqs[100]
    t_ns = stamps(seq)
    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    path = str(tmp_path / "rec") + (".bag" if ros1 else "")
    writer = Writer1(path) if ros1 else Writer2(path, version=9, storage_plugin={
        "sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage])
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    imu = np.column_stack([seq.gyro, seq.acc])
    truth = np.column_stack([seq.pos, rdf.matrix_to_quat_xyzw(seq.rot)])
    with writer:
        ci = writer.add_connection("/imu", rosbag.IMU_TYPE, typestore=ts)
        ct = writer.add_connection("/truth", POSE, typestore=ts)
        for k, t in enumerate(t_ns):
            raw = serialize(rosbag._build(ts, rosbag.IMU_TYPE, t, imu[k], "imu"), rosbag.IMU_TYPE)
            writer.write(ci, int(t), raw[:60] if k == 6 else raw)
            writer.write(ct, int(t), serialize(rosbag._build(ts, POSE, t, truth[k], "w"), POSE))
    with pytest.raises(DataFormatError, match="cannot deserialise it") as err:
        read_recording(path)
    one_line(err, path, f"topic /imu, message 7 (of {len(seq)})")


def test_csv_without_its_tum(tmp_path, seqs):
    path = write_seq("csv_tum", tmp_path / "rec", seqs[100])
    os.remove(tum.tum_path_for(path))
    with pytest.raises(DataFormatError, match="no truth file") as err:
        read_recording(path)
    one_line(err, path, tmp_path / "rec.tum")
    with pytest.raises(DataFormatError, match="no truth file") as err:
        list_recordings(tmp_path)
    one_line(err, path)


def test_empty_folder(tmp_path):
    with pytest.raises(DataFormatError, match="no recordings") as err:
        list_recordings(tmp_path)
    one_line(err, tmp_path)
    (tmp_path / "notes.txt").write_text("nothing here")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match="no recordings"):
        list_recordings(tmp_path)
    with pytest.raises(DataFormatError, match="not a recording") as err:
        read_recording(tmp_path / "empty")
    one_line(err, tmp_path / "empty")
    with pytest.raises(DataFormatError, match="recordings folder not found"):
        list_recordings(tmp_path / "missing")


def test_list_recordings_of_a_mixed_folder(tmp_path, seqs):
    seq = seqs[100]
    write_seq("ros1", tmp_path / "a_drive", seq)
    write_seq("sqlite3", tmp_path / "b_walk", seq)
    write_seq("mcap", tmp_path / "c_run", seq)
    write_seq("csv_tum", tmp_path / "d_phone", seq)
    write_seq("euroc", tmp_path / "e_flight", seq)
    (tmp_path / "README.md").write_text("ignored")
    (tmp_path / "other").mkdir()
    got = list_recordings(tmp_path)
    assert [(n, f) for n, _, f in got] == [("a_drive", "ros1"), ("b_walk", "ros2"),
                                           ("c_run", "ros2"), ("d_phone", "csv_tum"),
                                           ("e_flight", "euroc")]
    assert got[0][1] == str(tmp_path / "a_drive.bag")
    write_seq("ros1", tmp_path / "e_flight", seq)
    with pytest.raises(DataFormatError, match="two recordings named 'e_flight'"):
        list_recordings(tmp_path)


# --------------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------------
def test_acc_in_g_is_an_error_and_acc_scale_fixes_it(tmp_path, seqs):
    seq = seqs[100]
    t_ns = stamps(seq)
    q = rdf.matrix_to_quat_xyzw(seq.rot)
    path = write("csv_tum", tmp_path / "rec", t_ns, seq.gyro, seq.acc / G, t_ns, seq.pos, q)
    with pytest.raises(DataFormatError, match=r"in units of g \(set acc_scale=9.80665\)") as err:
        read_recording(path)
    mean_g = np.linalg.norm(seq.acc / G, axis=-1).mean()
    one_line(err, path, f"mean |acc| is {mean_g:.4g} m/s^2")
    (r,) = read_recording(path, acc_scale=G)
    np.testing.assert_allclose(r.acc, seq.acc, rtol=1e-15, atol=1e-14)


@pytest.mark.parametrize("scale", [1.0, 1.8])  # mean |acc| 0.56 and 1.0 m/s^2
def test_gravity_removed_is_an_error(tmp_path, seqs, scale):
    seq = seqs[100]
    t_ns = stamps(seq)
    linear = seq.acc - np.einsum("nji,j->ni", seq.rot, [0.0, 0.0, G])  # R^T (0, 0, g) removed
    linear *= scale
    path = write("mcap", tmp_path / "rec", t_ns, seq.gyro, linear, t_ns, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot))
    with pytest.raises(DataFormatError, match="gravity removed") as err:
        read_recording(path)
    one_line(err, path, "mean |acc| is")


def test_gyro_in_deg_s_is_an_error_and_gyro_scale_fixes_it(tmp_path):
    # seed 5: under 100 deg/s, so that the units check, not the physical bound, names it
    seq = synthetic.simulate_sequence("aggressive", 3.0, rate_hz=100, seed=5)
    t_ns = stamps(seq)
    path = write("ros1", tmp_path / "rec", t_ns, np.degrees(seq.gyro), seq.acc, t_ns, seq.pos,
                 rdf.matrix_to_quat_xyzw(seq.rot))
    with pytest.raises(DataFormatError, match=r"likely in deg/s \(set gyro_scale=") as err:
        read_recording(path)
    one_line(err, path, "the gyro turns 57.")
    (r,) = read_recording(path, gyro_scale=math.pi / 180)
    np.testing.assert_allclose(r.gyro, seq.gyro, rtol=1e-14, atol=1e-15)
    assert r.meta["gyro_truth_ratio"] == pytest.approx(1.0, abs=0.05)


def test_gyro_in_deg_s_with_little_truth_rotation(tmp_path, seqs):
    seq = seqs[100]  # the truth turns 0.65 rad in 0.2 s windows: too little for the ratio
    t_ns = stamps(seq)
    q = rdf.matrix_to_quat_xyzw(seq.rot)
    (r,) = read_recording(write("mcap", tmp_path / "ok", t_ns, seq.gyro, seq.acc, t_ns, seq.pos,
                                q))
    assert r.meta["gyro_truth_ratio"] is None
    p99 = np.percentile(np.linalg.norm(np.degrees(seq.gyro), axis=-1), 99)
    assert p99 > 2000 * math.pi / 180
    path = write("mcap", tmp_path / "rec", t_ns, np.degrees(seq.gyro), seq.acc, t_ns, seq.pos, q)
    with pytest.raises(DataFormatError, match=r"over 2000 deg/s .*likely in deg/s") as err:
        read_recording(path)
    one_line(err, path, f"99th percentile of |gyro| is {p99:.4g} rad/s")


def test_tum_reader_names_the_line(tmp_path):
    path = tmp_path / "x.tum"
    path.write_text("# t x y z qx qy qz qw\n0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0\n")
    with pytest.raises(DataFormatError, match=r"x.tum, line 3: 7 fields, want 8"):
        tum.read_tum(path)
    path.write_text("0 0 0 0 0 0 0 1\n0.1,1,2,3,0,0,0,1\n0.1 0 0 0 0 0 0 1\n")
    with pytest.raises(DataFormatError, match=r"line 3: timestamp 0.1 s does not increase"):
        tum.read_tum(path)
    path.write_text("0 0 0 0 0 0 0 1\n0.1 1 2 3 0 0 0 0\n")
    with pytest.raises(DataFormatError, match=r"line 2: quaternion has norm 0"):
        tum.read_tum(path)
    path.write_text("0 0 0 0 0 0 0 1\n0.1 1 2 3 0 nan 0 1\n")
    with pytest.raises(DataFormatError, match=r"line 2: value is not finite"):
        tum.read_tum(path)


def test_options_out_of_range(tmp_path, seqs):
    path = write_seq("csv_tum", tmp_path / "rec", seqs[100])
    for kw in ({"acc_scale": 0.0}, {"gyro_scale": -1.0}, {"max_bridge_s": -0.1},
               {"rate_hz": 0.0}, {"imu_from_truth": ([0, 0, 0], [0, 0, 0])},
               {"imu_from_truth": ([0, 0, 0, 0], [0, 0, 0])}):
        with pytest.raises(ValueError):
            read_recording(path, **kw)
    with pytest.raises(DataFormatError, match="imu_topic='/imu' applies to bags only"):
        read_recording(path, imu_topic="/imu")
    assert recordings.recording_format(path) == "csv_tum"


def test_euroc_folder_as_the_euroc_reader_reads_it(tmp_path):
    """The EuRoC fixture (truth 2 ms after the IMU, from 3 periods in): the same samples and
    poses as :func:`pidio_jax.data.euroc.read_euroc_sequence`, which interpolates the same
    way; read from ``NAME/`` or from ``NAME/mav0``."""
    from pidio_jax.data.euroc import read_euroc_sequence

    traj, _ = rdf.handheld_truth(3.0)
    seq_dir = str(tmp_path / "MH_09")
    rdf.write_euroc_sequence(seq_dir, traj, 500)
    ref = read_euroc_sequence(seq_dir)
    for path in (seq_dir, os.path.join(seq_dir, "mav0")):
        (r,) = read_recording(path)
        assert r.name == "MH_09" and r.meta["format"] == "euroc"
        assert r.meta["dropped_outside_truth"] == ref.meta["dropped_outside_truth"]
        assert r.meta["t0_ns"] == ref.meta["t0_ns"]
        for key in ("t", "gyro", "acc"):
            np.testing.assert_array_equal(getattr(r, key), getattr(ref, key), err_msg=key)
        np.testing.assert_allclose(r.rot, ref.rot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.pos, ref.pos, rtol=0, atol=1e-12)
