"""Tests for pidio_jax.metrics on hand-built trajectories with answers derived by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pidio_jax import metrics

LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)


def _rot_z(angle: np.ndarray) -> np.ndarray:
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def _poses(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    out = np.zeros(pos.shape[:-1] + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out


def _straight(n: int, spacing: float) -> np.ndarray:
    """n poses along +x, identity rotation, frame k at x = k * spacing."""
    pos = np.zeros((n, 3))
    pos[:, 0] = np.arange(n) * spacing
    return _poses(np.broadcast_to(np.eye(3), (n, 3, 3)), pos)


def _count_starts(n_frames: int, frames_per_segment: int, step: int = 10) -> int:
    """Starts f = 0, step, ... with f + frames_per_segment <= n_frames - 1."""
    return (n_frames - 1 - frames_per_segment) // step + 1


# Spacing just above 1 m: a segment of L metres then ends exactly L frames later, with an
# overshoot of L * 1e-10 m, far above the cumulative-sum rounding (~1e-13 m per frame).
SPACING = 1.0 + 1e-10


def test_scale_error_straight_gives_one_percent():
    gt = _straight(1001, SPACING)  # 1000 m
    pred = gt.copy()
    pred[:, :3, 3] *= 1.01
    res = metrics.kitti_relative_error(pred, gt)
    np.testing.assert_allclose(res["t_rel"], 1.0, atol=1e-9)
    assert res["r_rel"] == 0.0
    for length in LENGTHS:
        t, r = res["per_length"][length]
        np.testing.assert_allclose(t, 1.0, atol=1e-9)
        assert r == 0.0
    assert res["n_segments"] == sum(_count_starts(1001, n) for n in LENGTHS)
    np.testing.assert_allclose(res["path_length"], 1000.0, rtol=1e-9)


def test_segment_end_is_strictly_beyond_length():
    """With 1 m spacing, dist[f + L] == dist[f] + L is not beyond it: the segment is L + 1."""
    n = 1001
    gt = _straight(n, 1.0)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.01
    res = metrics.kitti_relative_error(pred, gt)
    counts = {length: _count_starts(n, length + 1) for length in LENGTHS}
    for length in LENGTHS:
        np.testing.assert_allclose(res["per_length"][length][0], (length + 1) / length, rtol=1e-12)
        assert res["per_length_count"][length] == counts[length]
    want = sum(counts[L] * (L + 1) / L for L in LENGTHS) / sum(counts.values())
    np.testing.assert_allclose(res["t_rel"], want, rtol=1e-12)
    assert res["n_segments"] == sum(counts.values())


def test_scale_error_on_a_circle():
    """On a curve the devkit measures the chord: t_err = 1% * chord / length, r_err = 0."""
    radius, alpha = 150.0, 1.0 / 150.0  # vertices every alpha rad on a circle
    n = 1001
    k = np.arange(n)
    pos = np.stack([radius * np.sin(k * alpha), radius * (1 - np.cos(k * alpha)), 0 * k], -1)
    gt = _poses(_rot_z(k * alpha), pos)  # heading tangent to the circle
    pred = gt.copy()
    pred[:, :3, 3] *= 1.01
    res = metrics.kitti_relative_error(pred, gt)

    step_chord = 2 * radius * math.sin(alpha / 2)
    total_num, total_t = 0, 0.0
    for length in LENGTHS:
        frames = math.floor(length / step_chord) + 1  # first n with n * step_chord > length
        chord = 2 * radius * abs(math.sin(frames * alpha / 2))
        count = _count_starts(n, frames)
        np.testing.assert_allclose(res["per_length"][length][0], chord / length, rtol=1e-9)
        assert res["per_length_count"][length] == count
        total_num += count
        total_t += count * chord / length
    np.testing.assert_allclose(res["t_rel"], total_t / total_num, rtol=1e-9)
    # R_E = I up to rounding; acos near 1 turns 1e-16 into ~1e-8 rad, over >= 100 m.
    assert res["r_rel"] < 1e-7


def test_constant_yaw_drift():
    """pred turns by an extra c rad per metre of (straight) ground-truth travel.

    Both trajectories advance SPACING metres along their own x axis each frame; the prediction
    also yaws by a = c * SPACING per frame. For a segment of n frames (L = n * SPACING):
    angle(E) = n a = c L, so r_err = c; and delta_pred's translation in the first frame is
    SPACING * sum_{j<n} exp(i j a) = SPACING (1 - e^{i n a}) / (1 - e^{i a}) (as a complex number
    x + iy) while delta_gt's is L, so t_err = |L - that| / L.
    """
    c = 1e-3  # rad/m
    n_frames = 1001
    a = c * SPACING
    k = np.arange(n_frames)
    gt = _straight(n_frames, SPACING)
    steps = SPACING * np.exp(1j * a * k[:-1])
    path = np.concatenate([[0.0], np.cumsum(steps)])
    pred = _poses(_rot_z(a * k), np.stack([path.real, path.imag, 0 * k], -1))
    res = metrics.kitti_relative_error(pred, gt)

    total_num, total_t = 0, 0.0
    for length in LENGTHS:
        n = length
        z = SPACING * (1 - np.exp(1j * n * a)) / (1 - np.exp(1j * a))
        t_err = abs(n * SPACING - z) / length
        count = _count_starts(n_frames, n)
        t, r = res["per_length"][length]
        np.testing.assert_allclose(t, 100 * t_err, rtol=1e-7)
        np.testing.assert_allclose(r, c * 180 / math.pi, rtol=1e-8)
        total_num += count
        total_t += count * t_err
    np.testing.assert_allclose(res["r_rel"], c * 180 / math.pi, rtol=1e-8)
    np.testing.assert_allclose(res["t_rel"], 100 * total_t / total_num, rtol=1e-7)
    # Sanity of the hand formula at small angles: an arc of curvature c deviates by ~ c L / 2.
    np.testing.assert_allclose(res["per_length"][100][0], 100 * c * 100 / 2, rtol=2e-2)


def _devkit_loop(pred, gt, lengths=LENGTHS, step=10):
    """A plain-loop transcription of evaluate_odometry.cpp's calcSequenceErrors."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dx, dy, dz = (gt[i][j][3] - gt[i - 1][j][3] for j in range(3))
        dist.append(dist[-1] + math.sqrt(dx * dx + dy * dy + dz * dz))
    segments = []
    first = 0
    while first < len(gt):
        for length in lengths:
            last = -1
            i = first
            while i < len(dist):
                if dist[i] > dist[first] + length:
                    last = i
                    break
                i += 1
            if last == -1:
                continue
            d_gt = np.linalg.inv(gt[first]) @ gt[last]
            d_res = np.linalg.inv(pred[first]) @ pred[last]
            e = np.linalg.inv(d_res) @ d_gt
            d = 0.5 * (e[0][0] + e[1][1] + e[2][2] - 1.0)
            r = math.acos(max(min(d, 1.0), -1.0))
            t = math.sqrt(e[0][3] ** 2 + e[1][3] ** 2 + e[2][3] ** 2)
            segments.append((length, t / length, r / length))
        first += step
    return segments


