"""experiments.evaluate / pidio_jax.evaluation: the files it writes, and metric values checked
against predictors with known errors on sequences long enough for every KITTI segment."""

import json
import os

import numpy as np
import pytest
from helpers import tiny_config
from trained import copy_workdir

from experiments.configs import synthetic_driving, synthetic_handheld
from pidio_jax import checkpoint as ckpt
from pidio_jax import evaluation, evaluation_io, metrics, training


def test_evaluate_writes_all_files(tmp_path, data_cache, trained_accurate):
    """On a copy of the shared tiny PI-Net workdir: every file evaluate names exists, the
    written prediction of drive_07 is the best checkpoint's own (recomputed here from the
    model's steps), and the fixed Σ is stored."""
    workdir = copy_workdir(trained_accurate[0], tmp_path / "run")
    cfg = tiny_config("accurate", cache_dir=data_cache)
    results = evaluation.evaluate(workdir)
    names = ["drive_05", "drive_07", "drive_10"]
    assert sorted(results["sequences"]) == names
    for n in names:
        for kind in ("pred", "gt"):
            path = os.path.join(workdir, "trajectories", f"{n}_{kind}.txt")
            rows = [line.split() for line in open(path)]
            assert rows and all(len(r) == 12 for r in rows)
            tum = [line.split() for line in open(path[:-len(".txt")] + ".tum")]
            assert len(tum) == len(rows) and all(len(r) == 8 for r in tum)
        assert os.path.getsize(os.path.join(workdir, "plots", f"trajectory_{n}.png")) > 0
    assert os.path.getsize(os.path.join(workdir, "plots", "segment_errors.png")) > 0
    loaded = json.load(open(os.path.join(workdir, "results.json")))
    assert set(loaded) >= {"sequences", "average"}
    assert set(loaded["average"]) == {"t_rel", "r_rel", "ate", "rte_60s", "rte_100m"}
    meta = json.load(open(os.path.join(workdir, evaluation.META_FILE)))
    assert meta["domain"] == "synthetic_driving" and meta["checkpoint"] == "best"
    md = open(os.path.join(workdir, "results.md")).read()
    assert "average" in md and "drive_07" in md
    for f in results["files"]:
        assert os.path.exists(f), f
    # the written prediction is the model's: recompute drive_07's from the checkpoint
    from pidio_jax import data, lie, workdir

    workdir_path = str(tmp_path / "run")
    model, _ = ckpt.load_model(workdir_path)
    seq = next(s for s in data.load_splits(cfg.data)["test"] if s.name == "drive_07")
    w = data.make_windows([seq], window=200, chunk=10, stride=200, cache_dir=None)
    rel = np.asarray(lie.se3_exp(model(w.inputs("accurate"), deterministic=True)), np.float64)
    mine = metrics.chain_relative_poses(rel.reshape(-1, 4, 4))
    written = evaluation_io.read_kitti_poses(
        os.path.join(workdir_path, "trajectories", "drive_07_pred.txt"))
    gt = evaluation_io.read_kitti_poses(
        os.path.join(workdir_path, "trajectories", "drive_07_gt.txt"))
    np.testing.assert_allclose(written[:, :3, 3], mine[:, :3, 3], atol=1e-4)
    assert np.abs(written[:, :3, 3] - gt[:, :3, 3]).max() > 0.1  # not the ground truth
    _check_fixed_sigma(workdir_path, cfg, model, results)


