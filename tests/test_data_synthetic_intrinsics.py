"""Device intrinsics of the synthetic sensor model (``data.intrinsics``): scale factor,
misalignment and constant bias, the same for every sequence of a domain; "none" is the sensor
model without them."""

import dataclasses
import json
import os

import numpy as np
import pytest

from pidio_jax import schema
from pidio_jax.data import _cache, config, sensors, synthetic
from pidio_jax.errors import ConfigError

SIZE = 0.001  # every sequence at the 12 s minimum
DOMAINS = ("driving", "handheld")


@pytest.fixture(scope="module")
def pairs():
    """{domain: (none, device)} small domains, same seed, no cache."""
    out = {}
    for domain in DOMAINS:
        none = synthetic.generate_domain(domain, size=SIZE, seed=4, cache_dir="")
        dev = synthetic.generate_domain(
            domain, size=SIZE, seed=4, intrinsics="device", cache_dir=""
        )
        out[domain] = (none, dev)
    return out


def _reference_matrix(scale, mis):
    """T = diag(1 + s) (I + m), written out element by element (float64)."""
    t = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            t[i, j] = (1.0 + scale[i]) * ((1.0 if i == j else 0.0) + mis[i][j])
    return t


@pytest.mark.parametrize("domain", DOMAINS)
def test_device_minus_none_is_the_affine_device_error(pairs, domain):
    none, dev = pairs[domain]
    intr = sensors.DEVICE_INTRINSICS[domain]
    tg = _reference_matrix(intr.gyro_scale, intr.gyro_misalignment)
    ta = _reference_matrix(intr.acc_scale, intr.acc_misalignment)
    bg, ba = np.array(intr.gyro_bias), np.array(intr.acc_bias)
    np.testing.assert_allclose(intr.matrices()[0], tg, rtol=0, atol=1e-15)
    np.testing.assert_allclose(intr.matrices()[1], ta, rtol=0, atol=1e-15)
    assert len(none) == len(dev) > 5
    for s0, s1 in zip(none, dev, strict=True):
        # the truth, the per-sequence biases and the noise stream are untouched
        for a in ("t", "rot", "pos", "vel"):
            np.testing.assert_array_equal(getattr(s0, a), getattr(s1, a))
        for a in ("gyro_clean", "acc_clean", "gyro_bias", "acc_bias"):
            np.testing.assert_array_equal(s0.meta[a], s1.meta[a])
        w, f = s0.meta["gyro_clean"].astype(np.float64), s0.meta["acc_clean"].astype(np.float64)
        np.testing.assert_allclose(s1.gyro - s0.gyro, w @ (tg - np.eye(3)).T + bg,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(s1.acc - s0.acc, f @ (ta - np.eye(3)).T + ba,
                                   rtol=0, atol=1e-12)
        assert s1.meta["intrinsics"] == intr.as_dict() and "intrinsics" not in s0.meta
    # the magnitudes asked for: the errors are visible, but small
    d = np.concatenate([s1.acc - s0.acc for s0, s1 in zip(none, dev, strict=True)])
    assert 1e-3 < np.abs(d).max() < 1.0


@pytest.mark.parametrize("domain", DOMAINS)
def test_intrinsics_are_the_same_for_every_sequence(pairs, domain):
    """(T, b) fitted by least squares to each sequence's device-minus-none difference are the
    same for all sequences (independent of the domain's constants)."""
    none, dev = pairs[domain]
    fits = []
    for s0, s1 in zip(none, dev, strict=True):
        fit = []
        for clean, d in (("gyro_clean", s1.gyro - s0.gyro), ("acc_clean", s1.acc - s0.acc)):
            x = np.concatenate([s0.meta[clean], np.ones((len(s0), 1))], axis=1)
            coef, *_ = np.linalg.lstsq(x, d, rcond=None)
            fit.append(coef)
        fits.append(np.concatenate(fit))
    for f in fits[1:]:
        np.testing.assert_allclose(f, fits[0], rtol=0, atol=1e-9)
    assert len({json.dumps(s.meta["intrinsics"]) for s in dev}) == 1


@pytest.mark.parametrize("domain", DOMAINS)
def test_none_is_the_sensor_model_without_intrinsics(pairs, domain):
    """"none" (and the default) is bit-identical to the sensor model without intrinsics,
    re-implemented here from the old formula with the same random stream."""
    none, _ = pairs[domain]
    default = synthetic.generate_domain(domain, size=SIZE, seed=4, intrinsics=None, cache_dir="")
    noise = sensors.DEFAULT_NOISE[domain]
    dt = 1.0 / schema.IMU_RATE_HZ
    for i, (s, s_def) in enumerate(zip(none, default, strict=True)):
        np.testing.assert_array_equal(s.gyro, s_def.gyro)
        np.testing.assert_array_equal(s.acc, s_def.acc)
        rng = synthetic._seq_seed(4, domain, i, 1)
        g, a, _ = sensors.apply_sensor_noise(
            s.meta["gyro_clean"], s.meta["acc_clean"], dt, noise, rng
        )
        np.testing.assert_array_equal(s.gyro, g)
        np.testing.assert_array_equal(s.acc, a)
        rng = synthetic._seq_seed(4, domain, i, 1)
        n = len(s)
        for x, meas, dens, b0s, rw in (
            (s.meta["gyro_clean"], s.gyro, noise.gyro_noise_density, noise.gyro_bias_sigma,
             noise.gyro_bias_rw),
            (s.meta["acc_clean"], s.acc, noise.acc_noise_density, noise.acc_bias_sigma,
             noise.acc_bias_rw),
        ):
            b0 = rng.normal(0.0, 1.0, 3) * b0s
            walk = np.cumsum(rng.normal(0.0, 1.0, (n, 3)) * (rw * np.sqrt(dt)), axis=0)
            bias = b0 + np.concatenate([np.zeros((1, 3)), walk[:-1]], axis=0)
            white = rng.normal(0.0, 1.0, (n, 3)) * (dens / np.sqrt(dt))
            np.testing.assert_array_equal(meas, x + bias + white)


def test_calibration_inverts_the_device_model():
    """PIFeatures' M (meas - b) with M = T^-1 recovers the truth from T x + b."""
    x = np.random.default_rng(0).normal(size=(50, 3))
    for intr in sensors.DEVICE_INTRINSICS.values():
        cal = intr.calibration()
        g, a = intr.apply(x, 2 * x)
        np.testing.assert_allclose((g - cal["gyro_bias"]) @ cal["gyro_matrix"].T, x, atol=1e-12)
        np.testing.assert_allclose((a - cal["acc_bias"]) @ cal["acc_matrix"].T, 2 * x,
                                   atol=1e-12)


class _Stop(Exception):
    pass


def _cache_file(monkeypatch, domain, **kw):
    """The cache file name generate_domain would use (nothing is generated or written)."""
    seen = []

    def fake_load(path, key, required, check=None):
        seen.append((os.path.basename(path), key))
        raise _Stop

    monkeypatch.setattr(_cache, "load_npz_checked", fake_load)
    with pytest.raises(_Stop):
        synthetic.generate_domain(domain, cache_dir="/nonexistent", **kw)
    (name, key), = seen
    # the name holds the settings' hash; the stored key adds the version and the code's digest
    prefix = f"synthetic_{domain}_"
    assert name.startswith(prefix) and name.endswith(".npz")
    assert key == _cache.stamped_key(name[len(prefix):-len(".npz")], synthetic.CODE_MODULES)
    return name


def test_cache_key_none_unchanged_device_differs(monkeypatch):
    # The cache files of the full domains (seed 0, default noise, intrinsics none); existing
    # caches and runs depend on them. (Update only when _VERSION or the default noise change on
    # purpose.)
    assert synthetic._VERSION == 3
    assert _cache_file(monkeypatch, "driving") == "synthetic_driving_ad7b6cc4bd28aa8c.npz"
    assert _cache_file(monkeypatch, "handheld") == "synthetic_handheld_47cc331f057419e8.npz"
    for domain in DOMAINS:
        layout = [(n, max(d * SIZE, synthetic.MIN_SEQUENCE_S), s)
                  for n, d, s in synthetic.domain_layout(domain)]
        old_key = _cache.config_hash({
            "v": synthetic._VERSION, "domain": domain, "layout": layout, "seed": 4,
            "noise": sensors.DEFAULT_NOISE[domain].as_dict(),
        })
        none = {_cache_file(monkeypatch, domain, size=SIZE, seed=4, intrinsics=v)
                for v in ("none", None)}
        assert none == {f"synthetic_{domain}_{old_key}.npz"}
        device = _cache_file(monkeypatch, domain, size=SIZE, seed=4, intrinsics="device")
        assert device not in none
        # the key holds the intrinsics and their model version
        other = dataclasses.replace(sensors.DEVICE_INTRINSICS[domain], gyro_bias=(0, 0, 1e-3))
        assert _cache_file(monkeypatch, domain, size=SIZE, seed=4, intrinsics=other) != device
        monkeypatch.setattr(synthetic, "INTRINSICS_VERSION", sensors.INTRINSICS_VERSION + 1)
        assert _cache_file(monkeypatch, domain, size=SIZE, seed=4, intrinsics="device") != device
        assert _cache_file(monkeypatch, domain, size=SIZE, seed=4) in none
        monkeypatch.undo()


def test_device_data_through_the_cache(tmp_path, pairs):
    cache = str(tmp_path)
    for intr in ("device", "device", "none"):  # write, read back, and a second file
        seqs = synthetic.generate_domain("driving", size=SIZE, seed=4, intrinsics=intr,
                                         cache_dir=cache)
        ref = pairs["driving"][intr == "device"]
        for s, r in zip(seqs, ref, strict=True):
            np.testing.assert_array_equal(s.gyro, r.gyro)
            np.testing.assert_array_equal(s.acc, r.acc)
            assert s.meta.get("intrinsics") == r.meta.get("intrinsics")
    assert len(os.listdir(cache)) == 2


def _data_cfg(source, intrinsics):
    c = config.get_data_config(source)
    c.cache_dir = ""
    c.intrinsics = intrinsics
    return c


@pytest.mark.parametrize("value", ["Device", "yes", "", 1, None])
def test_bad_intrinsics_is_a_config_error(value):
    c = config.get_data_config("synthetic_handheld")
    assert c.intrinsics == "none"
    with c.ignore_type():
        c.intrinsics = value
    with pytest.raises(ConfigError, match=r"data\.intrinsics"):
        config.load_splits(c)
    with pytest.raises(ValueError, match="intrinsics"):
        synthetic.generate_domain("handheld", size=SIZE, intrinsics=value or "x", cache_dir="")


@pytest.mark.parametrize("source", ["kitti", "oxiod", "euroc"])
def test_real_sources_refuse_device(source):
    c = _data_cfg(source, "device")
    c.root = "/nonexistent"  # the intrinsics are checked first
    with pytest.raises(ConfigError, match=r"data\.intrinsics.*only the synthetic"):
        config.load_splits(c)
    assert schema.check_intrinsics(_data_cfg(source, "none")) == "none"


def test_device_intrinsics_validation():
    with pytest.raises(ValueError, match="gyro_scale"):
        sensors.DeviceIntrinsics(gyro_scale=(0.0, 0.0))
    with pytest.raises(ValueError, match="diagonal"):
        sensors.DeviceIntrinsics(acc_misalignment=np.eye(3) * 1e-3)
    assert sensors.DeviceIntrinsics(acc_bias=np.ones(3)).acc_bias == (1.0, 1.0, 1.0)
