"""The filter where a user meets it: the ``filter`` config block, ``Predictor.filter`` and
``python -m experiments.predict --filter`` on a CSV + TUM recording and on a ROS 1 bag, on the
session's tiny trained PI-Net (``tests/trained.py``; each command a process of its own,
:func:`helpers.run_mains`) and a tiny untrained model with the covariance head, written without
training (:func:`helpers.write_workdir`, a fixed Σ stored by hand).

The references are computed here, independently of the code under test: the IMU-alone row from
:func:`pidio_jax.filter.run_filter` without measurements and :func:`pidio_jax.metrics.ate`, the
σ file from the filter's covariances, the head's Σ from the network's own log σ."""

import dataclasses
import os

import jax
import numpy as np
import pytest
from helpers import run_mains, tiny_config, tiny_train_config, write_workdir
from recording_fixtures import write_seq

from pidio_jax import data, fileio, metrics, schema, uncertainty
from pidio_jax import filter as flt
from pidio_jax.data.inputs import read_input
from pidio_jax.errors import ConfigError
from pidio_jax.predictor import FILTER_ROWS, filter_comparison, load_predictor

SIGMA_COLUMNS = 19  # time, 3 + 3 pose sigmas, 3 + 3 biases, 3 + 3 bias sigmas


# ------------------------------------------------------------------------- the config block


def test_the_schema_names_the_filter_s_presets_and_fields():
    assert schema.FILTER_PRESETS == tuple(flt.PRESETS)
    assert tuple(n for n, _ in schema.FILTER_FIELDS) == \
        tuple(f.name for f in dataclasses.fields(flt.FilterParams))


def test_the_filter_block_is_validated_and_old_configs_get_its_defaults():
    c = tiny_config()
    schema.validate(c)
    assert flt.check_filter_config(c.filter) == flt.filter_params("mems")
    c.filter.preset = "handheld"
    c.filter.acc_bias_rw = 1e-4
    schema.validate(c)
    assert flt.check_filter_config(c.filter) == flt.filter_params("handheld", acc_bias_rw=1e-4)
    for field, value in (("preset", "tactical"), ("acc_bias_rw", -1.0),
                         ("init_vel_sigma", 0.0), ("gyro_noise_density", float("nan"))):
        bad = tiny_config()
        bad.filter[field] = value
        with pytest.raises(ConfigError, match=f"filter.{field}="):
            schema.validate(bad)
    old = tiny_config().to_dict()
    del old["filter"]
    up = schema.upgrade(old)
    assert up["filter"] == {"preset": "mems", **dict.fromkeys(
        (f.name for f in dataclasses.fields(flt.FilterParams)), None)}
    assert "filter" not in old  # the saved dict is not modified


# ---------------------------------------------------------------------- predict --filter


@pytest.fixture(scope="module")
def predicted(trained_accurate, data_cache, tmp_path_factory):
    """predict --filter on the first test sequence as a CSV + TUM recording and as a ROS 1 bag
    (two commands started together): (workdir, seq, base, {kind: (rc, stdout, stderr)})."""
    workdir, _ = trained_accurate
    seq = data.load_splits(tiny_train_config(cache_dir=data_cache).data)["test"][0]
    base = tmp_path_factory.mktemp("filter_predict")
    inputs = {"csv": write_seq("csv_tum", base / "rec", seq),
              "bag": write_seq("ros1", base / "rec_ros1", seq)}
    # the filter's programs compiled here first (the tests compare with them): the commands
    # find them in the session's persistent compilation cache instead of each compiling them
    (part,) = read_input(inputs["csv"], "auto", 0.2, None)
    filter_comparison(load_predictor(workdir), part.t, part.gyro, part.acc, part.rot, part.pos,
                      driving=part.driving)
    cases = {k: ("experiments.predict", f"--workdir={workdir}", f"--input={v}",
                 f"--out={base / (k + '.tum')}", "--filter") for k, v in inputs.items()}
    out = run_mains(cases, base / "logs", env=dict(os.environ, JAX_PLATFORMS="cpu"),
                    timeout=900)
    return workdir, seq, base, inputs, out


def _table(stdout: str) -> dict[str, list[str]]:
    """{row name: cells} of the printed markdown table."""
    rows = {}
    for line in stdout.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and cells[0] in FILTER_ROWS:
            rows[cells[0]] = cells[1:]
    return rows


