"""End-to-end tests of pidio_jax.training on a tiny synthetic config (seconds on 2 cores)."""

import json
import os

import jax
import numpy as np
import pytest

from experiments.configs import synthetic_driving
from pidio_jax import training


def tiny_config(mode="accurate", cache_dir=""):
    """Smaller than ``quick``: 64 windows, hidden 16, 2 epochs of 4 steps."""
    c = synthetic_driving.get_config(f"{mode},quick")
    c.data.size = "small"
    c.data.cache_dir = cache_dir
    c.model.hidden = 16
    c.model.fc_features = (16,)
    c.batch_size = 16
    c.max_train_windows = 64
    c.max_val_windows = 16
    c.num_epochs = 2
    c.log_every_steps = 2
    return c


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("data_cache"))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, cache_dir):
    workdir = str(tmp_path_factory.mktemp("run_a"))
    out = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    return workdir, out


def _leaves(params):
    return [np.asarray(x) for x in jax.tree.leaves(params)]


def test_runs_end_to_end_and_loss_falls(uninterrupted):
    workdir, out = uninterrupted
    assert out["step"] == 8 and not out["stopped_early"]
    hist = out["history"]
    assert [h["epoch"] for h in hist] == [0, 1]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert all(np.isfinite(h["val_loss"]) for h in hist)
    for name in ("config.json", "metrics.jsonl", "normalization.json"):
        assert os.path.exists(os.path.join(workdir, name)), name
    assert any(f.startswith("events") for f in os.listdir(os.path.join(workdir, "tensorboard")))
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        records = [json.loads(line) for line in f]
    assert {r["split"] for r in records} == {"train", "epoch"}
    norm = json.load(open(os.path.join(workdir, "normalization.json")))
    assert np.asarray(norm["sigma"]).shape == (6, 6)


def test_checkpoints_latest_and_best(uninterrupted):
    workdir, out = uninterrupted
    mngr = training.checkpoint_manager(workdir, read_only=True)
    steps = mngr.all_steps()
    assert mngr.latest_step() == 8 and mngr.best_step() in steps and len(steps) <= 2
    model, info = training.load_model(workdir, which="latest")
    assert info["step"] == 8 and info["sigma"].shape == (6, 6)
    from flax import nnx

    np.testing.assert_array_equal(
        np.concatenate([a.ravel() for a in _leaves(nnx.state(model, nnx.Param))]),
        np.concatenate([a.ravel() for a in _leaves(out["params"])]),
    )


def test_interrupted_and_resumed_is_bitwise_identical(uninterrupted, tmp_path, cache_dir):
    _, ref = uninterrupted
    workdir = str(tmp_path / "run_b")
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.stop_after_steps = 6  # "killed" in epoch 2, after the epoch-1 checkpoint (step 4)
    first = training.train_and_evaluate(cfg, workdir)
    assert first["stopped_early"] and first["step"] == 6
    cfg.stop_after_steps = -1  # rerun the same command (run-control fields may differ)
    second = training.train_and_evaluate(cfg, workdir)
    assert second["step"] == 8 and [h["epoch"] for h in second["history"]] == [1]
    for a, b in zip(_leaves(ref["params"]), _leaves(second["params"]), strict=True):
        np.testing.assert_array_equal(a, b)
    # metrics.jsonl holds each step once (lines after the resumed checkpoint were dropped)
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        keys = [(r["split"], r["step"]) for r in map(json.loads, f)]
    assert len(keys) == len(set(keys))


def test_rerun_finished_is_noop_and_changed_config_refused(uninterrupted, cache_dir):
    workdir, ref = uninterrupted
    again = training.train_and_evaluate(tiny_config(cache_dir=cache_dir), workdir)
    assert again["step"] == 8 and again["history"] == []
    cfg = tiny_config(cache_dir=cache_dir)
    cfg.model.hidden = 32
    with pytest.raises(training.ConfigMismatchError, match="model.hidden"):
        training.train_and_evaluate(cfg, workdir)


def test_regularized_covariance_floors_each_block():
    rng = np.random.default_rng(0)
    # near-singular label covariance like the driving domain's (std 0.6 m forward, 1e-4 m lateral)
    std = np.array([0.6, 1e-4, 7e-3, 9e-4, 6e-4, 1.2e-2])
    x = rng.normal(size=(5000, 6)) * std
    sigma = np.cov(x, rowvar=False)
    same = training.regularized_covariance(sigma, 0.0)
    guard = 1e-9 * np.trace(sigma) / 6 * np.eye(6)  # the singularity guard only
    np.testing.assert_allclose(same, sigma + guard, rtol=1e-12, atol=0)
    reg = training.regularized_covariance(sigma, 0.1)
    assert np.allclose(reg, reg.T)
    d = np.diag(reg)
    assert np.all(d[:3] >= 0.1 * np.trace(sigma[:3, :3]) / 3)
    assert np.all(d[3:] >= 0.1 * np.trace(sigma[3:, 3:]) / 3)
    # within each block (one unit) the condition number is at most 1 + 3 / floor
    for blk in (slice(0, 3), slice(3, 6)):
        assert np.linalg.cond(reg[blk, blk]) <= 1 + 3 / 0.1
        assert np.linalg.cond(sigma[blk, blk]) > 300