def test_matches_plain_loop_devkit_on_random_walk():
    rng = np.random.default_rng(0)
    n = 900
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    fwd = rng.uniform(0.8, 1.6, n)
    pos = np.cumsum(np.stack([fwd * np.cos(yaw), fwd * np.sin(yaw), rng.normal(0, 0.05, n)], -1), 0)
    gt = _poses(_rot_z(yaw), pos)
    pred_yaw = yaw + np.cumsum(rng.normal(0, 0.01, n))
    pred = _poses(_rot_z(pred_yaw), pos + np.cumsum(rng.normal(0, 0.05, (n, 3)), 0))
    res = metrics.kitti_relative_error(pred, gt)

    segments = _devkit_loop(pred, gt)
    assert res["n_segments"] == len(segments)
    np.testing.assert_allclose(res["t_rel"], 100 * np.mean([s[1] for s in segments]), rtol=1e-10)
    np.testing.assert_allclose(
        res["r_rel"], 180 / math.pi * np.mean([s[2] for s in segments]), rtol=1e-10
    )
    for length in LENGTHS:
        sel = [s for s in segments if s[0] == length]
        if not sel:
            assert length not in res["per_length"]
            continue
        assert res["per_length_count"][length] == len(sel)
        t, r = res["per_length"][length]
        np.testing.assert_allclose(t, 100 * np.mean([s[1] for s in sel]), rtol=1e-10)
        np.testing.assert_allclose(r, 180 / math.pi * np.mean([s[2] for s in sel]), rtol=1e-10)


def test_step_size_and_lengths_are_honoured():
    gt = _straight(301, SPACING)
    res = metrics.kitti_relative_error(gt, gt, lengths=(50.0,), step_size=1)
    assert res["n_segments"] == 301 - 50
    assert res["t_rel"] == 0.0 and res["r_rel"] == 0.0


def test_too_short_trajectory_raises_with_path_length():
    gt = _straight(50, 1.0)
    with pytest.raises(ValueError, match=r"49\.000 m"):
        metrics.kitti_relative_error(gt, gt)


@pytest.mark.parametrize(
    "pred_shape, gt_shape, match",
    [((10, 4, 4), (11, 4, 4), "same shape"), ((10, 3, 4), (10, 3, 4), r"\(N, 4, 4\)")],
)
def test_shape_errors(pred_shape, gt_shape, match):
    with pytest.raises(ValueError, match=match):
        metrics.kitti_relative_error(np.zeros(pred_shape), np.zeros(gt_shape))


