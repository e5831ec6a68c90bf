"""predict and export never destroy what they did not write: predict replaces only its own earlier
output, recognised by its header line (never its --input or a recording), a folder or a path
under a file is one line ``error: ...`` (exit 2) for both, export writes atomically (a full disk
names --out and leaves no temporary file) and its file carries a digest that the loader checks.

The checks predict makes (:func:`pidio_jax.evaluation_io.check_predict_outputs`,
:func:`pidio_jax.data.inputs.read_input`) run in-process; the commands, each in a process of
its own (:func:`helpers.run_mains`), on workdirs that are missing or written without training.
The mains define their absl flags when imported (predict's and export's clash), so the export
of a tiny untrained model runs in a subprocess of its own."""

import os
import subprocess
import sys
import textwrap
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import run_mains, tiny_model_config, write_workdir

from experiments import cli
from pidio_jax import evaluation_io
from pidio_jax.data.inputs import read_input
from pidio_jax.data.plain_csv import write_plain_csv
from pidio_jax.predictor import load_exported, pack_exported

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RECORDING = "t,wx,wy,wz,ax,ay,az\n" + "".join(
    f"{0.01 * k!r},0,0,0,0,0,9.8\n" for k in range(50))


def _run(script, *args, timeout=300):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=REPO)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script), *map(str, args)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def checked(tmp_path_factory):
    base = tmp_path_factory.mktemp("predict_outputs")
    (base / "rec.txt").write_text(RECORDING)
    (base / "other.txt").write_text(RECORDING)
    (base / "old.txt").write_text(" ".join(["0"] * 12) + "\n")
    (base / "twelve.tum").write_text(" ".join(["0"] * 12) + "\n")  # KITTI lines in a .tum
    (base / "old.tum").write_text("# timestamp tx ty tz qx qy qz qw\n0.0 " + " ".join(["0"] * 6)
                                  + " 1\n")  # with the header comment evo writes
    (base / "euroc_like.tum").write_text("#timestamp,w_RS_S_x\n1403636579758555392,-0.09\n")
    (base / "empty.tum").write_text("")
    (base / "own.tum").write_text('# pidio_jax predict tum v1 --out="own.tum"\n0.0 '
                                  + " ".join(["0"] * 6) + " 1\n")
    (base / "own.txt").write_text('# pidio_jax predict kitti v1 --out="x.txt"\n'
                                  + " ".join(["0"] * 12) + "\n")
    (base / "d.tum").mkdir()
    os.symlink(base / "rec.txt", base / "link.txt")
    row = ["0"] * 16
    bad = list(row)
    bad[5] = "500"  # wy, rad/s
    (base / "imu1.csv").write_text(",".join(row) + "\n" + ",".join(bad) + "\n")
    (base / "euroc" / "mav0" / "imu0").mkdir(parents=True)
    (base / "euroc" / "mav0" / "imu0" / "data.csv").write_text(
        "#timestamp,w_RS_S_x,w_RS_S_y,w_RS_S_z,a_RS_S_x,a_RS_S_y,a_RS_S_z\n"
        "0,0,0,0,0,0,9.8\n5000000,0,0,0,0,0,1e300\n")
    t = np.concatenate([0.01 * np.arange(300), 8.0 + 0.01 * np.arange(200)])
    (base / "gap.csv").write_text("".join(f"{float(x)!r},0,0,0,0,0,9.8\n" for x in t))
    rec = str(base / "rec.txt")
    cases = {
        "input": (rec, rec),
        "recording": (str(base / "other.txt"), rec),
        "earlier_kitti": (str(base / "old.txt"), rec),
        "earlier_tum": (str(base / "old.tum"), rec),
        "twelve_as_tum": (str(base / "twelve.tum"), rec),
        "kitti_as_tum": (str(base / "old.txt").replace(".txt", ".tum") + "x.tum", rec),
        "empty": (str(base / "empty.tum"), rec),
        "own_tum": (str(base / "own.tum"), rec),
        "own_kitti": (str(base / "own.txt"), rec),
        "commented_recording": (str(base / "euroc_like.tum"), rec),
        "folder": (str(base / "d.tum"), rec),
        "under_file": (rec + "/x.tum", rec),
        "link": (str(base / "link.txt"), rec),
        "new_folder": (str(base / "new" / "sub" / "o.tum"), rec),
    }
    out = {}
    for name, (path, inp) in cases.items():
        try:
            evaluation_io.check_predict_outputs(path, [path], input_path=inp)
            out[name] = "ok"
        except Exception as e:  # noqa: BLE001 - the test compares the type and message
            out[name] = f"{type(e).__name__}: {e}"
    for name, (path, fmt) in {"oxiod": (f"{base}/imu1.csv", "oxiod"),
                              "euroc": (f"{base}/euroc", "euroc")}.items():
        try:
            read_input(path, fmt)
            out[name] = "ok"
        except Exception as e:  # noqa: BLE001 - the test compares the type and message
            out[name] = f"{type(e).__name__}: {e}"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parts = read_input(f"{base}/gap.csv", "csv", 0.2)
    out["gap"] = [[int(p.t.size), float(p.t[0])] for p in parts], len(w)
    return base, out


