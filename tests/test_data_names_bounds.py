"""Own recordings that cannot vanish, leak or hold impossible values: names matched literally,
one recording under two names refused, the IMU clock never silently repaired, every entry of
the recordings folder loaded or named as skipped, and one set of physical bounds in every
reader (pidio_jax.data.recordings, rosbag, tum, plain_csv, parsing)."""

import os
import shutil

import numpy as np
import pytest
import recording_fixtures as rf

from experiments.configs import recordings as recordings_config
from pidio_jax.data import recordings, synthetic
from pidio_jax.data.types import DataFormatError
from pidio_jax.errors import ConfigError


@pytest.fixture(scope="module")
def seq():
    """A 3 s synthetic handheld sequence at 100 Hz."""
    return synthetic.simulate_sequence("handheld", 3.0, rate_hz=100, seed=5)


@pytest.fixture(scope="module")
def other():
    """Another 3 s handheld sequence (other samples)."""
    return synthetic.simulate_sequence("handheld", 3.0, rate_hz=100, seed=6)


def _config(root, **splits):
    c = recordings_config.get_config("accurate")
    c.data.root, c.data.cache_dir = str(root), ""
    for k, v in splits.items():
        c.data.splits[k] = v
    return c


def _load(root, **splits) -> dict:
    """The recordings source's load of ``root`` at 100 Hz (no validation tails)."""
    c = _config(root, **splits)
    c.data.rate_hz = 100
    ids = {k: tuple(splits.get(k, ())) for k in ("train", "test", "val")}
    return recordings.load(c.data, ids)


def _one_line(err, *names) -> str:
    msg = str(err.value)
    assert "\n" not in msg, msg
    for n in names:
        assert str(n) in msg, (n, msg)
    return msg


# --------------------------------------------------------------------------------------------
# Names are literal, content is unique
# --------------------------------------------------------------------------------------------
def test_a_name_with_pattern_characters_is_its_own_recording(tmp_path, seq, other):
    root = tmp_path / "recs"
    root.mkdir()
    rf.write_seq("csv_tum", str(root / "a[1]"), seq)
    rf.write_seq("csv_tum", str(root / "a1"), other)
    names = [n for n, _, _ in recordings.list_recordings(root)]
    assert names == ["a1", "a[1]"]
    out = _load(root, train=("a[1]",), test=("a1",))
    assert [s.name for s in out["train"]] == ["a[1]"]
    assert [s.name for s in out["test"]] == ["a1"]
    np.testing.assert_array_equal(out["train"][0].gyro, seq.gyro)
    np.testing.assert_array_equal(out["test"][0].gyro, other.gyro)


def test_split_entries_match_names_exactly():
    names = ["run_1", "walk_1", "walk_2"]
    got = recordings.split_names(names, {"train": ("walk_1", "walk_2"), "test": ("run_1",),
                                         "val": ()})
    assert got == {"train": ["walk_1", "walk_2"], "test": ["run_1"], "val": []}
    for entry in ("walk_*", "walk", "run_?", "WALK_1"):
        with pytest.raises(ConfigError) as e:
            recordings.split_names(names, {"train": (entry,), "test": ("run_1",), "val": ()})
        _one_line(e, "data.splits.train", repr(entry), "match exactly")
    with pytest.raises(ConfigError) as e:
        recordings.split_names(names, {"train": ("walk_1",), "test": ("run_1",),
                                       "val": ("walk_1",)})
    _one_line(e, "walk_1 in both train and val")


def test_one_recording_under_two_names_is_refused(tmp_path, seq, other):
    """A ROS 1 bag and its mcap copy (the same samples), beside another recording: one line
    naming both, whichever splits they are in."""
    root = tmp_path / "recs"
    root.mkdir()
    rf.write_seq("ros1", str(root / "drive"), seq)
    rf.write_seq("mcap", str(root / "drive_copy"), seq)
    rf.write_seq("csv_tum", str(root / "walk"), other)
    for splits in ({}, {"train": ("drive", "walk"), "test": ("drive_copy",)},
                   {"train": ("drive", "drive_copy"), "test": ("walk",)}):
        with pytest.raises(DataFormatError) as e:
            _load(root, **splits)
        _one_line(e, "'drive'", "'drive_copy'", "same IMU samples", "drive.bag")
    out = _load(root, train=("drive",), test=("walk",))  # no copy chosen
    assert [s.name for s in out["train"]] == ["drive"]


