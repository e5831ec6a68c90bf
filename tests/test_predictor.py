"""pidio_jax.predictor on small untrained models of the three kinds (IO-Net, PI-Net, end-to-end
PI-Net): the trajectory equals evaluate's windows, predictions and chaining, and a numpy chain
of the increments; a stream fed in random blocks equals the trajectory bit for bit."""

import numpy as np
import pytest
from helpers import CHUNK, KINDS, WINDOW, tiny_predictor

from pidio_jax import data, evaluation, lie
from pidio_jax.predictor import BATCH, RecordingError


@pytest.fixture(scope="module", params=sorted(KINDS))
def predictor(request):
    return request.param, tiny_predictor(*KINDS[request.param])


def recording(m=1234, seed=1, jitter=True):
    rng = np.random.default_rng(seed)
    t = 5.0 + 0.01 * np.arange(m)
    if jitter:
        t += rng.uniform(-2e-4, 2e-4, m)
    gyro = rng.normal(0, 0.3, (m, 3))
    acc = rng.normal(0, 1.0, (m, 3)) + [0, 0, 9.81]
    return t, gyro, acc


def sequence(t, gyro, acc):
    m = t.size
    return data.ImuSequence(name="rec", t=t, gyro=gyro, acc=acc, rot=np.tile(np.eye(3), (m, 1, 1)),
                            pos=np.zeros((m, 3)), vel=None, meta={"domain": "driving"})


