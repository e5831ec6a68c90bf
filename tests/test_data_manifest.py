"""Every run remembers its data: the workdir's ``data_manifest.json`` (what each split held),
checked by evaluating and resuming before anything is written."""

import hashlib
import json
import os
import shutil
import struct

import numpy as np
import pytest
import recording_fixtures as rf

from experiments.configs import recordings as recordings_config
from pidio_jax import evaluation, training
from pidio_jax.data import ImuSequence, manifest, synthetic
from pidio_jax.errors import DataChangedError

NAMES = ("a_walk", "b_walk", "c_walk")  # c_walk, the last by name, is the default test


def _tiny(root):
    c = recordings_config.get_config("raw,quick")
    c.data.root, c.data.cache_dir = root, ""
    c.model.hidden, c.model.fc_features = 8, (8,)
    c.batch_size, c.max_train_windows, c.max_val_windows = 8, 16, 8
    c.num_epochs, c.log_every_steps = 1, 1
    return c


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny workdir trained and evaluated on a folder of three CSV + TUM recordings."""
    base = tmp_path_factory.mktemp("manifest")
    root = base / "recs"
    root.mkdir()
    samples = {}
    for i, name in enumerate(NAMES):
        seq = synthetic.simulate_sequence("handheld", 22.0, rate_hz=100, seed=20 + i)
        rf.write_seq("csv_tum", str(root / name), seq)
        samples[name] = len(seq)
    work = str(base / "w")
    training.train_and_evaluate(_tiny(str(root)), work)
    evaluation.evaluate(work)
    return str(root), work, samples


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


@pytest.mark.slow
def test_the_manifest_names_each_recording_of_each_split(trained):
    root, work, samples = trained
    saved = json.load(open(os.path.join(work, manifest.MANIFEST_FILE)))
    test = saved["splits"]["test"]
    assert [(e["name"], e["format"], e["path"], e["samples"]) for e in test] == [
        ("c_walk", "csv_tum", "c_walk.csv", samples["c_walk"])]
    assert sorted(e["name"] for e in saved["splits"]["train"]) == ["a_walk", "b_walk"]
    assert all(len(e["sha256"]) == 64 for s in saved["splits"].values() for e in s)


@pytest.mark.slow
def test_evaluate_refuses_changed_or_missing_data_and_leaves_the_results(trained, caplog):
    root, work, _ = trained
    before = _state(work)
    assert "results.json" in before and any(k.startswith("checkpoints") for k in before)
    path = os.path.join(root, "a_walk.csv")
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
        assert "\n" not in msg and "'a_walk'" in msg and "changed" in msg
        assert "b_walk" not in msg and "--accept_changed_data" in msg
        assert _state(work) == before
    finally:
        with open(path, "w") as f:
            f.write(original)

    moved = os.path.join(os.path.dirname(root), "c_walk.csv")
    shutil.move(os.path.join(root, "c_walk.csv"), moved)
    shutil.move(os.path.join(root, "c_walk.tum"), moved[:-4] + ".tum")
    try:  # the default split would now test on b_walk, a training recording
        with pytest.raises(DataChangedError, match=r"test recording 'c_walk' \(c_walk.csv\) is "
                           r"missing; test recording 'b_walk' \(b_walk.csv\) was not in it"):
            evaluation.evaluate(work)
        assert _state(work) == before
        res = evaluation.evaluate(work, accept_changed_data=True)
        assert list(res["sequences"]) == ["b_walk"]
        saved = json.load(open(os.path.join(work, "results.json")))
        assert any("'c_walk'" in d and "missing" in d for d in saved["data_changed"])
        assert "accepted with --accept_changed_data" in open(
            os.path.join(work, "results.md")).read()
    finally:
        shutil.move(moved, os.path.join(root, "c_walk.csv"))
        shutil.move(moved[:-4] + ".tum", os.path.join(root, "c_walk.tum"))
    res = evaluation.evaluate(work)  # the data restored: evaluated as before
    assert list(res["sequences"]) == ["c_walk"] and "data_changed" not in res
    assert "data_changed" not in json.load(open(os.path.join(work, "results.json")))


@pytest.mark.slow
def test_resuming_on_changed_data_is_refused_before_anything_is_written(trained):
    root, work, _ = trained
    before = _state(work)
    config_before = open(os.path.join(work, "config.json"), "rb").read()
    path = os.path.join(root, "b_walk.csv")
    original = open(path).read()
    cfg = _tiny(root)
    cfg.num_epochs = 2  # one more epoch: a resume
    try:
        with open(path, "w") as f:  # the last samples cut away
            f.write("".join(original.splitlines(keepends=True)[:-50]))
        with pytest.raises(DataChangedError,
                           match=r"train recording 'b_walk'.*Refusing to resume training"):
            training.train_and_evaluate(cfg, work)
        assert _state(work) == before
        assert open(os.path.join(work, "config.json"), "rb").read() == config_before
    finally:
        with open(path, "w") as f:
            f.write(original)


@pytest.mark.slow
def test_a_workdir_without_a_manifest_records_one_on_first_use(trained, tmp_path):
    root, work, _ = trained
    copy = str(tmp_path / "old")
    shutil.copytree(work, copy)
    os.remove(os.path.join(copy, manifest.MANIFEST_FILE))
    evaluation.evaluate(copy)
    assert (json.load(open(os.path.join(copy, manifest.MANIFEST_FILE)))
            == json.load(open(os.path.join(work, manifest.MANIFEST_FILE))))
