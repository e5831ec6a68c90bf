"""Windows as flat streams: the batches gathered on the device (pidio_jax.steps.gather_batch)
and the host's per-window views equal windows cut from the sequences with plain numpy slicing,
at sequence boundaries too; the training statistics from the weighted streams equal those of the
materialised windows; a gathered training step is the step on the materialised batch."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from pidio_jax import lie, models, steps
from pidio_jax.data import ImuSequence, label_covariance, make_windows, training_statistics
from pidio_jax.preintegration import pi_features

WINDOW, CHUNK, S = 40, 10, 4


def _rotations(rng, n):
    """(n, 3, 3) proper rotations (QR of Gaussian matrices, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def _sequence(rng, n, name):
    """A random recording of n samples at about 100 Hz (jittered times), kilometre positions."""
    t = np.cumsum(0.01 + 1e-4 * rng.random(n))
    return ImuSequence(name=name, t=t, gyro=rng.normal(size=(n, 3)),
                       acc=rng.normal(size=(n, 3)) + [0, 0, 9.81], rot=_rotations(rng, n),
                       pos=1e3 + np.cumsum(rng.normal(size=(n, 3)), 0), vel=rng.normal(size=(n, 3)),
                       meta={})


@pytest.fixture(scope="module")
def seqs():
    rng = np.random.default_rng(0)
    return [_sequence(rng, n, f"s{i}") for i, n in enumerate((97, 47, 150, 63))]


@pytest.fixture(scope="module")
def wins(seqs):
    """The windows of the sequences at strides 10 (chunk step 1), 15 (a table), 5 (step 2)."""
    return {k: make_windows(seqs, window=WINDOW, chunk=CHUNK, stride=k) for k in (10, 15, 5)}


def _reference(seqs, stride):
    """Windows cut with numpy slicing: (seq, start) per window, in make_windows' order."""
    return [(i, s) for i, q in enumerate(seqs) for s in range(0, len(q) - WINDOW, stride)]


def _ref_raw(seq, s):
    return np.concatenate([seq.gyro[s : s + WINDOW], seq.acc[s : s + WINDOW]], -1).astype(
        np.float32)


def _ref_dt(seq, s):
    return np.diff(seq.t)[s : s + WINDOW].astype(np.float32)


def _ref_labels(seq, s):
    """(S, 4, 4) float32 relative poses of the window's chunks (lie.relative_pose, float64)."""
    a = s + CHUNK * np.arange(S)
    b = a + CHUNK
    with jax.enable_x64(True):
        rel = lie.relative_pose(seq.rot[a], seq.pos[a], seq.rot[b], seq.pos[b])
        return np.asarray(rel, np.float64).astype(np.float32)


def _picks(ref, rng, k=6):
    """Random windows plus every window at a sequence boundary: the last of each sequence and
    the first of the next."""
    seq_of = np.array([i for i, _ in ref])
    last = np.flatnonzero(np.diff(seq_of))  # last window of sequence i; +1 is the next's first
    picks = np.concatenate([rng.choice(len(ref), k, replace=False), last, last + 1])
    return rng.permutation(picks)


@pytest.mark.slow  # compiles the gather of three layouts
@pytest.mark.parametrize("stride", [10, 15, 5])  # step 1, a chunk table, step 2
def test_gathered_batches_equal_windows_sliced_from_the_sequences(seqs, wins, stride):
    w = wins[stride]
    ref = _reference(seqs, stride)
    assert len(w) == len(ref)
    assert [(int(i), int(s)) for i, s in zip(w.seq_index, w.start, strict=True)] == ref
    assert (w.chunk_table is not None) == (stride == 15)
    # the last window of every sequence ends at its last valid start (s + window = n - 1)
    for i, q in enumerate(seqs):
        assert max(s for j, s in ref if j == i) + WINDOW <= len(q) - 1
    idx = _picks(ref, np.random.default_rng(stride)).astype(np.int32)
    want_raw = np.stack([_ref_raw(seqs[i], s) for i, s in (ref[k] for k in idx)])
    want_dt = np.stack([_ref_dt(seqs[i], s) for i, s in (ref[k] for k in idx)])
    want_y = np.stack([_ref_labels(seqs[i], s) for i, s in (ref[k] for k in idx)])
    want_seq = np.array([ref[k][0] for k in idx], np.int32)
    for mode, pi_layer in (("raw", False), ("accurate", False), ("forster", True)):
        layout = steps.layout_for(w, mode, pi_layer=pi_layer)
        streams = steps.make_streams(w, np.arange(len(w)), mode, pi_layer=pi_layer,
                                     chunk_extras={"log": w.label_log},
                                     window_extras={"seq": w.seq_index})
        got = steps.gather_batch(jax.device_put(streams), layout, jnp.asarray(idx))
        np.testing.assert_array_equal(got.extras["seq"], want_seq)
        np.testing.assert_allclose(got.y, want_y, rtol=0, atol=2e-6)
        np.testing.assert_array_equal(got.extras["log"], w.label_log[w.chunk_index(idx)])
        if mode == "raw":
            np.testing.assert_array_equal(got.x, want_raw)
            np.testing.assert_array_equal(w.window_raw(idx), want_raw)
            np.testing.assert_array_equal(w.inputs("raw", index=idx), want_raw)
        elif pi_layer:
            np.testing.assert_array_equal(got.x, np.concatenate([want_raw, want_dt[..., None]],
                                                                -1))
            np.testing.assert_array_equal(w.window_dt(idx), want_dt)
        else:  # the features of the reference window's own samples
            f = pi_features(want_raw[..., :3], want_raw[..., 3:], want_dt, chunk=CHUNK,
                            method=mode)
            np.testing.assert_allclose(got.x, f, rtol=1e-6, atol=1e-6)
            np.testing.assert_array_equal(got.x, w.inputs(mode, index=idx))
    np.testing.assert_allclose(w.per_window("label_se3", idx), want_y, rtol=0, atol=2e-6)


@pytest.mark.parametrize("mode", ["raw", "forster", "accurate"])
@pytest.mark.parametrize("stride", [10, 15])
def test_statistics_from_the_streams_equal_those_of_the_materialised_windows(seqs, wins, mode,
                                                                             stride):
    w = wins[stride]
    index = np.sort(np.random.default_rng(1).choice(len(w), len(w) * 2 // 3, replace=False))
    got = training_statistics(w, index, mode)
    ref = _reference(seqs, stride)
    if mode == "raw":
        x = np.stack([_ref_raw(seqs[i], s) for i, s in (ref[k] for k in index)])
    else:
        x = w.inputs(mode, index=index)
    labels = w.per_window("label_log", index)
    want = models.normalization_stats(x, labels)
    for k in models.NORM_KEYS:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got["label_covariance"], label_covariance(labels), rtol=1e-12,
                               atol=1e-12 * np.abs(label_covariance(labels)).max())


@pytest.mark.slow  # compiles two raw-LSTM train steps, once each
def test_a_gathered_training_step_is_the_step_on_the_materialised_batch(seqs, wins):
    """Losses, gradient norms and parameters of steps gathered from the streams are bitwise those
    of the same steps on batches cut from the sequences with numpy."""
    w = wins[10]
    ref = _reference(seqs, 10)
    model = models.IONet("raw", hidden=4, fc_features=(4,), dropout=0.1, window=WINDOW,
                         chunk=CHUNK, rngs=nnx.Rngs(params=0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    tx = optax.adam(1e-2)
    mesh = steps.make_mesh()
    fns = steps.make_steps(graphdef, np.eye(6, dtype=np.float32), tx, mesh,
                           layout=steps.layout_for(w, "raw"))
    streams = jax.device_put(steps.make_streams(w, np.arange(len(w)), "raw"))
    epoch_idx = np.stack([_picks(ref, np.random.default_rng(b), 2)[:8] for b in range(3)]
                         ).astype(np.int32)
    # replicated on the steps' mesh, as training places it and as the steps return it (on the
    # host, the first step of each would compile once more for the state it returns)
    a = b = jax.device_put(steps.TrainState(np.uint32(0), {"model": params},
                                            tx.init({"model": params}), jax.random.key(0),
                                            other),
                           jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
    for k in range(epoch_idx.shape[0]):
        a, loss_a, g_a = fns.train_step_at(a, streams, epoch_idx, np.int32(k))
        # inputs sliced from the sequences; labels as make_windows stores them (checked
        # against lie.relative_pose above)
        batch = steps.Batch(np.stack([_ref_raw(seqs[i], s) for i, s in
                                      (ref[j] for j in epoch_idx[k])]),
                            w.per_window("label_se3", epoch_idx[k]), {})
        b, loss_b, g_b = fns.train_step(b, batch)
        assert float(loss_a) == float(loss_b) and float(g_a) == float(g_b)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("stride", [10, 15])  # first chunks with a step, a chunk table
def test_the_streams_of_an_index_hold_those_windows_in_that_order(seqs, wins, stride):
    """Streams of a permuted subset of the windows: gathered window k is window ``index[k]``
    cut from the sequences with numpy (inputs, labels), and its window extras are the k-th."""
    w = wins[stride]
    ref = _reference(seqs, stride)
    index = np.random.default_rng(stride).permutation(len(w))[: len(w) // 2]
    streams = steps.make_streams(w, index, "raw",
                                 window_extras={"k": np.arange(index.size, dtype=np.int32)})
    assert streams.gstart.shape == streams.chunks.shape[:1] == index.shape
    got = steps.gather_batch(jax.device_put(streams), steps.layout_for(w, "raw"),
                             jnp.arange(index.size, dtype=jnp.int32))
    np.testing.assert_array_equal(got.x, np.stack([_ref_raw(seqs[i], s)
                                                   for i, s in (ref[k] for k in index)]))
    np.testing.assert_allclose(got.y, np.stack([_ref_labels(seqs[i], s)
                                                for i, s in (ref[k] for k in index)]),
                               rtol=0, atol=2e-6)
    np.testing.assert_array_equal(got.extras["k"], np.arange(index.size))
