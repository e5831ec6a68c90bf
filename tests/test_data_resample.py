"""Recordings at another rate than the run's: ``data.resample_hz`` resamples them when they
load, ``evaluate --data`` resamples a folder to the model's rate, and fine-tuning from a model
(``init_from``) resamples to the source model's rate or, with ``data.resample_hz=-1``, refuses
naming both rates.

The reference of the resampling is a plain numpy mean of each pair of 200 Hz samples (a 2:1
decimation on a uniform clock: the new interval [T_j, T_j+1) holds samples 2j and 2j+1), not
:mod:`pidio_jax.resample` itself, whose accuracy ``tests/test_resample.py`` proves."""

import logging

import numpy as np
import pytest
from flax import nnx
from helpers import tiny_model_config, write_workdir
from real_data_fixtures import matrix_to_quat_xyzw

from experiments import evaluating
from experiments.configs import recordings as recordings_config
from pidio_jax import checkpoint as ckpt
from pidio_jax import data
from pidio_jax.data import synthetic, tum
from pidio_jax.errors import ConfigError

#: Seconds of each recording, and the times' origin (whole ms at both rates).
SECONDS, T0 = 24.0, 1000.0


def _write(root, name, rate_hz, seed):
    """A handheld recording at ``rate_hz`` as NAME.csv + NAME.tum (truth at the IMU
    instants); returns the written sequence."""
    seq = synthetic.simulate_sequence("handheld", SECONDS, rate_hz=rate_hz, seed=seed)
    t = T0 + np.arange(seq.t.size) / rate_hz
    tum.write_csv_tum(root / f"{name}.csv", t, seq.gyro, seq.acc, t, seq.pos,
                      matrix_to_quat_xyzw(seq.rot))
    return seq


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory):
    """A folder of one 200 Hz recording (``a_fast``, training) and one 100 Hz recording
    (``b_slow``, the default test recording): their written sequences, by name."""
    root = tmp_path_factory.mktemp("mixed")
    seqs = {"a_fast": _write(root, "a_fast", 200, 3), "b_slow": _write(root, "b_slow", 100, 4)}
    return root, seqs


def _data_config(root, resample_hz):
    d = data.get_data_config("recordings")
    d.root, d.cache_dir, d.resample_hz = str(root), "", resample_hz
    return d


def test_recordings_resampled_on_load_are_the_pair_means_of_the_fast_one(mixed_root, caplog):
    """With ``data.resample_hz=100`` the 200 Hz recording loads at 100 Hz, each sample the
    mean of two of its samples (gyro and specific force), its truth at the new instants; the
    100 Hz one loads as written; one log line says what was resampled. Without it the folder's
    two rates are refused, naming the odd recording."""
    root, seqs = mixed_root
    with caplog.at_level(logging.INFO, logger="pidio_jax.data.recordings"):
        d = _data_config(root, 100)
        splits = data.load_splits(d)
    assert int(d.rate_hz) == 100
    loaded = {s.name: s for split in splits.values() for s in split}
    fast = seqs["a_fast"]
    n = fast.t.size // 2
    for name in ("gyro", "acc"):
        got, x = np.concatenate([getattr(s, name) for s in splits["train"] + splits["val"]]), \
            getattr(fast, name)
        assert got.shape == (n, 3)
        # every new interval inside the recording: the mean of its two samples; the last new
        # sample, at the last-but-one sample's time, has no interval inside the recording: the
        # held value at that instant (a sample on either side of it, as the ns clock rounds)
        np.testing.assert_allclose(got[:-1], x[:2 * n - 2].reshape(n - 1, 2, 3).mean(axis=1),
                                   rtol=1e-6, atol=1e-9)
        assert any(np.allclose(got[-1], x[k], rtol=1e-6, atol=1e-9) for k in (2 * n - 3,
                                                                                2 * n - 2))
    pos = np.concatenate([s.pos for s in splits["train"] + splits["val"]])
    np.testing.assert_allclose(pos, fast.pos[:2 * n:2], atol=1e-9)  # the instants T_j
    np.testing.assert_array_equal(loaded["b_slow"].gyro, seqs["b_slow"].gyro)
    said = [r.getMessage() for r in caplog.records if "resampled" in r.getMessage()]
    assert len(said) == 1 and "1 of 2 part(s) resampled from 200 Hz to data.resample_hz=100" \
        in said[0], said
    with pytest.raises(ConfigError, match="not at one rate.*a_fast 200 Hz"):
        data.load_splits(_data_config(root, 0))


