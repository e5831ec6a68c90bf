"""EuRoC MAV reader on fixture files in the exact ASL format, made from an exact synthetic truth."""

import os
import warnings

import jax
import numpy as np
import pytest
import real_data_fixtures as F

from pidio_jax import lie, preintegration
from pidio_jax.data import (
    DataFormatError,
    get_data_config,
    load_splits,
    make_windows,
    sensors,
    synthetic,
)
from pidio_jax.data.euroc import find_euroc_sequence, read_euroc_sequence

N = 2400  # IMU rows at 200 Hz (12 s)


@pytest.fixture(scope="module")
def euroc(tmp_path_factory):
    """(root, seq dir, planted values) of one sequence ``MH_04_difficult``."""
    _, traj = synthetic.simulate_sequence("handheld", 12.1, seed=2, index=1,
                                          noise=sensors.SensorNoise(), return_internal=True)
    root = str(tmp_path_factory.mktemp("euroc"))
    seq_dir = os.path.join(root, "MH_04_difficult")
    planted = F.write_euroc_sequence(seq_dir, traj, N)
    return root, seq_dir, planted


def _gt_times(seq_dir):
    path = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0", "data.csv")
    with open(path) as f:
        return np.array([int(ln.split(",")[0]) for ln in f.read().splitlines()[1:]])


def test_euroc_reads_truth_interpolated_to_imu_time(euroc):
    _, seq_dir, planted = euroc
    s = read_euroc_sequence(seq_dir)
    tg = _gt_times(seq_dir)
    inside = np.nonzero((planted["t_ns"] >= tg[0]) & (planted["t_ns"] <= tg[-1]))[0]
    assert len(s) == inside.size < N  # samples outside the truth span dropped
    assert s.meta["dropped_outside_truth"] == (int(inside[0]), N - 1 - int(inside[-1]))
    assert s.meta["t0_ns"] == planted["t_ns"][inside[0]] and s.meta["rate_hz"] == 200.0
    np.testing.assert_allclose(s.t, (planted["t_ns"][inside] - planted["t_ns"][inside[0]]) * 1e-9,
                               atol=1e-12)
    # truth 2 ms off the IMU rows, interpolated back: slerp and linear to the planted values
    ang = np.degrees(np.linalg.norm(lie.so3_log_f64(
        np.einsum("nji,njk->nik", s.rot, planted["rot"][inside])), axis=-1))
    assert ang.max() < 0.01
    np.testing.assert_allclose(s.pos, planted["pos"][inside], atol=2e-4)
    np.testing.assert_allclose(s.vel, planted["vel"][inside], atol=5e-3)
    np.testing.assert_allclose(s.meta["gyro_bias"], planted["gyro_bias"][inside], atol=1e-9)
    np.testing.assert_allclose(s.meta["acc_bias"], planted["acc_bias"][inside], atol=1e-9)
    assert s.meta["gyro_bias"].shape == (len(s), 3) and s.meta["domain"] == "mav"


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_euroc_one_second_prediction_by_preintegration(euroc):
    """From the true state, preintegrating 1 s (200 samples) with the true biases predicts the
    state 1 s ahead to a few centimetres (median), as on real EuRoC data."""
    _, seq_dir, _ = euroc
    s = read_euroc_sequence(seq_dir)
    starts = np.arange(0, len(s) - 201, 50)
    idx = starts[:, None] + np.arange(200)[None]
    dt = np.diff(s.t)[idx]
    with jax.enable_x64(True):
        pim = preintegration.preintegrate(
            s.gyro[idx], s.acc[idx], dt, gyro_bias=s.meta["gyro_bias"][starts],
            acc_bias=s.meta["acc_bias"][starts])
        pred = preintegration.predict(
            preintegration.NavState(s.rot[starts], s.vel[starts], s.pos[starts]), pim)
        err = np.linalg.norm(np.asarray(pred.pos) - s.pos[starts + 200], axis=-1)
        # without the biases the same prediction is off by decimetres: the biases matter
        pim0 = preintegration.preintegrate(s.gyro[idx], s.acc[idx], dt)
        pred0 = preintegration.predict(
            preintegration.NavState(s.rot[starts], s.vel[starts], s.pos[starts]), pim0)
        err0 = np.linalg.norm(np.asarray(pred0.pos) - s.pos[starts + 200], axis=-1)
    assert np.median(err) < 0.03
    assert np.median(err0) > 0.05


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_euroc_windows_chunk20_window400_labels(euroc):
    """The euroc data block (window 400, chunk 20) cuts windows whose labels span 0.1 s."""
    root, seq_dir, _ = euroc
    c = get_data_config("euroc")
    assert (c.window, c.chunk, c.stride_train, c.stride_eval) == (400, 20, 20, 400)
    assert c.splits.test == ("MH_04", "MH_05", "V1_03", "V2_03")
    assert c.splits.train == ("MH_01", "MH_02", "MH_03", "V1_01", "V1_02", "V2_01", "V2_02")
    c.root, c.splits.train, c.splits.test, c.cache_dir = root, [], ["MH_04"], ""
    (s,) = load_splits(c)["test"]
    assert s.name == "MH_04"
    w = make_windows([s], window=c.window, chunk=c.chunk, stride=c.stride_eval)
    assert w.window_raw().shape[1:] == (400, 6) and w.per_window("label_se3").shape[1] == 20
    i = 3  # step 3 of window 1 spans samples 400 + 60 .. 400 + 80
    a, b = int(w.start[1]) + 20 * i, int(w.start[1]) + 20 * (i + 1)
    np.testing.assert_allclose(s.t[b] - s.t[a], 0.1, atol=1e-9)
    np.testing.assert_allclose(w.per_window("label_se3")[1, i, :3, 3],
                               s.rot[a].T @ (s.pos[b] - s.pos[a]), atol=1e-5)


