"""python -m experiments.predict / experiments.export as a user runs them (subprocesses), on a
tiny model trained once for the session (``tests/trained.py``): plain CSVs (with and without
header), an OxIOD pair with truth (ATE / RTE printed, the TUM file starts at the first true
pose), a ROS 1 bag holding the IMU alone (no truth: the trajectory and one line saying so),
the files against Predictor.trajectory, a rate mismatch (EuRoC's 200 Hz against a 100 Hz
model) and bad input. Each command is a process of its own, forked from one interpreter that
imported the libraries once (:func:`helpers.run_mains`); a missing workdir's error is also
checked in-process (the module's fast test)."""

import os

import numpy as np
import pytest
import real_data_fixtures as F
from helpers import run_mains, tiny_train_config

from experiments import cli
from pidio_jax import data, evaluation_io
from pidio_jax.data import rosbag
from pidio_jax.data.plain_csv import write_plain_csv
from pidio_jax.errors import WorkdirError
from pidio_jax.predictor import load_exported, load_predictor

#: A user's file where a part's output would go.
RECORDING_TEXT = "t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n"


#: The tests that read :func:`results` (a trained model and a dozen commands) are slow.
slow = pytest.mark.slow


@pytest.fixture(scope="module")
def trained(trained_accurate, data_cache):
    """The session's tiny trained PI-Net (read-only: predict and export write elsewhere) and
    the first test sequence of its domain."""
    workdir, _ = trained_accurate
    seq = data.load_splits(tiny_train_config(cache_dir=data_cache).data)["test"][0]
    return workdir, seq


@pytest.fixture(scope="module")
def results(trained, tmp_path_factory):
    """Every predict/export command of the module, started together."""
    workdir, seq = trained
    base = tmp_path_factory.mktemp("predict_out")
    write_plain_csv(base / "synthetic.csv", seq.t, seq.gyro, seq.acc)
    rng = np.random.default_rng(0)
    m = 650
    t = 100.0 + 0.01 * np.arange(m)
    write_plain_csv(base / "random.csv", t, rng.normal(0, 0.2, (m, 3)),
                    rng.normal(0, 1, (m, 3)) + [0, 0, 9.8], header=False)
    write_plain_csv(base / "slow.csv", 0.02 * np.arange(m), np.zeros((m, 3)), np.zeros((m, 3)))
    (base / "bad.csv").write_text("t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,0,x,0,0,9.8\n")
    traj, _ = F.handheld_truth(35.0, seed=1)
    syn = base / "oxiod"
    F.write_oxiod_pair(str(syn), 1, traj, 3000, rot_vicon_imu=np.eye(3), offset_ms=0)
    F.write_euroc_sequence(str(base / "euroc"), traj, 1500)
    t2 = np.concatenate([0.01 * np.arange(m), 20.0 + 0.01 * np.arange(m)])  # a 13.5 s gap
    write_plain_csv(base / "gap.csv", t2, rng.normal(0, 0.2, (2 * m, 3)),
                    rng.normal(0, 1, (2 * m, 3)) + [0, 0, 9.8])
    (base / "parts_part2.tum").write_text(RECORDING_TEXT)  # not a trajectory: kept
    imu_ns = 2_000_000_000_000 + np.round(seq.t * 1e9).astype(np.int64)
    rosbag.write_bag(base / "imu_only.bag", [rosbag.Stream(
        "/imu", rosbag.IMU_TYPE, imu_ns, np.column_stack([seq.gyro, seq.acc]))])
    jobs = {
        "tum": ("--input", base / "synthetic.csv", "--out", base / "synthetic_pred.tum"),
        "kitti": ("--input", base / "synthetic.csv", "--out", base / "synthetic_pred.txt",
                  "--format=csv", "--checkpoint=latest"),
        "random": ("--input", base / "random.csv", "--out", base / "random_pred.tum"),
        "oxiod": ("--input", syn / "imu1.csv", "--out", base / "oxiod.tum"),
        "slow": ("--input", base / "slow.csv", "--out", base / "slow_pred.tum", "--noresample"),
        "euroc": ("--input", base / "euroc", "--out", base / "euroc.tum", "--noresample"),
        "euroc_resampled": ("--input", base / "euroc", "--out", base / "euroc_100hz.tum"),
        "bad": ("--input", base / "bad.csv", "--out", base / "bad_pred.tum"),
        "parts": ("--input", base / "gap.csv", "--out", base / "parts.tum"),
        "imu_only": ("--input", base / "imu_only.bag", "--out", base / "imu_only.tum"),
    }
    write_plain_csv(base / "rec.csv", 0.01 * np.arange(50), np.zeros((50, 3)),
                    np.zeros((50, 3)))
    cases = {k: ("experiments.predict", f"--workdir={workdir}", *v) for k, v in jobs.items()}
    cases["export"] = ("experiments.export", f"--workdir={workdir}",
                       f"--out={base / 'model.jaxexport'}")
    cases["missing"] = ("experiments.predict", f"--workdir={base / 'no_such_workdir'}",
                        f"--input={base / 'rec.csv'}", f"--out={base / 'rec_pred.tum'}")
    # the predictor's program compiled here first (the tests compare with it): the commands
    # find it in the session's persistent compilation cache instead of each compiling it
    load_predictor(workdir).trajectory(seq.t, seq.gyro, seq.acc)
    out = run_mains(cases, base / "logs", env=dict(os.environ, JAX_PLATFORMS="cpu"),
                    timeout=900)
    return base, out


