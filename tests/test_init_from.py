"""``config.init_from``: a run that starts from another workdir's checkpoint (fresh optimizer,
step 0), its normalisation from the source or from its own data, and the one-line error of a
model whose parameter shapes differ from the source's."""

import json
import os

import jax
import numpy as np
import pytest
from helpers import handheld_config, tiny_config

from pidio_jax import checkpoint as ckpt
from pidio_jax import data, models, training
from pidio_jax import workdir as wd
from pidio_jax.errors import ConfigError, WorkdirError


def _train_losses(workdir):
    with open(os.path.join(workdir, wd.METRICS_FILE)) as f:
        records = [json.loads(line) for line in f]
    return [(r["step"], r["loss"]) for r in records if r["split"] == "train"]


def _norm(workdir):
    with open(os.path.join(workdir, wd.NORM_FILE)) as f:
        d = json.load(f)
    return {k: np.asarray(d[k]) for k in models.NORM_KEYS}


@pytest.fixture(scope="module")
def source(trained_accurate, data_cache):
    """The session's tiny trained driving run (:func:`trained.trained_accurate`: 2 epochs of 4
    steps; read-only, every run below writes into a workdir of its own) and its config."""
    return trained_accurate[0], tiny_config(cache_dir=data_cache)


def test_parse_init_from():
    assert ckpt.parse_init_from("runs/a") == ("runs/a", "best")
    assert ckpt.parse_init_from("runs/a:latest") == ("runs/a", "latest")
    assert ckpt.parse_init_from("runs/a:96") == ("runs/a", "96")
    assert ckpt.parse_init_from("C:/runs/a") == ("C:/runs/a", "best")


@pytest.mark.slow  # two one-step runs (the source's programs, compiled once)
def test_fine_tuned_run_starts_from_the_sources_weights(tmp_path, source):
    """A run with ``init_from`` starts at step 0 (the source's step count is not continued)
    from the source's best parameters with a fresh optimizer: after its one step every weight
    is within one Adam step (the learning rate) of the source's, and its first loss, on the
    same first batch and dropout draw as a fresh run's, is the trained source's, below the
    fresh model's (a fresh start would give the fresh run's loss bit for bit). The source's
    normalisation is kept (the float32 values its model used)."""
    from flax import nnx

    src, src_cfg = source
    cfg = src_cfg.copy_and_resolve_references()
    cfg.log_every_steps, cfg.stop_after_steps = 1, 1
    training.train_and_evaluate(cfg, str(tmp_path / "scratch"))
    (_, scratch_first), = _train_losses(str(tmp_path / "scratch"))
    cfg.init_from = src
    out = training.train_and_evaluate(cfg, str(tmp_path / "ft"))
    assert out["step"] == 1
    (step, first), = _train_losses(str(tmp_path / "ft"))
    assert step == 1
    assert first < scratch_first, (first, scratch_first)  # a fresh start: equal, bitwise
    start = nnx.to_pure_dict(nnx.state(ckpt.load_model(src, which="best")[0], nnx.Param))
    tuned = nnx.to_pure_dict(out["params"])
    delta = np.array([np.max(np.abs(np.asarray(x) - np.asarray(y))) for x, y in zip(
        jax.tree.leaves(start), jax.tree.leaves(tuned), strict=True)])
    lr = float(cfg.optim.lr)
    assert delta.max() <= 1.01 * lr and delta.max() > 0.1 * lr, delta
    saved = wd.load_config(str(tmp_path / "ft"))
    assert saved.init_from == src and saved.init_from_normalization == "source"
    np.testing.assert_array_equal(_norm(str(tmp_path / "ft"))["input_std"],
                                  _norm(src)["input_std"].astype(np.float32))


@pytest.mark.slow  # two one-step runs on the handheld domain
def test_normalisation_from_the_source_or_the_new_data(tmp_path, source, data_cache):
    src, _ = source
    target = handheld_config(data_cache)  # pretrained on driving, fine-tuned on handheld
    target.init_from, target.stop_after_steps = f"{src}:latest", 1
    training.train_and_evaluate(target, str(tmp_path / "source_norm"))
    for k, v in _norm(src).items():
        np.testing.assert_array_equal(_norm(str(tmp_path / "source_norm"))[k],
                                      v.astype(np.float32), err_msg=k)

    target.init_from_normalization = "data"
    training.train_and_evaluate(target, str(tmp_path / "data_norm"))
    arrays = data.training_arrays(target)  # the materialised windows' statistics
    w, idx = arrays["train"], arrays["train_index"]
    want = models.normalization_stats(w.inputs(target.mode, index=idx),
                                      w.per_window("label_log", idx))
    got = _norm(str(tmp_path / "data_norm"))
    for k in models.NORM_KEYS:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-6, err_msg=k)
    assert not np.allclose(got["input_std"], _norm(src)["input_std"], rtol=1e-3)


