"""predict and export replace only what they wrote themselves, and predict reads a recording
that holds the IMU alone.

The output checks (:func:`pidio_jax.evaluation_io.check_predict_outputs`, the one predict's
main calls for every path it writes; :func:`experiments.export.check_out`, export's) run here
in-process on hand-built files: each refused file is compared byte for byte afterwards. The
IMU-only readers (:func:`pidio_jax.data.inputs.read_input`) are compared with the arrays the
bags and CSVs were written from."""

import os

import numpy as np
import pytest

from experiments import export
from pidio_jax import evaluation_io, fileio
from pidio_jax.data import inputs, rosbag
from pidio_jax.data.plain_csv import write_plain_csv
from pidio_jax.errors import UserError
from pidio_jax.predictor import pack_exported

CSV = "t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,0,0,0,0,9.8\n"
TUM = "0 0 0 0 0 0 0 1\n0.01 0 0 0 0 0 0 1\n"
NOT_OURS = ("exists and is not a file predict wrote (its first line does not start with "
            "'# pidio_jax predict ')")


def _bytes(*paths):
    return {str(p): open(p, "rb").read() for p in paths}


def _refused(out, paths=None, **kw) -> str:
    with pytest.raises(UserError) as e:
        evaluation_io.check_predict_outputs(str(out), [str(p) for p in (paths or [out])], **kw)
    return str(e.value)


@pytest.fixture
def recording(tmp_path):
    """``rec.csv`` + ``rec.tum`` (a recording with its truth) and ``other/b.csv`` +
    ``other/b.tum`` (another one)."""
    (tmp_path / "rec.csv").write_text(CSV)
    (tmp_path / "rec.tum").write_text(TUM)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "b.csv").write_text(CSV)
    (tmp_path / "other" / "b.tum").write_text(TUM)
    return tmp_path


# ------------------------------------------------------------------------------ predict


def test_predict_refuses_the_recordings_own_tum_truth(recording):
    truth = recording / "rec.tum"
    before = _bytes(truth)
    msg = _refused(truth, input_path=str(recording / "rec.csv"))
    assert msg == (f"--out={truth} is the truth file of the recording {recording}/rec.csv (a "
                   "NAME.tum beside a NAME.csv is read as its truth); refusing to write it: "
                   f"choose another --out, e.g. {recording}/rec_pred.tum")
    assert _bytes(truth) == before


def test_predict_refuses_the_inputs_truth_even_when_it_holds_predicts_header(recording):
    """A truth file beside the ``--input`` is never written, even one that holds predict's
    header (a prediction someone took for truth)."""
    truth = recording / "rec.tum"
    truth.write_text(evaluation_io.predict_header("tum", "rec.tum") + "\n" + TUM)
    before = _bytes(truth)
    msg = _refused(truth, input_path=str(recording / "rec.csv"))
    assert msg.startswith(f"--out={truth} is the truth file of the recording")
    assert _bytes(truth) == before


def test_predict_refuses_another_recordings_truth_existing_or_not(recording):
    """Another recording's truth is refused, and so is a new ``NAME.tum`` beside a
    ``NAME.csv``: the next read of that CSV would take the prediction for its truth."""
    truth = recording / "other" / "b.tum"
    before = _bytes(truth)
    assert _refused(truth, input_path=str(recording / "rec.csv")).startswith(
        f"--out={truth} is the truth file of the recording {recording}/other/b.csv (a NAME.tum "
        "beside a NAME.csv is read as its truth)")
    assert _bytes(truth) == before
    (recording / "other" / "c.csv").write_text(CSV)  # a recording whose truth is not there yet
    new = recording / "other" / "c.tum"
    assert _refused(new, input_path=str(recording / "rec.csv")).startswith(
        f"--out={new} is the truth file of the recording {recording}/other/c.csv")
    assert not new.exists()


def test_predict_refuses_a_twelve_number_txt_it_did_not_write(recording):
    table = recording / "poses.txt"
    table.write_text(" ".join(["1"] + ["0"] * 11) + "\n")
    before = _bytes(table)
    assert _refused(table, input_path=str(recording / "rec.csv")) == (
        f"--out={table} {NOT_OURS}; refusing to replace it: remove it or choose another --out")
    assert _bytes(table) == before