def _ok(res):
    rc, so, se = res
    assert rc == 0, se[-3000:]
    return so


@slow
def test_csv_to_tum_and_kitti_equal_the_predictor(trained, results):
    workdir, seq = trained
    base, out = results
    line = _ok(out["tum"]).strip().splitlines()[-1]
    times, poses = load_predictor(workdir).trajectory(seq.t, seq.gyro, seq.acc)
    assert line.startswith(f"{len(seq)} samples, {seq.duration:.1f} s, {poses.shape[0]} poses")
    length = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=-1).sum()
    assert f"path length {length:.1f} m" in line
    t_file, p_file = evaluation_io.read_tum(base / "synthetic_pred.tum")
    np.testing.assert_allclose(t_file, times, atol=1e-9)
    np.testing.assert_allclose(p_file, poses, atol=1e-6)
    _ok(out["kitti"])
    latest = load_predictor(workdir, "latest").trajectory(seq.t, seq.gyro, seq.acc)[1]
    np.testing.assert_allclose(evaluation_io.read_kitti_poses(base / "synthetic_pred.txt"), latest,
                               rtol=1e-8, atol=1e-8)


@slow
def test_headerless_csv_keeps_its_clock(results):
    base, out = results
    assert _ok(out["random"]).strip().splitlines()[-2] == (
        f"{base}/random.csv: no truth to score against (the recording holds the IMU alone): "
        "no ATE or RTE")
    t_file, _ = evaluation_io.read_tum(base / "random_pred.tum")
    # 650 samples: 3 whole 200-sample windows, a pose each 0.1 s from t[0] = 100 s
    np.testing.assert_allclose(t_file, 100.0 + 0.1 * np.arange(61), atol=1e-9)


@slow
def test_a_bag_holding_the_imu_alone_is_predicted_and_says_there_is_no_truth(trained,
                                                                           results):
    """A deployed robot's bag (the IMU topic only): the trajectory from the identity on the
    bag's clock, equal to the predictor's, and one line that there is no truth (no ATE)."""
    workdir, seq = trained
    base, out = results
    lines = _ok(out["imu_only"]).strip().splitlines()
    assert lines[-2] == (f"{base}/imu_only.bag: no truth to score against (the recording holds "
                         "the IMU alone): no ATE or RTE")
    assert "ATE" not in lines[-1] and lines[-1].endswith(f"-> {base}/imu_only.tum")
    times, poses = load_predictor(workdir).trajectory(seq.t, seq.gyro, seq.acc)
    t_file, p_file = evaluation_io.read_tum(base / "imu_only.tum")
    np.testing.assert_allclose(t_file, 2000.0 + times, atol=1e-6)
    np.testing.assert_allclose(p_file, poses, atol=1e-5)


