"""pidio_jax.data.config: the data blocks of each source, the checks of the rate, and the splits
it loads (sequences, validation tails)."""

import logging

import pytest

from pidio_jax import schema
from pidio_jax.data import config, get_data_config, load_splits
from pidio_jax.errors import ConfigError


def test_configs_and_synthetic_splits(tmp_path):
    for name in ("synthetic_driving", "synthetic_handheld", "kitti", "oxiod"):
        c = get_data_config(name)
        assert c.window == 200 and c.chunk == 10 and c.stride_train == 10 and c.stride_eval == 200
    c = get_data_config("synthetic_handheld")
    assert len(c.splits.train) == 17 and len(c.splits.test) == 7
    c.size, c.cache_dir, c.val_fraction = "0.01", str(tmp_path), 0.2
    sp = load_splits(c)
    assert len(sp["train"]) == 17 and len(sp["test"]) == 7 and len(sp["val"]) > 0
    assert {s.name for s in sp["test"]} == {f"handheld/{x}" for x in c.splits.test}
    k = get_data_config("kitti")
    assert k.splits.test == ("05", "07", "10") and "03" not in k.splits.train


def test_a_val_fraction_that_leaves_no_window_is_named_where_the_split_is_made(tmp_path):
    c = config.get_data_config("synthetic_driving")
    with c.ignore_type():
        c.size, c.cache_dir = 0.001, ""  # 12 s sequences: a 0.01 tail is 12 samples < 201
    c.val_fraction = 0.01
    with pytest.raises(ConfigError, match=r"config field data\.val_fraction=0\.01: must leave"):
        config.load_splits(c)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_validation_tails_scale_with_the_rate():
    """A tail is made when it holds one 2 s window (2 rate + 1 samples), at every rate: 2.4 s
    tails of 12 s flights at 20 Hz (48 samples, fewer than the 201 of 100 Hz); a fraction that
    leaves no tail that long is a config error."""
    c = config.get_data_config("synthetic_aggressive")
    c.size, c.cache_dir, c.val_fraction, c.rate_hz = "0.001", "", 0.2, 20
    val = config.load_splits(c)["val"]
    assert len(val) == 10 and all(len(s) == 48 for s in val)
    c.val_fraction = 0.15  # 36-sample tails: none, which is named
    with pytest.raises(ConfigError, match=r"data\.val_fraction=0\.15: must leave at least one "
                       r"validation window \(41 samples"):
        config.load_splits(c)


def test_rate_config_errors_and_chunk_warning(caplog):
    for value in (30, 20.5, "20", True):
        c = config.get_data_config("synthetic_driving")
        with c.ignore_type():
            c.rate_hz = value
        with pytest.raises(ConfigError, match=r"data\.rate_hz"):
            schema.check_rate(c)
    c = config.get_data_config("kitti")
    c.rate_hz = 20
    c.root = "/nonexistent"  # the rate is checked first
    with pytest.raises(ConfigError, match=r"data\.rate_hz=20.*not resampled"):
        config.load_splits(c)
    assert schema.check_rate(config.get_data_config("euroc")) == 200
    c = config.get_data_config("synthetic_handheld")
    c.chunk = 10
    c.rate_hz = 20
    with caplog.at_level(logging.WARNING, logger="pidio_jax.data.config"):
        assert schema.check_rate(c) == 20
    assert "data.chunk=10 is 0.5 s at data.rate_hz=20" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pidio_jax.data.config"):
        schema.check_rate(config.get_data_config("synthetic_handheld"))
    assert not caplog.text


def test_window_counts(caplog):
    from experiments.configs import synthetic_driving

    c = synthetic_driving.get_config("accurate")
    with pytest.raises(ConfigError, match=r"config field data\.val_fraction=0\.1: must leave"):
        config.check_window_counts(c, 100, 0)
    with caplog.at_level(logging.WARNING, logger="pidio_jax.data.config"):
        config.check_window_counts(c, 10, 5)
    assert [r.getMessage() for r in caplog.records] == [
        "config field batch_size=64 is larger than the 10 training windows; each batch holds "
        "all of them"]
    caplog.clear()
    config.check_window_counts(c, 64, 1)
    assert not caplog.records
