"""Builders of OxIOD and EuRoC fixture files in the exact on-disk formats, from the synthetic
generator's exact 1 kHz truth (``pidio_jax.data.synthetic.simulate_sequence(...,
return_internal=True)``), so that the tests compare the readers against planted values."""

from __future__ import annotations

import os

import numpy as np

from pidio_jax import lie
from pidio_jax.data import sensors, synthetic

G0 = 9.80665


def matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (x, y, z, w), w >= 0 (numpy)."""
    r = np.asarray(r, np.float64)
    tr = np.trace(r, axis1=-2, axis2=-1)
    cand = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], -1)
    k = np.argmax(cand, -1)
    q = np.empty((r.shape[0], 4))
    for i in range(r.shape[0]):
        m = r[i]
        if k[i] == 0:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s,
                    s / 4]
        elif k[i] == 1:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s,
                    (m[2, 1] - m[1, 2]) / s]
        elif k[i] == 2:
            s = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
            q[i] = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s,
                    (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
            q[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4,
                    (m[1, 0] - m[0, 1]) / s]
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def planted_rotation(angle_deg: float, seed: int) -> np.ndarray:
    """A (3, 3) rotation of ``angle_deg`` degrees about a random axis."""
    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)
    return lie.so3_exp_f64(axis * np.radians(angle_deg))


def handheld_truth(duration_s: float, seed: int = 0):
    """(InternalTrajectory, 100 Hz sequence) of a noise-free synthetic handheld recording."""
    seq, traj = synthetic.simulate_sequence(
        "handheld", duration_s, seed=seed, index=3, noise=sensors.SensorNoise(),
        return_internal=True)
    return traj, seq


def write_oxiod_pair(
    syn_dir: str,
    j: int,
    traj,
    n: int,
    *,
    rot_vicon_imu: np.ndarray,
    offset_ms: int,
    gyro_noise: float = 0.005,
    vicon_noise_deg: float = 0.05,
    seed: int = 0,
) -> dict:
    """Write ``<syn_dir>/imu<j>.csv`` and ``vi<j>.csv`` (OxIOD syn format) from a 1 kHz truth.

    IMU row k is the truth at internal sub-step ``10 (k + 5)`` (its gyro and specific force,
    point-sampled, gyro plus white noise ``gyro_noise`` rad/s); Vicon row k is the pose at sub-step
    ``10 (k + 5) - offset_ms`` (so the Vicon pose of IMU row k is about row
    ``k + offset_ms / 10``), in the object frame ``R_wv = R_wi R_vi^T`` with orientation noise
    ``vicon_noise_deg`` (deg, per axis). Needs ``traj`` of at least ``10 (n + 10)`` sub-steps.

    Returns:
      dict with the planted arrays: ``rot_imu`` (n, 3, 3) world-from-IMU at the IMU instants,
      ``pos`` (n, 3), ``acc`` (n, 3) specific force.
    """
    rng = np.random.default_rng(seed)
    os.makedirs(syn_dir, exist_ok=True)
    si = 10 * (np.arange(n) + 5)
    sv = si - offset_ms
    assert sv.min() >= 0 and si.max() < traj.gyro.shape[0] and sv.max() <= traj.gyro.shape[0]
    gyro = traj.gyro[si] + rng.normal(scale=gyro_noise, size=(n, 3))
    acc = traj.acc[si]
    imu = np.zeros((n, 16))
    imu[:, 0] = 1000.0 + np.arange(n) * 0.0101  # the unreliable syn timestamps
    imu[:, 4:7] = gyro
    imu[:, 7:10] = -acc / G0  # gravity (g); user acceleration 0 (only their sum matters)
    imu[:, 13:16] = [20.0, -5.0, 40.0]
    noise = lie.so3_exp_f64(rng.normal(scale=np.radians(vicon_noise_deg), size=(n, 3)))
    r_wv = traj.rot[sv] @ rot_vicon_imu.T @ noise
    vi = np.zeros((n, 9))
    vi[:, 0] = imu[:, 0]
    vi[:, 2:5] = traj.pos[sv] + [1.5, -2.0, 1.0]
    vi[:, 5:9] = matrix_to_quat_xyzw(r_wv)
    np.savetxt(os.path.join(syn_dir, f"imu{j}.csv"), imu, delimiter=",", fmt="%.9f")
    np.savetxt(os.path.join(syn_dir, f"vi{j}.csv"), vi, delimiter=",", fmt="%.9f")
    return {"rot_imu": traj.rot[si], "pos": traj.pos[si] + [1.5, -2.0, 1.0], "acc": acc}


def write_asl_tables(seq_dir: str, t_ns, gyro, acc, gt_t_ns, pos, quat_xyzw, vel=None,
                     gyro_bias=None, acc_bias=None) -> tuple[str, str]:
    """Write ``<seq_dir>/mav0/imu0/data.csv`` and ``state_groundtruth_estimate0/data.csv`` as
    the EuRoC (ASL) files are: the IMU file with CRLF line ends, values as ``repr`` of float64
    (read back bitwise).

    Args:
      t_ns: (N,) int IMU timestamps, ns; gyro, acc: (N, 3) rad/s, m/s^2.
      gt_t_ns: (M,) int truth timestamps, ns; pos: (M, 3) m; quat_xyzw: (M, 4) (written as
        q_RS w x y z); vel, gyro_bias, acc_bias: (M, 3) or None (zeros).

    Returns:
      the paths of the two files.
    """
    m = len(gt_t_ns)
    vel, gyro_bias, acc_bias = (np.zeros((m, 3)) if x is None else np.broadcast_to(x, (m, 3))
                                for x in (vel, gyro_bias, acc_bias))
    imu_dir = os.path.join(seq_dir, "mav0", "imu0")
    gt_dir = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0")
    os.makedirs(imu_dir, exist_ok=True)
    os.makedirs(gt_dir, exist_ok=True)
    imu_path, gt_path = os.path.join(imu_dir, "data.csv"), os.path.join(gt_dir, "data.csv")
    with open(imu_path, "w") as f:
        f.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\r\n")
        for k in range(len(t_ns)):
            f.write(f"{int(t_ns[k])}," + ",".join(repr(float(x)) for x in (*gyro[k], *acc[k]))
                    + "\r\n")
    with open(gt_path, "w") as f:
        f.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
                "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
                "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n")
        for i in range(m):
            q = quat_xyzw[i]
            vals = (*pos[i], q[3], *q[:3], *vel[i], *gyro_bias[i], *acc_bias[i])
            f.write(f"{int(gt_t_ns[i])}," + ",".join(repr(float(x)) for x in vals) + "\n")
    return imu_path, gt_path


def write_euroc_sequence(
    seq_dir: str,
    traj,
    n: int,
    *,
    gyro_bias=(0.01, -0.02, 0.015),
    acc_bias=(-0.05, 0.1, 0.08),
    truth_shift_ms: int = 2,
    truth_extra: int = 3,
    t0_ns: int = 1403636579758555392,
) -> dict:
    """Write ``<seq_dir>/mav0/{imu0,state_groundtruth_estimate0}/data.csv`` (EuRoC ASL format).

    The IMU runs at 200 Hz: row k is the truth's sub-step ``5 (k + 2)`` of the 1 kHz ``traj``
    (point-sampled rate and specific force) plus constant biases (slowly drifting in the
    ground-truth bias columns by a known ramp of 1e-4 per second); ground-truth rows are at
    200 Hz too but ``truth_shift_ms`` later than the IMU rows (so the reader must interpolate),
    starting ``truth_extra`` IMU periods after the first IMU row (those IMU rows are outside the
    truth span). Needs ``traj`` of at least ``5 (n + 4)`` sub-steps.

    Returns:
      dict of the planted values at the IMU instants: ``t_ns`` (n,), ``rot`` (n, 3, 3),
      ``pos``, ``vel``, ``gyro_bias``, ``acc_bias`` (n, 3).
    """
    si = 5 * (np.arange(n) + 2)
    t_ns = t0_ns + np.arange(n, dtype=np.int64) * 5_000_000
    ramp = (np.arange(n) * 0.005 * 1e-4)[:, None]
    bg = np.asarray(gyro_bias) + ramp
    ba = np.asarray(acc_bias) - ramp
    gyro = traj.gyro[si] + bg
    acc = traj.acc[si] + ba
    g = np.arange(truth_extra, n - truth_extra)
    sg = si[g] + truth_shift_ms
    ramp_g = ((g + truth_shift_ms / 5.0) * 0.005 * 1e-4)[:, None]
    write_asl_tables(seq_dir, t_ns, gyro, acc, t_ns[g] + truth_shift_ms * 1_000_000,
                     traj.pos[sg], matrix_to_quat_xyzw(traj.rot[sg]), traj.vel[sg],
                     np.asarray(gyro_bias) + ramp_g, np.asarray(acc_bias) - ramp_g)
    return {"t_ns": t_ns, "rot": traj.rot[si], "pos": traj.pos[si], "vel": traj.vel[si],
            "gyro_bias": bg, "acc_bias": ba}


#: Runs of repeated Vicon poses (frames per run) measured in the real OxIOD
#: ``handheld/data1/syn`` files: vi4 126 frames in 120 runs of 1-6, vi2 28 in 6 runs of up to
#: 12, vi3 15 in 5 runs of up to 7, vi7 a single frame.
VICON_REPEAT_RUNS = {
    "vi4": (6, 2) + (1,) * 118,
    "vi2": (12, 6, 4, 3, 2, 1),
    "vi3": (7, 3, 2, 2, 1),
    "vi7": (1,),
}


def spread_runs(lengths, n: int, seed: int = 0) -> list[tuple[int, int]]:
    """[start, stop) row ranges of runs of the given lengths, in shuffled order, spread evenly
    over rows 50 ... n - 50 of an n-row file with tracked rows between them."""
    order = np.random.default_rng(seed).permutation(len(lengths))
    slot = (n - 100) // len(lengths)
    assert slot > max(lengths) + 1, "file too short for these runs"
    starts = 50 + slot * np.arange(len(lengths)) + slot // 3
    return [(int(a), int(a) + int(lengths[k])) for a, k in zip(starts, order, strict=True)]


def plant_vicon_repeats(vi_path: str, runs) -> np.ndarray:
    """Rewrite an OxIOD vi file as Vicon writes a dropped frame: rows ``[a, b)`` of each run
    repeat row a-1 exactly (frame counter, translation and quaternion; the timestamp goes on),
    so the frame counter (column 2, set to 48000 + row) skips ``b - a + 1`` at row b.

    Returns:
      (N, 9) the file's rows before the edit (the tracked poses the repeats hid).
    """
    rows = np.loadtxt(vi_path, delimiter=",", ndmin=2)
    rows[:, 1] = 48000 + np.arange(rows.shape[0])
    before = rows.copy()
    for a, b in runs:
        rows[a:b, 1:9] = rows[a - 1, 1:9]
    np.savetxt(vi_path, rows, delimiter=",", fmt="%.9f")
    return before