def test_describe_data_names_the_recordings_that_hold_the_same_samples(tmp_path, seq, other,
                                                                      capsys):
    """The ROS 1 bag, its mcap copy and a CSV + TUM copy beside another recording: each copy's
    row names the others, the table is followed by one line naming all three; the other
    recording names none."""
    from experiments import data_tables

    root = tmp_path / "recs"
    root.mkdir()
    rf.write_seq("ros1", str(root / "drive"), seq)
    rf.write_seq("mcap", str(root / "drive_copy"), seq)
    rf.write_seq("csv_tum", str(root / "drive_csv"), seq)
    rf.write_seq("csv_tum", str(root / "walk"), other)
    rows = {r["name"]: r["same_samples"] for r in recordings.describe(_config(root).data)}
    assert rows == {"drive": ["drive_copy", "drive_csv"], "drive_copy": ["drive", "drive_csv"],
                    "drive_csv": ["drive", "drive_copy"], "walk": []}
    data_tables.describe_recordings(_config(root).data)
    said = [ln for ln in capsys.readouterr().out.splitlines() if "same IMU samples" in ln]
    assert len(said) == 1 and said[0].startswith("same IMU samples: drive and drive_copy, "
                                                 "drive_csv ("), said


# --------------------------------------------------------------------------------------------
# Time is never silently repaired
# --------------------------------------------------------------------------------------------
def _jumped(seq, at=150, back_s=3.0):
    """The sequence's stamps with the IMU clock jumping back ``back_s`` at sample ``at``."""
    t_ns = rf.stamps(seq)
    jumped = t_ns.copy()
    jumped[at:] -= int(back_s * 1e9)
    return t_ns, jumped


@pytest.mark.filterwarnings("ignore:.*dropped whose timestamp")
@pytest.mark.parametrize("fmt", ["ros1", "mcap", "euroc"])
def test_a_clock_jump_back_is_one_line_naming_both_times(tmp_path, seq, fmt):
    t_ns, jumped = _jumped(seq)
    kw = {} if fmt == "euroc" else {"imu_recv": t_ns}  # a bag's messages in arrival order
    path = rf.write(fmt, tmp_path / "rec", jumped, seq.gyro, seq.acc, t_ns, seq.pos,
                    rf.rdf.matrix_to_quat_xyzw(seq.rot), **kw)
    with pytest.raises(DataFormatError) as e:
        recordings.read_recording(path)
    where = "line 152" if fmt == "euroc" else "topic /imu, message 151"  # 1 header line
    msg = _one_line(e, where, f"{jumped[150] * 1e-9:.9f} s", f"{t_ns[149] * 1e-9:.9f} s",
                    "jumps back")
    assert ("line 151" if fmt == "euroc" else "message 150") in msg


def test_a_local_reordering_is_sorted_and_counted_in_describe_data(tmp_path, seq, other,
                                                                 capsys):
    from experiments import data_tables

    root = tmp_path / "recs"
    root.mkdir()
    t_ns = rf.stamps(seq)
    recv = t_ns.copy()
    recv[10:60:2], recv[11:60:2] = t_ns[11:60:2], t_ns[10:60:2]  # 25 pairs arrive swapped
    rf.write_seq("ros1", str(root / "a"), seq, imu_recv=recv)
    rf.write_seq("csv_tum", str(root / "b"), other)
    c = _config(root)
    with pytest.warns(UserWarning, match="25 message.s. out of time order"):
        rows = {r["name"]: r for r in recordings.describe(c.data)}
    assert (rows["a"]["out_of_order"], rows["b"]["out_of_order"]) == (25, 0)
    with pytest.warns(UserWarning):
        data_tables.describe_recordings(c.data)
    table = capsys.readouterr().out
    head = [h.strip() for h in table.splitlines()[1].strip("|").split("|")]
    row = [x.strip() for x in table.splitlines()[3].strip("|").split("|")]
    assert row[0] == "a" and row[head.index("out of order")] == "25"