def test_predict_refuses_its_input_and_any_file_it_did_not_write(checked):
    base, out = checked
    assert out["input"] == (f"UserError: --out={base}/rec.txt is the --input ({base}/rec.txt); "
                            "refusing to write there: choose another --out")
    not_ours = ("exists and is not a file predict wrote (its first line does not start with "
                "'# pidio_jax predict '); refusing to replace it")
    assert out["recording"].startswith(f"UserError: --out={base}/other.txt {not_ours}")
    assert out["commented_recording"].startswith(
        f"UserError: --out={base}/euroc_like.tum {not_ours}")
    assert (base / "rec.txt").read_text() == RECORDING
    assert (base / "other.txt").read_text() == RECORDING


def test_a_file_of_trajectory_numbers_without_the_header_is_not_taken_for_predicts(checked):
    """A file is predict's own by its header line, not by a count of numbers: 12 numbers in a
    ``.tum`` or ``.txt``, 8 in a ``.tum`` (evo's header comment above), an empty file, and a
    symbolic link are all refused."""
    base, out = checked
    for name, file in (("twelve_as_tum", "twelve.tum"), ("earlier_kitti", "old.txt"),
                       ("earlier_tum", "old.tum"), ("empty", "empty.tum")):
        assert out[name].startswith(f"UserError: --out={base}/{file} exists and is not a file "
                                    "predict wrote"), name
    assert (base / "twelve.tum").read_text() == " ".join(["0"] * 12) + "\n"
    assert out["link"].startswith(f"UserError: --out={base}/link.txt is a symbolic link")
    assert (base / "link.txt").is_symlink()


def test_predict_replaces_its_own_earlier_outputs(checked):
    base, out = checked
    for name in ("own_tum", "own_kitti", "new_folder", "kitti_as_tum"):
        assert out[name] == "ok", (name, out[name])
    assert not (base / "new").exists()  # created by the writer, not by the check


def test_predict_out_a_folder_or_under_a_file_is_one_line(checked):
    base, out = checked
    assert out["folder"] == f"UserError: --out={base}/d.tum: is a folder; give a file name"
    assert out["under_file"] == (f"UserError: --out={base}/rec.txt/x.tum: {base}/rec.txt is not "
                                 "a folder, so nothing can be written under it")


def test_predict_checks_the_physical_bounds_of_imu_only_recordings(checked):
    base, out = checked
    assert out["oxiod"].startswith(f"DataFormatError: {base}/imu1.csv, line 2: wy (column 6) = "
                                   "500.0 rad/s is outside the physical bound")
    assert out["euroc"].startswith(f"DataFormatError: {base}/euroc/mav0/imu0/data.csv, line 3: "
                                   "a_RS_S_z (column 7) = 1e+300 m/s^2 is outside")


def test_predict_splits_a_plain_csv_at_a_gap_with_one_warning(checked):
    base, out = checked
    parts, warnings = out["gap"]
    assert parts == [[300, 0.0], [200, 8.0]] and warnings == 1


# ------------------------------------------------------------------------- the commands


#: A 6-s bridge: a 5.01 s gap is bridged, a 13.01 s one splits the recording.
BRIDGE_S = 6.0


