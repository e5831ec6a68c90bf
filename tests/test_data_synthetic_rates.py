"""IMU rates of the synthetic sources (``data.rate_hz``) and the aggressive
flight domain: samples at rate r are the 1 kHz truth's point samples, the white noise scales with
sqrt(r), 100 Hz is the default data (and its cache file names), the window / chunk /
strides follow the rate, and a 20 Hz PI-Net trains end to end."""

import os

import jax
import numpy as np
import pytest
from ml_collections.config_flags import config_path

from experiments.configs import (
    common,
    euroc,
    synthetic_aggressive,
    synthetic_driving,
    synthetic_handheld,
)
from pidio_jax import data, models, schema, training, workdir
from pidio_jax.data import _cache, config, diagnostics, make_windows, sensors, synthetic

DUR = 12.34  # s; not a multiple of 0.1 s, so the sample counts differ in rounding


def _seq(domain, rate, noise=None, duration=DUR, index=1):
    return synthetic.simulate_sequence(domain, duration, seed=3, index=index, noise=noise,
                                       rate_hz=rate, return_internal=True)


@pytest.mark.parametrize(("domain", "rate"), [("driving", 20), ("handheld", 50),
                                              ("aggressive", 200), ("aggressive", 10)])
def test_samples_are_the_1khz_truth_subsampled(domain, rate):
    """Sample k at r Hz is the 1 kHz sub-step input and truth at sub-step (1000 / r) k, the
    same 1 kHz signal as at 100 Hz (the motion does not depend on the rate)."""
    seq, traj = _seq(domain, rate, noise=sensors.SensorNoise())
    ref, traj100 = _seq(domain, 100, noise=sensors.SensorNoise())
    for a in ("gyro", "acc", "rot", "vel", "pos"):
        np.testing.assert_array_equal(getattr(traj, a), getattr(traj100, a))
    f = 1000 // rate
    m = traj.gyro.shape[0]
    assert m == 10 * round(DUR * 100)  # the grid: whole 100 Hz samples at every rate
    n = m // f
    assert len(seq) == n and len(ref) == round(DUR * 100)
    k = f * np.arange(n)
    np.testing.assert_array_equal(seq.t, np.arange(n) / rate)
    assert np.all(seq.t[-1] < m / 1000.0)
    for ours, full in (("gyro", traj.gyro), ("acc", traj.acc), ("rot", traj.rot),
                       ("vel", traj.vel), ("pos", traj.pos)):
        np.testing.assert_array_equal(getattr(seq, ours), full[k])
    np.testing.assert_array_equal(seq.meta["gyro_clean"], seq.gyro)  # noise-free
    assert seq.meta["rate_hz"] == float(rate)
    if 100 % rate == 0:  # a subset of the 100 Hz samples
        step = 100 // rate
        np.testing.assert_array_equal(seq.gyro, ref.gyro[::step][:n])
        np.testing.assert_array_equal(seq.pos, ref.pos[::step][:n])


def test_noise_scales_with_sqrt_rate():
    """White-noise std density * sqrt(r), bias random-walk step rw / sqrt(r), per axis."""
    noise = sensors.SensorNoise(gyro_noise_density=1e-3, acc_noise_density=2e-2,
                                  gyro_bias_rw=1e-2, acc_bias_rw=5e-2)
    for rate in (10, 20, 100, 200):
        seq, _ = _seq("driving", rate, noise=noise, duration=60.0, index=0)
        for x, dens, rw in (("gyro", noise.gyro_noise_density, noise.gyro_bias_rw),
                            ("acc", noise.acc_noise_density, noise.acc_bias_rw)):
            bias = seq.meta[f"{x}_bias"]
            white = getattr(seq, x) - seq.meta[f"{x}_clean"] - bias
            # 600 x 3 samples at 10 Hz: the std estimate is within ~3 % (1 sigma)
            assert np.std(white) / (dens * np.sqrt(rate)) == pytest.approx(1.0, abs=0.12)
            steps = np.diff(bias, axis=0)
            assert np.std(steps) / (rw / np.sqrt(rate)) == pytest.approx(1.0, abs=0.12)


