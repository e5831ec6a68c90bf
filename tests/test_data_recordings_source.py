"""The recordings source (``data.source="recordings"``): a folder of recordings in mixed
formats, its rate measured, splits by name, and the training, evaluation, prediction and
description of a model on it (the session fixture ``trained_recordings``)."""

import json
import os

import numpy as np
import pytest
import recording_fixtures as rf

from experiments.configs import recordings as recordings_config
from pidio_jax import schema
from pidio_jax.data import load_splits, recordings, resolve, synthetic
from pidio_jax.errors import ConfigError

#: One recording per format, named so that the EuRoC folder is the last (the default test).
MIXED = (("ros1", "a_ros1"), ("sqlite3", "b_ros2"), ("mcap", "c_mcap"), ("csv_tum", "d_csv"),
         ("euroc", "e_euroc"))


def _folder(tmp_path, rate_hz=100, seconds=25.0, formats=MIXED, rates=None):
    root = tmp_path / "recs"
    root.mkdir()
    seqs = {}
    for i, (fmt, name) in enumerate(formats):
        rate = (rates or {}).get(name, rate_hz)
        seqs[name] = synthetic.simulate_sequence("handheld", seconds, rate_hz=rate, seed=10 + i)
        rf.write_seq(fmt, str(root / name), seqs[name])
    return str(root), seqs


def _config(root, **data):
    c = recordings_config.get_config("accurate")
    c.data.root, c.data.cache_dir = root, ""
    for k, v in data.items():
        c.data[k] = v
    return c


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_the_rate_is_measured_and_the_windows_follow_it(tmp_path):
    root, _ = _folder(tmp_path, rate_hz=200, seconds=6.0, formats=MIXED[:2])
    c = _config(root)
    assert (c.data.rate_hz, c.data.window) == (0, 0)  # measured when the recordings load
    resolve(c.data)
    assert (c.data.rate_hz, c.data.window, c.data.chunk, c.data.stride_train,
            c.data.stride_eval) == (200, 400, 20, 20, 400)  # 2 s and 0.1 s at 200 Hz
    schema.validate(c)


def test_recordings_at_different_rates_are_one_line_naming_the_odd_ones(tmp_path):
    root, _ = _folder(tmp_path, seconds=5.0, formats=MIXED[:3], rates={"c_mcap": 200})
    with pytest.raises(ConfigError) as e:
        resolve(_config(root).data)
    msg = str(e.value)
    assert "\n" not in msg and "c_mcap 200 Hz" in msg and "a_ros1" not in msg.split("(")[1]


def test_default_splits_and_names(tmp_path, caplog):
    names = ["walk_1", "walk_2", "run_1", "zz_last"]
    with caplog.at_level("INFO", logger="pidio_jax.data.recordings"):
        got = recordings.split_names(sorted(names), {"train": (), "test": (), "val": ()})
    assert got == {"train": ["run_1", "walk_1", "walk_2"], "test": ["zz_last"], "val": []}
    assert any("testing on the last (zz_last)" in r.getMessage() for r in caplog.records)
    got = recordings.split_names(sorted(names), {"train": ("walk_1", "walk_2"),
                                                 "test": ("run_1",), "val": ("zz_last",)})
    assert got == {"train": ["walk_1", "walk_2"], "test": ["run_1"], "val": ["zz_last"]}
    with pytest.raises(ConfigError, match=r"data\.splits\.test: 'swim' is not the name of a "
                       "recording"):
        recordings.split_names(sorted(names), {"train": ("walk_1",), "test": ("swim",),
                                               "val": ()})
    with pytest.raises(ConfigError, match="walk_1 in both train and test"):
        recordings.split_names(sorted(names), {"train": ("walk_1",), "test": ("walk_1",),
                                               "val": ()})
    with pytest.raises(ConfigError, match="one recording"):
        recordings.split_names(["only"], {"train": (), "test": (), "val": ()})


def test_the_splits_hold_the_recordings_as_written(tmp_path):
    root, seqs = _folder(tmp_path, seconds=6.0, formats=MIXED[:3])
    c = _config(root, val_fraction=0.4)  # a 2.4 s tail: one 2 s window
    c.data.splits.train = ("a_ros1", "c_mcap")
    c.data.splits.test = ("b_ros2",)
    out = load_splits(c.data)
    assert [s.name for s in out["test"]] == ["b_ros2"]
    assert [s.name for s in out["train"]] == ["a_ros1", "c_mcap"]  # their heads; tails: val
    assert [s.name for s in out["val"]] == ["a_ros1/val", "c_mcap/val"]
    b = out["test"][0]
    np.testing.assert_array_equal(b.gyro, seqs["b_ros2"].gyro)
    np.testing.assert_allclose(b.pos, seqs["b_ros2"].pos, atol=1e-9)
    assert c.data.rate_hz == 100
    from pidio_jax import constants

    assert not [k for k, v in vars(recordings).items()  # nothing kept between loads
                if isinstance(v, (dict, list, set)) and not k.startswith("__")
                and v is not vars(constants).get(k)]