def test_predict_replaces_a_file_its_own_writer_wrote(recording):
    """What :func:`write_tum` / :func:`write_kitti_poses` write with predict's header passes
    the check, and reads back with the project's readers and numpy."""
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = rng.normal(0, 1, (3, 3))
    t = np.array([1.0, 1.1, 1.2])
    out_tum, out_txt = recording / "p.tum", recording / "p.txt"
    evaluation_io.write_tum(out_tum, t, poses,
                            header=evaluation_io.predict_header("tum", out_tum))
    evaluation_io.write_kitti_poses(out_txt, poses,
                                    header=evaluation_io.predict_header("kitti", out_txt))
    for out in (out_tum, out_txt):
        evaluation_io.check_predict_outputs(str(out), [str(out)],
                                            input_path=str(recording / "rec.csv"))
        assert out.read_text().splitlines()[0] == (
            f'# pidio_jax predict {"tum" if out.suffix == ".tum" else "kitti"} v1 '
            f'--out="{out.name}"')
    t_read, p_read = evaluation_io.read_tum(out_tum)
    np.testing.assert_allclose(t_read, t, atol=1e-9)
    np.testing.assert_allclose(p_read, poses, atol=1e-8)
    np.testing.assert_allclose(evaluation_io.read_kitti_poses(out_txt), poses, atol=1e-8)
    assert np.loadtxt(out_txt, ndmin=2).shape == (3, 12)  # '#' is numpy's comment too


def test_predict_never_writes_inside_its_input_folder_or_data_root(tmp_path):
    euroc = tmp_path / "seq" / "mav0" / "imu0"
    euroc.mkdir(parents=True)
    root = tmp_path / "recs"
    assert _refused(tmp_path / "seq" / "x.tum", input_path=str(tmp_path / "seq")) == (
        f"--out={tmp_path}/seq/x.tum is inside the --input ({tmp_path}/seq); refusing to "
        "write there: choose another --out")
    assert _refused(root / "new.tum", input_path=str(tmp_path / "a.bag"),
                    data_root=str(root)).startswith(
        f"--out={root}/new.tum is inside the recordings folder data.root of --workdir")
    assert sorted(os.listdir(tmp_path)) == ["seq"]
    evaluation_io.check_predict_outputs(str(tmp_path / "x.tum"), [str(tmp_path / "x.tum")],
                                        input_path=str(tmp_path / "seq"), data_root=str(root))


def test_predict_refuses_a_link_and_a_fifo_without_opening_them(recording):
    link = recording / "l.tum"
    os.symlink(recording / "rec.tum", link)
    fifo = recording / "f.tum"
    os.mkfifo(fifo)
    assert _refused(link, input_path=str(recording / "x.bag")).startswith(
        f"--out={link} is a symbolic link (to '{recording}/rec.tum'), not a file predict wrote")
    assert _refused(fifo, input_path=str(recording / "x.bag")) == (
        f"--out={fifo} exists and is not a regular file; refusing to replace it")
    assert link.is_symlink() and (recording / "rec.tum").read_text() == TUM


def _own(path, out):
    path.write_text(evaluation_io.predict_header("tum", out) + "\n" + TUM)


