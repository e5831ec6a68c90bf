"""The defects of real KITTI and OxIOD files, reproduced on fixtures in the exact formats."""

import os
import warnings

import numpy as np
import pytest
import real_data_fixtures as F

from experiments.benchmark_readers import GAPS_0027, kitti_defect_times, write_kitti_extract
from pidio_jax import lie
from pidio_jax.data import DataFormatError, kitti, oxiod


def _messages(w):
    return [str(x.message) for x in w]


def _reference_parts(times, gap=0.1):
    """Plain loop: keep a sample iff later than the latest kept one, then split at gaps."""
    kept, latest = [], -np.inf
    for i, t in enumerate(times):
        if t > latest:
            kept.append(i)
            latest = t
    parts, cur = [], [kept[0]]
    for a, b in zip(kept[:-1], kept[1:], strict=True):
        if times[b] - times[a] > gap:
            parts.append(cur)
            cur = []
        cur.append(b)
    parts.append(cur)
    return kept, parts


# --------------------------------------------------------------------------------------------
# KITTI: timestamps going backwards (the measured defects of drives 0027 and 0042)


@pytest.mark.parametrize(
    "seq, drive, n, backward, gaps",
    [("00", "0027", 1200, 5, GAPS_0027), ("01", "0042", 400, 1, ())],
)
def test_kitti_backward_timestamps_dropped_then_split(tmp_path, seq, drive, n, backward, gaps):
    times, b_at, g_at = kitti_defect_times(n, backward, gaps)
    assert np.count_nonzero(np.diff(times) < 0) == backward
    assert np.count_nonzero(np.diff(times) > 0.1) == len(gaps)
    if gaps:
        assert np.isclose(np.diff(times).max(), 1.92)
    write_kitti_extract(str(tmp_path), "2011_10_03", drive, times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        seqs = kitti.load_kitti_odometry_sequence(str(tmp_path), seq)
    kept, parts = _reference_parts(times)
    dropped = n - len(kept)
    assert dropped == 6 * backward  # -50 ms: the sample 50 ms back up to the latest kept time
    msgs = _messages(w)
    drop_msg = [m for m in msgs if "dropped" in m]
    assert len(drop_msg) == 1
    assert f"timestamps.txt, line {b_at[0] + 1}: {dropped} sample(s) dropped" in drop_msg[0]
    assert f"{backward} backward step(s)" in drop_msg[0]
    assert [len(s) for s in seqs] == [len(p) for p in parts]
    assert len(seqs) == len(gaps) + 1
    for s, p in zip(seqs, parts, strict=True):
        np.testing.assert_allclose(s.t, times[p], atol=2e-6)
        assert np.all(np.diff(s.t) > 0) and np.all(np.diff(s.t) <= 0.1)
        assert s.meta["first_line"] == p[0] + 1
    if gaps:
        assert any(f"{len(gaps)} timestamp gap(s) over 0.1 s" in m for m in msgs)


def test_kitti_duplicate_is_dropped_with_line(tmp_path):
    times = np.arange(30) * 0.01
    times = np.insert(times, 10, times[9])  # a duplicate at line 11
    drive = write_kitti_extract(str(tmp_path), "2011_09_30", "0018", times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        (s,) = kitti.read_kitti_raw_drive(drive)
    assert len(s) == 30
    assert any("line 11: 1 sample(s) dropped" in m and "1 duplicate" in m for m in _messages(w))


# --------------------------------------------------------------------------------------------
# KITTI: the 10 Hz sync release where the 100 Hz extract is expected


def _make_sync_drive(root, date, drive, n=30):
    """A synced drive: the extract's format at 10 Hz, in ``<date>_drive_<NNNN>_sync``."""
    ext = write_kitti_extract(root, date, drive, np.arange(n) * 0.1)
    sync = ext[: -len("_extract")] + "_sync"
    os.rename(ext, sync)
    return sync, ext


def test_kitti_sync_only_says_pi_needs_the_extract(tmp_path):
    sync, ext = _make_sync_drive(str(tmp_path), "2011_09_30", "0018")
    with pytest.raises(DataFormatError) as e:
        kitti.load_kitti_odometry_sequence(str(tmp_path), "05")
    text = str(e.value)
    assert text.startswith(ext + ": ") and "PI features need the 100 Hz" in text
    assert sync in text and "2011_09_30_drive_0018_extract.zip" in text
    # reading the sync folder directly says the same, naming the folder expected
    with pytest.raises(DataFormatError) as e:
        kitti.read_kitti_raw_drive(sync)
    assert "10 Hz synced" in str(e.value) and "PI features need the 100 Hz" in str(e.value)
    assert f"expected the folder {ext}" in str(e.value)
    # a 10 Hz drive under an extract name is caught by its timestamps
    renamed = str(tmp_path / "other" / "x_extract")
    os.makedirs(os.path.dirname(renamed))
    os.rename(sync, renamed)
    with pytest.raises(DataFormatError, match=r"median timestamp step 0\.100 s.*100 Hz"):
        kitti.read_kitti_raw_drive(renamed)


def test_kitti_missing_extract_names_the_folder(tmp_path):
    with pytest.raises(DataFormatError) as e:
        kitti.load_kitti_odometry_sequence(str(tmp_path), "00")
    assert str(e.value).startswith(
        os.path.join(str(tmp_path), "2011_10_03", "2011_10_03_drive_0027_extract") + ": ")


# --------------------------------------------------------------------------------------------
# OxIOD: the IMU frame is not the Vicon object frame (rotation + time offset)


@pytest.fixture(scope="module")
def handheld():
    """1 kHz exact truth of a 30 s synthetic handheld recording (3000 OxIOD rows)."""
    traj, _ = F.handheld_truth(30.2)
    return traj


def _rot_angle_deg(a, b):
    rel = np.einsum("...ji,...jk->...ik", a, b)
    return np.degrees(np.linalg.norm(lie.so3_log_f64(rel), axis=-1))


@pytest.mark.parametrize(
    "angle, offset_ms, seed", [(150.0, 23, 1), (175.0, -40, 2), (162.0, 37, 3), (168.0, -8, 4)]
)
def test_oxiod_alignment_recovers_planted_rotation_and_offset(
    tmp_path, handheld, angle, offset_ms, seed
):
    r_vi = F.planted_rotation(angle, seed)
    syn = str(tmp_path / "handheld" / "data1" / "syn")
    planted = F.write_oxiod_pair(syn, 1, handheld, 3000, rot_vicon_imu=r_vi,
                                 offset_ms=offset_ms, seed=seed)
    imu, vi = os.path.join(syn, "imu1.csv"), os.path.join(syn, "vi1.csv")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        (s,) = oxiod.read_oxiod_recording(imu, vi)
    assert not _messages(w)
    a = s.meta["vicon_alignment"]
    assert a["aligned"] and _rot_angle_deg(np.asarray(a["rot_vicon_imu"]), r_vi) < 0.5
    assert abs(a["angle_deg"] - angle) < 0.5
    assert abs(a["lag_samples"] - offset_ms / 10.0) <= 1.0  # within one sample
    assert a["time_offset_s"] == pytest.approx(a["lag_samples"] / 100.0)
    assert a["rate_residual_rad_s"] < 0.15 < a["rate_residual_unaligned_rad_s"]
    # the truth is now the IMU's, on the IMU's time base (planted rows k = 100 t)
    k = np.round(s.t * 100).astype(int)
    assert np.median(_rot_angle_deg(s.rot, planted["rot_imu"][k])) < 0.5
    # positions on the IMU's time base: within the 0.5-sample lag rounding (~5 mm at walking
    # speed), where the unshifted Vicon rows are off by the offset (2-4 cm)
    assert np.median(np.linalg.norm(s.pos - planted["pos"][k], axis=-1)) < 0.01
    np.testing.assert_allclose(s.acc, planted["acc"][k], atol=1e-6)
    # gravity: the specific force rotated into the world averages +9.8 m/s^2 along +z
    f_world = np.einsum("nij,nj->ni", s.rot, s.acc).mean(0)
    np.testing.assert_allclose(f_world, [0.0, 0.0, 9.80665], atol=0.1)
    np.testing.assert_allclose(a["mean_world_specific_force"], f_world, atol=1e-9)
    # turned off: the Vicon frame is kept and gravity is not along +z
    (s0,) = oxiod.read_oxiod_recording(imu, vi, align=False)
    f0 = np.einsum("nij,nj->ni", s0.rot, s0.acc).mean(0)
    assert f0[2] < 8.0 and not s0.meta["vicon_alignment"]["aligned"]


def test_oxiod_alignment_warns_when_the_residual_is_large(tmp_path, handheld):
    """A Vicon file of another recording: no rotation explains the gyro, so it warns."""
    syn = str(tmp_path / "syn")
    F.write_oxiod_pair(syn, 1, handheld, 3000, rot_vicon_imu=np.eye(3), offset_ms=0)
    other, _ = F.handheld_truth(30.2, seed=7)
    F.write_oxiod_pair(str(tmp_path / "other"), 1, other, 3000, rot_vicon_imu=np.eye(3),
                       offset_ms=0)
    os.replace(str(tmp_path / "other" / "vi1.csv"), os.path.join(syn, "vi1.csv"))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        oxiod.read_oxiod_recording(os.path.join(syn, "imu1.csv"), os.path.join(syn, "vi1.csv"))
    msgs = [m for m in _messages(w) if "rate residual" in m]
    assert len(msgs) == 1 and "vi1.csv" in msgs[0] and "imu1.csv" in msgs[0]


def test_oxiod_config_field_turns_alignment_off(tmp_path, handheld):
    from pidio_jax.data import get_data_config, load_splits

    r_vi = F.planted_rotation(160.0, 5)
    for folder, j in [("data1", 1), ("data1", 2)]:
        F.write_oxiod_pair(str(tmp_path / "handheld" / folder / "syn"), j, handheld, 3000,
                           rot_vicon_imu=r_vi, offset_ms=20)
    c = get_data_config("oxiod")
    assert c.align_vicon is True
    c.root, c.splits.test, c.val_fraction = str(tmp_path), ("data1/imu2",), 0.1
    on = load_splits(c)["test"][0]
    c.align_vicon = False
    off = load_splits(c)["test"][0]
    assert on.meta["vicon_alignment"]["aligned"] and not off.meta["vicon_alignment"]["aligned"]
    assert np.einsum("nij,nj->ni", off.rot, off.acc).mean(0)[2] < 8.0
    np.testing.assert_allclose(np.einsum("nij,nj->ni", on.rot, on.acc).mean(0)[2], 9.8, atol=0.1)


# --------------------------------------------------------------------------------------------
# OxIOD: Vicon dropouts (zero or repeated poses)


def _edit_vi(path, edit):
    with open(path) as f:
        lines = f.read().splitlines()
    edit(lines)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def test_oxiod_vicon_dropouts_split_the_recording(tmp_path, handheld):
    syn = str(tmp_path / "syn")
    planted = F.write_oxiod_pair(syn, 1, handheld, 1200, rot_vicon_imu=np.eye(3), offset_ms=0)
    imu, vi = os.path.join(syn, "imu1.csv"), os.path.join(syn, "vi1.csv")

    def edit(lines):
        for i in range(300, 305):  # lines 301-305: Vicon writes zeros
            lines[i] = ",".join(lines[i].split(",")[:2] + ["0"] * 7)
        for i in range(600, 625):  # lines 601-625 repeat line 600's pose: 0.25 s, not bridged
            lines[i] = ",".join(lines[i].split(",")[:2] + lines[599].split(",")[2:])
        lines[899] = ",".join(lines[899].split(",")[:5] + ["0", "0", "0", "0"])  # line 900

    _edit_vi(vi, edit)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = oxiod.read_oxiod_recording(imu, vi, name="seq", align=False)
    msgs = [m for m in _messages(w) if "dropout" in m]
    assert len(msgs) == 1 and msgs[0].startswith(f"{vi}, lines 301-305, 601-625, 900: ")
    assert "31 line(s) removed" in msgs[0]
    assert [p.name for p in parts] == ["seq_part0", "seq_part1", "seq_part2", "seq_part3"]
    expect = [(0, 300), (305, 600), (625, 899), (900, 1200)]
    assert [(int(round(p.t[0] * 100)), int(round(p.t[-1] * 100)) + 1) for p in parts] == expect
    assert [p.meta["vi_lines"] for p in parts] == [(a + 1, b) for a, b in expect]
    for p in parts:
        k = np.round(p.t * 100).astype(int)
        assert np.isfinite(p.rot).all() and np.isfinite(p.pos).all()
        np.testing.assert_allclose(p.pos, planted["pos"][k], atol=1e-6)
    # read_oxiod_sequence refuses to glue the parts
    with pytest.raises(DataFormatError, match=r"vi1\.csv, line 301: .*4 parts"):
        oxiod.read_oxiod_sequence(imu, vi, align=False)
    # with the alignment on, the parts are still dropout-free and gravity is +z
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        aligned = oxiod.read_oxiod_recording(imu, vi, name="seq")
    assert len(aligned) == 4
    for p in aligned:
        k = np.round(p.t * 100).astype(int)
        assert np.median(_rot_angle_deg(p.rot, planted["rot_imu"][k])) < 0.5


def test_oxiod_zero_translation_is_a_dropout_only_away_from_the_origin():
    vi = np.zeros((5, 9))
    vi[:, 8] = 1.0
    vi[:, 2] = [0.0, 0.001, 0.002, 0.003, 0.004]  # a recording starting at the origin
    assert not oxiod.vicon_dropouts(vi).any()
    vi[:, 2:5] += [[1.0, 2.0, 0.5]]  # 2.3 m from the origin, then a row of zeros
    vi[2, 2:5] = 0.0
    assert oxiod.vicon_dropouts(vi).tolist() == [False, False, True, False, False]


# --------------------------------------------------------------------------------------------
# OxIOD: Vicon frames dropped and the last pose repeated (the run lengths of the real files)


def _bridge_messages(w):
    return [m for m in _messages(w) if "bridged" in m], [m for m in _messages(w) if "split" in m]


def _planted_repeats(tmp_path, handheld, runs, j=4, n=3000):
    syn = str(tmp_path / "handheld" / "data1" / "syn")
    F.write_oxiod_pair(syn, j, handheld, n, rot_vicon_imu=np.eye(3), offset_ms=0)
    imu, vi = os.path.join(syn, f"imu{j}.csv"), os.path.join(syn, f"vi{j}.csv")
    hidden = F.plant_vicon_repeats(vi, runs)
    return imu, vi, hidden


@pytest.mark.parametrize("file", ["vi4", "vi2", "vi3", "vi7"])
def test_oxiod_repeated_vicon_frames_are_bridged(tmp_path, handheld, file):
    from scipy.spatial.transform import Rotation, Slerp

    lengths = F.VICON_REPEAT_RUNS[file]
    runs = F.spread_runs(lengths, 3000, seed=len(lengths))
    imu, vi, hidden = _planted_repeats(tmp_path, handheld, runs)
    edited = np.loadtxt(vi, delimiter=",")
    for a, b in runs:  # as in the real files: the pose and frame counter repeat, then skip
        assert (edited[a:b, 1:9] == edited[a - 1, 1:9]).all()
        assert edited[b, 1] - edited[b - 1, 1] == b - a + 1
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = oxiod.read_oxiod_recording(imu, vi, name="seq", align=False)
    bridged, split = _bridge_messages(w)
    assert not split and len(bridged) == 1 and bridged[0].startswith(f"{vi}, line")
    assert f"{sum(lengths)} repeated Vicon pose(s) in {len(lengths)} dropout(s)" in bridged[0]
    assert f"longest {max(lengths) / 100:.2f} s" in bridged[0]
    (p,) = parts
    assert p.name == "seq" and len(p) == 3000 and p.meta["vicon_bridged"] == sum(lengths)
    # independent reference: scipy's slerp and numpy's linear interpolation between the
    # tracked rows around each run
    rows = np.arange(3000)
    gap = np.zeros(3000, bool)
    for a, b in runs:
        gap[a:b] = True
    key, fill = rows[~gap], rows[gap]
    ref_rot = Slerp(key, Rotation.from_quat(edited[key, 5:9]))(fill).as_matrix()
    np.testing.assert_allclose(p.rot[fill], ref_rot, atol=1e-9)
    ref_pos = np.stack([np.interp(fill, key, edited[key, 2 + c]) for c in range(3)], -1)
    np.testing.assert_allclose(p.pos[fill], ref_pos, atol=1e-12)
    np.testing.assert_allclose(p.rot[key], Rotation.from_quat(edited[key, 5:9]).as_matrix(),
                               atol=1e-12)
    np.testing.assert_array_equal(p.pos[key], edited[key, 2:5])
    # the bridge is a fair guess of the hidden poses (walking: mm over a few frames)
    assert np.abs(p.pos[fill] - hidden[fill, 2:5]).max() < 0.02


def test_oxiod_paper_test_recording_stays_one_trajectory(tmp_path, handheld):
    """data1/imu2 (a paper test recording) with vi2's dropouts, read through the data config."""
    from pidio_jax.data import get_data_config, load_splits

    r_vi = F.planted_rotation(160.0, 5)
    syn = str(tmp_path / "handheld" / "data1" / "syn")
    for j in (1, 2):
        F.write_oxiod_pair(syn, j, handheld, 3000, rot_vicon_imu=r_vi, offset_ms=20, seed=j)
    F.plant_vicon_repeats(os.path.join(syn, "vi2.csv"),
                          F.spread_runs(F.VICON_REPEAT_RUNS["vi2"], 3000))
    c = get_data_config("oxiod")
    c.root, c.splits.test, c.val_fraction = str(tmp_path), ("data1/imu2",), 0.1
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        test = load_splits(c)["test"]
    assert [s.name for s in test] == ["handheld/data1/imu2"]
    assert len(test[0]) >= 3000 - 3  # only the rows the 20 ms offset moves outside the file
    assert sum("bridged" in m for m in _messages(w)) == 1
    assert test[0].meta["vicon_alignment"]["aligned"]
    # the config field reaches the reader: without bridging the recording shatters again
    c.max_bridge_s = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(load_splits(c)["test"]) > 1


def test_oxiod_dropout_longer_than_max_bridge_still_splits(tmp_path, handheld):
    imu, vi, _ = _planted_repeats(tmp_path, handheld, [(1000, 1012), (2000, 2021)])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = oxiod.read_oxiod_recording(imu, vi, name="seq", align=False)
    bridged, split = _bridge_messages(w)
    # 12 frames (0.12 s) bridged; 21 frames (0.21 s) over the default 0.2 s: removed, split
    assert len(bridged) == 1
    assert "lines 1001-1012: 12 repeated" in bridged[0]
    assert len(split) == 1 and split[0].startswith(f"{vi}, lines 2001-2021: ")
    assert [(p.meta["vi_lines"]) for p in parts] == [(1, 2000), (2022, 3000)]
    # the bound is in seconds, inclusive; 0 turns bridging off
    for bound, count in [(0.12, 2), (0.11, 3), (0.21, 1), (0.0, 3)]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            got = oxiod.read_oxiod_recording(imu, vi, align=False, max_bridge_s=bound)
        assert len(got) == count, bound