@pytest.mark.slow  # needs the trained source
def test_shape_mismatch_is_one_line_naming_the_parameter(tmp_path, source):
    src, src_cfg = source
    cfg = src_cfg.copy_and_resolve_references()
    cfg.init_from, cfg.model.hidden = src, 8
    fresh = tmp_path / "ft"
    with pytest.raises(ConfigError) as e:
        training.train_and_evaluate(cfg, str(fresh))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"config.init_from={src!r}: parameter ")
    assert "has shape" in msg and "model.hidden: 16 -> 8" in msg
    assert not os.path.exists(fresh)


def test_bad_init_from_fields_are_named(tmp_path):
    cfg = tiny_config()
    cfg.init_from_normalization = "both"
    with pytest.raises(ConfigError, match="init_from_normalization='both'"):
        training.train_and_evaluate(cfg, str(tmp_path / "a"))
    cfg = tiny_config()
    cfg.init_from = str(tmp_path / "nowhere")
    with pytest.raises(WorkdirError, match=r"config.init_from=.*nowhere.*not a training workdir"):
        training.train_and_evaluate(cfg, str(tmp_path / "b"))
    assert not os.path.exists(tmp_path / "a") and not os.path.exists(tmp_path / "b")


def test_workdir_saved_without_the_fields_resumes(tmp_path):
    cfg = tiny_config()
    saved = wd.config_to_dict(cfg)
    del saved["init_from"], saved["init_from_normalization"]
    os.makedirs(tmp_path / "old")
    with open(tmp_path / "old" / wd.CONFIG_FILE, "w") as f:
        json.dump(saved, f)
    assert not wd.plan_config(cfg, str(tmp_path / "old")).changed
    loaded = wd.load_config(str(tmp_path / "old"))
    assert (loaded.init_from, loaded.init_from_normalization) == ("", "source")
    cfg.init_from = "elsewhere"
    with pytest.raises(wd.ConfigMismatchError, match=r"init_from: '' -> 'elsewhere'"):
        wd.plan_config(cfg, str(tmp_path / "old"))


@pytest.mark.slow  # trains a model with the covariance head for one epoch
def test_a_model_without_the_head_fine_tunes_into_one_with_it(tmp_path, source):
    """Every parameter but the covariance head comes from the source; the head starts as a
    fresh model's; the run trains it with the likelihood loss."""
    from flax import nnx

    src, src_cfg = source
    cfg = src_cfg.copy_and_resolve_references()
    cfg.init_from, cfg.model.uncertainty, cfg.loss, cfg.num_epochs = src, "diagonal", "nll", 1
    fresh = nnx.to_pure_dict(nnx.state(ckpt.build_model(cfg), nnx.Param))
    init = ckpt.init_from(src, cfg, nnx.state(ckpt.build_model(cfg), nnx.Param))
    src_params = nnx.to_pure_dict(nnx.state(ckpt.load_model(src)[0], nnx.Param))
    assert set(init["params"]) == set(src_params) | {ckpt.HEAD}
    for name in src_params:
        for a, b in zip(jax.tree.leaves(init["params"][name]), jax.tree.leaves(src_params[name]),
                        strict=True):
            np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(init["params"][ckpt.HEAD]), jax.tree.leaves(
            fresh[ckpt.HEAD]), strict=True):
        np.testing.assert_array_equal(a, b)
    out = training.train_and_evaluate(cfg, str(tmp_path / "ft"))
    head = nnx.to_pure_dict(out["params"])[ckpt.HEAD]
    assert np.abs(np.asarray(head["kernel"])).max() > 0  # trained away from its zero init
    # the other way (a source with the head into a model without it) is refused by name
    back = src_cfg.copy_and_resolve_references()
    back.init_from = str(tmp_path / "ft")
    with pytest.raises(ConfigError, match="parameter log_sigma/.* is not in this model"):
        training.train_and_evaluate(back, str(tmp_path / "back"))