@pytest.mark.slow  # compiles a model
def test_trajectory_is_evaluates_chain_of_its_windows(predictor):
    name, p = predictor
    t, gyro, acc = recording()
    times, poses = p.trajectory(t, gyro, acc)
    w_count = (t.size - 1) // WINDOW
    assert poses.shape == (w_count * WINDOW // CHUNK + 1, 4, 4) and times.shape == poses.shape[:1]
    # evaluate's path: make_windows (stride = window), make_predict_fn, chain_windows
    seq = sequence(t, gyro, acc)
    w = data.make_windows([seq], window=WINDOW, chunk=CHUNK, stride=WINDOW)
    assert len(w) == w_count
    predict = evaluation.make_predict_fn(p.model, 256)
    _, ref = evaluation.chain_windows(predict(w.input_view(p.model.mode,
                                                          pi_layer=p.model.pi_layer)))
    # evaluate runs batches of 256 windows of precomputed features: equal to float32 rounding
    np.testing.assert_allclose(poses, ref, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(times, t[np.arange(poses.shape[0]) * CHUNK])
    # a numpy chain of the increments, window by window
    g, a, d = (np.stack([x[s : s + WINDOW] for s in range(0, w_count * WINDOW, WINDOW)])
               for x in (gyro, acc, np.diff(t)))
    xi = p.increments(g, a, d)
    assert xi.shape == (w_count, WINDOW // CHUNK, 6) and xi.dtype == np.float32
    pose, ref2 = np.eye(4), [np.eye(4)]
    for step in np.asarray(lie.se3_exp(xi.reshape(-1, 6)), np.float64):
        pose = pose @ step
        ref2.append(pose)
    np.testing.assert_allclose(poses, np.stack(ref2), atol=1e-5)


@pytest.mark.slow  # compiles a model
def test_stream_in_random_blocks_equals_trajectory(predictor):
    _, p = predictor
    t, gyro, acc = recording(m=1000 + 7, seed=2)
    start = np.eye(4)
    start[:3, :3] = np.asarray(lie.so3_exp(np.array([0.1, -0.2, 0.3])), np.float64)
    start[:3, 3] = [1.0, 2.0, 3.0]
    times, poses = p.trajectory(t, gyro, acc, initial_pose=start)
    rng = np.random.default_rng(3)
    stream = p.stream(initial_pose=start)
    got_t, got_p, i, sizes = [], [], 0, []
    while i < t.size:
        b = int(rng.choice([0, 1, 1, 2, 7, WINDOW - 1, WINDOW, WINDOW + 1, 3 * WINDOW + 5]))
        nt, npose = stream.push(t[i : i + b], gyro[i : i + b], acc[i : i + b])
        assert nt.shape[0] == npose.shape[0]
        got_t.append(nt)
        got_p.append(npose)
        sizes.append(b)
        i += b
    assert 1 in sizes and 3 * WINDOW + 5 in sizes
    np.testing.assert_array_equal(np.concatenate(got_t), times)
    np.testing.assert_array_equal(np.concatenate(got_p), poses)
    np.testing.assert_array_equal(stream.poses, poses)
    np.testing.assert_array_equal(stream.times, times)


@pytest.mark.slow  # compiles a model
def test_stream_one_sample_at_a_time_over_more_than_a_batch():
    p = tiny_predictor("accurate", seed=4)
    t, gyro, acc = recording(m=(BATCH + 3) * WINDOW + 2, seed=5, jitter=False)
    times, poses = p.trajectory(t, gyro, acc)
    stream = p.stream()
    completed = [stream.push(t[i], gyro[i], acc[i])[1].shape[0] for i in range(t.size)]
    # a window completes on the sample after its end: window k at sample (k + 1) * WINDOW
    done = np.flatnonzero(completed)
    np.testing.assert_array_equal(done, WINDOW * np.arange(1, BATCH + 4))
    np.testing.assert_array_equal(stream.poses, poses)


@pytest.mark.slow  # compiles a model
def test_short_recording_has_no_pose():
    p = tiny_predictor("raw")
    t, gyro, acc = recording(m=WINDOW)  # the window needs the sample after it
    times, poses = p.trajectory(t, gyro, acc)
    assert times.shape == (0,) and poses.shape == (0, 4, 4)
    assert p.trajectory(*recording(m=WINDOW + 1))[1].shape == (WINDOW // CHUNK + 1, 4, 4)


def test_recording_errors_are_clear():
    p = tiny_predictor("raw")
    t, gyro, acc = recording(m=200)
    slow = 5.0 + 0.02 * np.arange(200)
    msg = r"sampled at 50 Hz but the model was trained at 100 Hz"
    with pytest.raises(RecordingError, match=msg):
        p.trajectory(slow, gyro, acc)
    with pytest.raises(RecordingError, match=msg):
        p.stream().push(slow, gyro, acc)
    bad = t.copy()
    bad[17] = bad[16]
    with pytest.raises(RecordingError, match="do not increase at sample 17"):
        p.trajectory(bad, gyro, acc)
    nan = acc.copy()
    nan[33, 1] = np.nan
    with pytest.raises(RecordingError, match="acc is not finite at sample 33"):
        p.trajectory(t, gyro, nan)
    with pytest.raises(RecordingError, match=r"gyro \(M, 3\)"):
        p.trajectory(t, gyro[:, :2], acc)
    with pytest.raises(RecordingError, match=r"increments expects gyro, acc \(B, 40, 3\)"):
        p.increments(gyro[None, :30], acc[None, :30], np.diff(t)[None, :30])
    stream = p.stream()
    stream.push(t[:10], gyro[:10], acc[:10])
    with pytest.raises(RecordingError, match="do not increase at sample 1"):
        stream.push(t[5:8], gyro[5:8], acc[5:8])  # goes back in time across pushes


@pytest.mark.slow  # compiles a model
def test_increments_agree_across_batch_sizes():
    p = tiny_predictor("accurate", seed=6)
    rng = np.random.default_rng(7)
    g = rng.normal(0, 0.3, (5, WINDOW, 3))
    a = rng.normal(0, 1, (5, WINDOW, 3))
    d = np.full((5, WINDOW), 0.01)
    whole = p.increments(g, a, d)
    one = np.concatenate([p.increments(g[k : k + 1], a[k : k + 1], d[k : k + 1])
                          for k in range(5)])
    np.testing.assert_allclose(whole, one, rtol=0, atol=1e-6)


def test_check_rate_allows_one_percent_either_way_and_names_both_rates():
    from pidio_jax.predictor import check_rate

    for rate, model in ((99.01, 100.0), (100.0, 100.0), (100.99, 100.0), (198.1, 200.0),
                        (201.9, 200.0)):
        check_rate(rate, model)
    for rate, model in ((98.9, 100.0), (101.1, 100.0), (105.0, 100.0), (95.0, 100.0),
                        (197.9, 200.0), (202.1, 200.0)):
        with pytest.raises(RecordingError, match=rf"sampled at {rate:g} Hz but the model was "
                                                 rf"trained at {model:g} Hz"):
            check_rate(rate, model)


def test_input_mismatch_compares_standard_deviations_not_variances():
    """Standardised inputs alternating +-a in one channel (mean 0, standard deviation exactly
    a) and +-1 in the others: a = 2.5 and 0.3 are within the factor 4 of the training spread 1
    either way (their variances 6.25 and 0.09 are not); a = 4.5 and 0.2 are outside it."""
    p = tiny_predictor("raw")
    p.model.set_normalization(np.zeros(6), np.ones(6), np.zeros(6), np.ones(6))
    m = 4 * WINDOW + 1
    t = 0.01 * np.arange(m)
    sign = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)[:, None]

    def mismatch(a):
        x = sign * np.ones((m, 6))
        x[:, 1] *= a  # gyro y
        return p.input_mismatch((t, x[:, :3], x[:, 3:]))

    assert mismatch(2.5) is None and mismatch(0.3) is None and mismatch(3.9) is None
    for a in (4.5, 0.2):
        msg = mismatch(a)
        assert msg is not None and "gyro y (rad/s) mean +0.0 training spreads" in msg
        assert f"spread {a:.2g} x the training spread" in msg and "acc" not in msg