@pytest.fixture(scope="module")
def commands(tmp_path_factory):
    """The commands, each in a process of its own, run together: five that stop at a bad
    --out or --workdir (nothing loaded), and predict on a workdir written without training
    whose model bridges :data:`BRIDGE_S` (a recording of three 3-s pieces, 5.01 s and 13.01 s
    apart). Returns (folder, {name: (exit status, stdout, stderr)})."""
    tmp_path = tmp_path_factory.mktemp("commands")
    rec = tmp_path / "rec.txt"
    rec.write_text(RECORDING)
    (tmp_path / "d.jaxexport").mkdir()
    gaps = tmp_path_factory.mktemp("gaps")
    config = tiny_model_config("raw")
    config.data.max_bridge_s = BRIDGE_S
    write_workdir(str(gaps / "model"), config, [(4, 1.0)])
    t = np.concatenate([0.01 * np.arange(300), 8.0 + 0.01 * np.arange(300),
                        24.0 + 0.01 * np.arange(300)])
    rng = np.random.default_rng(0)
    write_plain_csv(gaps / "rec.csv", t, rng.normal(0, 0.1, (900, 3)),
                    rng.normal(0, 0.1, (900, 3)) + [0, 0, 9.81])
    jobs = {
        "predict_input": ["experiments.predict", f"--workdir={tmp_path}/none", f"--input={rec}",
                          f"--out={rec}"],
        "export_folder": ["experiments.export", f"--workdir={tmp_path}/none",
                          f"--out={tmp_path}/d.jaxexport"],
        "export_under_file": ["experiments.export", f"--workdir={tmp_path}/none",
                              f"--out={rec}/m.jaxexport"],
        "evaluate_file": ["experiments.evaluate", f"--workdir={rec}"],
        "predict_empty": ["experiments.predict", "--workdir=", f"--input={rec}",
                          f"--out={tmp_path}/o.tum"],
        "gaps": ["experiments.predict", f"--workdir={gaps / 'model'}",
                 f"--input={gaps / 'rec.csv'}", f"--out={gaps / 'o.tum'}"],
    }
    res = run_mains(jobs, tmp_path_factory.mktemp("logs"),
                    env=dict(os.environ, JAX_PLATFORMS="cpu"))
    return tmp_path, gaps, res


@pytest.mark.slow  # five commands (one interpreter's imports, forked)
def test_the_commands_end_with_one_line_and_leave_the_files(commands):
    tmp_path, _, res = commands
    rec = tmp_path / "rec.txt"
    got = {k: (rc, err.strip()) for k, (rc, _, err) in res.items() if k != "gaps"}
    assert got["predict_input"] == (2, f"error: --out={rec} is the --input ({rec}); refusing to "
                                       "write there: choose another --out")
    assert got["export_folder"] == (2, f"error: --out={tmp_path}/d.jaxexport: is a folder; give "
                                       "a file name")
    assert got["export_under_file"] == (2, f"error: --out={rec}/m.jaxexport: {rec} is not a "
                                           "folder, so nothing can be written under it")
    assert got["evaluate_file"] == (2, f"error: --workdir={rec}: exists and is not a folder")
    assert got["predict_empty"] == (2, "error: --workdir is empty; give a folder")
    assert rec.read_text() == RECORDING
    assert sorted(os.listdir(tmp_path)) == ["d.jaxexport", "rec.txt"]
    assert os.listdir(tmp_path / "d.jaxexport") == []


@pytest.mark.slow  # a predict command on a workdir written without training
def test_predict_splits_at_gaps_over_the_models_max_bridge_s(commands):
    """The model's ``data.max_bridge_s`` (6 s, not the default 0.2 s) decides: the 5.01 s gap
    is bridged, the 13.01 s one splits the recording in two parts (one warning), written to
    ``o_part1.tum`` and ``o_part2.tum``, the second starting after the gap."""
    _, gaps, res = commands
    rc, out, err = res["gaps"]
    assert rc == 0, err[-3000:]
    assert err.count(f"time gap(s) over {BRIDGE_S:g} s") == 1, err
    assert "rec.csv: 2 parts" in out
    assert sorted(p.name for p in gaps.glob("o*.tum")) == ["o_part1.tum", "o_part2.tum"]

    def times(name):  # after predict's header line
        return [float(ln.split()[0]) for ln in (gaps / name).read_text().split("\n")
                if ln.strip() and not ln.startswith("#")]

    first, second = times("o_part1.tum"), times("o_part2.tum")
    assert first[0] == 0.0 and 8.0 <= first[-1] < 11.0  # across the bridged gap
    assert second[0] == 24.0  # no pose chained across the split


EXPORT = """
    import errno, os, sys
    import numpy as np
    out = sys.argv[1]
    sys.argv = ["export", "--workdir=unused", "--out=" + out]
    sys.path.insert(0, "tests")
    from helpers import WINDOW, tiny_predictor
    from experiments import cli, export
    from pidio_jax import fileio, predictor
    p = tiny_predictor("accurate")
    predictor.load_predictor = lambda *a, **k: p
    # a link planted where a fixed temporary name would be: never written through
    os.symlink(out + ".precious", out + ".tmp")
    open(out + ".precious", "wb").write(b"precious")
    export.FLAGS(sys.argv)
    export.main(["export"])
    assert open(out + ".precious", "rb").read() == b"precious"
    assert os.path.isfile(out) and not os.path.islink(out)
    rng = np.random.default_rng(0)
    g = rng.normal(0, 0.3, (2, WINDOW, 3)).astype(np.float32)
    a = (rng.normal(0, 1, (2, WINDOW, 3)) + [0, 0, 9.81]).astype(np.float32)
    d = np.full((2, WINDOW), 0.01, np.float32)
    xi = np.asarray(predictor.load_exported(out).call(g, a, d))
    assert np.abs(xi - p.increments(g, a, d)).max() < 1e-5
    os.remove(out)
    os.remove(out + ".tmp")
    os.remove(out + ".precious")
    print("exported", flush=True)
    def fsync(fd):
        raise OSError(errno.ENOSPC, "No space left on device")
    fileio.os.fsync = fsync
    cli.run(export.main, config_flag=None)
"""


