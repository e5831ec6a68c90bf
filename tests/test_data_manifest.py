"""Every run remembers its data: the workdir's ``data_manifest.json`` (what each split held),
checked by evaluating and resuming before anything is written. The workdir is the session
fixture ``trained_recordings`` (tests/trained.py: a folder of every recording layout), copied
with its folder by the tests that change the data or write."""

import hashlib
import json
import os
import shutil
import struct

import numpy as np
import pytest

from pidio_jax import evaluation, training
from pidio_jax.data import ImuSequence, manifest
from pidio_jax.errors import DataChangedError


def _copy(fx, tmp_path):
    """A writable copy of the recordings folder and the workdir of the session fixture
    ``trained_recordings``, the copy's ``config.json`` pointing at the copied folder (as a
    user's moved data folder): (root, workdir)."""
    root = shutil.copytree(fx["root"], tmp_path / "recs")
    work = shutil.copytree(fx["workdir"], tmp_path / "w")
    path = os.path.join(work, "config.json")
    saved = json.load(open(path))
    saved["data"]["root"] = str(root)
    with open(path, "w") as f:
        json.dump(saved, f)
    return str(root), str(work)


def _state(work):
    """The bytes of results.json, metrics.jsonl and every checkpoint file of ``work``."""
    out = {}
    for folder, _, files in os.walk(work):
        for f in files:
            rel = os.path.relpath(os.path.join(folder, f), work)
            if rel == "results.json" or rel == "metrics.jsonl" or rel.startswith("checkpoints"):
                with open(os.path.join(folder, f), "rb") as fh:
                    out[rel] = fh.read()
    return out


def test_the_digest_is_sha256_of_the_float64_arrays_in_order():
    rng = np.random.default_rng(0)
    n = 3
    seq = ImuSequence("s", np.arange(n) * 0.01, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                      np.tile(np.eye(3), (n, 1, 1)), rng.normal(size=(n, 3)), None, meta={})
    raw = b"".join(struct.pack("<d", float(x)) for a in (seq.t, seq.gyro, seq.acc, seq.pos,
                                                         seq.rot) for x in a.reshape(-1))
    assert manifest.digest(seq) == hashlib.sha256(raw).hexdigest()


@pytest.mark.slow  # the trained_recordings session fixture trains
def test_the_manifest_names_each_recording_of_each_split(trained_recordings):
    fx = trained_recordings
    saved = json.load(open(os.path.join(fx["workdir"], manifest.MANIFEST_FILE)))
    test = saved["splits"]["test"]
    assert [(e["name"], e["format"], e["path"], e["samples"]) for e in test] == [
        ("g_euroc", "euroc", "g_euroc/mav0/imu0/data.csv", len(fx["seqs"]["g_euroc"]))]
    train = {e["name"]: e for e in saved["splits"]["train"]}
    assert sorted(train) == ["a_ros1", "b_ros2", "c_mcap", "d_csv", "e_humble_db3",
                             "f_humble_mcap"]
    assert (train["d_csv"]["format"], train["d_csv"]["path"]) == ("csv_tum", "d_csv.csv")
    assert all(len(e["sha256"]) == 64 for s in saved["splits"].values() for e in s)


@pytest.mark.slow  # the trained_recordings session fixture trains
def test_evaluate_refuses_changed_or_missing_data_and_leaves_the_results(trained_recordings,
                                                                          tmp_path):
    root, work = _copy(trained_recordings, tmp_path)
    before = _state(work)
    assert "results.json" in before and any(k.startswith("checkpoints") for k in before)
    path = os.path.join(root, "d_csv.csv")
    original = open(path).read()
    lines = original.splitlines(keepends=True)
    fields = lines[10].split(",")
    fields[1] = f"{float(fields[1]) + 0.01:.9f}"  # one gyro value of one training recording
    try:
        with open(path, "w") as f:
            f.write("".join(lines[:10] + [",".join(fields)] + lines[11:]))
        with pytest.raises(DataChangedError) as e:
            evaluation.evaluate(work)
        msg = str(e.value)
        assert "\n" not in msg and "'d_csv'" in msg and "changed" in msg
        assert "e_humble_db3" not in msg and "--accept_changed_data" in msg
        assert _state(work) == before
    finally:
        with open(path, "w") as f:
            f.write(original)

    moved = os.path.join(os.path.dirname(root), "g_euroc")
    shutil.move(os.path.join(root, "g_euroc"), moved)
    try:  # the default split would now test on f_humble_mcap, a training recording
        with pytest.raises(DataChangedError, match=r"test recording 'g_euroc' \(g_euroc/mav0/imu0/"
                           r"data.csv\) is missing; test recording 'f_humble_mcap' "
                           r"\(f_humble_mcap\) was not in it"):
            evaluation.evaluate(work)
        assert _state(work) == before
        res = evaluation.evaluate(work, accept_changed_data=True)
        assert list(res["sequences"]) == ["f_humble_mcap"]
        saved = json.load(open(os.path.join(work, "results.json")))
        assert any("'g_euroc'" in d and "missing" in d for d in saved["data_changed"])
        assert "accepted with --accept_changed_data" in open(
            os.path.join(work, "results.md")).read()
    finally:
        shutil.move(moved, os.path.join(root, "g_euroc"))
    res = evaluation.evaluate(work)  # the data restored: evaluated as before
    assert list(res["sequences"]) == ["g_euroc"] and "data_changed" not in res
    assert "data_changed" not in json.load(open(os.path.join(work, "results.json")))