def test_a_part_file_gets_the_check_and_another_runs_part_needs_overwrite(recording):
    """``--out=x.tum`` on a recording in two parts writes ``x_part1.tum`` and
    ``x_part2.tum``: a user's file at a part's name is refused (all parts are checked, the
    first refused is named); predict's own part written for another ``--out`` is replaced only
    with ``overwrite``; one written by the same ``--out`` (a rerun) is replaced."""
    out = recording / "x.tum"
    parts = [recording / "x_part1.tum", recording / "x_part2.tum"]
    parts[1].write_text(CSV)
    before = _bytes(parts[1])
    assert _refused(out, parts, input_path=str(recording / "y.bag")) == (
        f"--out={parts[1]} {NOT_OURS}; refusing to replace it: remove it or choose another "
        "--out")
    assert _bytes(parts[1]) == before and not parts[0].exists()
    _own(parts[1], "x_part2.tum")  # predict --out=x_part2.tum wrote it
    assert _refused(out, parts, input_path=str(recording / "y.bag")) == (
        f"{parts[1]} holds predict's output for --out=x_part2.tum, and --out={out} would "
        "replace it (a part or σ file of it); pass --overwrite to replace it, or choose "
        "another --out")
    evaluation_io.check_predict_outputs(str(out), [str(p) for p in parts],
                                        input_path=str(recording / "y.bag"), overwrite=True)
    _own(parts[1], "x.tum")  # an earlier run of this same --out
    evaluation_io.check_predict_outputs(str(out), [str(p) for p in parts],
                                        input_path=str(recording / "y.bag"))
    # the σ file of --filter gets the same check
    sigma = recording / "x_part1_sigma.txt"
    sigma.write_text("# my notes\n")
    assert _refused(out, [parts[0], sigma, parts[1]], input_path=str(recording / "y.bag")
                    ).startswith(f"--out={sigma} {NOT_OURS}")


def test_predict_writes_in_a_workdir_only_new_names_at_its_top(tmp_path):
    wd = tmp_path / "runs" / "quick"
    (wd / "trajectories").mkdir(parents=True)
    (wd / "config.json").write_text("{}")
    assert _refused(wd / "trajectories" / "a_pred.tum", input_path=str(tmp_path / "a.bag")) == (
        f"--out={wd}/trajectories/a_pred.tum is inside the folder trajectories/ of the workdir "
        f"{wd}; refusing to write there: choose another --out")
    assert _refused(wd / "log.txt", input_path=str(tmp_path / "a.bag")) == (
        f"--out={wd}/log.txt is the workdir {wd}'s own log.txt; refusing to write it: choose "
        "another --out")
    evaluation_io.check_predict_outputs(str(wd / "a.tum"), [str(wd / "a.tum")],
                                        input_path=str(tmp_path / "a.bag"))
    assert sorted(os.listdir(wd)) == ["config.json", "trajectories"]


# ------------------------------------------------------------------------------- export


def test_export_refuses_a_csv_it_did_not_write_and_replaces_its_own(tmp_path):
    csv = tmp_path / "rec.csv"
    csv.write_text(CSV)
    before = _bytes(csv)
    with pytest.raises(UserError) as e:
        export.check_out(str(csv))
    assert str(e.value) == (
        f"--out={csv} exists and is not a file export wrote (its first line does not start "
        "with 'pidio-jaxexport '); refusing to replace it: remove it or choose another --out")
    assert _bytes(csv) == before
    own = tmp_path / "m.jaxexport"
    own.write_bytes(pack_exported(b"\x00payload\n\xff"))
    assert export.check_out(str(own)) is True
    assert export.check_out(str(tmp_path / "new.jaxexport")) is False


def test_export_refuses_the_workdirs_config_json_and_its_data_root(tmp_path):
    wd = tmp_path / "wd"
    (wd / "checkpoints").mkdir(parents=True)
    config = wd / "config.json"
    config.write_text('{"data": {"root": "recs"}}\n')
    before = _bytes(config)
    for path, msg in [
            (config, f"--out={config} is the workdir {wd}'s own config.json; refusing to write "
             "it: choose another --out"),
            (wd / "results.json", f"--out={wd}/results.json is the workdir {wd}'s own "
             "results.json; refusing to write it: choose another --out"),
            (wd / "checkpoints" / "m.jaxexport", f"--out={wd}/checkpoints/m.jaxexport is "
             f"inside the folder checkpoints/ of the workdir {wd}")]:
        with pytest.raises(UserError) as e:
            export.check_out(str(path))
        assert str(e.value).startswith(msg), str(e.value)
    assert _bytes(config) == before
    root = tmp_path / "recs"
    with pytest.raises(UserError, match="is inside the recordings folder data.root"):
        export.check_out(str(root / "m.jaxexport"), str(root))
    assert sorted(os.listdir(wd)) == ["checkpoints", "config.json"]
    assert not root.exists()