# --------------------------------------------------------------------------------------------
# Nothing is skipped without a word
# --------------------------------------------------------------------------------------------
def _two(root, seq, other):
    root.mkdir()
    rf.write_seq("csv_tum", str(root / "a"), seq)
    rf.write_seq("csv_tum", str(root / "b"), other)


def test_every_entry_is_loaded_or_named_once_as_skipped(tmp_path, seq, other, capsys):
    from experiments import data_tables

    root = tmp_path / "recs"
    _two(root, seq, other)
    (root / "notes.txt").write_text("walk 1: left the building\n")
    (root / "empty").mkdir()
    (root / ".hidden").write_text("x")
    (root / "lone.tum").write_text("1 0 0 0 0 0 0 1\n")
    os.symlink(str(root / "gone.bag"), str(root / "link.bag"))
    os.mkfifo(str(root / "pipe"))
    want = {"notes.txt": "not a recording format", "empty": "not a recording",
            ".hidden": "hidden", "lone.tum": "TUM truth file without",
            "link.bag": "which does not exist", "pipe": "FIFO"}
    log = recordings.LoadLog()
    with pytest.warns(UserWarning) as caught:
        found = recordings.list_recordings(root, log)
        recordings.list_recordings(root, log)  # the same load: said once
    assert [n for n, _, _ in found] == ["a", "b"]
    said = [str(w.message) for w in caught]
    assert len(said) == len(want), said
    for entry, reason in want.items():
        path = str(root / entry)
        assert reason in log.skipped[path], (entry, log.skipped[path])
        assert [m for m in said if m.startswith(f"{path}: ")] == [
            f"{path}: {log.skipped[path]}; skipped"]
    with pytest.warns(UserWarning):
        data_tables.describe_recordings(_config(root).data)
    out = capsys.readouterr().out
    for entry in want:
        assert f"skipped: {root / entry}: " in out


def test_a_bare_mcap_is_read_and_a_bare_db3_or_a_folder_without_metadata_is_named(
        tmp_path, seq, other):
    root = tmp_path / "recs"
    _two(root, seq, other)
    bag = rf.write_seq("mcap", str(tmp_path / "bag"), seq)
    shutil.copy(os.path.join(bag, "bag.mcap"), root / "c_bare.mcap")
    found = {n: f for n, _, f in recordings.list_recordings(root)}
    assert found == {"a": "csv_tum", "b": "csv_tum", "c_bare": "ros2"}
    (part,) = recordings.read_recording(root / "c_bare.mcap")
    np.testing.assert_array_equal(part.gyro, seq.gyro)
    os.remove(root / "c_bare.mcap")
    db3 = rf.write_seq("sqlite3", str(tmp_path / "db"), other)
    shutil.copy(os.path.join(db3, "db.db3"), root / "c_bare.db3")
    with pytest.raises(DataFormatError) as e:
        recordings.list_recordings(root)
    _one_line(e, "c_bare.db3", "metadata.yaml is missing")
    os.remove(root / "c_bare.db3")
    os.makedirs(root / "c_folder")
    shutil.copy(os.path.join(db3, "db.db3"), root / "c_folder" / "db.db3")
    with pytest.raises(DataFormatError) as e:
        recordings.list_recordings(root)
    _one_line(e, "c_folder", "db.db3", "metadata.yaml is missing")