def test_a_rate_besides_the_resampling_rate_is_refused(mixed_root):
    """``data.rate_hz`` other than ``data.resample_hz`` (both set) is one line naming both."""
    d = _data_config(mixed_root[0], 100)
    d.rate_hz = 200
    with pytest.raises(ConfigError, match=r"data.rate_hz=200.*data.resample_hz=100"):
        data.resolve(d)


@pytest.fixture(scope="module")
def model_100hz(tmp_path_factory):
    """An untrained 100 Hz PI-Net workdir (window 40, hidden 8), written without training."""
    workdir = str(tmp_path_factory.mktemp("model"))
    write_workdir(workdir, tiny_model_config("accurate"), [(4, 1.0)])
    return workdir


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget): an evaluation's compilation
def test_evaluate_on_a_folder_resamples_it_to_the_model_s_rate(mixed_root, model_100hz,
                                                               tmp_path):
    """``evaluate --data`` on the folder of 100 and 200 Hz recordings scores both at the
    model's 100 Hz; with ``--noresample`` the folder is refused naming the recordings' rates."""
    from experiments.configs import common  # noqa: F401 (the configs' fields registered)

    root, _ = mixed_root
    res = evaluating.evaluate_into(model_100hz, str(tmp_path / "out"), recordings=str(root))
    assert set(res["sequences"]) == {"a_fast", "b_slow"}
    assert all(np.isfinite(v["ate"]) for v in res["sequences"].values())
    with pytest.raises(ConfigError, match="not at one rate"):
        evaluating.evaluate_into(model_100hz, str(tmp_path / "out2"), recordings=str(root),
                                 resample=False)


def _fine_tuning_config(root, source, resample_hz):
    c = recordings_config.get_config("accurate,quick")
    c.data.root, c.data.cache_dir = str(root), ""
    c.data.resample_hz = resample_hz
    c.init_from = source
    return c


def test_fine_tuning_takes_the_source_model_s_rate(mixed_root, model_100hz, tmp_path, caplog):
    """With ``init_from`` and ``data.resample_hz`` 0 the run takes the source model's rate
    (100 Hz, read from its config); a value the user set is kept (-1: never resampled). At
    another rate than the source's (200 Hz recordings, not resampled)
    :func:`pidio_jax.checkpoint.init_from` says so in one warning naming both rates."""
    root, _ = mixed_root
    c = _fine_tuning_config(root, model_100hz, 0)
    ckpt.take_init_from_rate(c, str(tmp_path / "new"))
    assert c.data.resample_hz == 100
    c = _fine_tuning_config(root, model_100hz, -1)
    ckpt.take_init_from_rate(c, str(tmp_path / "new"))
    assert c.data.resample_hz == -1
    c.data.rate_hz = 200
    c.model.hidden, c.model.fc_features = 8, (8,)  # the source's shape (its window aside)
    params = nnx.state(ckpt.build_model(c), nnx.Param)
    caplog.clear()  # the lines above may have logged (at INFO, when the level lets them)
    with caplog.at_level(logging.WARNING):
        assert ckpt.init_from(model_100hz, c, params)["step"] == 4
    said = [r.getMessage() for r in caplog.records if "init_from" in r.getMessage()]
    assert len(said) == 1 and "trained at 100 Hz, this run's data are at 200 Hz and not " \
        "resampled to it (data.resample_hz=-1)" in said[0], said