def test_the_workdir_of_a_path_is_the_nearest_folder_holding_config_json(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "config.json").write_text("{}")
    assert fileio.workdir_of(tmp_path / "a" / "b" / "x.tum") == str(tmp_path / "a")
    assert fileio.workdir_of(tmp_path / "x.tum") is None


# ---------------------------------------------------------------------- the IMU alone

N = 250


def _imu(seed=0):
    rng = np.random.default_rng(seed)
    t_ns = 1_000_000_000_000 + 10_000_000 * np.arange(N, dtype=np.int64)
    gyro = rng.normal(0, 0.2, (N, 3))
    acc = rng.normal(0, 0.5, (N, 3)) + [0, 0, 9.81]
    return t_ns, gyro, acc


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_a_bag_with_the_imu_alone_is_one_part_without_truth(tmp_path, storage):
    t_ns, gyro, acc = _imu()
    path = str(tmp_path / ("imu.bag" if storage == "ros1" else "imu"))
    rosbag.write_bag(path, [rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns,
                                          np.column_stack([gyro, acc]))], storage=storage)
    (part,) = inputs.read_input(path)
    assert part.rot is None and part.pos is None
    np.testing.assert_array_equal(part.gyro, gyro)
    np.testing.assert_array_equal(part.acc, acc)
    np.testing.assert_allclose(part.t + part.t0, t_ns * 1e-9, rtol=0, atol=1e-9)
    assert part.t[0] == 0.0


def test_a_bag_with_the_imu_alone_is_split_at_a_gap_and_bounded(tmp_path):
    t_ns, gyro, acc = _imu(1)
    t_ns[150:] += 3_000_000_000  # a 3 s gap after sample 150
    path = str(tmp_path / "gap.bag")
    rosbag.write_bag(path, [rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns,
                                          np.column_stack([gyro, acc]))])
    with pytest.warns(UserWarning, match=r"message 151: 1 time gap\(s\) over 0.2 s"):
        parts = inputs.read_input(path, "auto", 0.2, {"max_bridge_s": 0.2})
    assert [p.t.size for p in parts] == [150, 100]
    np.testing.assert_allclose(parts[1].t + parts[1].t0, t_ns[150:] * 1e-9, atol=1e-9)
    acc[7, 1] = 5e4  # m/s^2: beyond any IMU
    rosbag.write_bag(str(tmp_path / "wild.bag"), [rosbag.Stream(
        "/imu", rosbag.IMU_TYPE, t_ns, np.column_stack([gyro, acc]))])
    with pytest.raises(inputs.DataFormatError, match=r"topic /imu, message 8: "
                       r"linear_acceleration.y = 50000.0 m/s\^2 is outside the physical bound"):
        inputs.read_input(str(tmp_path / "wild.bag"))


def test_a_csv_without_its_tum_is_read_in_the_recordings_units(tmp_path):
    """With a model trained on recordings (their options given), ``NAME.csv`` without
    ``NAME.tum`` is a recording holding the IMU alone, scaled by ``acc_scale`` /
    ``gyro_scale``; ``--format=recording`` reads it so too."""
    t_ns, gyro, acc = _imu(2)
    g = 9.80665
    write_plain_csv(tmp_path / "walk.csv", t_ns * 1e-9, gyro, acc / g)  # acc in g
    opts = {"max_bridge_s": 0.2, "acc_scale": g, "gyro_scale": 1.0}
    for fmt in ("auto", "recording"):
        (part,) = inputs.read_input(str(tmp_path / "walk.csv"), fmt, 0.2, opts)
        assert part.rot is None
        np.testing.assert_allclose(part.acc, acc, rtol=1e-12)
        np.testing.assert_allclose(part.gyro, gyro, rtol=1e-12)
        np.testing.assert_allclose(part.t + part.t0, t_ns * 1e-9, atol=1e-9)
    (plain,) = inputs.read_input(str(tmp_path / "walk.csv"), "csv", 0.2, opts)
    np.testing.assert_allclose(plain.acc, acc / g, rtol=1e-12)  # --format=csv: as written
