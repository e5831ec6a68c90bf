"""TUM trajectory files, the trajectory errors ATE / RTE (against evo and hand-built cases with
known answers) and experiments.reporting's tables and figures, including
``experiments.reproduce --figures_only`` on fake run dirs (no training anywhere in this file)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from matplotlib.container import BarContainer
from scipy.spatial.transform import Rotation

from experiments import reporting
from pidio_jax import calibration, evaluation, evaluation_io, metrics
from pidio_jax.data.types import DataFormatError
from pidio_jax.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def _poses(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    out = np.broadcast_to(np.eye(4), (len(pos), 4, 4)).copy()
    out[:, :3, :3] = rot
    out[:, :3, 3] = pos
    return out


def _rigid(seed: int) -> np.ndarray:
    """A random rigid transform (4, 4)."""
    rng = np.random.default_rng(seed)
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    t[:3, 3] = rng.normal(0, 50, 3)
    return t


def _walk(n: int, seed: int) -> np.ndarray:
    """A smooth random 3-D trajectory of n poses (10 Hz, ~1 m/s, turning), (n, 4, 4)."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    rot = Rotation.from_euler("zyx", np.stack([yaw, 0.1 * np.sin(yaw), 0.05 * np.cos(3 * yaw)],
                                              -1)).as_matrix()
    step = np.stack([0.1 * np.cos(yaw), 0.1 * np.sin(yaw), rng.normal(0, 0.005, n)], -1)
    return _poses(rot, np.cumsum(step, 0))


# ------------------------------------------------------------------------------ TUM files


def test_tum_round_trip_and_convention(tmp_path):
    rot = np.concatenate([
        Rotation.random(200, random_state=1).as_matrix(),
        Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi - 1e-7, 0], [0, 0, 1e-12]]).as_matrix(),
    ])
    poses = _poses(rot, np.random.default_rng(2).normal(0, 300, (len(rot), 3)))
    times = 1.3e9 + 0.1 * np.arange(len(poses))  # Unix-epoch stamps keep their 0.1 s steps
    path = tmp_path / "traj.tum"
    evaluation_io.write_tum(path, times, poses)
    t, back = evaluation_io.read_tum(path)
    np.testing.assert_allclose(back, poses, atol=1e-6)  # 1e-9 relative on 300 m positions
    np.testing.assert_allclose(back[:, :3, :3], poses[:, :3, :3], atol=1e-8)
    np.testing.assert_allclose(t, times, rtol=0, atol=1e-6)
    # the convention, on a hand-made line: 90 deg about z is q = (0, 0, sin 45, cos 45), w last
    evaluation_io.write_tum(tmp_path / "z90.tum", [2.5], _poses(
        Rotation.from_euler("z", [90], degrees=True).as_matrix(), np.array([[1.0, 2.0, 3.0]])))
    fields = [float(x) for x in open(tmp_path / "z90.tum").read().split()]
    np.testing.assert_allclose(fields, [2.5, 1, 2, 3, 0, 0, np.sqrt(0.5), np.sqrt(0.5)],
                               atol=1e-9)
    # and evo reads the file as the same poses
    from evo.tools import file_interface

    traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(np.asarray(traj.poses_se3), poses, atol=1e-6)
    np.testing.assert_allclose(traj.timestamps, times, atol=1e-6)


@pytest.mark.parametrize("bad_line, match", [
    ("0.3 1 2 3 0 0 0", "expected 8 numbers"),
    ("0.3 1 2 x 0 0 0 1", "'x' is not a number"),
    ("0.3 1 2 nan 0 0 0 1", "non-finite"),
    ("0.3 1 2 3 0 0 0 2", "norm 2"),
])
def test_read_tum_malformed_line_names_file_and_line(tmp_path, bad_line, match):
    path = tmp_path / "bad.tum"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n0.1 0 0 0 0 0 0 1\n\n" + bad_line + "\n")
    with pytest.raises(DataFormatError, match=match) as info:
        evaluation_io.read_tum(path)
    assert f"{path}, line 4" in str(info.value)
    assert info.value.line == 4


