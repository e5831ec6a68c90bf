"""Synthetic IMU sampling (``data.sampling``): point samples (the default: the sensor reads the
signal at each sample time) and interval averages (an integrating sensor), against the 1 kHz
signal and truth the generator integrates exactly."""

import numpy as np
import pytest

from pidio_jax import schema
from pidio_jax.data import _cache, config, diagnostics, sensors, synthetic
from pidio_jax.errors import ConfigError


@pytest.fixture(scope="module")
def handheld():
    """Noise-free and default-noise handheld sequences (20 s), point and averaged, and the
    1 kHz internal trajectory."""
    out = {}
    for sampling in schema.SAMPLING_OPTIONS:
        for noisy in (False, True):
            out[sampling, noisy] = synthetic.simulate_sequence(
                "handheld", 20.0, seed=2, index=1, sampling=sampling, return_internal=True,
                noise=None if noisy else sensors.SensorNoise())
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


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_averaged_gyro_integrates_to_the_truth(handheld):
    """The hand jitter's point-sampling error (diagnostics.gyro_sampling_error: the noise-free
    gyro integrated over each 0.1 s chunk against the truth): ~1.7 mrad per chunk; averaged
    samples leave only the second-order coning term. A wrong interval or frame in the
    statistic would make both large."""
    point = diagnostics.gyro_sampling_error(handheld["point", True][0])
    avg = diagnostics.gyro_sampling_error(handheld["average", True][0])
    assert point > 5e-4, point
    assert avg < 2e-5, avg
    # the statistic reads the noise-free samples: the same for the noise-free sequence
    assert diagnostics.gyro_sampling_error(handheld["average", False][0]) == avg


def test_averaged_samples_preintegrate_to_the_truths_velocity_change_by_the_accurate_method(
        handheld):
    """Interval-averaged samples are what a sensor integrating a constant body-frame rate and
    specific force over each interval reads, the accurate preintegration's model: the noise-free
    samples' dv over 0.1 s matches the truth's preintegration target to ~3e-5 m/s, while
    Forster's constant world-frame acceleration leaves ~2e-3 m/s (the hand's rotation within an
    interval), the floor of an accelerometer calibration fit with it. A wrong gravity, frame or
    interval in the targets would make both ~1 m/s."""
    seq = handheld["average", True][0]
    acc = diagnostics.velocity_sampling_error(seq, method="accurate")
    forster = diagnostics.velocity_sampling_error(seq, method="forster")
    assert acc < 1e-4 and forster > 20 * acc, (acc, forster)
    assert diagnostics.velocity_sampling_error(handheld["point", True][0]) > 1e-3  # the jitter


def test_cache_key_point_unchanged_average_differs(tmp_path):
    layout = [(n, max(d * 0.001, synthetic.MIN_SEQUENCE_S), s)
              for n, d, s in synthetic.domain_layout("driving")]
    old_key = _cache.config_hash({
        "v": synthetic._VERSION, "domain": "driving", "layout": layout, "seed": 4,
        "noise": sensors.DEFAULT_NOISE["driving"].as_dict(),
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
        schema.check_sampling(c)
    with pytest.raises(ValueError, match="sampling"):
        synthetic.simulate_sequence("handheld", 12.0, sampling=value)