def _check_fixed_sigma(workdir, cfg, model, results):
    """A model without the head: its fixed Σ is the second moment of its validation residuals
    (recomputed here from the model's own outputs), stored by training and scored by
    evaluate; an older workdir without the file gets it computed on first use."""
    from pidio_jax import data, lie
    from pidio_jax import uncertainty as unc

    arrays = data.training_arrays(cfg)
    val, idx = arrays["val"], arrays["val_index"]
    xi = model(val.inputs(cfg.mode, index=idx), deterministic=True)
    label = val.per_window("label_se3", idx)
    phi = np.asarray(lie.se3_log(lie.se3_inverse(label) @ lie.se3_exp(xi)),
                     np.float64).reshape(-1, 6)
    want = np.einsum("ni,nj->ij", phi, phi) / len(phi)
    step = results["step"]
    stored = unc.stored_sigma(workdir, step)
    np.testing.assert_allclose(stored, want, rtol=1e-3, atol=1e-9)
    assert abs(metrics.nees(phi, stored).mean() - 6.0) < 1e-3  # calibrated on validation
    report = results["uncertainty"]
    assert report["source"] == "fixed" and report["step"] == step
    loaded = json.load(open(os.path.join(workdir, "results.json")))["uncertainty"]
    assert loaded["nees"] == report["nees"] > 0 and set(loaded["coverage"]) == set(
        unc.COMPONENTS)
    assert os.path.getsize(os.path.join(workdir, "plots", "calibration.png")) > 0
    os.remove(os.path.join(workdir, unc.FIXED_SIGMA_FILE))  # a workdir trained before it
    again = evaluation.evaluate(workdir)
    np.testing.assert_allclose(unc.stored_sigma(workdir, step), stored, rtol=1e-6)
    assert again["uncertainty"]["nees"] == pytest.approx(report["nees"], rel=1e-6)


def _scaled(scale):
    """A predictor returning the true relative poses with translations scaled by ``scale``:
    the chained trajectory is the true one scaled about its start, so every KITTI segment's
    translation error is (scale - 1) x its straight-line displacement <= its path length."""

    def predict(w):
        rel = np.array(w.per_window("label_se3"), np.float64)
        rel[..., :3, 3] *= scale
        return rel

    return predict


