"""A trained model's entry points on a workdir written without training (fast tier): which
checkpoint ``best`` and ``latest`` load, the start pose of a trajectory, the warning for a
recording unlike the training data, and ``experiments.predict`` / ``experiments.export`` run
as a user runs them.

The workdir holds an IO-Net of a tiny config and three checkpoints written with the project's
checkpoint writer (:func:`helpers.write_workdir`): step 8 (val loss 1, the best) and step 12
(val loss 3, the latest), each with other weights; its normalisation is the
per-channel mean and spread of a driving-like recording, computed here with numpy.
"""

import os
import subprocess
import sys
import warnings

import jax
import numpy as np
import pytest
from flax import nnx
from helpers import tiny_model_config, tiny_predictor, write_workdir

from pidio_jax import checkpoint as ckpt
from pidio_jax import lie
from pidio_jax.data.plain_csv import write_plain_csv
from pidio_jax.errors import WorkdirError
from pidio_jax.predictor import (
    INPUT_MEAN_LIMIT,
    INPUT_SPREAD_LIMIT,
    InputMismatchWarning,
    input_channels,
    load_exported,
    load_predictor,
)
from pidio_jax.preintegration import pi_features

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: (step, validation loss) of the workdir's checkpoints: the best is not the latest.
STEPS = ((8, 1.0), (12, 3.0))
BEST, LATEST = 8, 12


def driving_like(seed, seconds=12.0, t0=0.0):
    """A car-like 100 Hz recording: slow yaw, gentle forward and lateral accelerations,
    gravity on z. Returns t (M,) s, gyro (M, 3) rad/s, acc (M, 3) m/s^2."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(int(seconds * 100) + 1) / 100.0
    ph = rng.uniform(0, 2 * np.pi, 3)
    gyro = rng.normal(0, 0.005, (t.size, 3))
    gyro[:, 2] += 0.1 * np.sin(2 * np.pi * 0.05 * t + ph[0])
    acc = rng.normal(0, 0.05, (t.size, 3))
    acc[:, 0] += 0.5 * np.sin(2 * np.pi * 0.1 * t + ph[1])
    acc[:, 1] += 0.3 * np.sin(2 * np.pi * 0.05 * t + ph[2])
    acc[:, 2] += 9.81
    return t, gyro, acc


def handheld_like(seed, seconds=12.0):
    """A phone carried while walking, 100 Hz: fast rotation on every axis, the phone tilted
    (gravity shared by y and z), the steps' bounce on every axis."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 100) + 1) / 100.0
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    step = 2 * np.pi * 1.8 * t[:, None]
    gyro = 0.8 * np.sin(step + ph[0]) + rng.normal(0, 0.1, (t.size, 3))
    acc = (np.array([0.0, 9.81 * np.sin(1.0), 9.81 * np.cos(1.0)]) + 2.0 * np.sin(step + ph[1])
           + rng.normal(0, 0.3, (t.size, 3)))
    return t, gyro, acc


