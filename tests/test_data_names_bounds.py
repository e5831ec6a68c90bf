"""Own recordings that cannot vanish, leak or hold impossible values: names matched literally,
one recording under two names refused, the IMU clock never silently repaired, every entry of
the recordings folder loaded or named as skipped, and one set of physical bounds in every
reader (pidio_jax.data.recordings, rosbag, tum, plain_csv, parsing)."""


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
    from experiments import describe_data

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
        describe_data.describe_recordings(c.data)
    table = capsys.readouterr().out
    head = [h.strip() for h in table.splitlines()[1].strip("|").split("|")]
    row = [x.strip() for x in table.splitlines()[3].strip("|").split("|")]
    assert row[0] == "a" and row[head.index("out of order")] == "25"