@pytest.mark.timeout(60, method="thread")
@pytest.mark.parametrize("where", ["ros2_storage", "csv", "tum", "bag"])
def test_a_fifo_in_place_of_a_recording_file_is_refused_before_any_open(tmp_path, seq, other,
                                                                          where):
    """A FIFO that nothing writes blocks any open of it: the loaders refuse it from its
    ``os.stat``. Should one wait on it, the thread timeout ends the run (sqlite retries an
    interrupted open, so a signal could not)."""
    root = tmp_path / "recs"
    _two(root, seq, other)
    if where == "ros2_storage":
        bag = rf.write_seq("sqlite3", str(root / "c"), seq)
        fifo = os.path.join(bag, "c.db3")
    elif where == "bag":
        fifo = str(root / "c.bag")
    else:
        fifo = str(root / f"a.{where}")
    if os.path.exists(fifo):
        os.remove(fifo)
    os.mkfifo(fifo)
    splits = {"train": ("a", "c") if where == "ros2_storage" else ("a",), "test": ("b",)}
    c = _config(root, **splits)
    for call in (lambda: recordings.describe(c.data), lambda: recordings.resolve(c.data),
                 lambda: _load(root, **splits)):
        with pytest.raises(DataFormatError) as e:
            call()
        _one_line(e, fifo, "FIFO", "refused before opening")


# --------------------------------------------------------------------------------------------
# One set of physical bounds in every reader
# --------------------------------------------------------------------------------------------
def _write(fmt, base, seq, t_ns=None, acc=None, pos=None, gyro=None):
    t_ns = rf.stamps(seq) if t_ns is None else t_ns
    return rf.write(fmt, base, t_ns, seq.gyro if gyro is None else gyro,
                    seq.acc if acc is None else acc, rf.stamps(seq),
                    seq.pos if pos is None else pos, rf.rdf.matrix_to_quat_xyzw(seq.rot))


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_a_bag_value_outside_the_physical_bounds_is_one_line(tmp_path, seq, fmt):
    acc = seq.acc.copy()
    acc[100, 0] = 5e4  # m/s^2: no IMU reports it
    with pytest.raises(DataFormatError) as e:
        recordings.read_recording(_write(fmt, tmp_path / "acc", seq, acc=acc))
    _one_line(e, "topic /imu, message 101", "linear_acceleration.x = 50000.0 m/s^2",
              "physical bound", "<= 1000 m/s^2")
    pos = seq.pos.copy()
    pos[50] = (1e12, 0.0, 0.0)
    with pytest.raises(DataFormatError) as e:
        recordings.read_recording(_write(fmt, tmp_path / "pos", seq, pos=pos))
    _one_line(e, "topic /truth, message 51", "position", "norm 1e+12 m", "1e+07 m")


@pytest.mark.parametrize("fmt", ["ros1", "csv_tum", "euroc"])
def test_the_bounds_hold_the_samples_in_the_units_given(tmp_path, fmt):
    """A recording (bag, CSV + TUM, EuRoC folder) in deg/s turning up to 290 deg/s: inside the
    bound once ``gyro_scale`` makes it rad/s (the bound applies to the scaled samples, as
    predict's reader of the CSV alone applies it too); without it, one line naming where."""
    from pidio_jax.data import inputs

    fast = synthetic.simulate_sequence("aggressive", 3.0, rate_hz=100, seed=2)
    path = _write(fmt, tmp_path / "deg", fast, gyro=np.degrees(fast.gyro))
    assert np.abs(np.degrees(fast.gyro)).max() > 100.0
    (part,) = recordings.read_recording(path, gyro_scale=np.pi / 180)
    np.testing.assert_allclose(part.gyro, fast.gyro, rtol=1e-12)
    with pytest.raises(DataFormatError) as e:
        recordings.read_recording(path)
    where = {"ros1": "topic /imu, message", "csv_tum": "deg.csv, line",
             "euroc": "data.csv, line"}[fmt]
    msg = _one_line(e, where, "rad/s is outside the physical bound")
    assert fmt != "ros1" or "in deg/s?" in msg
    if fmt == "csv_tum":  # the CSV without its truth, as predict reads it
        os.remove(tmp_path / "deg.tum")
        (alone,) = inputs.read_input(path, "auto", 0.2, {"gyro_scale": np.pi / 180})
        np.testing.assert_allclose(alone.gyro, fast.gyro, rtol=1e-12)


