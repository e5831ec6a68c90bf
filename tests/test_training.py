"""End-to-end tests of pidio_jax.training on a tiny synthetic config (seconds on 2 cores):
the loop, bitwise resume, divergence, damaged checkpoints and text files, the lock, and a
workdir left as it was found by a run that fails before training."""

import glob
import json
import os
import shutil

import jax
import numpy as np
import pytest
from helpers import tiny_config
from trained import copy_workdir

from experiments.configs import kitti
from pidio_jax import checkpoint as ckpt
from pidio_jax import data, schema, steps, training
from pidio_jax import workdir as wd
from pidio_jax.errors import ConfigError, DataRootError, DivergenceError, WorkdirError


@pytest.fixture(scope="module")
def cache_dir(data_cache):
    return data_cache


@pytest.fixture
def uninterrupted(trained_accurate):
    """:func:`helpers.tiny_config` trained to its end: the session's shared workdir, read-only
    (a test that writes works on :func:`copy_of` it)."""
    return trained_accurate


@pytest.fixture
def copy_of(tmp_path):
    """A fresh copy of a workdir, to damage without touching the shared one."""

    def make(src):
        return copy_workdir(src, tmp_path / "copy")

    return make


def _leaves(params):
    return [np.asarray(x) for x in jax.tree.leaves(params)]


def _model_leaves(model):
    from flax import nnx

    return _leaves(nnx.state(model, nnx.Param))


def _records(workdir):
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        return [json.loads(line) for line in f]


def _garbage(path):
    with open(path, "wb") as f:
        f.write(b"\x00not a checkpoint\xff" * 8)


def test_runs_end_to_end_and_loss_falls(uninterrupted):
    workdir, out = uninterrupted
    assert out["step"] == 8 and out["stopped_by"] is None
    hist = out["history"]
    assert [h["epoch"] for h in hist] == [0, 1]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert all(np.isfinite(h["val_loss"]) for h in hist)
    for name in ("config.json", "metrics.jsonl", "normalization.json"):
        assert os.path.exists(os.path.join(workdir, name)), name
    assert not os.path.exists(os.path.join(workdir, wd.LOCK_FILE))  # released
    assert any(f.startswith("events") for f in os.listdir(os.path.join(workdir, "tensorboard")))
    assert {r["split"] for r in _records(workdir)} == {"train", "epoch"}
    norm = json.load(open(os.path.join(workdir, "normalization.json")))
    assert np.asarray(norm["sigma"]).shape == (6, 6)


