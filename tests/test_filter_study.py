"""The filter study's recordings folder (``experiments.filter_study.write_recording_folder``):
the formats and counts it states, read back by the recordings source, written once; the
recordings runs' config; their table."""

import json
import os

import numpy as np
import pytest

from experiments import filter_study as fs
from experiments import tables
from pidio_jax import data
from pidio_jax.data import list_recordings, read_recording

#: The source's format of each written format (both ROS 2 storages read as "ros2").
SOURCE_FORMAT = {"ros1": "ros1", "sqlite3": "ros2", "mcap": "ros2", "csv_tum": "csv_tum",
                 "euroc": "euroc"}


def _files(folder):
    """{path relative to folder: (size, mtime_ns)} of every file under it."""
    out = {}
    for d, _, names in os.walk(folder):
        for n in names:
            st = os.stat(os.path.join(d, n))
            out[os.path.relpath(os.path.join(d, n), folder)] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """The study's folder (its count of recordings), 3 s each: (folder, the marker's content)."""
    root = str(tmp_path_factory.mktemp("filter_study") / "folder")
    return root, fs.write_recording_folder(root, duration_s=3.0)


def test_folder_formats_and_counts(folder):
    root, made = folder
    assert made["written"] and os.path.isfile(root + ".json")
    names = fs.recording_names()
    assert len(names) == fs.RECORDING_COUNT == 12
    assert [f for _, f in names[:5]] == list(fs.RECORDING_FORMATS)  # formats in turn
    assert {f for _, f in names} == {"ros1", "sqlite3", "mcap", "csv_tum", "euroc"}
    listed = list_recordings(root)
    assert [(n, f) for n, _, f in listed] == [(n, SOURCE_FORMAT[f]) for n, f in names]
    for name, fmt in names:  # each ROS 2 bag of its own storage
        if fmt in ("sqlite3", "mcap"):
            ext = ".db3" if fmt == "sqlite3" else ".mcap"
            assert [e for e in os.listdir(os.path.join(root, name)) if e.endswith(ext)]
    for name, path, _ in listed:
        (seq,) = read_recording(path)
        rec = made["recordings"][name]
        assert rec["samples"] == seq.t.size == 300
        assert seq.meta["rate_hz"] == pytest.approx(fs.RECORDING_RATE_HZ)
        assert np.all(np.isfinite(seq.pos)) and seq.rot.shape == (300, 3, 3)
    assert made["splits"] == {"train": [n for n, _ in names[:-2]],
                              "test": [n for n, _ in names[-2:]]}


def test_folder_rerun_writes_nothing(folder):
    root, _ = folder
    before, marker = _files(root), os.stat(root + ".json").st_mtime_ns
    again = fs.write_recording_folder(root, duration_s=3.0)
    assert not again["written"]
    assert _files(root) == before and os.stat(root + ".json").st_mtime_ns == marker
    with pytest.raises(Exception, match="another recordings folder"):
        fs.write_recording_folder(root, duration_s=4.0)


def test_interrupted_write_is_redone(tmp_path):
    root = str(tmp_path / "folder")
    os.makedirs(os.path.join(root, "rec00_ros1.bag"))  # a half-written recording, no marker
    made = fs.write_recording_folder(root, count=2, duration_s=3.0)
    assert made["written"] and sorted(os.listdir(root)) == ["rec00_ros1.bag", "rec01_sqlite3"]
    open(os.path.join(root, "notes.txt"), "w").close()
    os.remove(root + ".json")
    with pytest.raises(Exception, match="notes.txt: not a recording"):
        fs.write_recording_folder(root, count=2, duration_s=3.0)


def test_recordings_config_splits(folder):
    root, made = folder
    config = fs.make_recordings_config("head_nll", 1, "quick", root)
    assert config.data.source == "recordings" and config.data.root == os.path.abspath(root)
    assert config.filter.preset == "handheld" and config.seed == 1
    assert config.loss == "nll" and config.model.uncertainty == "diagonal"
    config.data.val_fraction = 0.7  # a tail of one 2 s window of the 3 s recordings
    data.resolve(config.data, data.new_load_state(config.data))
    splits = data.load_splits(config.data)
    assert sorted(s.name for s in splits["test"]) == made["splits"]["test"]
    assert sorted({s.name for s in splits["train"]}) == made["splits"]["train"]
    # the synthetic runs' overrides as their summaries recorded them
    assert fs.overrides("handheld", "fixed", 2, "quick") == {
        "model.uncertainty": "none", "loss": "geodesic", "seed": 2, "filter.preset": "handheld"}


def test_recordings_table_by_hand(tmp_path):
    base = tmp_path / "results" / "filter_study" / "recordings"
    for seed, ate in ((0, 1.0), (1, 2.0)):
        d = base / f"fixed_seed{seed}"
        d.mkdir(parents=True)
        avg = {"filter": {"ate": ate, "rte_60s": 0.5, "nees": 6.0},
               "network (chained)": {"ate": 3.0, "rte_60s": 1.5, "nees": None},
               "IMU alone": {"ate": 40.0, "rte_60s": 20.0, "nees": 2.0},
               "standing still": {"ate": 5.0, "rte_60s": 2.0, "nees": None}}
        (d / "summary.json").write_text(json.dumps(
            {"domain": "recordings", "variant": "fixed", "seed": seed, "average": avg,
             "step_nees": 7.0}))
    text = tables.filter_study_recordings_table(str(tmp_path))
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]):
            [c.strip() for c in line.strip("|").split("|")[2:]]
            for line in text.splitlines()[2:]}
    assert rows[("no head (fixed Σ), geodesic loss", "filter")] == \
        ["1.5 ± 0.71", "0.5 ± 0", "6 ± 0", "2"]
    assert rows[("no head (fixed Σ), geodesic loss", "network (chained)")][2] == "7 ± 0"
    assert rows[("any", "standing still")] == ["5 ± 0", "2 ± 0", "n/a", "2"]
    assert rows[("head, NLL loss", "not run")] == ["n/a"] * 3 + ["0"]
    assert "recordings" not in tables.filter_study_table(str(tmp_path))  # the synthetic table
