"""Windowing: labels, PI features, caching, covariance, batching, configs."""

import numpy as np
import pytest

from pidio_jax.data import (
    batch_iterator, get_data_config, label_covariance, load_splits, make_windows, simulate_sequence)
from pidio_jax.data import _se3np as L


@pytest.fixture(scope="module")
def seqs():
    return [simulate_sequence("driving", 14.0, seed=0, index=i, name=f"d{i}") for i in range(2)]


@pytest.fixture(scope="module")
def win(seqs):
    return make_windows(seqs, window=200, chunk=10, stride=30)


def test_shapes_and_starts(seqs, win):
    w = len(win)
    assert win.raw.shape == (w, 200, 6) and win.raw.dtype == np.float32
    assert win.pi_accurate.shape == (w, 20, 9) and win.label_se3.shape == (w, 20, 4, 4)
    assert win.label_log.shape == (w, 20, 6) and win.dt.shape == (w, 200)
    assert win.sequence_names == ("d0", "d1")
    n = len(seqs[0])
    assert win.start[win.seq_index == 0].max() + 200 <= n - 1
    k = 7
    s, i = win.start[k], win.seq_index[k]
    np.testing.assert_array_equal(win.raw[k, :, :3], seqs[i].gyro[s:s + 200].astype(np.float32))
    assert win.inputs("raw") is win.raw and win.inputs("forster") is win.pi_forster


def test_labels_compose_to_window_relative_pose(seqs, win):
    for k in (0, 5, len(win) - 1):
        s, sq = win.start[k], seqs[win.seq_index[k]]
        t = np.eye(4)
        for step in L.se3_exp(win.label_log[k].astype(np.float64)):
            t = t @ step
        want = L.relative_pose(sq.rot[s], sq.pos[s], sq.rot[s + 200], sq.pos[s + 200])
        np.testing.assert_allclose(t[:3, :3], want[:3, :3], atol=2e-5)
        np.testing.assert_allclose(t[:3, 3], want[:3, 3], atol=2e-4 * max(1, np.abs(want[:3, 3]).max()))


def test_label_log_matches_lie_convention(win):
    import jax.numpy as jnp
    from pidio_jax import lie

    got = np.asarray(lie.se3_log(jnp.asarray(win.label_se3[:40])))
    np.testing.assert_allclose(got, win.label_log[:40], atol=2e-5)
    assert np.abs(win.label_log[..., 0]).max() > 0.05  # forward motion in rho x


def test_pi_features_equal_pi_features_of_raw(win):
    from pidio_jax import pi_features

    for method, arr in (("accurate", win.pi_accurate), ("forster", win.pi_forster)):
        f = np.asarray(pi_features(win.raw[:16, :, :3], win.raw[:16, :, 3:], win.dt[:16], chunk=10, method=method))
        np.testing.assert_allclose(f, arr[:16], rtol=1e-6, atol=1e-6)
    assert not np.allclose(win.pi_accurate, win.pi_forster)


def test_cache_hit_and_corrupt_rebuild(seqs, win, tmp_path):
    a = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    (f,) = list(tmp_path.glob("windows_*.npz"))
    np.testing.assert_array_equal(a.pi_accurate, win.pi_accurate)
    b = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(b.label_log, a.label_log)
    f.write_bytes(b"PK\x03\x04garbage")
    c = make_windows(seqs, stride=30, cache_dir=str(tmp_path))
    np.testing.assert_array_equal(c.pi_forster, a.pi_forster)
    assert f.stat().st_size > 1000
    d = make_windows(seqs, stride=40, cache_dir=str(tmp_path))  # other config -> other key
    assert len(list(tmp_path.glob("windows_*.npz"))) == 2 and len(d) != len(a)


def test_label_covariance(win):
    cov = label_covariance(win.label_log)
    x = win.label_log.reshape(-1, 6).astype(np.float64)
    np.testing.assert_allclose(cov, np.cov(x.T), rtol=1e-12)
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > -1e-15)


def test_batch_iterator():
    a = list(batch_iterator(103, 10, seed=1, epoch=0))
    b = list(batch_iterator(103, 10, seed=1, epoch=0))
    c = list(batch_iterator(103, 10, seed=1, epoch=1))
    assert len(a) == 10 and all(len(x) == 10 for x in a)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    full = np.concatenate(list(batch_iterator(103, 10, seed=1, epoch=0, drop_remainder=False)))
    assert sorted(full) == list(range(103))
    assert np.array_equal(np.concatenate(list(batch_iterator(5, 2, seed=0, epoch=0, shuffle=False))), [0, 1, 2, 3])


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
    assert k.splits.test == ["05", "07", "10"] and "03" not in k.splits.train