def _edit(path, line, text):
    with open(path) as f:
        lines = f.read().splitlines()
    lines[line - 1] = text(lines[line - 1])
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "which, line, text, msg",
    [
        ("imu0", 7, lambda s: s.rsplit(",", 1)[0], "line 7: expected 7 values, found 6"),
        ("imu0", 12, lambda s: s.replace(",", ",abc,", 1).rsplit(",", 1)[0],
         "line 12: not a number: 'abc'"),
        ("imu0", 20, lambda s: "1.5e18" + s[s.index(","):],
         "line 20: timestamp '1.5e18' is not an integer"),
        ("state_groundtruth_estimate0", 30, lambda s: s.rsplit(",", 1)[0] + ",nan",
         "line 30: NaN or infinite value nan in column 17 (b_a_RS_S_z)"),
        ("state_groundtruth_estimate0", 40,
         lambda s: ",".join(s.split(",")[:4] + ["0", "0", "0", "0"] + s.split(",")[8:]),
         "line 40: quaternion q_RS (w x y z) (0.0, 0.0, 0.0, 0.0) has norm 0"),
        ("state_groundtruth_estimate0", 50, lambda s: str(int(s.split(",")[0]) - 10_000_000)
         + s[s.index(","):], "line 50: timestamp"),
    ],
)
def test_euroc_malformed_rows_name_file_and_line(tmp_path, euroc, which, line, text, msg):
    import shutil

    _, seq_dir, _ = euroc
    d = str(tmp_path / "V1_03")
    shutil.copytree(seq_dir, d)
    path = os.path.join(d, "mav0", which, "data.csv")
    _edit(path, line, text)
    with pytest.raises(DataFormatError) as e:
        read_euroc_sequence(d)
    assert str(e.value).startswith(path + ", ") and msg in str(e.value)


def _edited_copy(tmp_path, euroc, name, relpath, edit):
    """A copy of the fixture sequence as ``tmp_path/name`` whose ``mav0/<relpath>`` lines are
    replaced by ``edit(lines)``; returns the copy's folder."""
    import shutil

    _, seq_dir, _ = euroc
    d = str(tmp_path / name)
    shutil.copytree(seq_dir, d)
    path = os.path.join(d, "mav0", *relpath)
    with open(path) as f:
        lines = f.read().splitlines()
    with open(path, "w") as f:
        f.write("\n".join(edit(lines)) + "\n")
    return d