def window_samples(t, x, window):
    """The rows of ``x`` (M, C) inside the recording's whole windows (the first W * N)."""
    return x[: (t.size - 1) // window * window]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """(workdir, config, {step: params}); the normalisation of :func:`driving_like` seed 0."""
    path = str(tmp_path_factory.mktemp("model"))
    config = tiny_model_config("raw")
    t, gyro, acc = driving_like(0, seconds=60.0)
    x = np.concatenate([gyro, acc], 1)
    norm = {"input_mean": x.mean(0), "input_std": x.std(0),
            "output_mean": np.array([0.5, 0, 0, 0, 0, 0.001]),
            "output_std": np.array([0.2, 0.02, 0.01, 0.001, 0.001, 0.01])}
    params = write_workdir(path, config, STEPS, norm)
    return path, config, params, norm


@pytest.fixture(scope="module")
def predictor(workdir):
    return load_predictor(workdir[0])


def _params(model):
    return jax.tree.map(np.asarray, nnx.to_pure_dict(nnx.state(model, nnx.Param)))


def _assert_same_params(got, want):
    flat_got = jax.tree_util.tree_leaves_with_path(got)
    flat_want = dict(jax.tree_util.tree_leaves_with_path(want))
    assert len(flat_got) == len(flat_want)
    for path, x in flat_got:
        np.testing.assert_array_equal(x, flat_want[path], err_msg=jax.tree_util.keystr(path))


# ----------------------------------------------------------------------- which checkpoint


def test_best_and_latest_load_their_own_steps(workdir):
    path, _, params, norm = workdir
    # the steps' weights differ, so equal parameters identify the step
    assert not np.array_equal(params[BEST]["out"]["kernel"], params[LATEST]["out"]["kernel"])
    for which, step in (("best", BEST), ("latest", LATEST), (BEST, BEST), (LATEST, LATEST)):
        model, info = ckpt.load_model(path, which=which)
        assert info["step"] == step, which
        _assert_same_params(_params(model), params[step])
        np.testing.assert_allclose(np.asarray(model.input_mean[...]), norm["input_mean"],
                                   rtol=1e-6)
    assert load_predictor(path).info["step"] == BEST
    assert load_predictor(path, "latest").info["step"] == LATEST


@pytest.mark.slow  # restores a checkpoint
def test_loading_prints_no_orbax_metadata_warning(workdir, caplog):
    caplog.set_level("DEBUG")
    load_predictor(workdir[0], "latest")
    assert not [r for r in caplog.records if "Metadata file" in r.getMessage()]


@pytest.mark.slow  # writes two workdirs
def test_a_reproduce_folder_names_its_model_workdirs(tmp_path, workdir):
    for name in ("raw_seed0", "accurate_seed0"):  # as experiments.reproduce lays them out
        write_workdir(str(tmp_path / name), workdir[1], STEPS[:1])
    (tmp_path / "results.md").write_text("table\n")
    with pytest.raises(WorkdirError) as e:
        load_predictor(str(tmp_path))
    assert str(e.value) == (f"{tmp_path} is not a model workdir but holds 2 of them: "
                            f"accurate_seed0, raw_seed0; give one of them, e.g. "
                            f"{tmp_path / 'accurate_seed0'}")


# -------------------------------------------------------------------------- the start pose


@pytest.mark.slow  # compiles the model
def test_a_start_pose_multiplies_the_identity_start_trajectory_on_the_left(predictor):
    t, gyro, acc = driving_like(1, seconds=3.0, t0=7.0)
    start = np.eye(4)
    start[:3, :3] = np.asarray(lie.so3_exp(np.array([0.3, -0.5, 1.1])), np.float64)
    start[:3, 3] = [10.0, -4.0, 2.5]
    times, poses = predictor.trajectory(t, gyro, acc)
    moved_times, moved = predictor.trajectory(t, gyro, acc, initial_pose=start)
    np.testing.assert_array_equal(moved_times, times)
    assert poses.shape == ((t.size - 1) // 40 * 4 + 1, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=0)
    # the chained steps are not pure translations, so start @ P != P @ start
    assert np.abs(poses[-1][:3, :3] - np.eye(3)).max() > 1e-4
    for k in range(poses.shape[0]):
        want = np.zeros((4, 4))
        for i in range(4):
            for j in range(4):
                want[i, j] = sum(start[i, m] * poses[k][m, j] for m in range(4))
        np.testing.assert_allclose(moved[k], want, rtol=0, atol=1e-12)
    assert np.abs(moved[-1] - poses[-1] @ start).max() > 1e-3
    stream = predictor.stream(initial_pose=start)
    for i in range(0, t.size, 37):
        stream.push(t[i : i + 37], gyro[i : i + 37], acc[i : i + 37])
    np.testing.assert_array_equal(stream.poses, moved)


# ------------------------------------------------------------------ unlike the training data


def _expected_failures(t, gyro, acc, norm, window=40):
    """The channels over the limits, worst first, and their (mean, spread) in training units,
    with plain numpy over the samples of the recording's whole windows."""
    x = window_samples(t, np.concatenate([gyro, acc], 1), window)
    z = (x.mean(0) - norm["input_mean"]) / norm["input_std"]
    r = x.std(0) / norm["input_std"]
    excess = np.maximum(np.abs(z) / 4.0, np.maximum(r, 1 / r) / 4.0)
    order = [int(c) for c in np.argsort(-excess) if excess[c] > 1]
    return order, z, r


@pytest.mark.slow  # compiles the model
def test_a_driving_model_warns_once_for_a_handheld_recording(predictor, workdir):
    norm = workdir[3]
    assert (INPUT_MEAN_LIMIT, INPUT_SPREAD_LIMIT) == (4.0, 4.0)
    t, gyro, acc = driving_like(2, seconds=12.0, t0=3.0)
    assert _expected_failures(t, gyro, acc, norm)[0] == []  # numpy: within the limits
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        predictor.trajectory(t, gyro, acc)
    assert [w for w in caught if issubclass(w.category, InputMismatchWarning)] == []
    assert predictor.input_mismatch((t, gyro, acc)) is None

    t, gyro, acc = handheld_like(3)
    bad, z, r = _expected_failures(t, gyro, acc, norm)
    assert len(bad) >= 4 and {0, 1, 2} <= set(bad)  # every gyro axis spins far faster
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        predictor.trajectory(t, gyro, acc)
    mismatch = [w for w in caught if issubclass(w.category, InputMismatchWarning)]
    assert len(mismatch) == 1
    msg = str(mismatch[0].message)
    names = input_channels("raw")
    assert msg.startswith("the recording is unlike the data the model was trained on: "
                          f"{names[bad[0]]} mean {z[bad[0]]:+.1f} training spreads from the "
                          f"training mean, spread {r[bad[0]]:.2g} x the training spread; ")
    for c in bad[:3]:
        assert names[c] in msg
    for c in set(range(6)) - set(bad[:3]):
        assert names[c] not in msg
    more = len(bad) - 3
    assert f"(and {more} more channel{'s' if more > 1 else ''})" in msg
    # the parts of one recording pool into one verdict
    assert predictor.input_mismatch((t[:600], gyro[:600], acc[:600]),
                                    (t[600:], gyro[600:], acc[600:])) is not None


@pytest.mark.slow  # compiles pi_features
def test_a_pi_net_compares_its_pi_features():
    """A PI-Net's normalisation is of PI features: a driving-like recording against the PI
    features of another one passes, a handheld-like one fails."""
    p = tiny_predictor("accurate", seed=1)  # window 40, chunk 4

    def features(t, gyro, acc):
        w = (t.size - 1) // 40
        g, a, d = (np.asarray(x[: w * 40], np.float32).reshape(w, 40, -1)
                   for x in (gyro, acc, np.diff(t)[:, None]))
        return np.asarray(pi_features(g, a, d[..., 0], chunk=4, method="accurate")).reshape(-1, 9)

    x = features(*driving_like(0, seconds=60.0))
    p.model.set_normalization(x.mean(0), x.std(0), np.zeros(6), np.ones(6))
    assert p.input_mismatch(driving_like(4, seconds=12.0)) is None
    msg = p.input_mismatch(handheld_like(5))
    assert msg is not None and "PI Log(dR)" in msg


# ----------------------------------------------------------------- the command-line mains


def _run(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow  # runs experiments.predict
def test_predict_writes_the_trajectory_and_warns_once_for_a_handheld_recording(
        tmp_path, workdir, predictor):
    path = workdir[0]
    t, gyro, acc = handheld_like(6, seconds=6.0)
    write_plain_csv(tmp_path / "phone.csv", t, gyro, acc)
    res = _run("experiments.predict", f"--workdir={path}", f"--input={tmp_path / 'phone.csv'}",
               f"--out={tmp_path / 'phone_pred.tum'}")
    assert res.returncode == 0, res.stderr[-3000:]
    warns = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warns) == 1 and warns[0].startswith(
        f"warning: {tmp_path / 'phone.csv'}: the recording is unlike the data the model was "
        "trained on: ")
    rows = np.loadtxt(tmp_path / "phone_pred.tum")
    w = (t.size - 1) // 40
    assert rows.shape == (w * 4 + 1, 8)
    np.testing.assert_allclose(rows[:, 0], t[np.arange(w * 4 + 1) * 10], atol=1e-6)
    np.testing.assert_allclose(rows[0, 1:], [0, 0, 0, 0, 0, 0, 1], atol=1e-9)  # no truth
    _, poses = predictor.trajectory(t, gyro, acc, check_inputs=False)
    np.testing.assert_allclose(rows[:, 1:4], poses[:, :3, 3], atol=1e-5)
    assert "-> " + str(tmp_path / "phone_pred.tum") in res.stdout


@pytest.mark.slow  # runs experiments.predict
def test_predict_on_a_reproduce_folder_names_the_model_workdirs(tmp_path, workdir):
    for name in ("forster_seed0", "raw_seed0"):
        write_workdir(str(tmp_path / "repro" / name), workdir[1], STEPS[:1])
    t, gyro, acc = driving_like(7, seconds=1.0)
    write_plain_csv(tmp_path / "drive.csv", t, gyro, acc)
    res = _run("experiments.predict", f"--workdir={tmp_path / 'repro'}",
               f"--input={tmp_path / 'drive.csv'}", f"--out={tmp_path / 'drive_pred.tum'}")
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'repro'} is not a model workdir but holds 2 of them: "
        f"forster_seed0, raw_seed0; give one of them, e.g. {tmp_path / 'repro' / 'forster_seed0'}"]
    assert not (tmp_path / "drive_pred.tum").exists()


@pytest.mark.slow  # runs experiments.export
def test_export_writes_a_file_that_gives_the_predictors_increments(tmp_path, workdir,
                                                                  predictor):
    out = tmp_path / "model.jaxexport"
    res = _run("experiments.export", f"--workdir={workdir[0]}", f"--out={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert sorted(os.listdir(tmp_path)) == ["model.jaxexport"]
    exported = load_exported(out)  # the size and digest of its header checked
    rng = np.random.default_rng(8)
    gyro = rng.normal(0, 0.1, (3, 40, 3)).astype(np.float32)
    acc = (rng.normal(0, 0.5, (3, 40, 3)) + [0, 0, 9.81]).astype(np.float32)
    dt = np.full((3, 40), 0.01, np.float32)
    want = predictor.increments(gyro, acc, dt)  # the best checkpoint's, the default
    assert np.abs(want).max() > 1e-3  # not a trivially small output
    np.testing.assert_allclose(np.asarray(exported.call(gyro, acc, dt)), want, rtol=0,
                               atol=1e-5)