@pytest.mark.slow  # generates a domain twice per parameter
@pytest.mark.parametrize("domain", ["driving", "handheld"])
def test_rate_100_is_the_default_data(domain):
    """rate_hz=100 (explicit) is the default path, and both are the 100 Hz sampling and sensor
    model, re-implemented here (n = round(100 d), sample k = sub-step 10 k, dt = 0.01 s) with the
    same random streams."""
    default = synthetic.generate_domain(domain, size=0.001, seed=4, cache_dir="")
    explicit = synthetic.generate_domain(domain, size=0.001, seed=4, rate_hz=100, cache_dir="")
    noise = sensors.DEFAULT_NOISE[domain]
    for i, (a, b) in enumerate(zip(default, explicit, strict=True)):
        for f in ("t", "gyro", "acc", "rot", "pos", "vel"):
            assert getattr(a, f).tobytes() == getattr(b, f).tobytes()
        assert a.meta["rate_hz"] == 100.0
        assert len(a) == round(max(synthetic.domain_layout(domain)[i][1] * 0.001, 12.0) * 100)
    seq, traj = _seq(domain, 100)
    n = round(DUR * 100)
    k = np.arange(n) * 10
    g, acc, _ = sensors.apply_sensor_noise(traj.gyro[k], traj.acc[k], 1.0 / 100, noise,
                                             synthetic._seq_seed(3, domain, 1, 1))
    np.testing.assert_array_equal(seq.t, np.arange(n) / 100)
    np.testing.assert_array_equal(seq.gyro, g)
    np.testing.assert_array_equal(seq.acc, acc)
    np.testing.assert_array_equal(seq.rot, traj.rot[k])


class _Stop(Exception):
    pass


def _cache_name(monkeypatch, domain, **kw):
    """The cache file name generate_domain would use (nothing is generated or written)."""
    seen = []

    def fake_load(path, key, required, check=None):
        seen.append(os.path.basename(path))
        raise _Stop

    monkeypatch.setattr(_cache, "load_npz_checked", fake_load)
    with pytest.raises(_Stop):
        synthetic.generate_domain(domain, cache_dir="/nonexistent", **kw)
    monkeypatch.undo()
    return seen[0]


#: The cache file names of the 100 Hz data (seed 0, default noise; size, intrinsics), which
#: existing caches and runs depend on.
GOLDEN = {
    ("driving", "full", "none"): "synthetic_driving_ad7b6cc4bd28aa8c.npz",
    ("driving", "medium", "none"): "synthetic_driving_6d47068b427c5a08.npz",
    ("driving", "small", "none"): "synthetic_driving_56c40259485e0e92.npz",
    ("driving", "full", "device"): "synthetic_driving_b3b24769023d010b.npz",
    ("handheld", "full", "none"): "synthetic_handheld_47cc331f057419e8.npz",
    ("handheld", "medium", "none"): "synthetic_handheld_84076638754e8b68.npz",
    ("handheld", "small", "none"): "synthetic_handheld_ce62efafc29f672d.npz",
    ("handheld", "full", "device"): "synthetic_handheld_b3fd957bcc8445eb.npz",
}


def test_cache_names_unchanged_at_100_hz_other_rates_differ(monkeypatch):
    for (domain, size, intr), name in GOLDEN.items():
        for kw in ({}, {"rate_hz": 100}):
            assert _cache_name(monkeypatch, domain, size=size, intrinsics=intr, **kw) == name
    names = {r: _cache_name(monkeypatch, "driving", rate_hz=r) for r in schema.RATE_OPTIONS}
    assert names[100] == GOLDEN[("driving", "full", "none")]
    assert len(set(names.values())) == len(schema.RATE_OPTIONS)


@pytest.mark.slow  # generates the small aggressive domain twice
def test_20_hz_through_the_cache(tmp_path):
    ref = synthetic.generate_domain("aggressive", size=0.001, rate_hz=20, cache_dir="")
    for _ in range(2):  # write, then read back
        seqs = synthetic.generate_domain("aggressive", size=0.001, rate_hz=20,
                                         cache_dir=str(tmp_path))
        for s, r in zip(seqs, ref, strict=True):
            np.testing.assert_array_equal(s.acc, r.acc)
            np.testing.assert_array_equal(s.t, r.t)
            assert s.meta["rate_hz"] == 20.0 and len(s) == 240
    assert len(os.listdir(tmp_path)) == 1
    with pytest.raises(ValueError, match="IMU rate 30"):
        synthetic.generate_domain("driving", size=0.001, rate_hz=30, cache_dir="")


def _data_fields(c):
    return tuple(int(c.data[f]) for f in ("rate_hz", "window", "chunk", "stride_train",
                                          "stride_eval"))


def test_window_chunk_strides_follow_the_rate():
    """2 s windows and 0.1 s steps at any rate, through the one override path and the
    command-line flags; an explicitly set field keeps its value."""
    c = synthetic_driving.get_config("accurate,paper")
    assert _data_fields(c) == (100, 200, 10, 10, 200)
    common.override(c, {"data.rate_hz": 20})
    assert _data_fields(c) == (20, 40, 2, 2, 40)
    assert workdir.config_to_dict(c)["data"]["window"] == 40
    c = synthetic_aggressive.get_config("raw,main")
    common.override(c, {"data.window": 80, "data.rate_hz": 50})
    assert _data_fields(c) == (50, 80, 5, 5, 100)
    assert _data_fields(euroc.get_config("accurate,paper")) == (200, 400, 20, 20, 400)
    # what a --config.data.rate_hz=10 flag of experiments.train does (config_flags' setter)
    c = synthetic_handheld.get_config("forster,paper")
    config_path.set_value("data.rate_hz", c, 10)
    assert _data_fields(c) == (10, 20, 1, 1, 20)