def _imu_alone_reference(part, chunk, window):
    """ATE (m) of the IMU alone, :func:`flt.run_filter` without measurements, float64, from the
    first true pose, on the samples of the part's whole windows, with the mems preset."""
    n = (part.t.size - 1) // window * window
    with jax.enable_x64(True):
        out = flt.run_filter(part.gyro[:n], part.acc[:n], np.diff(part.t)[:n], None, None,
                             flt.filter_params("mems"), chunk=chunk, method="accurate",
                             truth_rot=part.rot[0], truth_pos=part.pos[0])
        rot, pos = np.asarray(out.rot), np.asarray(out.pos)
    idx = np.arange(rot.shape[0]) * chunk
    est = np.tile(np.eye(4), (idx.size, 1, 1))
    est[:, :3, :3], est[:, :3, 3] = rot, pos
    gt = np.tile(np.eye(4), (idx.size, 1, 1))
    gt[:, :3, :3], gt[:, :3, 3] = part.rot[idx], part.pos[idx]
    return metrics.ate(est, gt), est


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["csv", "bag"])
def test_predict_filter_writes_both_files_and_the_table(predicted, kind):
    workdir, seq, base, inputs, out = predicted
    rc, so, se = out[kind]
    assert rc == 0, se[-3000:]
    predictor = load_predictor(workdir)
    (part,) = read_input(inputs[kind], "auto", 0.2, None)
    windows = (part.t.size - 1) // predictor.window
    poses = windows * predictor.steps + 1
    traj = np.loadtxt(base / f"{kind}.tum", comments="#", ndmin=2)
    assert traj.shape == (poses, 8)
    sig_path = base / f"{kind}_sigma.txt"
    mark, header = sig_path.read_text().splitlines()[:2]
    assert mark == f'# pidio_jax predict sigma v1 --out="{kind}.tum"'
    assert header.startswith("# timestamp(s) sigma_rot_x(rad)") and len(header.split()) == 20
    sig = np.loadtxt(sig_path, comments="#", ndmin=2)
    assert sig.shape == (poses, SIGMA_COLUMNS)
    np.testing.assert_allclose(sig[:, 0], traj[:, 0], atol=1e-9)
    table = _table(so)
    assert list(table) == list(FILTER_ROWS), so
    # the IMU-alone row is the filter without updates, computed here independently
    ate, est = _imu_alone_reference(part, predictor.chunk, predictor.window)
    assert float(table["IMU alone"][0]) == pytest.approx(ate, abs=6e-4)
    res, rows = filter_comparison(predictor, part.t, part.gyro, part.acc, part.rot, part.pos)
    assert rows["IMU alone"]["ate"] == pytest.approx(ate, rel=1e-6, abs=1e-9)
    # standing still: the first true pose held
    idx = np.arange(poses) * predictor.chunk
    gt = np.tile(np.eye(4), (poses, 1, 1))
    gt[:, :3, :3], gt[:, :3, 3] = part.rot[idx], part.pos[idx]
    still = metrics.ate(np.broadcast_to(gt[0], gt.shape), gt)
    assert float(table["standing still"][0]) == pytest.approx(still, abs=6e-4)
    # the written trajectory is the filter's and the σ file the square roots of its
    # covariance's diagonal blocks
    np.testing.assert_allclose(traj[:, 1:4], res.poses[:, :3, 3], atol=1e-6)
    std = np.sqrt(np.stack([np.diag(c) for c in res.cov]))
    np.testing.assert_allclose(sig[:, 1:4], std[:, 0:3], rtol=1e-6)
    np.testing.assert_allclose(sig[:, 4:7], std[:, 6:9], rtol=1e-6)
    np.testing.assert_allclose(sig[:, 7:10], res.gyro_bias, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(sig[:, 10:13], res.acc_bias, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(sig[:, 13:16], std[:, 9:12], rtol=1e-6)
    np.testing.assert_allclose(sig[:, 16:19], std[:, 12:15], rtol=1e-6)
    assert res.init == "truth" and res.sigma_source == "fixed"


# --------------------------------------------------------------------- the head's Σ


@pytest.fixture(scope="module")
def head_workdir(tmp_path_factory, data_cache):
    """A tiny untrained PI-Net with the covariance head, written without training (one
    checkpoint, step 4), with a fixed Σ of 1e-4 I stored for that step (what training
    stores), so the test can tell the head's Σ from it."""
    c = tiny_config(cache_dir=data_cache)
    c.model.uncertainty = "diagonal"
    workdir = str(tmp_path_factory.mktemp("head") / "wd")
    write_workdir(workdir, c, [(4, 1.0)])
    fileio.write_json(os.path.join(workdir, uncertainty.FIXED_SIGMA_FILE),
                      {"steps": {"4": {"sigma": (1e-4 * np.eye(6)).tolist()}}})
    return workdir, data.load_splits(c.data)["test"][0]


@pytest.mark.slow
def test_predictor_filter_uses_the_head_s_sigma(head_workdir):
    workdir, seq = head_workdir
    p = load_predictor(workdir)
    n = (seq.t.size - 1) // p.window
    res = p.filter(seq.t, seq.gyro, seq.acc, truth_rot=seq.rot[0], truth_pos=seq.pos[0])
    assert res.sigma_source == "head"
    # the head's log σ of each window, straight from the network
    f = p.function(log_sigma=True)
    idx = np.arange(n)[:, None] * p.window + np.arange(p.window)[None]
    dt = np.diff(seq.t).astype(np.float32)
    xi, log_sigma = (np.asarray(x, np.float64).reshape(-1, 6) for x in f(
        seq.gyro.astype(np.float32)[idx], seq.acc.astype(np.float32)[idx], dt[idx]))
    cov = np.zeros((log_sigma.shape[0], 6, 6))
    cov[:, np.arange(6), np.arange(6)] = np.exp(2 * log_sigma)
    np.testing.assert_allclose(res.step_cov, cov, rtol=1e-4)
    m = n * p.window
    with jax.enable_x64(True):
        ref = flt.run_filter(seq.gyro[:m], seq.acc[:m], np.diff(seq.t)[:m], xi, cov,
                             flt.filter_params("mems"), chunk=p.chunk, method="accurate",
                             truth_rot=seq.rot[0], truth_pos=seq.pos[0])
        ref_pos = np.asarray(ref.pos)
    np.testing.assert_allclose(res.poses[:, :3, 3], ref_pos, atol=1e-4)
    fixed = p.step_sigma()[0]
    assert not np.allclose(cov, fixed, rtol=0.1)  # the two Σ differ, so the test can tell
