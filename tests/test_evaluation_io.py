"""Tests for pidio_jax.evaluation_io: pose files, results files and plots."""

from __future__ import annotations

import json
import math

import matplotlib.image
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pidio_jax import evaluation_io


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 300.0, (n, 3))
    poses[:, 3, 3] = 1.0
    return poses


def test_pose_round_trip(tmp_path):
    poses = _random_poses(25)
    path = tmp_path / "sub" / "00.txt"
    evaluation_io.write_kitti_poses(path, poses)
    # Independent reader: what the devkit and evo do (12 numbers a line, row-major 3x4).
    raw = np.loadtxt(path)
    assert raw.shape == (25, 12)
    np.testing.assert_allclose(raw.reshape(-1, 3, 4), poses[:, :3], rtol=1e-9, atol=1e-12)
    first = path.read_text().splitlines()[0].split(" ")
    assert len(first) == 12 and all("e" in x for x in first)
    back = evaluation_io.read_kitti_poses(path)
    assert back.shape == (25, 4, 4)
    np.testing.assert_allclose(back, poses, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(back[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (25, 1)))


def test_read_matches_loadtxt_of_handwritten_file(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text("1 0 0 1.5 0 1 0 -2 0 0 1 3e2\n\n0 -1 0 0 1 0 0 0 0 0 1 0\n")
    poses = evaluation_io.read_kitti_poses(path)
    want = np.loadtxt(path).reshape(-1, 3, 4)
    np.testing.assert_array_equal(poses[:, :3], want)
    assert poses[0, 2, 3] == 300.0


def test_write_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        evaluation_io.write_kitti_poses(tmp_path / "x.txt", np.zeros((3, 3, 4)))


@pytest.mark.parametrize(
    "bad_line, match",
    [
        ("1 0 0 0 0 1 0 0 0 0 1", "expected 12 numbers, got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 0 7", "expected 12 numbers, got 13"),
        ("1 0 0 0 0 1 0 abc 0 0 1 0", "'abc' is not a number"),
        ("1 0 0 nan 0 1 0 0 0 0 1 0", "non-finite"),
    ],
)
def test_malformed_file_error_names_file_and_line(tmp_path, bad_line, match):
    path = tmp_path / "bad.txt"
    good = "1 0 0 0 0 1 0 0 0 0 1 0"
    path.write_text(f"{good}\n{good}\n{bad_line}\n{good}\n")
    with pytest.raises(ValueError, match=match) as info:
        evaluation_io.read_kitti_poses(path)
    assert f"{path}:3:" in str(info.value)


def test_results_json_shape_and_markdown(tmp_path):
    results = {
        "sequences": {
            "05": {"t_rel": np.float32(2.5), "r_rel": 0.01, "n_segments": np.int64(40)},
            "07": {"t_rel": 3.5, "r_rel": float("nan"), "n_segments": 12},
        },
        "average": {"t_rel": 3.0, "r_rel": 0.01, "n_segments": 26},
    }
    json_path, md_path = evaluation_io.write_results(tmp_path / "eval", results)
    with open(json_path) as f:
        text = f.read()
    assert "NaN" not in text  # strict JSON
    data = json.loads(text)
    assert set(data) == {"sequences", "average"}
    assert set(data["sequences"]) == {"05", "07"}
    assert data["sequences"]["05"] == {"t_rel": 2.5, "r_rel": 0.01, "n_segments": 40}
    assert data["sequences"]["07"]["r_rel"] is None
    assert data["average"] == {"t_rel": 3.0, "r_rel": 0.01, "n_segments": 26}

    md = open(md_path).read().strip().splitlines()
    assert md[0] == "| sequence | t_rel | r_rel | n_segments |"
    assert md[1].startswith("|---|")
    assert md[2].startswith("| 05 | 2.5 | 0.01 | 40 |")
    assert md[3].startswith("| 07 | 3.5 | n/a | 12 |")
    assert md[4].startswith("| **average** | 3 |")
    assert len(md) == 5


def test_results_markdown_title_and_labels(tmp_path):
    results = {"sequences": {"a": {"t_rel": 1.0}}, "average": {"t_rel": 1.0}}
    _, md_path = evaluation_io.write_results(
        tmp_path, results, title="kitti - accurate", labels={"t_rel": "t_rel (%)"}
    )
    md = open(md_path).read().splitlines()
    assert md[0] == "# kitti - accurate"
    assert md[2] == "| sequence | t_rel (%) |"
    data = json.load(open(tmp_path / "results.json"))
    assert data == results


def test_results_average_computed_when_missing(tmp_path):
    results = {"sequences": {"a": {"err": 1.0}, "b": {"err": 2.0}, "c": {"err": math.inf}}}
    json_path, _ = evaluation_io.write_results(tmp_path, results)
    data = json.load(open(json_path))
    assert data["average"] == {"err": 1.5}
    assert data["sequences"]["c"] == {"err": None}


@pytest.mark.parametrize(
    "results",
    [{"seqs": {}}, {"sequences": {"a": 1.0}}, {"sequences": {"a": {"m": "x"}}}],
)
def test_results_bad_shape_raises(tmp_path, results):
    with pytest.raises(ValueError):
        evaluation_io.write_results(tmp_path, results)


def _assert_png(path):
    assert path.exists() and path.stat().st_size > 1000
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image[..., :3].std() > 0  # something was drawn


def test_plots_are_written(tmp_path):
    t = np.linspace(0, 2 * np.pi, 200)
    gt = np.broadcast_to(np.eye(4), (200, 4, 4)).copy()
    gt[:, 0, 3], gt[:, 1, 3] = 100 * np.cos(t), 50 * np.sin(t)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.05
    evaluation_io.plot_trajectory(tmp_path / "plots" / "traj.png", pred, gt, "seq 05")
    _assert_png(tmp_path / "plots" / "traj.png")

    per_length = {
        "IO-Net": {100.0: (5.0, 0.05), 200.0: (4.0, 0.04), 300.0: (3.5, 0.03)},
        "PI-Net": {"100": (3.0, 0.03), "200": (2.5, 0.02)},
    }
    evaluation_io.plot_segment_errors(tmp_path / "seg.png", per_length)
    _assert_png(tmp_path / "seg.png")
    with pytest.raises(ValueError, match="empty"):
        evaluation_io.plot_segment_errors(tmp_path / "none.png", {})


def _plotted(monkeypatch, *args, **kwargs):
    """The (N, 2) points and labels of the lines :func:`evaluation_io.plot_trajectory` draws."""
    figs = []
    monkeypatch.setattr(evaluation_io, "save_figure", lambda fig, path: figs.append(fig))
    evaluation_io.plot_trajectory("unused.png", *args, **kwargs)
    lines = figs[0].axes[0].get_lines()
    return {ln.get_label(): ln.get_xydata() for ln in lines}


def test_trajectory_plot_draws_the_prediction_as_the_ate_aligns_it(monkeypatch):
    rng = np.random.default_rng(4)
    n = 50
    pred = np.tile(np.eye(4), (n, 1, 1))
    pred[:, :3, 3] = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    r0 = Rotation.from_rotvec([0.1, -0.2, 1.3]).as_matrix()
    gt = pred.copy()  # the truth is the prediction moved rigidly: aligned, they coincide
    gt[:, :3, :3] = r0 @ pred[:, :3, :3]
    gt[:, :3, 3] = pred[:, :3, 3] @ r0.T + np.array([5.0, -2.0, 0.5])
    raw = _plotted(monkeypatch, pred, gt)
    np.testing.assert_allclose(raw["predicted"], pred[:, :2, 3])
    lines = _plotted(monkeypatch, pred, gt, align=True, ate=0.0)
    (label,) = [k for k in lines if k.startswith("predicted")]
    assert "aligned as for the ATE" in label and "ATE 0 m" in label
    np.testing.assert_allclose(lines[label], gt[:, :2, 3], atol=1e-9)
    np.testing.assert_allclose(lines["ground truth"], gt[:, :2, 3])


def test_results_markdown_defines_each_metric_under_the_table():
    from pidio_jax import evaluation

    results = {"sequences": {"a": {"disp_err": 12.0, "ate": 1.5}},
               "average": {"disp_err": 12.0, "ate": 1.5}}
    md = evaluation_io.format_results_markdown(results, labels=evaluation.METRIC_LABELS,
                                               definitions=evaluation.METRIC_DEFINITIONS)
    lines = md.splitlines()
    assert lines[0] == "| sequence | disp. err. (%) | ATE (m) |"
    assert "- disp. err. (%): displacement error: |predicted - true displacement| over " \
           "|true displacement|" in md
    assert any(ln.startswith("- ATE (m): absolute trajectory error") for ln in lines)
    assert not any(ln.startswith("- t_rel") for ln in lines)  # only the table's columns
    printed = evaluation.results_markdown({**results, "domain": "d", "mode": "raw"})
    assert "- disp. err. (%): displacement error" in printed


def test_evaluate_names_every_file_it_wrote():
    from pidio_jax import evaluation

    files = ["w/trajectories/a_pred.txt", "w/trajectories/a_pred.tum", "w/plots/trajectory_a.png",
             "w/results.json", "w/results.md"]
    text = evaluation.files_written({"files": files})
    assert text.splitlines() == [
        "wrote 2 trajectory files (KITTI .txt, TUM .tum) in w/trajectories: a_pred.txt, "
        "a_pred.tum", "wrote w/plots/trajectory_a.png", "wrote w/results.json",
        "wrote w/results.md"]
    assert evaluation.files_written({"files": []}) == ""


def test_format_stat_values_mean_and_sample_std():
    """One value, an integer, none, mean ± sample std (ddof 1, by hand: values 1, 2, 4 have
    mean 7/3 and std sqrt(7/3)), and equal values up to float rounding as ``± 0``."""
    assert evaluation_io.format_stat(None) == "n/a"
    assert evaluation_io.format_stat([None, float("nan")]) == "n/a"
    assert evaluation_io.format_stat(7) == "7"
    assert evaluation_io.format_stat(1.23456, digits=3) == "1.23"
    assert evaluation_io.format_stat([1.0, 2.0, 4.0], digits=3) == "2.33 ± 1.5"
    assert evaluation_io.format_stat([897.0, 897.0 + 1e-13, 897.0]) == "897 ± 0"
    assert evaluation_io.format_stat([897.0, 897.001, 897.0]) == "897 ± 0.00058"