def test_tum_and_csv_values_outside_the_bounds_are_one_line_naming_the_line(tmp_path, seq):
    from pidio_jax.data import tum

    pos = seq.pos.copy()
    pos[20, 1] = 1e300
    path = _write("csv_tum", tmp_path / "pos", seq, pos=pos)
    with pytest.raises(DataFormatError) as e:  # was a LinAlgError traceback
        recordings.read_recording(path)
    _one_line(e, "pos.tum, line 22", "y = 1e+300", "1e+07 m")  # 1 header line
    t_ns = rf.stamps(seq)
    stray = t_ns.copy()
    stray[-1] += int(2e6 * 1e9)  # a stamp 23 days after the others
    path = _write("csv_tum", tmp_path / "stray", seq, t_ns=stray)
    with pytest.raises(DataFormatError) as e:
        recordings.read_recording(path)
    _one_line(e, "stray.csv, line 301", "t - t[0] = ", "<= 1e+06 s")
    (tmp_path / "huge.tum").write_text("1e300 0 0 0 0 0 0 1\n1e300 0 0 0 0 0 0 1\n")
    with pytest.raises(DataFormatError) as e:
        tum.read_tum(tmp_path / "huge.tum")
    _one_line(e, "huge.tum, line 1", "t = 1e+300")


def test_a_plain_csv_value_outside_the_bounds_names_its_line_past_comments_and_blanks(
        tmp_path):
    """A plain IMU CSV with a header, a comment and a blank line before its rows: the gyro
    value of the third row (line 6 of the file) over the bound is named with that line, in
    rad/s and, read in deg/s (``gyro_scale``), with the factor."""
    from pidio_jax.data import plain_csv

    rows = ["0.00,0,0,0,0,0,9.8", "0.01,0,0,0,0,0,9.8", "0.02,0,300,0,0,0,9.8"]
    path = tmp_path / "imu.csv"
    path.write_text("t,wx,wy,wz,ax,ay,az\n# phone, left pocket\n\n" + "\n".join(rows) + "\n")
    with pytest.raises(DataFormatError) as e:
        plain_csv.read_plain_csv(path)
    _one_line(e, "imu.csv, line 6", "wy (column 3) = 300.0 rad/s", "<= 100 rad/s")
    plain_csv.read_plain_csv(path, gyro_scale=np.pi / 180)  # 300 deg/s is within the bound
    path.write_text(path.read_text().replace(",300,", ",9000,"))
    with pytest.raises(DataFormatError) as e:
        plain_csv.read_plain_csv(path, gyro_scale=np.pi / 180)
    _one_line(e, "imu.csv, line 6", "wy (column 3) = 9000.0 (x 0.0174533 = 157.08 rad/s)")