@pytest.fixture(scope="module")
def driving_config(data_cache):
    c = synthetic_driving.get_config("accurate")
    c.data.size = "full"  # KITTI-length test drives: every 100-800 m segment length fits
    c.data.cache_dir = data_cache
    return c


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.0, 1.01])
def test_driving_metrics_of_known_predictors(driving_config, tmp_path, scale):
    out = str(tmp_path)
    res = evaluation.evaluate_predictor(_scaled(scale), driving_config, out)
    assert sorted(res["sequences"]) == ["drive_05", "drive_07", "drive_10"]
    lengths = []
    for name, values in res["sequences"].items():
        assert np.isfinite(values["t_rel"]) and np.isfinite(values["r_rel"]), name
        pred = evaluation_io.read_kitti_poses(os.path.join(out, "trajectories", f"{name}_pred.txt"))
        gt = evaluation_io.read_kitti_poses(os.path.join(out, "trajectories", f"{name}_gt.txt"))
        ref = metrics.kitti_relative_error(pred, gt)
        lengths.append(len(ref["per_length"]))
        # the files hold 10 significant digits; arccos near 1 makes r_rel sensitive to them
        np.testing.assert_allclose(values["t_rel"], ref["t_rel"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(values["r_rel"], ref["r_rel"], rtol=1e-4, atol=1e-5)
        # ATE / RTE of the (world-frame) TUM files equal those of the KITTI files
        t, pred_w = evaluation_io.read_tum(os.path.join(out, "trajectories", f"{name}_pred.tum"))
        _, gt_w = evaluation_io.read_tum(os.path.join(out, "trajectories", f"{name}_gt.tum"))
        np.testing.assert_allclose(values["ate"], metrics.ate(pred_w, gt_w), atol=1e-5)
        np.testing.assert_allclose(values["rte_60s"], metrics.rte_time(pred_w, gt_w, t),
                                   atol=1e-5)
        if scale == 1.0:
            assert values["t_rel"] < 1e-4 and values["r_rel"] < 1e-6
            assert values["ate"] < 1e-4 and values["rte_100m"] < 1e-4
        else:  # 1 % of the displacement, which is at most (and on roads nearly) the path length
            assert 0.6 < values["t_rel"] <= 1.0 + 1e-6 and values["r_rel"] < 1e-6
    assert max(lengths) == 8  # a drive with all of 100, 200, ..., 800 m
    saved = json.load(open(os.path.join(out, "results.json")))
    np.testing.assert_allclose(saved["average"]["t_rel"], res["average"]["t_rel"], rtol=1e-12)


@pytest.fixture(scope="module")
def handheld_config(data_cache):
    c = synthetic_handheld.get_config("accurate")
    c.data.size = "small"
    c.data.cache_dir = data_cache
    return c


@pytest.mark.parametrize("scale", [1.0, 1.01])
def test_handheld_metrics_of_known_predictors(handheld_config, tmp_path, scale):
    res = evaluation.evaluate_predictor(_scaled(scale), handheld_config, str(tmp_path))
    assert len(res["sequences"]) == 7
    err = np.array([v["disp_err"] for v in res["sequences"].values()])
    # each window's displacement is scaled by exactly `scale`: error (scale - 1) x 100 %
    np.testing.assert_allclose(err, 100 * (scale - 1), atol=1e-4)


@pytest.mark.slow  # trains a tiny model with the head, evaluates it
def test_a_model_with_the_head_reports_its_calibration(tmp_path, data_cache):
    """The quick run's check in small: model.uncertainty=diagonal, loss=nll; evaluate writes
    the NEES and coverage of the predicted Σ (recomputed here from the model's outputs) to
    results.json, results.md and the printed table, and the calibration figure."""
    from helpers import handheld_config

    from pidio_jax import data, lie
    from pidio_jax import uncertainty as unc

    cfg = handheld_config(cache_dir=data_cache)
    cfg.model.uncertainty, cfg.loss, cfg.nll_warmup_epochs = "diagonal", "nll", 1
    workdir = str(tmp_path / "head")
    training.train_and_evaluate(cfg, workdir)
    results = evaluation.evaluate(workdir)
    report = results["uncertainty"]
    assert report["source"] == "head"
    model, _ = ckpt.load_model(workdir)
    nees, n, inside = [], 0, np.zeros((3, 6))
    for seq in data.load_splits(cfg.data)["test"]:
        w = data.make_windows([seq], window=cfg.data.window, chunk=cfg.data.chunk,
                              stride=cfg.data.window, cache_dir=None)
        if not len(w):
            continue
        xi, log_sigma = model(w.inputs(cfg.mode), deterministic=True, log_sigma=True)
        label = w.per_window("label_se3")
        phi = np.asarray(lie.se3_log(lie.se3_inverse(label) @ lie.se3_exp(xi)),
                         np.float64).reshape(-1, 6)
        sigma = np.exp(np.asarray(log_sigma, np.float64)).reshape(-1, 6)
        nees.append(np.sum((phi / sigma) ** 2, axis=1))
        inside += [(np.abs(phi) <= k * sigma).sum(0) for k in (1, 2, 3)]
        n += len(phi)
    assert report["steps"] == n
    assert report["nees"] == pytest.approx(np.concatenate(nees).mean(), rel=1e-3)
    got = np.asarray([report["coverage"][c] for c in unc.COMPONENTS]).T
    assert np.abs(got - inside / n).max() <= 2.0 / n  # a residual or two on a level's edge
    loaded = json.load(open(os.path.join(workdir, "results.json")))
    assert set(loaded) >= {"sequences", "average", "uncertainty"}
    assert loaded["uncertainty"]["expected"] == pytest.approx([0.6827, 0.9545, 0.9973],
                                                              abs=1e-4)
    for text in (evaluation.results_markdown(results),
                 open(os.path.join(workdir, "results.md")).read()):
        assert "## Uncertainty" in text and "Mean NEES" in text and "rho_x" in text
    with open(os.path.join(workdir, "plots", "calibration.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