def test_euroc_truth_gap_and_missing_files(tmp_path, euroc):
    # 20 rows (0.1 s) missing
    d = _edited_copy(tmp_path, euroc, "V2_03", ("state_groundtruth_estimate0", "data.csv"),
                     lambda lines: lines[:100] + lines[120:])
    with pytest.raises(DataFormatError, match=r"data\.csv, line 101: ground-truth gap of 0\.105"):
        read_euroc_sequence(d)
    os.remove(os.path.join(d, "mav0", "imu0", "data.csv"))
    with pytest.raises(DataFormatError, match=r"imu0.data\.csv: file not found"):
        read_euroc_sequence(d)
    with pytest.raises(DataFormatError, match=r"MH_05.*EuRoC sequence folder not found"):
        find_euroc_sequence(str(tmp_path), "MH_05")


def test_euroc_missing_root_names_env(tmp_path):
    from pidio_jax.errors import DataRootError

    c = get_data_config("euroc")
    c.root = ""
    with pytest.raises(DataRootError, match="EUROC_ROOT.*--config.data.root=/path"):
        load_splits(c)


def test_euroc_imu_duplicate_timestamp_dropped(tmp_path, euroc):
    # line 501 repeats line 500
    d = _edited_copy(tmp_path, euroc, "MH_01", ("imu0", "data.csv"),
                     lambda lines: lines[:500] + [lines[499]] + lines[500:])
    path = os.path.join(d, "mav0", "imu0", "data.csv")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        s = read_euroc_sequence(d)
    assert any(str(x.message).startswith(f"{path}, line 501: 1 sample(s) dropped") for x in w)
    assert np.all(np.diff(s.t) > 0)


def test_euroc_truth_rotation_is_slerped_across_sign_flips_and_large_steps(tmp_path):
    """Truth rows 5 ms apart whose quaternions alternate in sign (q and -q are one rotation) and
    turn by up to ~2.5 rad per row; IMU rows every 1 ms in between. The rotations read must be
    scipy's slerp of the truth (a lerp of the quaternion components is not: it passes near zero
    across a sign flip and lags on a large step)."""
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(5)
    t0, n_gt = 1_403_636_579_000_000_000, 7
    tg = t0 + np.arange(n_gt, dtype=np.int64) * 5_000_000
    steps = Rotation.from_rotvec(rng.normal(size=(n_gt, 3)) * 1.2)
    rots = [Rotation.identity()]
    for k in range(1, n_gt):
        rots.append(rots[-1] * steps[k])
    quat = np.stack([r.as_quat() for r in rots]) * np.where(np.arange(n_gt) % 2, -1.0, 1.0)[:, None]
    ti = t0 + np.arange(31, dtype=np.int64) * 1_000_000
    seq_dir = tmp_path / "MH_01_easy"
    (seq_dir / "mav0" / "imu0").mkdir(parents=True)
    (seq_dir / "mav0" / "state_groundtruth_estimate0").mkdir(parents=True)
    with open(seq_dir / "mav0" / "imu0" / "data.csv", "w") as f:
        f.write("#timestamp,wx,wy,wz,ax,ay,az\n")
        f.writelines(f"{t},0,0,0,0,0,9.81\n" for t in ti)
    with open(seq_dir / "mav0" / "state_groundtruth_estimate0" / "data.csv", "w") as f:
        f.write("#timestamp,px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,bay,baz\n")
        for t, (x, y, z, w) in zip(tg, quat, strict=True):
            f.write(f"{t},0,0,0," + ",".join(repr(float(v)) for v in (w, x, y, z))
                    + ",0,0,0,0,0,0,0,0,0\n")
    s = read_euroc_sequence(str(seq_dir))
    assert len(s) == ti.size
    want = Slerp((tg - t0) * 1e-9, Rotation.from_quat(quat))((ti - t0) * 1e-9).as_matrix()
    np.testing.assert_allclose(s.rot, want, atol=1e-9)