@pytest.mark.slow  # the trained_recordings session fixture trains
def test_resuming_on_changed_data_is_refused_before_anything_is_written(trained_recordings,
                                                                         tmp_path):
    from trained import recordings_train_config

    root, work = _copy(trained_recordings, tmp_path)
    before = _state(work)
    config_before = open(os.path.join(work, "config.json"), "rb").read()
    path = os.path.join(root, "d_csv.csv")
    original = open(path).read()
    cfg = recordings_train_config(root)
    cfg.num_epochs = 2  # one more epoch: a resume
    try:
        with open(path, "w") as f:  # the last samples cut away
            f.write("".join(original.splitlines(keepends=True)[:-50]))
        with pytest.raises(DataChangedError,
                           match=r"train recording 'd_csv'.*Refusing to resume training"):
            training.train_and_evaluate(cfg, work)
        assert _state(work) == before
        assert open(os.path.join(work, "config.json"), "rb").read() == config_before
    finally:
        with open(path, "w") as f:
            f.write(original)


@pytest.mark.slow  # the trained_recordings session fixture trains
def test_a_workdir_without_a_manifest_records_one_on_first_use(trained_recordings, tmp_path):
    work = trained_recordings["workdir"]
    copy = str(tmp_path / "old")
    shutil.copytree(work, copy)
    os.remove(os.path.join(copy, manifest.MANIFEST_FILE))
    evaluation.evaluate(copy)
    assert (json.load(open(os.path.join(copy, manifest.MANIFEST_FILE)))
            == json.load(open(os.path.join(work, manifest.MANIFEST_FILE))))


@pytest.mark.slow  # the trained_recordings session fixture trains
def test_rerunning_a_finished_recordings_run_reads_no_recording(trained_recordings, tmp_path,
                                                                 monkeypatch):
    """A rerun of the finished recordings run (``data.rate_hz=0``: measured) is recognised from
    the workdir alone, its saved rate taken for the check: no recording is opened. With one
    more epoch asked for, the files are measured as a fresh run measures them (rate 100 Hz)
    before training goes on: one of them replaced by a 200 Hz recording, the folder is refused
    as not at one rate, before anything is written."""
    from trained import recordings_train_config

    from pidio_jax.data import recordings

    root, work = _copy(trained_recordings, tmp_path)
    config = recordings_train_config(root)
    assert int(config.data.rate_hz) == 0
    read = []
    real = recordings.read_recording
    monkeypatch.setattr(recordings, "read_recording",
                        lambda *a, **k: read.append(a[0]) or real(*a, **k))
    before = _state(work)
    out = training.train_and_evaluate(config, work)
    assert read == [] and out["step"] == 2 and _state(work) == before

    config = recordings_train_config(root)
    config.num_epochs = 2

    class Stop(Exception):
        pass

    def stop(config, *args):  # the training that would follow: the rate it was given
        raise Stop(int(config.data.rate_hz))

    monkeypatch.setattr(training, "_train", stop)
    with pytest.raises(Stop) as e:
        training.train_and_evaluate(config, work)
    assert read and e.value.args == (100,)

    # the csv recording replaced by one at 200 Hz: measured, the folder is not at one rate
    import recording_fixtures as rf

    from pidio_jax.data import synthetic
    from pidio_jax.errors import ConfigError

    for f in os.listdir(root):
        if f.startswith("d_csv"):
            os.remove(os.path.join(root, f))
    rf.write_seq("csv_tum", os.path.join(root, "d_csv"),
                 synthetic.simulate_sequence("handheld", 25.0, rate_hz=200, seed=13))
    config = recordings_train_config(root)
    config.num_epochs = 2
    before = _state(work)
    with pytest.raises(ConfigError, match=r"not at one rate.*d_csv 200 Hz"):
        training.train_and_evaluate(config, work)
    assert _state(work) == before