# ------------------------------------------------------------------------------------ ATE


def test_ate_equals_evo_ape_on_written_files(tmp_path):
    from evo.core import metrics as evo_metrics
    from evo.tools import file_interface

    gt = _walk(600, 3)
    # a drifting prediction (scale and heading drift, noise), in another frame altogether
    rng = np.random.default_rng(4)
    pred = gt.copy()
    drift = Rotation.from_euler("z", np.linspace(0, 8, len(gt))[:, None], degrees=True).as_matrix()
    pred[:, :3, 3] = np.einsum("nij,nj->ni", drift, 1.03 * gt[:, :3, 3])
    pred[:, :3, 3] += rng.normal(0, 0.05, (len(gt), 3))
    pred = _rigid(5) @ pred
    times = 0.1 * np.arange(len(gt))
    evaluation_io.write_tum(tmp_path / "gt.tum", times, gt)
    evaluation_io.write_tum(tmp_path / "pred.tum", times, pred)

    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    est = file_interface.read_tum_trajectory_file(str(tmp_path / "pred.tum"))
    est.align(ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    evo_rmse = ape.get_statistic(evo_metrics.StatisticsType.rmse)

    mine = metrics.ate(evaluation_io.read_tum(tmp_path / "pred.tum")[1],
                       evaluation_io.read_tum(tmp_path / "gt.tum")[1])
    assert evo_rmse > 0.5  # a real error, not a degenerate comparison
    np.testing.assert_allclose(mine, evo_rmse, rtol=0, atol=1e-6)
    np.testing.assert_allclose(metrics.ate(pred, gt), evo_rmse, rtol=0, atol=1e-6)


def test_ate_of_rigidly_moved_truth_is_zero():
    gt = _walk(300, 6)
    for seed in (7, 8):
        assert metrics.ate(_rigid(seed) @ gt, gt) < 1e-9


def test_ate_of_constant_lateral_offset():
    """Concentric circles, same phase: the offset d is lateral to the direction of travel all
    the way round, no rigid motion reduces it (scale is not aligned), so ATE = d wherever the
    prediction is placed."""
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)
    rot = Rotation.from_euler("z", (ang + np.pi / 2)[:, None]).as_matrix()
    gt = _poses(rot, 20.0 * circle)
    pred = _rigid(9) @ _poses(rot, 20.3 * circle)
    np.testing.assert_allclose(metrics.ate(pred, gt), 0.3, rtol=1e-9)


def test_umeyama_recovers_a_known_transform():
    src = _walk(100, 10)[:, :3, 3]
    t = _rigid(11)
    rot, trans = metrics.umeyama_alignment(src, src @ t[:3, :3].T + t[:3, 3])
    np.testing.assert_allclose(rot, t[:3, :3], atol=1e-9)
    np.testing.assert_allclose(trans, t[:3, 3], atol=1e-7)
    # a mirror image is matched best by a reflection, which is not a rigid motion: the result
    # stays a rotation, and the ATE of a mirrored trajectory is not zero
    cloud = np.random.default_rng(14).normal(0, 1, (100, 3))  # 3-D, not near a plane
    mirrored = cloud * [1.0, -1.0, 1.0]
    rot, _ = metrics.umeyama_alignment(mirrored, cloud)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    assert metrics.ate(_poses(np.eye(3), mirrored), _poses(np.eye(3), cloud)) > 0.5


# ------------------------------------------------------------------------------------ RTE