# --------------------------------------------------------------------------------------------
# Units per recording
# --------------------------------------------------------------------------------------------
def test_a_folder_mixing_units_reads_each_recording_in_its_declared_units(tmp_path, seq, other,
                                                                        capsys):
    import json
    import warnings

    from experiments import data_tables

    root = tmp_path / "recs"
    root.mkdir()
    rf.write_seq("csv_tum", str(root / "a_si"), seq)
    t = rf.stamps(other)
    rf.write("ros1", str(root / "b_deg_g"), t, np.degrees(other.gyro), other.acc / 9.80665, t,
             other.pos, rf.rdf.matrix_to_quat_xyzw(other.rot))
    (root / "b_deg_g.units.json").write_text(json.dumps({"gyro": "deg/s", "acc": "g"}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the sidecar is part of its recording, not skipped
        out = _load(root, train=("a_si",), test=("b_deg_g",))
        rows = {r["name"]: r for r in recordings.describe(_config(root).data)}
    (b,) = out["test"]
    np.testing.assert_allclose(b.acc, other.acc, rtol=1e-12)
    np.testing.assert_allclose(b.gyro, other.gyro, rtol=1e-12)
    np.testing.assert_array_equal(out["train"][0].acc, seq.acc)
    assert (rows["a_si"]["units"], rows["b_deg_g"]["units"]) == ("rad/s, m/s^2", "deg/s, g")
    data_tables.describe_recordings(_config(root).data)
    assert "| deg/s, g |" in capsys.readouterr().out
    (root / "b_deg_g.units.json").write_text(json.dumps({"gyro": "rpm"}))
    with pytest.raises(DataFormatError) as e:
        _load(root, train=("a_si",), test=("b_deg_g",))
    _one_line(e, "b_deg_g.units.json", "unknown unit 'rpm'")


def test_predict_reads_a_recording_in_the_units_its_sidecar_declares(tmp_path, other):
    """The input reader of predict (:func:`pidio_jax.data.inputs.read_input`, with the options
    of a model trained on recordings in rad/s and m/s^2) applies the recording's own
    ``NAME.units.json``: a recording written in deg/s and g, with its truth and as the IMU
    alone, reads as the same samples in rad/s and m/s^2."""
    import json

    from pidio_jax.data import inputs

    opts = recordings.options(_config(tmp_path).data)
    t = rf.stamps(other)
    path = rf.write("csv_tum", str(tmp_path / "deg_g"), t, np.degrees(other.gyro),
                    other.acc / 9.80665, t, other.pos, rf.rdf.matrix_to_quat_xyzw(other.rot))
    (tmp_path / "deg_g.units.json").write_text(json.dumps({"gyro": "deg/s", "acc": "g"}))
    for label in ("with its truth", "the IMU alone"):
        (part,) = inputs.read_input(path, "auto", 0.2, opts)
        np.testing.assert_allclose(part.gyro, other.gyro, rtol=1e-12, err_msg=label)
        np.testing.assert_allclose(part.acc, other.acc, rtol=1e-12, err_msg=label)
        (tmp_path / "deg_g.tum").unlink(missing_ok=True)  # then: the IMU alone


# --------------------------------------------------------------------------------------------
# Bounded memory for every text format
# --------------------------------------------------------------------------------------------
def test_a_tum_file_has_the_size_and_line_limits_of_every_text_reader(tmp_path):
    from pidio_jax.data import euroc, parsing, tum

    huge = tmp_path / "huge.tum"
    with open(huge, "wb") as f:  # sparse: no disk used, 2 GiB of zero bytes, no newline
        f.truncate(2 << 30)
    for read in (tum.read_tum, lambda p: euroc.parse_asl_csv(p, ("timestamp", "a"))):
        with pytest.raises(DataFormatError) as e:
            read(str(huge))
        _one_line(e, "huge.tum: file is 2147483648 bytes, larger than any recording")
    long = tmp_path / "long.tum"
    long.write_text("1 0 0 0 0 0 0 1\n" + "2 " * parsing.MAX_LINE_CHARS + "\n")
    with pytest.raises(DataFormatError) as e:
        tum.read_tum(long)
    _one_line(e, "long.tum, line 2", "line longer than 65536 characters")


def test_the_text_readers_allocate_their_rows_once(tmp_path, seq, monkeypatch):
    """The TUM, plain CSV and EuRoC readers size their row buffers from the file's line count
    (no doubling: the rows' arrays are the memory held) and give the rows written back."""
    from pidio_jax.data import euroc, parsing, plain_csv, tum

    grown = []
    append = parsing.RowBuffer.append

    def spy(self, values):
        if self.n == self.buf.shape[0]:
            grown.append(self.buf.shape)
        append(self, values)

    monkeypatch.setattr(parsing.RowBuffer, "append", spy)
    csv = rf.write_seq("csv_tum", str(tmp_path / "rec"), seq)
    folder = rf.write_seq("euroc", str(tmp_path / "asl"), seq)
    t, pos, quat = tum.read_tum(tum.tum_path_for(csv))
    np.testing.assert_array_equal(pos, seq.pos)
    tc, gyro, _ = plain_csv.read_plain_csv(csv)
    np.testing.assert_array_equal(gyro, seq.gyro)
    a = euroc.read_asl_tables(folder)
    np.testing.assert_array_equal(a.imu[:, 0:3], seq.gyro)
    assert len(t) == len(tc) == len(a.imu_t_ns) == len(seq) > 256 and not grown