def _rotation_stats(domain):
    seqs = synthetic.generate_domain(domain, size="small", cache_dir="")
    w = np.concatenate([np.linalg.norm(s.meta["gyro_clean"], axis=-1) for s in seqs])
    theta = np.degrees(w / 100.0)  # rotation per 100 Hz sample, deg
    return seqs, np.median(theta), np.percentile(theta, 90)


@pytest.mark.slow  # generates two small domains
def test_aggressive_domain_rotates_several_times_faster_than_handheld():
    """Designed (full size): median / p90 rotation per 100 Hz sample 1.13 / 2.21 deg against
    the handheld domain's 0.26 / 0.47 (4.3x / 4.7x); pinned loosely at >= 3x on the small
    size, with plausible bounds."""
    agg, med_a, p90_a = _rotation_stats("aggressive")
    _, med_h, p90_h = _rotation_stats("handheld")
    assert 0.2 < med_h < 0.35 and 0.6 < med_a < 1.6
    assert med_a > 3.0 * med_h and p90_a > 3.0 * p90_h
    st = diagnostics.domain_statistics(agg)
    assert 3.0 < st["dyn_acc"]["p90"] < 9.0 and st["gyro_norm"]["max"] < 15.0
    assert st["speed"]["p50"] < 5.0
    tilt = np.degrees(np.arccos(np.concatenate([s.rot[:, 2, 2] for s in agg])))
    assert 15.0 < np.percentile(tilt, 90) and tilt.max() < 75.0
    # a quadrotor: the specific force is along the thrust (body z), up to the frame vibration
    f = np.concatenate([s.meta["acc_clean"] for s in agg])
    assert np.median(np.abs(f[:, :2])) < 0.5 < np.min(f[:, 2])
    names = {s.name: s.meta["split"] for s in agg}
    c = config.get_data_config("synthetic_aggressive")
    assert sorted(names) == sorted(c.splits.train + c.splits.test)
    assert all(names[n] == "test" for n in c.splits.test) and len(c.splits.test) == 4
    assert c.domain == "aggressive" and "synthetic_aggressive" in data.SOURCES


@pytest.mark.slow  # the PI features of 20 Hz windows compile
def test_20_hz_windows_and_models():
    """At 20 Hz: 40-sample windows of 20 steps of 2 samples; PI features (B, 20, 9), and the
    raw IO-Net reads its LSTM out every 2 samples."""
    seqs = synthetic.generate_domain("driving", size=0.001, rate_hz=20, cache_dir="")
    w = make_windows(seqs[:2], window=40, chunk=2, stride=40)
    assert w.window_raw().shape[1:] == (40, 6) and w.per_window("pi_accurate").shape[1:] == (20, 9)
    np.testing.assert_allclose(w.window_dt(), 0.05, rtol=1e-5)
    cfg = {"hidden": 8, "dropout": 0.0, "fc_features": (8,), "unroll": 1, "pi_layer": False}
    for mode in ("raw", "accurate"):
        net = models.create_model(mode, cfg, window=40, chunk=2, seed=0)
        x = jax.ShapeDtypeStruct((3, *w.inputs(mode).shape[1:]), np.float32)
        assert jax.eval_shape(net.features, x).shape == (3, 20, 16)  # traced, not compiled
        assert jax.eval_shape(net, x).shape == (3, 20, 6)


@pytest.mark.slow
def test_tiny_training_at_20_hz(tmp_path):
    """train_and_evaluate of the accurate PI-Net on the small aggressive domain at 20 Hz."""
    c = synthetic_aggressive.get_config("accurate,quick")
    common.override(c, {
        "data.rate_hz": 20, "data.size": "small", "data.cache_dir": "", "model.hidden": 8,
        "model.fc_features": (8,), "batch_size": 8, "max_train_windows": 16,
        "max_val_windows": 8, "num_epochs": 1, "log_every_steps": 1,
        "data.val_fraction": 0.2,  # small: 12 s flights, whose 10 % tail is under a window
    })
    out = training.train_and_evaluate(c, str(tmp_path))
    assert out["step"] == 2 and np.isfinite(out["history"][-1]["val_loss"])
    saved = workdir.load_config(str(tmp_path)).data
    assert (saved.rate_hz, saved.window, saved.chunk, saved.stride_train) == (20, 40, 2, 2)