@pytest.mark.slow  # exports a tiny model in a subprocess (about 15 s on 2 loaded cores)
def test_export_writes_atomically_and_a_full_disk_names_the_file(tmp_path):
    out = tmp_path / "m.jaxexport"
    res = _run(EXPORT, out)
    assert res.stdout.strip().splitlines()[-1] == "exported", res.stderr[-3000:]
    assert res.returncode == 2, res.stderr[-3000:]
    assert res.stderr.strip() == f"error: no space left on device (writing {out})"
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------- the export's digest


@pytest.fixture
def exported_file(tmp_path):
    exp = jax.export.export(jax.jit(lambda x: jnp.sin(x) * 2.0))(
        jax.ShapeDtypeStruct((4,), jnp.float32))
    path = tmp_path / "m.jaxexport"
    path.write_bytes(pack_exported(exp.serialize()))
    return path


def test_an_exported_file_loads_and_computes(exported_file):
    x = np.linspace(0, 1, 4, dtype=np.float32)
    np.testing.assert_allclose(np.asarray(load_exported(exported_file).call(x)),
                               2 * np.sin(x), rtol=1e-6)
    head = exported_file.read_bytes().split(b"\n", 1)[0].split()
    assert head[:2] == [b"pidio-jaxexport", b"1"] and len(head[3]) == 64


@pytest.mark.parametrize("damage", ["four bytes", "truncated", "one byte"])
def test_a_changed_or_truncated_export_is_a_clear_error(exported_file, damage):
    blob = bytearray(exported_file.read_bytes())
    mid = len(blob) // 2
    if damage == "four bytes":
        blob[mid:mid + 4] = bytes(b ^ 0xFF for b in blob[mid:mid + 4])
    elif damage == "one byte":
        blob[-1] ^= 0x01
    else:
        blob = blob[:mid]
    exported_file.write_bytes(bytes(blob))
    with pytest.raises(ValueError, match=r"m\.jaxexport: damaged \(size or sha256 digest differs "
                       r"from its header\)"):
        load_exported(exported_file)


def test_a_file_without_the_header_is_not_an_export(tmp_path):
    path = tmp_path / "raw.jaxexport"
    path.write_bytes(b"\x00" * 300)
    with pytest.raises(ValueError, match=r"raw\.jaxexport: not a file written by "
                       "experiments.export"):
        load_exported(path)


# ------------------------------------------------------------------- --workdir and --config


@pytest.mark.parametrize("make, value, message", [
    (None, "", "--workdir is empty; give a folder"),
    ("file", "{f}", "--workdir={f}: exists and is not a folder"),
    ("file", "{f}/sub/wd", "--workdir={f}/sub/wd: {f} is not a folder, so no workdir can be "
     "made under it"),
    (None, "{d}/new/wd", None),
])
def test_a_workdir_that_cannot_be_one_is_named(tmp_path, make, value, message):
    f = tmp_path / "a_file"
    f.write_text("x")
    value = value.format(f=f, d=tmp_path)
    message = message.format(f=f) if message else None
    assert cli.workdir_error(value) == message
    assert f.read_text() == "x"


def test_a_config_field_given_twice_takes_the_last_value_for_every_type(monkeypatch):
    from absl import flags
    from ml_collections import config_flags

    argv = ["train", "--config=experiments/configs/synthetic_driving.py:accurate,quick",
            "--config.model.fc_features=(16,)", "--config.model.fc_features", "(8,)",
            "--config.model.hidden=3", "--config.model.hidden=5",
            "--config.data.root=a", "--config.data.root=b",
            "--config.optim.lr=0.1", "--config.optim.lr=0.002",
            "--config.allow_config_change", "--noconfig.allow_config_change"]
    monkeypatch.setattr(sys, "argv", argv)
    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", flag_values=fv)
    fv(cli.last_overrides(argv, "config", fv))
    c = fv.config
    assert tuple(c.model.fc_features) == (8,)
    assert (c.model.hidden, c.data.root, c.optim.lr) == (5, "b", 0.002)
    assert c.allow_config_change is False