def test_check_poses_shape_and_finiteness():
    poses = np.tile(np.eye(4), (3, 1, 1))
    got = metrics.check_poses(poses.astype(np.float32), "p")
    assert got.dtype == np.float64 and got.shape == (3, 4, 4)
    with pytest.raises(ValueError, match=r"p must have shape \(N, 4, 4\), got \(4, 4\)"):
        metrics.check_poses(np.eye(4), "p")
    poses[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match="p contains non-finite values"):
        metrics.check_poses(poses, "p")
    with pytest.raises(ValueError, match="pred_poses contains non-finite"):
        metrics.kitti_relative_error(poses, np.tile(np.eye(4), (3, 1, 1)))
    assert np.isnan(metrics.check_poses(poses, finite=False)[1, 0, 3])  # pose files may hold NaN


def test_chain_relative_poses_square():
    rel = _poses(_rot_z(np.full(4, np.pi / 2)), np.tile([1.0, 0.0, 0.0], (4, 1)))
    traj = metrics.chain_relative_poses(rel)
    assert traj.shape == (5, 4, 4)
    np.testing.assert_allclose(
        traj[:, :2, 3], [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], atol=1e-12
    )
    np.testing.assert_allclose(traj[4], np.eye(4), atol=1e-12)
    initial = _poses(_rot_z(np.pi), np.array([5.0, 0.0, 2.0]))
    traj = metrics.chain_relative_poses(rel[:1], initial)
    np.testing.assert_allclose(traj[0], initial)
    np.testing.assert_allclose(traj[1, :3, 3], [4.0, 0.0, 2.0], atol=1e-12)


def _window(yaw_rate: float, steps: np.ndarray) -> np.ndarray:
    """(S, 4, 4) relative poses: translate by steps[k] then yaw by yaw_rate."""
    s = steps.shape[0]
    return _poses(_rot_z(np.full(s, yaw_rate)), steps)


def test_oxiod_scale_error_gives_percent():
    rng = np.random.default_rng(1)
    s = 20
    gt = np.stack(
        [
            _window(0.0, np.tile([0.05, 0.0, 0.0], (s, 1))),  # 1 m straight
            _window(0.1, rng.normal(0, 0.05, (s, 3)) + [0.05, 0, 0]),  # curved, rotating
            _window(0.0, np.zeros((s, 3))),  # standing still: excluded
        ]
    )
    pred = gt.copy()
    pred[0, :, :3, 3] *= 1.02  # 2 % long
    pred[1, :, :3, 3] *= 0.95  # with the rotations unchanged the displacement scales by 0.95
    pred[2, :, :3, 3] += 0.001
    err = metrics.oxiod_displacement_error(pred, gt)
    assert err.shape == (3,)
    np.testing.assert_allclose(err[:2], [2.0, 5.0], rtol=1e-10)
    assert np.isnan(err[2])
    np.testing.assert_allclose(metrics.mean_displacement_error(pred, gt), 3.5, rtol=1e-10)


def test_oxiod_lateral_error():
    """A straight 1 m window predicted 3 cm to the side: 3 % error."""
    s = 10
    gt = _window(0.0, np.tile([0.1, 0.0, 0.0], (s, 1)))[None]
    pred = _window(0.0, np.tile([0.1, 0.003, 0.0], (s, 1)))[None]
    np.testing.assert_allclose(metrics.oxiod_displacement_error(pred, gt), [3.0], rtol=1e-10)


def test_oxiod_errors():
    with pytest.raises(ValueError, match="same shape"):
        metrics.oxiod_displacement_error(np.zeros((2, 3, 4, 4)), np.zeros((2, 4, 4, 4)))
    with pytest.raises(ValueError, match=r"\(W, S, 4, 4\)"):
        metrics.oxiod_displacement_error(np.zeros((3, 4, 4)), np.zeros((3, 4, 4)))
    still = np.broadcast_to(np.eye(4), (2, 5, 4, 4))
    with pytest.raises(ValueError, match="below"):
        metrics.mean_displacement_error(still, still)


def _straight_poses(pos: np.ndarray) -> np.ndarray:
    """(N, 4, 4) identity rotations at the positions (N, 3)."""
    poses = np.tile(np.eye(4), (len(pos), 1, 1))
    poses[:, :3, 3] = pos
    return poses


def test_rte_time_horizon_is_in_seconds_at_25_hz():
    """At 25 Hz, a drift of 0.01 m/s along x gives 0.6 m after 60 s at every start: the horizon
    is 1500 samples, not 60 (samples) nor 600 (10 Hz)."""
    t = np.arange(0, 120.0, 0.04)
    gt = _straight_poses(np.stack([2.0 * t, np.sin(t), 0 * t], axis=-1))
    pred = gt.copy()
    pred[:, 0, 3] += 0.01 * t
    np.testing.assert_allclose(metrics.rte_time(pred, gt, t), 0.6, rtol=1e-9)