def test_the_recordings_options_reach_the_reader(tmp_path):
    """Samples in g read with data.acc_scale; without it, the units check names the cause."""
    root = tmp_path / "recs"
    root.mkdir()
    first = synthetic.simulate_sequence("handheld", 6.0, rate_hz=100, seed=2)
    seq = synthetic.simulate_sequence("handheld", 6.0, rate_hz=100, seed=1)
    for name, s in (("a", first), ("b", seq)):  # two recordings (the same one is refused)
        t = rf.stamps(s)
        rf.write("ros1", str(root / name), t, s.gyro, s.acc / 9.80665, t, s.pos,
                 rf.rdf.matrix_to_quat_xyzw(s.rot))
    from pidio_jax.data.types import DataFormatError

    with pytest.raises(DataFormatError, match="units of g"):
        resolve(_config(str(root)).data)
    c = _config(str(root), acc_scale=9.80665, val_fraction=0.4)
    resolve(c.data)
    out = load_splits(c.data)
    np.testing.assert_allclose(out["test"][0].acc, seq.acc, rtol=1e-12)


@pytest.mark.slow  # the trained_recordings session fixture trains; the predictor compiles
def test_train_evaluate_predict_and_describe_a_folder_of_every_layout(trained_recordings,
                                                                      capsys):
    """The model of the session fixture ``trained_recordings`` (tests/trained.py: the
    recordings config trained on a folder of every layout and evaluated, as ``experiments.train
    --evaluate`` does): its saved config holds the measured rate and the windows it gives, it
    was evaluated on the last recording by name (the EuRoC folder) with finite errors; a ROS 1
    bag, a ROS 2 sqlite3 bag and a CSV + TUM recording read as ``experiments.predict`` reads
    them (:func:`pidio_jax.data.inputs.read_input` with the model's recordings options) hold
    the written samples and truth and give finite errors against it; ``describe_data``'s table
    lists every recording. (``experiments.predict`` itself runs on a Humble bag of the same
    workdir in test_data_rosbag_layouts.py.)"""
    from trained import RECORDING_LAYOUTS

    from experiments import data_tables
    from pidio_jax import evaluation, workdir
    from pidio_jax.data import inputs
    from pidio_jax.predictor import load_predictor

    fx = trained_recordings
    work, root = fx["workdir"], fx["root"]
    saved = json.load(open(os.path.join(work, "config.json")))
    assert (saved["data"]["rate_hz"], saved["data"]["window"]) == (100, 200)
    results = json.load(open(os.path.join(work, "results.json")))
    assert list(results["sequences"]) == ["g_euroc"] == list(fx["results"]["sequences"])
    assert np.isfinite(results["average"]["ate"])
    predictor = load_predictor(work)
    data_cfg = workdir.load_config(work).data
    for name in ("a_ros1", "b_ros2", "d_csv"):
        (part,) = inputs.read_input(fx["paths"][name], "auto", float(data_cfg.max_bridge_s),
                                    recordings.options(data_cfg))
        seq = fx["seqs"][name]
        np.testing.assert_array_equal(part.gyro, seq.gyro, err_msg=name)
        np.testing.assert_allclose(part.pos, seq.pos, atol=1e-9, err_msg=name)
        times, chain = predictor.trajectory(part.t, part.gyro, part.acc, check_inputs=False)
        assert chain.shape == ((seq.t.size - 1) // 200 * 20 + 1, 4, 4), name
        k = np.arange(chain.shape[0]) * predictor.chunk
        gt = np.tile(np.eye(4), (k.size, 1, 1))
        gt[:, :3, :3], gt[:, :3, 3] = part.rot[k], part.pos[k]
        err = evaluation.trajectory_errors(gt[0] @ chain, gt, times, driving=False)
        assert np.isfinite(err["ate"]) and err["ate"] > 0, name
    c = _config(root)
    resolve(c.data)
    schema.validate(c)
    data_tables.describe_recordings(c.data)
    out = capsys.readouterr().out
    for _, name in RECORDING_LAYOUTS:
        assert f"| {name} |" in out
    assert ("| g_euroc | euroc | 25.0 | 100 | 100 | - | rad/s, m/s^2 | 0 | 0 | 0 | 0 | 1 | test |"
            in out)


def test_two_loads_in_one_process_share_nothing(tmp_path, monkeypatch, caplog):
    """Each load has its own LoadLog: the recordings its resolve read reach its own load only
    (each file read once in a load; a load whose windows come from the cache, resolve only,
    leaves nothing to the next), and each load logs its default split."""
    root, _ = _folder(tmp_path, seconds=4.0, formats=MIXED[:2])
    reads = []
    read = recordings.read_recording
    monkeypatch.setattr(recordings, "read_recording",
                        lambda path, **kw: reads.append(os.path.basename(path)) or read(path, **kw))
    ids = {"train": (), "test": (), "val": ()}
    with caplog.at_level("INFO", logger="pidio_jax.data.recordings"):
        first = _config(root)
        recordings.resolve(first.data, recordings.LoadLog())  # resolve only
        recordings.load(first.data, ids, recordings.LoadLog())  # another load: reads itself
        for _ in range(2):
            c = _config(root)
            log = recordings.LoadLog()
            recordings.resolve(c.data, log)
            out = recordings.load(c.data, ids, log)
            assert [s.name for s in out["test"]] == ["b_ros2"] and log.read == {}
    assert reads == ["a_ros1.bag", "b_ros2"] * 4
    said = [r for r in caplog.records if "testing on the last (b_ros2)" in r.getMessage()]
    assert len(said) == 4


# --------------------------------------------------------------------------------------------
# The rate, the splits and the folder's entries, each rule at its edge
# --------------------------------------------------------------------------------------------
def _clocked_folder(tmp_path, factors, rate_hz=100, seconds=5.0):
    """CSV + TUM recordings ``r<k>`` of one sequence whose clock runs ``factor`` times as
    fast (rate ``rate_hz * factor``), truth at the IMU instants."""
    import real_data_fixtures as rdf

    root = tmp_path / "clocked"
    root.mkdir(parents=True)
    seq = synthetic.simulate_sequence("handheld", seconds, rate_hz=rate_hz, seed=3)
    quat = rdf.matrix_to_quat_xyzw(seq.rot)
    for k, f in enumerate(factors):
        t_ns = rf.T0_NS + np.round(seq.t * 1e9 / f).astype(np.int64)
        rf.write("csv_tum", root / f"r{k}", t_ns, seq.gyro, seq.acc, t_ns, seq.pos, quat)
    return str(root)


def test_recordings_two_percent_apart_are_not_one_rate(tmp_path):
    """The recordings of a run agree within 1 %: 102 Hz beside two at 100 Hz is named, 100.5 Hz
    is not."""
    with pytest.raises(ConfigError) as e:
        resolve(_config(_clocked_folder(tmp_path / "a", (1.0, 1.0, 1.02))).data)
    assert "r2 102 Hz" in str(e.value) and "r0" not in str(e.value).split("(")[1]
    c = _config(_clocked_folder(tmp_path / "b", (1.0, 1.0, 1.005)))
    resolve(c.data)
    assert c.data.rate_hz == 100


def test_the_measured_rate_is_rounded_to_a_whole_hz(tmp_path):
    """199.97 Hz (a clock 0.015 % slow) is data.rate_hz=200, not 199."""
    c = _config(_clocked_folder(tmp_path, (199.97 / 200, 199.97 / 200), rate_hz=200, seconds=3.0))
    resolve(c.data)
    assert c.data.rate_hz == 200 and c.data.window == 400
    c = _config(_clocked_folder(tmp_path / "low", (100.4 / 100, 100.4 / 100), seconds=3.0))
    resolve(c.data)
    assert c.data.rate_hz == 100


def test_split_names_match_whole_names_not_prefixes():
    names = ["V1_01", "V1_02", "V2_01"]
    for entry in ("V1_0", "V1_0*"):
        with pytest.raises(ConfigError, match=r"data\.splits\.train: 'V1_0\*?' is not the name "
                           "of a recording"):
            recordings.split_names(names, {"train": (entry,), "test": ("V2_01",), "val": ()})
    got = recordings.split_names(names, {"train": ("V1_01", "V1_02"), "test": ("V2_01",),
                                         "val": ()})
    assert got["train"] == ["V1_01", "V1_02"]


def test_a_dangling_link_among_the_recordings_is_named(tmp_path):
    root, _ = _folder(tmp_path, seconds=3.0, formats=MIXED[:2])
    os.symlink(os.path.join(root, "gone.bag"), os.path.join(root, "c_link.bag"))
    with pytest.warns(UserWarning, match=r"c_link\.bag: a link to .*gone\.bag, which does not "
                      "exist; skipped"):
        found = recordings.list_recordings(root)
    assert [n for n, _, _ in found] == ["a_ros1", "b_ros2"]


@pytest.mark.slow  # the windows and PI features of three 25 s recordings, twice
def test_a_training_load_reads_each_recording_once(tmp_path, monkeypatch):
    """What training does, through the data package: the load state of ``new_load_state``
    given to ``resolve`` (the rate measured) and to ``training_arrays`` (the windows) lets the
    load take the recordings the resolve read: each file is read once, and the windows equal
    those of a load that read everything itself."""
    from pidio_jax import data

    root, _ = _folder(tmp_path, seconds=25.0, formats=MIXED[:3])
    reads = []
    read = recordings.read_recording
    monkeypatch.setattr(recordings, "read_recording",
                        lambda path, **kw: reads.append(os.path.basename(path)) or read(path, **kw))
    config = _config(root)
    config.data.cache_dir = ""
    state = data.new_load_state(config.data)
    assert isinstance(state, recordings.LoadLog)
    data.resolve(config.data, state)
    shared = data.training_arrays(config, state)
    assert sorted(reads) == sorted(set(reads)) and len(reads) == 3, reads
    alone = data.training_arrays(_config(root))  # its own state: reads every file again
    assert len(reads) == 6
    np.testing.assert_array_equal(shared["train"].input_view("accurate"),
                                  alone["train"].input_view("accurate"))