def test_checkpoints_latest_and_best(uninterrupted):
    workdir, out = uninterrupted
    assert ckpt.checkpoint_steps(workdir) == [4, 8]
    val = {r["step"]: r["val_loss"] for r in _records(workdir) if r["split"] == "epoch"}
    assert ckpt.best_step(workdir) == min(val, key=val.get) == out["best_step"]
    model, info = ckpt.load_model(workdir, which="latest")
    assert info["step"] == 8 and info["sigma"].shape == (6, 6)
    for a, b in zip(_model_leaves(model), _leaves(out["params"]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_preservation_keeps_two_latest_and_the_finite_best(tmp_path):
    """Orbax policy of the workdir: latest two + lowest *finite* validation loss."""
    mngr = ckpt.checkpoint_manager(str(tmp_path))
    for step, v in [(1, 3.0), (2, 1.0), (3, 2.5), (4, float("nan")), (5, 2.0)]:
        import orbax.checkpoint as ocp

        mngr.save(step, args=ocp.args.StandardSave({"x": np.full(2, step, np.float32)}),
                  metrics={"val_loss": v}, force=True)
    mngr.wait_until_finished()
    mngr.close()
    assert ckpt.checkpoint_steps(str(tmp_path)) == [2, 4, 5]
    assert ckpt.best_step(str(tmp_path)) == 2


def test_interrupted_and_resumed_is_bitwise_identical(uninterrupted, tmp_path, cache_dir):
    _, ref = uninterrupted
    workdir = str(tmp_path / "run_b")
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.stop_after_steps = 6  # "killed" in epoch 2, after the epoch-1 checkpoint (step 4)
    first = training.train_and_evaluate(cfg, workdir)
    assert first["stopped_by"] == "stop_after_steps" and first["step"] == 6
    # a kill during a write leaves a torn last line in metrics.jsonl: resume drops it
    with open(os.path.join(workdir, "metrics.jsonl"), "a") as f:
        f.write('{"step": 7, "split": "tra')
    cfg.stop_after_steps = -1  # rerun the same command (run-control fields may differ)
    second = training.train_and_evaluate(cfg, workdir)
    assert second["step"] == 8 and [h["epoch"] for h in second["history"]] == [1]
    for a, b in zip(_leaves(ref["params"]), _leaves(second["params"]), strict=True):
        np.testing.assert_array_equal(a, b)
    # metrics.jsonl holds each step once (lines after the resumed checkpoint were dropped)
    keys = [(r["split"], r["step"]) for r in _records(workdir)]
    assert len(keys) == len(set(keys))


def test_rerun_finished_is_noop_and_changed_config_refused(uninterrupted, cache_dir, copy_of):
    workdir = copy_of(uninterrupted[0])
    again = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert again["step"] == 8 and again["history"] == []
    saved = open(os.path.join(workdir, "config.json"), "rb").read()
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.model.hidden = 32
    with pytest.raises(wd.ConfigMismatchError, match="model.hidden"):
        training.train_and_evaluate(cfg, workdir)
    # allowed change, but the checkpoints cannot hold the new model: config.json untouched
    cfg.allow_config_change = True
    with pytest.raises(WorkdirError, match="config.json is unchanged"):
        training.train_and_evaluate(cfg, workdir)
    assert open(os.path.join(workdir, "config.json"), "rb").read() == saved
    assert not glob.glob(os.path.join(workdir, "config.*.json"))
    assert ckpt.checkpoint_steps(workdir) == [4, 8]


def _diverging_config(cache_dir):
    """:func:`helpers.tiny_config` run for 6 epochs at a learning rate of 1e6 (diverges at its
    first steps); one config for both divergence tests, so that they share one compiled train
    step (the schedule's constants are part of the program)."""
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.num_epochs = 6
    cfg.optim.lr = 1e6
    return cfg


@pytest.mark.slow
def test_divergence_stops_without_writing_a_checkpoint(uninterrupted, cache_dir, copy_of):
    """Resumed past its finished run (steps 4 and 8) at a diverging learning rate, training
    stops with a DivergenceError naming the step and epoch, writes no checkpoint and leaves
    the best step and every checkpoint finite."""
    workdir = copy_of(uninterrupted[0])
    best_before = ckpt.best_step(workdir)
    cfg = _diverging_config(cache_dir)
    cfg.allow_config_change = True
    with pytest.raises(DivergenceError, match=r"step \d+ \(epoch \d/6\).*(loss|validation)"):
        training.train_and_evaluate(cfg, workdir)
    assert ckpt.checkpoint_steps(workdir) == [4, 8]  # nothing written after the divergence
    assert ckpt.best_step(workdir) == best_before
    for step in ckpt.checkpoint_steps(workdir):
        model, _ = ckpt.load_model(workdir, which=str(step))
        assert all(np.isfinite(x).all() for x in _model_leaves(model))


@pytest.mark.slow
def test_divergent_fresh_run_exits_with_no_checkpoint(tmp_path, cache_dir):
    """A fresh run that diverges in its first epoch raises a DivergenceError and writes no
    checkpoint."""
    cfg = _diverging_config(cache_dir)
    with pytest.raises(DivergenceError, match="step"):
        training.train_and_evaluate(cfg, str(tmp_path / "w"))
    assert ckpt.checkpoint_steps(str(tmp_path / "w")) == []


@pytest.mark.parametrize("damage", ["data", "metadata", "metrics", "no_default"])
def test_damaged_newest_checkpoint_falls_back(uninterrupted, cache_dir, copy_of, damage):
    workdir, ref = uninterrupted
    workdir = copy_of(workdir)
    newest = os.path.join(workdir, "checkpoints", "8")
    if damage == "data":
        for p in glob.glob(os.path.join(newest, "default", "**", "d", "*"), recursive=True):
            _garbage(p)
    elif damage == "metadata":
        _garbage(os.path.join(newest, "default", "_METADATA"))
        _garbage(os.path.join(newest, "_CHECKPOINT_METADATA"))
    elif damage == "metrics":
        _garbage(os.path.join(newest, "metrics", "metrics"))
    else:
        shutil.rmtree(os.path.join(newest, "default"))
    # evaluation-side loading: best/latest fall back, an explicit intact step works
    _, info = ckpt.load_model(workdir, which="latest")
    assert info["step"] == 4
    assert ckpt.load_model(workdir, which="4")[1]["step"] == 4
    with pytest.raises(WorkdirError, match="step 8"):
        ckpt.load_model(workdir, which="8")
    if damage != "data":
        return  # the training-side fallback is the same code for every kind of damage
    # training resumes from step 4, recomputes epoch 2 bitwise, keeps the damaged one aside
    out = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert out["step"] == 8 and [h["epoch"] for h in out["history"]] == [1]
    for a, b in zip(_leaves(ref["params"]), _leaves(out["params"]), strict=True):
        np.testing.assert_array_equal(a, b)
    assert os.listdir(os.path.join(workdir, wd.DAMAGED_DIR)) == ["8"]
    assert ckpt.checkpoint_steps(workdir) == [4, 8]


def test_second_run_on_a_held_workdir_is_refused(uninterrupted, cache_dir, copy_of):
    workdir = copy_of(uninterrupted[0])
    with wd.WorkdirLock(workdir):
        with pytest.raises(WorkdirError, match=rf"in use by another run \(pid {os.getpid()}"):
            training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    # a lock file left by a killed run (no process holds it) is taken over
    with open(os.path.join(workdir, wd.LOCK_FILE), "w") as f:
        f.write("pid 999999 on elsewhere since 2026-01-01: killed run")
    out = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert out["step"] == 8
    assert not os.path.exists(os.path.join(workdir, wd.LOCK_FILE))


def test_failures_before_training_leave_the_workdir_as_found(tmp_path, monkeypatch):
    monkeypatch.delenv("KITTI_RAW_ROOT", raising=False)
    fresh = str(tmp_path / "fresh")
    with pytest.raises(DataRootError, match="KITTI_RAW_ROOT"):
        training.train_and_evaluate(kitti.get_config("accurate"), fresh)
    assert not os.path.exists(fresh)
    empty = tmp_path / "empty"
    empty.mkdir()
    cfg = kitti.get_config("accurate")
    cfg.data.root = str(tmp_path / "nowhere")
    with pytest.raises(DataRootError, match="nowhere"):
        training.train_and_evaluate(cfg, str(empty))
    assert os.listdir(empty) == []
    for field, value in [("optim.lr", -1.0), ("mode", "imu"), ("data.chunk", 7),
                         ("optim.schedule", "step")]:
        cfg = tiny_config()
        node, _, leaf = field.rpartition(".")
        (cfg[node] if node else cfg)[leaf] = value
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            training.train_and_evaluate(cfg, fresh)
        assert not os.path.exists(fresh)


def test_damaged_text_files_are_named(uninterrupted, cache_dir, copy_of):
    workdir = copy_of(uninterrupted[0])
    cfg_path = os.path.join(workdir, "config.json")
    text = open(cfg_path).read()
    with open(cfg_path, "w") as f:
        f.write(text[: len(text) // 2])  # truncated
    with pytest.raises(WorkdirError, match=r"config\.json, line \d+"):
        training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    with pytest.raises(WorkdirError, match=r"config\.json, line \d+"):
        ckpt.load_model(workdir)
    os.remove(cfg_path)  # missing beside checkpoints: said, not silently recreated
    with pytest.raises(WorkdirError, match="missing but .* holds checkpoints"):
        training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert not os.path.exists(cfg_path)
    with open(cfg_path, "w") as f:
        f.write(text)
    m_path = os.path.join(workdir, "metrics.jsonl")
    lines = open(m_path).read().splitlines()
    lines[1] = lines[1][:5]  # damage in the middle is not a torn write: refuse
    with open(m_path, "w") as f:
        f.write("\n".join(lines) + "\n")
    with pytest.raises(WorkdirError, match=r"metrics\.jsonl, line 2"):
        wd.read_metrics(m_path)


def test_disk_full_is_one_clear_error(uninterrupted, cache_dir, copy_of, monkeypatch):
    import errno

    workdir = copy_of(uninterrupted[0])

    def full(*args, **kwargs):
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as e:  # orbax wraps the OS error the same way
            raise ValueError("RESOURCE_EXHAUSTED: Error writing ...") from e

    monkeypatch.setattr(wd.MetricWriter, "write", full)
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.num_epochs = 3
    with pytest.raises(WorkdirError, match=f"no space left on device while writing to .*{workdir}"):
        training.train_and_evaluate(cfg, workdir)


def test_early_stopping_state_counts_epochs_since_the_best():
    recs = [{"split": "train", "step": 2, "loss": 9.0}]
    recs += [{"split": "epoch", "step": 4 * (e + 1), "epoch": e, "val_loss": v}
             for e, v in enumerate([5.0, 4.0, 4.5, 4.0, 3.0, 3.5])]
    assert training.early_stopping_state([], 0) == (float("inf"), -1, 0)
    assert training.early_stopping_state(recs, 8) == (4.0, 1, 0)
    assert training.early_stopping_state(recs, 16) == (4.0, 1, 2)  # equal is no improvement
    assert training.early_stopping_state(recs, 24) == (3.0, 4, 1)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_early_stopping_stops_resumes_and_is_idempotent(tmp_path, cache_dir, monkeypatch):
    """Scripted validation losses (no improvement after epoch 2, patience 2): the run stops after
    epoch 4, an interrupted run stops at the same step, and a rerun of a stopped run is a no-op
    (no new checkpoint, no new metrics)."""
    scripted = [5.0, 4.0, 4.5, 4.2, 3.0, 2.0]
    calls = []

    def fake_val_loss(eval_step_at, state, streams, n, batch_size):
        calls.append(1)
        return scripted[len(calls) - 1]

    cfg = tiny_config(cache_dir=cache_dir)
    cfg.num_epochs, cfg.early_stopping_patience = 6, 2
    monkeypatch.setattr(steps, "evaluate_loss", fake_val_loss)
    full = str(tmp_path / "full")
    out = training.train_and_evaluate(cfg, full)
    assert out["stopped_by"] == "early_stopping" and out["epoch"] == 3 and out["step"] == 16
    assert out["best_step"] == 8 and len(calls) == 4

    before = sorted(os.listdir(os.path.join(full, "checkpoints")))
    n_lines = len(open(os.path.join(full, "metrics.jsonl")).readlines())
    again = training.train_and_evaluate(cfg, full)  # stopped before: nothing to do
    assert again["stopped_by"] == "early_stopping" and again["step"] == 16 and len(calls) == 4
    assert sorted(os.listdir(os.path.join(full, "checkpoints"))) == before
    assert len(open(os.path.join(full, "metrics.jsonl")).readlines()) == n_lines

    # killed in epoch 3 (after its checkpoint at step 8 + 2 steps), then resumed
    calls.clear()
    part = str(tmp_path / "part")
    cfg.stop_after_steps = 10
    training.train_and_evaluate(cfg, part)
    assert len(calls) == 2
    cfg.stop_after_steps = -1
    resumed = training.train_and_evaluate(cfg, part)
    assert resumed["stopped_by"] == "early_stopping" and resumed["step"] == 16 and len(calls) == 4


def test_workdir_saved_before_early_stopping_existed_resumes(uninterrupted, copy_of):
    """A config.json written before the early_stopping_patience field existed compares equal
    to patience 0 (the old behaviour): the finished run is left as it is, not refused."""
    workdir = copy_of(uninterrupted[0])
    path = os.path.join(workdir, "config.json")
    saved = json.loads(open(path).read())
    saved.pop("early_stopping_patience")
    with open(path, "w") as f:
        json.dump(saved, f)
    cfg = tiny_config(cache_dir=saved["data"]["cache_dir"])
    assert wd.plan_config(cfg, workdir).diffs == []
    cfg.early_stopping_patience = 3
    with pytest.raises(wd.ConfigMismatchError, match="early_stopping_patience"):
        wd.plan_config(cfg, workdir)


def test_paper_variant_is_the_papers_protocol():
    from experiments.configs import common, synthetic_handheld

    c = synthetic_handheld.get_config("accurate,paper")
    assert (c.model.hidden, c.model.dropout, c.optim.lr, c.optim.schedule) == (
        128, 0.25, 1e-3, "constant")
    assert (c.num_epochs, c.max_train_windows, c.data.stride_train) == (100, -1, 10)
    assert c.early_stopping_patience == common.PAPER_PATIENCE > 0
    schema.validate(c)


def test_busy_workdir_is_refused_before_the_data_loads(tmp_path, monkeypatch):
    import subprocess
    import sys

    workdir = tmp_path / "busy"
    workdir.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], "
         "os.O_RDWR | os.O_CREAT); fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, b'pid child'); "
         "print('held', flush=True); time.sleep(60)", str(workdir / wd.LOCK_FILE)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"

        def no_data(*a, **k):
            raise AssertionError("the data was loaded before the lock was taken")

        monkeypatch.setattr(data, "training_arrays", no_data)
        with pytest.raises(WorkdirError, match="in use by another run"):
            training.train_and_evaluate(tiny_config(), str(workdir))
    finally:
        holder.kill()
        holder.wait()


def test_failure_after_the_workdir_is_made_leaves_no_new_workdir(tmp_path, monkeypatch):
    monkeypatch.delenv("KITTI_RAW_ROOT", raising=False)
    fresh = tmp_path / "fresh"
    seen, training_arrays = [], data.training_arrays

    def spy(config, *args):
        seen.append(os.path.exists(fresh / wd.LOCK_FILE))  # made and locked before the data
        return training_arrays(config, *args)

    monkeypatch.setattr(data, "training_arrays", spy)
    cfg = kitti.get_config("accurate")
    cfg.data.root = str(tmp_path / "nowhere")
    with pytest.raises(DataRootError, match="nowhere"):
        training.train_and_evaluate(cfg, str(fresh))
    assert seen == [True] and not os.path.exists(fresh)


class _FourDevices:
    """Stands in for a mesh of 4 devices where only its size is read."""

    devices = np.empty(4, object)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_batch_not_divisible_over_the_devices_is_refused_before_writing(tmp_path, cache_dir,
                                                                        monkeypatch):
    with pytest.raises(ConfigError, match="batch_size=3 is not a multiple of the 2 devices"):
        training._batch_size(_with(tiny_config(), batch_size=3), 64, 2)
    assert training._batch_size(_with(tiny_config(), batch_size=100), 64, 2) == 64
    assert training._batch_size(_with(tiny_config(), batch_size=8), 64, 2) == 8
    # in a run: refused after the data loads (the windows bound the batch), before anything
    # is written: a new workdir is removed, an existing one is left as it was
    monkeypatch.setattr(steps, "make_mesh", lambda devices=None: _FourDevices())
    cfg = _with(tiny_config(cache_dir=cache_dir), batch_size=30)
    empty = tmp_path / "empty"
    empty.mkdir()
    for workdir in (tmp_path / "fresh", empty):
        with pytest.raises(ConfigError, match="batch_size=30 is not a multiple of the 4 devices"):
            training.train_and_evaluate(cfg, str(workdir))
    assert not os.path.exists(tmp_path / "fresh") and os.listdir(empty) == []


def _with(config, **fields):
    for k, v in fields.items():
        config[k] = v
    return config


def test_rerun_of_a_finished_run_loads_no_data_and_builds_no_model(uninterrupted, cache_dir,
                                                                    copy_of, monkeypatch):
    workdir = copy_of(uninterrupted[0])
    before = sorted(os.listdir(workdir))

    def forbidden(*a, **k):
        raise AssertionError("a finished run loaded its data or built its model")

    monkeypatch.setattr(data, "training_arrays", forbidden)
    monkeypatch.setattr(ckpt, "build_model", forbidden)
    monkeypatch.setattr(steps, "make_steps", forbidden)
    again = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert (again["step"], again["epoch"], again["history"], again["stopped_by"]) == (
        8, 1, [], None)
    assert again["best_step"] == ckpt.best_step(workdir)
    assert sorted(os.listdir(workdir)) == before
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.num_epochs = 3  # one more epoch to go: not finished, the data loads
    with pytest.raises(AssertionError, match="loaded its data"):
        training.train_and_evaluate(cfg, workdir)
