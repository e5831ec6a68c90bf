"""experiments.preintegration_study against independent references.

- A constant body rate and specific force (truth from scipy's 5x5 matrix exponential): the
  accurate method is exact by construction (error ~1e-9 or below), Forster's is not.
- One (rate, horizon) of a synthetic track against a plain numpy/scipy loop over a few start
  points (per-sample exact integration by ``scipy.linalg.expm`` and Forster's update).
- Subsampling (point / average), rates above the native rate, the synthetic tracks being the
  domain's test sequences, bias subtraction, and the command line end to end.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from experiments import preintegration_study as ps
from pidio_jax.data import ImuSequence, generate_domain
from pidio_jax.errors import UserError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
G = np.array([0.0, 0.0, -9.80665])


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _exact_body(w, f, h):
    """(Exp(w h), int_0^h R f, int_0^h int R f) for constant body rate w and force f, by the
    5x5 matrix exponential of [[w^, f, 0], [0, 0, 1], [0, 0, 0]] h."""
    a = np.zeros((5, 5))
    a[:3, :3], a[:3, 3], a[3, 4] = _hat(w), f, 1.0
    x = expm(a * h)
    return x[:3, :3], x[:3, 3], x[:3, 4]


def _constant_track(w, f, seconds=2.5, rate=1000.0):
    rot0 = Rotation.from_rotvec([0.2, -0.4, 1.0]).as_matrix()
    v0, p0 = np.array([3.0, -1.0, 0.5]), np.array([100.0, 20.0, -3.0])
    m = int(round(seconds * rate))
    t = np.arange(m + 1) / rate
    rot, vel, pos = np.empty((m + 1, 3, 3)), np.empty((m + 1, 3)), np.empty((m + 1, 3))
    for j, tj in enumerate(t):
        r, a, b = _exact_body(w, f, tj)
        rot[j], vel[j] = rot0 @ r, v0 + G * tj + rot0 @ a
        pos[j] = p0 + v0 * tj + 0.5 * G * tj * tj + rot0 @ b
    return ps.Track("constant", rate, t, np.tile(w, (m, 1)), np.tile(f, (m, 1)), rot, vel, pos)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_constant_inputs_accurate_exact_forster_not():
    w, f = np.array([0.3, -0.5, 1.2]), np.array([0.5, 1.0, 9.0])
    track = _constant_track(w, f)
    # window shapes (4, 400), (4, 20): shared with the other tests (one compile each)
    res = ps.run_study([track], [200, 10], [2], max_starts=4, keep_errors=True)
    assert res["num_starts"] == 4 and len(res["rows"]) == 2
    for row in res["rows"]:
        acc, fo = row["errors"]["accurate"], row["errors"]["forster"]
        assert acc["vel"].max() < 1e-9 and acc["pos"].max() < 1e-9, row
        assert acc["rot"].max() < 1e-8 and fo["rot"].max() < 1e-8  # same rotation update
        # Forster's world-constant acceleration misses ~ theta/2 |f| dt per sample
        theta = np.linalg.norm(w) / row["rate_hz"]
        assert fo["vel"].min() > 0.1 * theta * 9.0 / row["rate_hz"], row
        assert row["gain_pct"]["vel"] > 99.9
    assert abs(res["rows"][0]["theta_deg"] - np.degrees(np.linalg.norm(w) / 200)) < 1e-9


def _loop_errors(track, j0, factor, n, method):
    """Plain per-sample integration of point-sampled inputs from the true state at j0."""
    rot, vel, pos = track.rot[j0].copy(), track.vel[j0].copy(), np.zeros(3)
    for i in range(n):
        a, b = j0 + i * factor, j0 + (i + 1) * factor
        w, f, h = track.gyro[a], track.acc[a], track.t[b] - track.t[a]
        if method == "accurate":
            dr, dv, dp = _exact_body(w, f, h)
            pos = pos + vel * h + 0.5 * G * h * h + rot @ dp
            vel = vel + G * h + rot @ dv
            rot = rot @ dr
        else:
            acc_w = rot @ f + G
            pos = pos + vel * h + 0.5 * acc_w * h * h
            vel = vel + acc_w * h
            rot = rot @ Rotation.from_rotvec(w * h).as_matrix()
    e = j0 + n * factor
    d_rot = Rotation.from_matrix(rot.T @ track.rot[e]).magnitude()
    return (np.degrees(d_rot), np.linalg.norm(vel - track.vel[e]),
            np.linalg.norm(pos - (track.pos[e] - track.pos[j0])))


def test_study_matches_numpy_loop():
    track = ps.synthetic_tracks("handheld", "small")[0]
    res = ps.run_study([track], [20], [1.0], max_starts=4, keep_errors=True)
    starts = ps.start_points([track], 1.0, max_starts=4)
    assert len(starts) == 4 and all(j % 100 == 0 for _, j in starts)
    assert starts[-1][1] > 0.8 * (track.steps - 1000)  # spread over the sequence
    row = res["rows"][0]
    assert row["samples"] == 20
    for method in ("forster", "accurate"):
        got = row["errors"][method]
        for b, (_, j0) in enumerate(starts):
            want = _loop_errors(track, j0, 50, 20, method)
            for q, w in zip(("rot", "vel", "pos"), want, strict=True):
                np.testing.assert_allclose(got[q][b], w, rtol=1e-6, atol=1e-12,
                                           err_msg=f"{method} {q} start {j0}")
        med = {q: float(np.median(got[q])) for q in ("rot", "vel", "pos")}
        assert row["median"][method] == pytest.approx(med)
    assert row["errors"]["forster"]["vel"].mean() != pytest.approx(
        row["errors"]["accurate"]["vel"].mean(), rel=1e-3)


def test_subsampling_and_rates():
    m = 100
    t = np.arange(m + 1) * 0.005
    t[-5:] += 0.001  # a non-uniform tail: averaging weights by time
    x = np.stack([np.arange(m, dtype=float) ** 2, np.ones(m), -np.arange(m, dtype=float)], -1)
    eye = np.broadcast_to(np.eye(3), (m + 1, 3, 3))
    tr = ps.Track("ramp", 200.0, t, x, 2 * x, eye, np.zeros((m + 1, 3)), np.zeros((m + 1, 3)))
    g, a, dt = ps.subsample(tr, 4, "point")
    np.testing.assert_array_equal(g, x[::4])
    np.testing.assert_allclose(dt, t[4::4] - t[:-4:4])
    g, a, dt = ps.subsample(tr, 4, "average")
    h = np.diff(t)
    want = np.stack([(x[k:k + 4] * h[k:k + 4, None]).sum(0) / h[k:k + 4].sum()
                     for k in range(0, m, 4)])
    np.testing.assert_allclose(g, want, rtol=1e-12)
    np.testing.assert_allclose(a, 2 * want, rtol=1e-12)
    assert ps.rate_factor(200.0, 400.0) is None and ps.rate_factor(1000.0, 20.0) == 50
    with pytest.raises(UserError, match="integer"):
        ps.rate_factor(1000.0, 300.0)
    res = ps.run_study([tr], [400, 200], [0.1], max_starts=4)
    assert [s["rate_hz"] for s in res["skipped"]] == [400]
    assert [r["rate_hz"] for r in res["rows"]] == [200.0] and res["num_starts"] == 4
    with pytest.raises(UserError, match="longer than the horizon"):
        ps.run_study([tr], [100], [1.0])
    with pytest.raises(UserError, match="whole number of samples"):
        ps.run_study([tr], [200], [0.0125])


def test_synthetic_tracks_are_the_domain_test_sequences(data_cache):
    tracks = ps.synthetic_tracks("driving", "small")
    test = [s for s in generate_domain("driving", size="small", cache_dir=data_cache)
            if s.meta["split"] == "test"]
    assert [tr.name for tr in tracks] == [s.name for s in test]
    for tr, s in zip(tracks, test, strict=True):
        assert tr.rate_hz == 1000.0 and tr.steps == 10 * len(s)
        np.testing.assert_allclose(tr.rot[::10][:len(s)], s.rot, atol=1e-12)
        np.testing.assert_allclose(tr.vel[::10][:len(s)], s.vel, atol=1e-9)
        np.testing.assert_allclose(tr.gyro[::10], s.meta["gyro_clean"], atol=1e-12)


def test_sequence_track_subtracts_biases():
    n = 6
    rng = np.random.default_rng(0)
    gyro, acc = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    bg, ba = rng.normal(size=(n, 3)), np.array([0.1, 0.2, 0.3])
    seq = ImuSequence("s", np.arange(n) * 0.005, gyro, acc, np.broadcast_to(np.eye(3), (n, 3, 3)),
                      np.zeros((n, 3)), np.zeros((n, 3)),
                      {"rate_hz": 200.0, "gyro_bias": bg, "acc_bias": ba})
    tr = ps.sequence_track(seq)
    assert tr.steps == n - 1 and tr.rate_hz == 200.0
    np.testing.assert_allclose(tr.gyro, (gyro - bg)[:-1])
    np.testing.assert_allclose(tr.acc, (acc - ba)[:-1])


def test_euroc_tracks_subtract_the_true_biases(tmp_path):
    import real_data_fixtures as F

    from pidio_jax.data import SensorNoise, get_data_config, simulate_sequence

    _, traj = simulate_sequence("handheld", 3.0, seed=2, index=1, noise=SensorNoise(),
                                return_internal=True)
    planted = F.write_euroc_sequence(str(tmp_path / "MH_04_difficult"), traj, 580)
    cfg = get_data_config("euroc")
    cfg.root, cfg.splits.test = str(tmp_path), ["MH_04"]
    tracks, what = ps.load_tracks("euroc", cfg, "medium")
    assert "biases subtracted" in what and [t.name for t in tracks] == ["MH_04"]
    tr = tracks[0]
    assert tr.rate_hz == 200.0
    # the first IMU row inside the truth (which starts 2 ms after row 3); row k = sub-step 5(k+2)
    first = int(np.searchsorted(planted["t_ns"], planted["t_ns"][3] + 2_000_000))
    sub = 5 * (first + np.arange(tr.steps) + 2)
    np.testing.assert_allclose(tr.gyro, traj.gyro[sub], atol=1e-12)
    np.testing.assert_allclose(tr.acc, traj.acc[sub], atol=1e-12)
    res = ps.run_study(tracks, [400, 200, 10], [2], max_starts=4)
    assert [s["rate_hz"] for s in res["skipped"]] == [400]
    assert [r["rate_hz"] for r in res["rows"]] == [200.0, 10.0]
    med = res["rows"][0]["median"]
    for m in ("forster", "accurate"):  # 0.006 deg, 0.002 m/s; unsubtracted: 3.1 deg, 0.55 m/s
        assert med[m]["rot"] < 0.05 and med[m]["vel"] < 0.02, med


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_command_line(tmp_path, jax_cache):
    out = tmp_path / "study"
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=jax_cache,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    cmd = [sys.executable, "-m", "experiments.preintegration_study", "--domain=synthetic_handheld",
           "--size=small", "--rates=2000,200,10", "--horizons=2", "--max_starts=4",
           f"--out={out}"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| 10 | 2 |" in proc.stdout and "skipped 2000 Hz" in proc.stdout
    res = json.loads((out / "results.json").read_text())
    assert [(r["rate_hz"], r["horizon_s"]) for r in res["rows"]] == [(200, 2), (10, 2)]
    assert res["num_starts"] == 4 and res["skipped"][0]["rate_hz"] == 2000
    assert res["sequences"][0] == "handheld/data1/imu2"
    assert "Skipped 2000 Hz" in (out / "results.md").read_text()
    assert (out / "errors_vs_rate.png").stat().st_size > 1000
    # a bad flag value is a UserError (cli.run prints it as one line and exits 2)
    with pytest.raises(UserError, match="--rates must be comma-separated numbers"):
        ps._floats("abc", "rates")
    with pytest.raises(UserError, match="positive"):
        ps._floats("100,-5", "rates")