@slow
def test_oxiod_with_truth_starts_at_the_true_pose_and_prints_errors(results):
    base, out = results
    line = _ok(out["oxiod"]).strip().splitlines()[-1]
    assert "ATE (m)" in line and "RTE 60 s (m) n/a" in line  # 30 s: shorter than 60 s
    part = data.read_oxiod_recording(str(base / "oxiod" / "imu1.csv"),
                                     str(base / "oxiod" / "vi1.csv"))[0]
    _, p_file = evaluation_io.read_tum(base / "oxiod.tum")
    np.testing.assert_allclose(p_file[0, :3, :3], part.rot[0], atol=1e-6)
    np.testing.assert_allclose(p_file[0, :3, 3], part.pos[0], atol=1e-9)


@slow
@pytest.mark.parametrize("name, message", [
    ("slow", "sampled at 50 Hz but the model was trained at 100 Hz"),
    ("euroc", "sampled at 200 Hz but the model was trained at 100 Hz"),
    ("bad", "bad.csv, line 3: not a number"),
])
def test_user_errors_are_one_line(results, name, message):
    _, out = results
    rc, _, se = out[name]
    assert rc == 2, se[-3000:]
    assert message in se and "Traceback" not in se
    assert [ln for ln in se.splitlines() if ln.startswith("error:")] == [
        se.strip().splitlines()[-1]]
    out_name = "euroc.tum" if name == "euroc" else f"{name}_pred.tum"
    assert not os.path.exists(results[0] / out_name)


@slow
def test_a_200_hz_recording_is_resampled_to_the_models_100_hz_and_said_once(results):
    """Without ``--noresample`` the 200 Hz EuRoC folder is predicted at the model's 100 Hz (one
    line says so) and its trajectory has a pose per 100 Hz step of the recording."""
    base, out = results
    rc, so, se = out["euroc_resampled"]
    assert rc == 0, se[-3000:]
    said = [ln for ln in (so + se).splitlines() if "resampled" in ln]
    assert len(said) == 1 and "200 Hz" in said[0] and "100 Hz" in said[0], said
    t, _ = evaluation_io.read_tum(str(base / "euroc_100hz.tum"))
    # a pose per model step: 10 samples at 100 Hz (at the recording's 200 Hz it would be 0.05 s)
    np.testing.assert_allclose(np.median(np.diff(t)), 10 / 100.0, rtol=1e-6)


@slow
def test_a_parts_output_gets_the_check_that_out_gets(results):
    """A recording split in two parts writes ``<stem>_part1.tum`` and ``<stem>_part2.tum``;
    an existing ``parts_part2.tum`` that predict did not write (no header line) is refused
    (exit 2, one line)
    before any part is written, as ``--out`` itself would be."""
    base, out = results
    rc, so, se = out["parts"]
    assert rc == 2, so + se[-3000:]
    assert (f"error: --out={base}/parts_part2.tum exists and is not a file predict wrote"
            ) in se and "Traceback" not in se
    assert (base / "parts_part2.tum").read_text() == RECORDING_TEXT
    assert not (base / "parts_part1.tum").exists()


@slow
def test_export_cli_file_matches_the_predictor(trained, results):
    workdir, seq = trained
    base, out = results
    assert "call(gyro (b, 200, 3)" in _ok(out["export"])
    exported = load_exported(base / "model.jaxexport")
    p = load_predictor(workdir)
    g, a, d, _ = p._windows(seq.t, seq.gyro, seq.acc)
    np.testing.assert_allclose(np.asarray(exported.call(g[:2], a[:2], d[:2])),
                               p.increments(g[:2], a[:2], d[:2]), atol=1e-5)


@slow
def test_a_missing_workdir_is_one_line_before_anything_is_read_or_written(results):
    """The CLI contract on the cheapest path (no model): a --workdir that does not exist is
    one ``error:`` line naming it, exit 2, and --out is not created."""
    base, out = results
    rc, _, se = out["missing"]
    assert rc == 2, se[-3000:]
    errors = [ln for ln in se.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and str(base / "no_such_workdir") in errors[0], se[-3000:]
    assert "Traceback" not in se
    assert not (base / "rec_pred.tum").exists()


def test_a_missing_workdir_is_a_user_error_naming_it(tmp_path):
    """In-process: what predict loads a workdir with refuses a missing one as a user error
    that the CLI prints as one line naming it, exit 2."""
    missing = tmp_path / "no_such_workdir"
    with pytest.raises(WorkdirError) as e:
        load_predictor(str(missing))
    code, line = cli.failure(e.value)
    assert code == 2 and str(missing) in line and "\n" not in line, line
    assert not missing.exists()
