"""Synthetic IMU sampling (``data.sampling``): point samples (the default, the data as before
the option) and interval averages (an integrating sensor), against the 1 kHz signal and truth
the generator integrates exactly."""

import jax
import numpy as np
import pytest

from pidio_jax import lie
from pidio_jax import preintegration as pre
from pidio_jax.data import _cache, config, synthetic
from pidio_jax.errors import ConfigError


def _chunk_rotation_residual(seq, gyro):
    """rms over 0.1 s chunks of |Log(dR(gyro)^T R_i^T R_j)|, float64, rad."""
    n = (len(seq.t) - 1) // 10 * 10
    with jax.enable_x64(True):
        feats = np.asarray(pre.pi_features(gyro[None, :n], np.zeros((1, n, 3)),
                                           np.full((1, n), 0.01)))[0]
        rel = np.einsum("kji,kjl->kil", seq.rot[0:n:10], seq.rot[10 : n + 1 : 10])
        r = np.asarray(lie.so3_log(np.swapaxes(np.asarray(lie.so3_exp(feats[:, :3])), -1, -2)
                                   @ rel))
    return float(np.sqrt(np.mean(np.sum(r**2, axis=-1))))


@pytest.fixture(scope="module")
def handheld():
    """Noise-free and default-noise handheld sequences (20 s), point and averaged, and the
    1 kHz internal trajectory."""
    out = {}
    for sampling in synthetic.SAMPLING_OPTIONS:
        for noisy in (False, True):
            out[sampling, noisy] = synthetic.simulate_sequence(
                "handheld", 20.0, seed=2, index=1, sampling=sampling, return_internal=True,
                noise=None if noisy else synthetic.SensorNoise())
    return out


def test_average_is_the_interval_mean_of_the_1khz_signal(handheld):
    seq, traj = handheld["average", False]
    n = len(seq.t)
    for x, full in ((seq.gyro, traj.gyro), (seq.acc, traj.acc)):
        ref = np.stack([full[10 * k : 10 * k + 10].mean(axis=0) for k in range(n)])
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12)
    point, _ = handheld["point", False]
    np.testing.assert_array_equal(point.gyro, traj.gyro[::10][:n])
    for field in ("t", "rot", "pos", "vel"):  # the truth is taken at the same instants
        np.testing.assert_array_equal(getattr(seq, field), getattr(point, field))
    assert seq.meta["sampling"] == "average" and "sampling" not in point.meta


def test_noise_draws_do_not_depend_on_the_sampling(handheld):
    a, _ = handheld["average", True]
    p, _ = handheld["point", True]
    np.testing.assert_allclose(a.gyro - a.meta["gyro_clean"], p.gyro - p.meta["gyro_clean"],
                               rtol=0, atol=1e-14)  # the same draws, up to rounding
    np.testing.assert_array_equal(a.meta["gyro_bias"], p.meta["gyro_bias"])


def test_averaged_gyro_integrates_to_the_truth(handheld):
    """The hand jitter's point-sampling error: ~1.7 mrad per 0.1 s chunk between the integrated
    noise-free gyro and the truth; averaged samples leave only the second-order coning term."""
    point = _chunk_rotation_residual(handheld["point", False][0],
                                     handheld["point", False][0].gyro)
    avg = _chunk_rotation_residual(handheld["average", False][0],
                                   handheld["average", False][0].gyro)
    assert point > 5e-4, point
    assert avg < 2e-5, avg


def test_cache_key_point_unchanged_average_differs(tmp_path):
    layout = [(n, max(d * 0.001, synthetic.MIN_SEQUENCE_S), s)
              for n, d, s in synthetic.domain_layout("driving")]
    old_key = _cache.config_hash({
        "v": synthetic._VERSION, "domain": "driving", "layout": layout, "seed": 4,
        "noise": synthetic.DEFAULT_NOISE["driving"].as_dict(),
    })
    point = synthetic.generate_domain("driving", size=0.001, seed=4, cache_dir=str(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"synthetic_driving_{old_key}.npz"]
    avg = synthetic.generate_domain("driving", size=0.001, seed=4, sampling="average",
                                    cache_dir=str(tmp_path))
    assert len(list(tmp_path.iterdir())) == 2
    again = synthetic.generate_domain("driving", size=0.001, seed=4, sampling="average",
                                      cache_dir=str(tmp_path))  # read back from the cache
    for a, b, p in zip(avg, again, point, strict=True):
        np.testing.assert_array_equal(a.gyro, b.gyro)
        assert b.meta["sampling"] == "average" and "sampling" not in p.meta
        assert not np.array_equal(a.gyro, p.gyro)


@pytest.mark.parametrize("source", ["kitti", "oxiod", "euroc"])
def test_real_sources_refuse_average(source):
    c = config.get_data_config(source)
    c.update(cache_dir="", root="/nonexistent", sampling="average")
    with pytest.raises(ConfigError, match=r"data\.sampling.*only the synthetic"):
        config.load_splits(c)


@pytest.mark.parametrize("value", ["mean", "", "Point"])
def test_bad_sampling_is_a_config_error(value):
    c = config.get_data_config("synthetic_handheld")
    assert c.sampling == "point"
    c.sampling = value
    with pytest.raises(ConfigError, match=r"data\.sampling"):
        config.check_sampling(c)
    with pytest.raises(ValueError, match="sampling"):
        synthetic.simulate_sequence("handheld", 12.0, sampling=value)