def _straight(n: int, step: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``rate`` Hz moving ``step`` m a frame along x (identity rotations), times."""
    pos = np.zeros((n, 3))
    pos[:, 0] = step * np.arange(n)
    return _poses(np.eye(3), pos), np.arange(n) / rate


def test_rte_time_of_constant_velocity_error():
    gt, t = _straight(2001, 0.1, 10.0)  # 200 s at 1 m/s
    pred = gt.copy()
    pred[:, :3, 3] += np.outer(t, [0.0, 0.02, 0.0])  # 0.02 m/s lateral velocity error
    # drift over 60 s = rate x 60 s, from every start time; any rigid placement of the
    # prediction (the starting pose is aligned) gives the same
    np.testing.assert_allclose(metrics.rte_time(pred, gt, t), 0.02 * 60, rtol=1e-9)
    np.testing.assert_allclose(metrics.rte_time(_rigid(12) @ pred, gt, t), 1.2, rtol=1e-9)
    np.testing.assert_allclose(metrics.rte_time(pred, gt, t, delta_s=30.0), 0.6, rtol=1e-9)


def test_rte_time_aligns_the_starting_orientation():
    """A prediction whose heading is off by 90 deg from the start but moves right in its own
    frame has no drift; a world-frame comparison would see 60 m per 60 s."""
    gt, t = _straight(1201, 0.1, 10.0)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    assert metrics.rte_time(turn @ gt, gt, t) < 1e-9


def test_rte_shorter_than_the_horizon_is_nan():
    gt, t = _straight(500, 0.1, 10.0)  # 49.9 s, 49.9 m
    assert np.isnan(metrics.rte_time(gt, gt, t))
    assert np.isnan(metrics.rte_distance(gt, gt))
    gt, t = _straight(601, 0.1, 10.0)  # exactly 60 s: one start fits
    assert metrics.rte_time(gt, gt, t) == 0.0
    with pytest.raises(ValueError, match="timestamps"):
        metrics.rte_time(gt, gt, t[::-1])


def test_rte_distance_of_constant_drift_per_metre():
    gt, _ = _straight(501, 1.0, 10.0)  # 500 m
    pred = gt.copy()
    pred[:, 1, 3] += 0.02 * gt[:, 0, 3]  # 2 cm lateral drift per metre driven
    # the segment from i ends at the first frame more than 100 m along: 101 m later
    np.testing.assert_allclose(metrics.rte_distance(pred, gt), 0.02 * 101, rtol=1e-9)
    np.testing.assert_allclose(metrics.rte_distance(_rigid(13) @ pred, gt), 2.02, rtol=1e-9)


def test_trajectory_errors_of_a_non_finite_prediction_are_nan():
    gt, t = _straight(700, 0.1, 10.0)
    pred = gt.copy()
    pred[5:, 0, 3] = np.nan
    errs = evaluation.trajectory_errors(pred, gt, t, driving=True)
    assert set(errs) == {"ate", "rte_60s", "rte_100m"} and all(np.isnan(list(errs.values())))
    assert set(evaluation.trajectory_errors(gt, gt, t, driving=False)) == {"ate", "rte_60s"}


def test_trajectory_times_follow_the_windows():
    seq = types.SimpleNamespace(t=5.0 + 0.01 * np.arange(1000))
    starts = np.arange(0, 1000 - 200, 200)  # evaluation windows: 4, every 200 samples
    times = evaluation.trajectory_times(seq, starts, 200, 10)
    assert times.shape == (4 * 20 + 1,)
    np.testing.assert_allclose(times, 5.0 + 0.1 * np.arange(81), atol=1e-12)


# ------------------------------------------------------------------------------ reporting

DRIVING_SEQS = ("drive_05", "drive_07")
HANDHELD_SEQS = ("handheld/data1/imu2", "handheld/data3/imu1")


def _fake_run(run_dir: Path, seqs, *, driving: bool, offset: float, n: int = 300) -> dict:
    """A run dir as evaluate writes it (trajectories and results.json via the project's
    writers); the prediction is the truth scaled by 1 + offset. Returns its results."""
    per_seq = {}
    for k, seq in enumerate(seqs):
        gt = _walk(n, 20 + k)
        pred = gt.copy()
        pred[:, :3, 3] *= 1.0 + offset
        times = 0.1 * np.arange(n)
        safe = seq.replace("/", "_")
        for kind, poses in (("pred", pred), ("gt", gt)):
            evaluation_io.write_kitti_poses(run_dir / "trajectories" / f"{safe}_{kind}.txt",
                                            poses)
            evaluation_io.write_tum(run_dir / "trajectories" / f"{safe}_{kind}.tum", times,
                                    poses)
        errs = evaluation.trajectory_errors(pred, gt, times, driving=driving)
        paper = ({"t_rel": 100 * offset + k, "r_rel": 0.01} if driving
                 else {"disp_err": 100 * offset + k})
        per_seq[seq] = {**paper, **errs}
    keys = evaluation.DRIVING_METRICS if driving else evaluation.HANDHELD_METRICS
    average = {m: evaluation._nanmean([r[m] for r in per_seq.values()]) for m in keys}
    evaluation_io.write_results(run_dir, {"sequences": per_seq, "average": average})
    with open(run_dir / "results.json") as f:
        return json.load(f)


def _fake_reproduce_dir(base: Path, seeds: int, *, driving: bool = True) -> tuple[dict, dict]:
    seqs = DRIVING_SEQS if driving else HANDHELD_SEQS
    runs, run_dirs = {}, {}
    for m, (mode, _) in enumerate(reporting.MODELS):
        for seed in range(seeds):
            run_dir = base / reporting.run_dir_name(mode, seed)
            runs.setdefault(mode, []).append(
                _fake_run(run_dir, seqs, driving=driving, offset=0.02 * (m + 1) + 0.003 * seed))
            run_dirs.setdefault(mode, []).append(str(run_dir))
    return runs, run_dirs


def test_bold_rule_and_number_format_of_a_hand_built_row():
    nan = float("nan")
    row = reporting.best_cells({
        "a": [2.0, 2.2],           # the lowest mean, 2.1
        "b": [2.1004, None, nan],  # one finite seed, 2.1004: prints as 2.10, a tie with a
        "c": [2.2, nan, 2.4],      # 2.3
        "e": [2.106],              # 2.106 prints as 2.11: not a tie
        "d": [nan, None],          # no finite value
    })
    assert row == {"a": "**2.10 ± 0.14**", "b": "**2.10**", "c": "2.30 ± 0.14", "e": "2.11",
                   "d": "n/a"}
    # a seed's NaN is dropped, not the row's lowest value; one model or no finite value: no bold
    assert reporting.best_cells({"a": [nan, 3.0], "b": [2.0, 5.0]}) == {
        "a": "**3.00**", "b": "3.50 ± 2.1"}
    assert reporting.best_cells({"a": [1.0, 1.0]}) == {"a": "1.00 ± 0.0"}
    assert reporting.best_cells({"a": [nan], "b": [None]}) == {"a": "n/a", "b": "n/a"}
    # the rows of a table: per test sequence, then the average
    runs = {"raw": [{"sequences": {"s1": {"x": 1.0}, "s2": {"x": 5.0}}, "average": {"x": 3.0}}],
            "forster": [{"sequences": {"s1": {"x": 2.0}, "s2": {"x": 4.0}},
                         "average": {"x": 3.0}}]}
    assert reporting.row_cells(runs, ["x"]) == [
        ("s1", {("raw", "x"): "**1.00**", ("forster", "x"): "2.00"}),
        ("s2", {("raw", "x"): "5.00", ("forster", "x"): "**4.00**"}),
        ("average", {("raw", "x"): "**3.00**", ("forster", "x"): "**3.00**"})]


def test_tables_over_one_and_three_seeds(tmp_path):
    runs1, _ = _fake_reproduce_dir(tmp_path / "one", 1)
    runs3, _ = _fake_reproduce_dir(tmp_path / "three", 3)
    for runs, n in ((runs1, 1), (runs3, 3)):
        paper = reporting.paper_table(runs, "paper")
        traj = reporting.trajectory_table(runs, "traj")
        assert "t_rel (%)" in paper and "ATE (m)" not in paper
        for label in ("ATE (m)", "RTE 60 s (m)", "RTE 100 m (m)"):
            assert label in traj
        assert "t_rel" not in traj
        rows = [r for r in traj.splitlines() if r.startswith("|")]
        assert rows[-1].startswith("| **avg.** |") and "drive_07" in traj
        assert "lower is better" in traj.lower()
        assert ("±" in traj) == (n > 1) and ("±" in paper) == (n > 1)
    # the 3-seed average ATE cell: mean ± sample std of the three seeds' values
    ate = [r["average"]["ate"] for r in runs3["raw"]]
    avg = [r for r in reporting.trajectory_table(runs3, "").splitlines() if "avg." in r][0]
    cells = avg.split(" | ")
    # IO-Net's fake errors are the lowest: its cell is the row's best, in bold, 3 / 2
    # significant digits
    assert cells[1] == f"**{np.mean(ate):.3g} ± {np.std(ate, ddof=1):.2g}**"
    # the 30 s fake sequences are shorter than both RTE horizons: null in results.json, n/a
    assert runs1["raw"][0]["average"]["rte_60s"] is None
    assert cells[2] == "n/a" and cells[3] == "n/a"
    # results.json written before ATE/RTE existed: no second table
    old = {m: [{"sequences": {"a": {"t_rel": 1.0}}, "average": {"t_rel": 1.0}}] for m in runs1}
    assert reporting.trajectory_table(old, "x") == ""
    assert "t_rel" in reporting.paper_table(old, "x")


@pytest.mark.filterwarnings("error")  # e.g. numpy's "Degrees of freedom <= 0" of a 1-seed std
@pytest.mark.parametrize("seeds, driving", [(1, True), (3, False)])
def test_figures_are_written(tmp_path, seeds, driving):
    runs, run_dirs = _fake_reproduce_dir(tmp_path / "runs", seeds, driving=driving)
    files = reporting.write_figures(str(tmp_path / "figures"), runs, run_dirs, title="t")
    seqs = DRIVING_SEQS if driving else HANDHELD_SEQS
    main = "t_rel" if driving else "disp_err"
    want = [str(tmp_path / "figures" / f"trajectories_{s.replace('/', '_')}.png") for s in seqs]
    want.append(str(tmp_path / "figures" / f"average_{main}.png"))
    assert files == want
    for f in files:
        assert os.path.getsize(f) > 1000, f
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.filterwarnings("error")
def test_bar_chart_with_missing_values(tmp_path):
    runs = {"raw": [{"average": {"t_rel": None}}],
            "forster": [{"average": {"t_rel": 1.0}}, {"average": {"t_rel": None}}],
            "accurate": [{"average": {"t_rel": v}} for v in (1.0, 2.0, 4.0)]}
    fig = reporting.plot_average_bars(str(tmp_path / "bars.png"), runs, "t_rel")
    assert os.path.getsize(tmp_path / "bars.png") > 1000
    ax = fig.axes[0]
    # bars: the seed means of forster (one finite value) and accurate; raw has none ("n/a")
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    heights = [b.get_height() for c in bars for b in c.patches]
    np.testing.assert_allclose(heights, [1.0, 7.0 / 3.0])
    assert "n/a" in [t.get_text() for t in ax.texts]
    # error bars only where there are several seeds: ±1 sample std of accurate's
    with_err = [c for c in bars if c.errorbar is not None]
    assert len(with_err) == 1
    seg = with_err[0].errorbar.lines[2][0].get_segments()[0]
    np.testing.assert_allclose(seg[:, 1], 7 / 3 + np.array([-1, 1]) * np.std([1, 2, 4], ddof=1))
    # every finite per-seed value is a dot
    dots = [y for line in ax.lines if line.get_marker() == "o" for y in line.get_ydata()]
    np.testing.assert_allclose(sorted(dots), [1.0, 1.0, 2.0, 4.0])


def test_trajectory_figure_draws_every_seed(tmp_path):
    gt = _walk(50, 30)
    preds = {"raw": [gt, gt, None], "accurate": [gt]}
    fig = reporting.plot_sequence_trajectories(str(tmp_path / "t.png"), "s", preds, gt)
    lines = [ln for ln in fig.axes[0].lines if ln.get_label() != "ground truth"
             and ln.get_marker() != "o"]
    # raw seeds 0, 1 (seed 2 has no file) and accurate seed 0; seed 0 solid and labelled
    got = [(None if ln.get_label().startswith("_") else ln.get_label(), ln.get_alpha())
           for ln in lines]
    assert got == [("IO-Net", 1.0), (None, 0.3), ("PI-Net (Accurate PI)", 1.0)]


def _reproduce(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "experiments.reproduce", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "JAX_PLATFORMS": "cpu"})


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_reproduce_figures_only(tmp_path):
    good, bad = tmp_path / "good", tmp_path / "bad"
    _fake_reproduce_dir(good, 2)
    _fake_reproduce_dir(bad, 2)
    missing = bad / "accurate_seed1"
    for p in sorted(missing.rglob("*"), reverse=True):
        p.unlink() if p.is_file() else p.rmdir()
    missing.rmdir()
    (good / "results.json").write_text(json.dumps(
        {"seconds": {"raw_seed0": 12.4}, "train_seconds": {"raw_seed0": 300.0},
         "epochs": {"raw_seed0": 7}, "seeds": 2, "machine": "test box"}))
    before = sorted(str(p.relative_to(good)) for p in good.rglob("*"))
    procs = [_reproduce("--domain=synthetic_driving", f"--workdir={d}", "--seeds=2",
                        "--figures_only") for d in (good, bad)]
    (out, err), (_, bad_err) = (p.communicate(timeout=300) for p in procs)
    assert procs[0].returncode == 0, err[-3000:]
    md = (good / "results.md").read_text()
    assert "| **avg.** |" in md and "t_rel (%)" in md and "ATE (m)" in md
    assert md.index("t_rel (%)") < md.index("trajectory errors") < md.index("ATE (m)")
    assert "±" in md and "--figures_only" in md
    # the footer of the run that trained them is kept
    assert "raw_seed0 12 s" in md and "raw_seed0 300 s (7)" in md and "machine: test box" in md
    figures = sorted(p.name for p in (good / "figures").iterdir())
    assert figures == ["average_t_rel.png", "trajectories_drive_05.png",
                       "trajectories_drive_07.png"]
    assert all((good / "figures" / f).stat().st_size > 1000 for f in figures)
    # nothing trained or evaluated: the run dirs hold what they held
    after = sorted(str(p.relative_to(good)) for p in good.rglob("*")
                   if not str(p.relative_to(good)).startswith(("figures", "results.md")))
    assert set(after) - set(before) <= {"log.txt", "results.json"}, set(after) - set(before)
    assert set(before) <= set(after)
    # a missing run dir: one error line naming it, exit status 2, nothing written
    assert procs[1].returncode == 2, bad_err[-3000:]
    assert f"error: run dir {missing} is missing" in bad_err
    assert not (bad / "results.md").exists() and not (bad / "figures").exists()


def test_calibration_errors_and_table_of_a_hand_built_calibration(tmp_path):
    """A device T = diag(1.01, 1, 1) with a 0.002 rad x-y misalignment, and a learned M that
    undoes its scale but not its misalignment: M T - I has diagonal 0 and one off-diagonal
    entry 0.002 (0.1146 deg). The table states it, the bias errors relative to the device's
    bias (against the data's shared bias and the device's) and the best validation loss of
    metrics.jsonl."""
    mis = np.zeros((3, 3))
    mis[0, 1] = 0.002
    t = np.diag([1.01, 1.0, 1.0]) @ (np.eye(3) + mis)
    m = np.diag([1 / 1.01, 1.0, 1.0])
    e = calibration.calibration_errors(m, t)
    np.testing.assert_allclose(e["scale"], 0.0, atol=1e-15)
    np.testing.assert_allclose(e["misalignment_deg"], np.degrees(0.002), rtol=1e-12)
    np.testing.assert_allclose(e["fro"], 0.002, rtol=1e-12)
    b_dev = [0.3, 0.0, 0.4]  # |b| = 0.5
    cal = {"learned": {"gyro_matrix": m.tolist(), "acc_matrix": np.eye(3).tolist(),
                       "gyro_bias": [0.0, 0.0, 0.0], "acc_bias": [0.3, 0.05, 0.4]},
           "planted": {"calibration": {"gyro_matrix": np.linalg.inv(t).tolist(),
                                       "acc_matrix": np.linalg.inv(t).tolist(),
                                       "gyro_bias": b_dev, "acc_bias": b_dev},
                       "device_matrix_minus_I_fro": {"gyro": 0.01, "acc": 0.01},
                       "data_bias": {"gyro_bias": [0.0, 0.0, 0.0], "acc_bias": b_dev}}}
    run = tmp_path / "accurate_e2e_seed0"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in (
        {"step": 4, "split": "epoch", "val_loss": 3.5}, {"step": 4, "split": "train", "loss": 1.0},
        {"step": 8, "split": "epoch", "val_loss": 2.25}, {"step": 12, "split": "epoch",
                                                          "val_loss": 2.5})))
    text = reporting.calibration_table({"accurate_e2e": [{"calibration": cal}]},
                                       {"accurate_e2e": [str(run)]}, "t")
    row = [c.strip() for c in text.strip().splitlines()[-1].strip("|").split("|")]
    # gyro: fro 0.002, scale 0, misalignment 0.11 deg, bias 0 vs data, |0 - b|/|b| = 1 vs device
    assert row[2:7] == ["0.002", "0", "0.11", "0", "1"], row
    # acc: M = I leaves T - I: scale 1 %, misalignment 1.01 x 0.002 rad (0.116 deg); bias off
    # by 0.05 (0.1 of 0.5)
    assert row[8:12] == ["1", "0.12", "0.1", "0.1"] and row[12] == "2.25", row
    assert reporting.calibration_table({"accurate": [{"sequences": {}}]},
                                       {"accurate": [str(run)]}, "t") == ""


@pytest.mark.parametrize("content, match", [
    (b'{"sequences": {"s": {"t_rel": "6.3"}}, "average": {}}', r"sequences/s/t_rel: expected a"),
    (b'{"sequences": [1, 2], "average": {}}', r"sequences: expected an object"),
    (b'{"sequences": {"s": [1]}, "average": {}}', r"sequences/s: expected an object"),
    (b'\xff\xfe{"sequences"', r"not UTF-8"),
])
def test_load_runs_names_the_malformed_field(tmp_path, content, match):
    run = tmp_path / "forster_seed0"
    run.mkdir()
    (run / "results.json").write_bytes(content)
    with pytest.raises(UserError, match=str(run / "results.json") + ": " + match):
        reporting.load_runs(str(tmp_path), ["forster"], 1)


def test_load_runs_recomputes_the_average_from_the_rows(tmp_path):
    run = tmp_path / "forster_seed0"
    run.mkdir()
    (run / "results.json").write_text(json.dumps(
        {"sequences": {"a": {"t_rel": 2.0}, "b": {"t_rel": 4.0, "r_rel": None}},
         "average": {"t_rel": 99.0}}))
    runs, _ = reporting.load_runs(str(tmp_path), ["forster"], 1)
    assert runs["forster"][0]["average"] == {"t_rel": 3.0, "r_rel": None}


def test_torn_kitti_trajectory_is_one_error(tmp_path):
    traj = tmp_path / "trajectories"
    traj.mkdir()
    (traj / "drive_05_pred.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1\n")
    with pytest.raises(UserError, match=r"drive_05_pred.txt:2: expected 12 numbers, got 6"):
        reporting.load_trajectory(str(tmp_path), "drive_05", "pred")


def test_every_table_defines_its_columns_under_it(tmp_path):
    runs, _ = _fake_reproduce_dir(tmp_path / "one", 1)
    paper = reporting.paper_table(runs, "paper").splitlines()
    traj = reporting.trajectory_table(runs, "traj").splitlines()
    assert [ln.split(":", 1)[0] for ln in paper if ln.startswith("- ")] == [
        "- t_rel (%)", "- r_rel (deg/m)"]
    assert [ln.split(":", 1)[0] for ln in traj if ln.startswith("- ")] == [
        "- ATE (m)", "- RTE 60 s (m)", "- RTE 100 m (m)"]
    assert any("rigid alignment (SE(3) Umeyama, no scale)" in ln for ln in traj)