def test_rte_time_with_uneven_timestamps_is_closed_form():
    """10 Hz for 50 s, then 20 Hz: the 60 s horizon lands on a sample from every start, after
    600 or 1200 samples. With a drift of c t^2 the error from t_i is c ((t_i + 60)^2 - t_i^2)
    = c (120 t_i + 3600), so RTE^2 = mean over the starts of that, squared."""
    t = np.concatenate([np.arange(0, 500) * 0.1, 50.0 + np.arange(0, 1400) * 0.05])
    gt = _straight_poses(np.stack([t, 0 * t, 0 * t], axis=-1))
    pred = gt.copy()
    c = 1e-4
    pred[:, 1, 3] += c * t**2
    starts = t[t <= t[-1] - 60.0 + 1e-9]
    want = np.sqrt(np.mean((c * (120.0 * starts + 3600.0)) ** 2))
    np.testing.assert_allclose(metrics.rte_time(pred, gt, t), want, rtol=1e-9)


# ------------------------------------------------------------------------------ calibration


def test_nees_hand_values():
    e = np.array([[1.0, 2.0], [3.0, 0.0], [0.0, 0.0]])
    cov = np.array([[4.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(metrics.nees(e, cov), [1 / 4 + 4, 9 / 4, 0.0], rtol=1e-15)
    # a correlated covariance: [1, 1] Σ⁻¹ [1, 1] with Σ = [[2, 1], [1, 2]], Σ⁻¹ = [[2, -1],
    # [-1, 2]] / 3: (2 - 1 - 1 + 2) / 3
    np.testing.assert_allclose(metrics.nees([1.0, 1.0], [[2.0, 1.0], [1.0, 2.0]]), 2 / 3)
    # one covariance per residual
    per = np.stack([np.eye(2), 4 * np.eye(2), np.eye(2)])
    np.testing.assert_allclose(metrics.nees(e, per), [5.0, 9 / 4, 0.0])
    with pytest.raises(ValueError, match="positive definite"):
        metrics.nees(e, -np.eye(2))
    with pytest.raises(ValueError, match="cov"):
        metrics.nees(e, np.eye(3))


def test_coverage_hand_values():
    e = np.array([[0.5, -1.5], [-2.5, 0.0], [3.5, 1.0], [1.0, -3.0]])
    got = metrics.coverage(e, [1.0, 1.0])
    # |e| <= 1, 2, 3 per column: [0.5, 2.5, 3.5, 1.0] and [1.5, 0, 1, 3]
    np.testing.assert_array_equal(got, [[0.5, 0.5], [0.5, 0.75], [0.75, 1.0]])
    # per-residual standard deviations scale the residuals
    np.testing.assert_array_equal(metrics.coverage(e, np.full_like(e, 0.5), (2.0,)),
                                  [[0.5, 0.5]])
    with pytest.raises(ValueError, match="> 0"):
        metrics.coverage(e, [1.0, 0.0])
    with pytest.raises(ValueError, match="std"):
        metrics.coverage(e, [1.0, 1.0, 1.0])


def test_expected_coverage_is_the_normal_cdf():
    from scipy.stats import norm

    levels = (0.5, 1.0, 2.0, 3.0)
    np.testing.assert_allclose(metrics.expected_coverage(levels),
                               [norm.cdf(n) - norm.cdf(-n) for n in levels], rtol=1e-14)


def test_draws_from_a_known_gaussian_are_calibrated():
    """Draws from N(0, Σ) with a full Σ: the mean NEES lies within 4 standard errors of 6
    (χ²₆ has variance 12), and per axis the coverage within the binomial 4 σ band."""
    rng = np.random.default_rng(0)
    n = 20000
    a = rng.normal(0, 1, (6, 6))
    cov = a @ a.T + 0.5 * np.eye(6)
    e = rng.multivariate_normal(np.zeros(6), cov, n)
    mean = metrics.nees(e, cov).mean()
    assert abs(mean - 6) < 4 * np.sqrt(12 / n)
    cover = metrics.coverage(e, np.sqrt(np.diag(cov)))
    p = metrics.expected_coverage()[:, None]
    assert np.all(np.abs(cover - p) < 4 * np.sqrt(p * (1 - p) / n))
    # an overconfident Σ (halved) is caught: NEES about 12, coverage too low
    assert metrics.nees(e, cov / 2).mean() > 11
    assert np.all(metrics.coverage(e, np.sqrt(np.diag(cov / 2)))[0] < 0.6)
