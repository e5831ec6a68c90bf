"""The streaming filter (``Predictor.stream(filter=True)``): a recording pushed in uneven blocks
gives, push by push, the poses, covariances and biases of the batch filter
(:meth:`pidio_jax.predictor.Predictor.filter`) on the same recording, from the IMU alone (a
static alignment) and from a true initial pose, on the session's tiny trained PI-Net (a copy:
its fixed Σ is written into the workdir on first use)."""

import numpy as np
import pytest
from helpers import tiny_predictor, tiny_train_config
from trained import copy_workdir

from pidio_jax import data
from pidio_jax import predictor as pr
from pidio_jax.errors import UserError
from pidio_jax.predictor import FilterResult, RecordingError, load_predictor

#: The stream and the batch filter run the same float64 equations in other scan lengths.
RTOL, ATOL = 1e-9, 1e-12
ARRAYS = tuple(k for k in FilterResult._fields if k not in ("init", "sigma_source"))


@pytest.fixture(scope="module")
def model_and_seq(trained_accurate, data_cache, tmp_path_factory):
    workdir = copy_workdir(trained_accurate[0], tmp_path_factory.mktemp("fs") / "wd")
    seq = data.load_splits(tiny_train_config(cache_dir=data_cache).data)["test"][0]
    return load_predictor(workdir), seq


def _push_unevenly(stream, seq, seed):
    """Pushes ``seq`` in random blocks (0 to 3 windows and a bit); returns [(end sample, the
    push's result)]."""
    rng = np.random.default_rng(seed)
    n, i, out = stream._p.window, 0, []
    while i < seq.t.size:
        b = int(rng.choice([0, 1, 2, 7, n - 1, n, n + 1, 3 * n + 5]))
        res = stream.push(seq.t[i : i + b], seq.gyro[i : i + b], seq.acc[i : i + b])
        i += b
        out.append((min(i, seq.t.size), res))
    return out


def _assert_equal_results(got: FilterResult, ref: FilterResult):
    for k in ARRAYS:
        a, b = getattr(got, k), getattr(ref, k)
        assert a.shape == b.shape, k
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=k)
    assert (got.init, got.sigma_source) == (ref.init, ref.sigma_source)


@pytest.mark.slow  # compiles the batch filter and the window-sized one (~10 s each, unloaded)
@pytest.mark.parametrize("start", ["static alignment", "truth"])
def test_stream_pushed_unevenly_equals_the_batch_filter(model_and_seq, start):
    p, seq = model_and_seq
    n, k = p.window, p.steps
    if start == "truth":
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = seq.rot[0], seq.pos[0]
        vel = np.asarray(seq.vel[0], np.float64) if seq.vel is not None else None
        ref = p.filter(seq.t, seq.gyro, seq.acc, truth_rot=seq.rot[0], truth_pos=seq.pos[0],
                       truth_vel=vel, check_inputs=False)
        stream = p.stream(pose, filter=True, initial_velocity=vel)
    else:  # the IMU alone: no truth anywhere
        ref = p.filter(seq.t, seq.gyro, seq.acc, check_inputs=False)
        stream = p.stream(filter=True)
    assert ref.init == start and ref.times.size == (seq.t.size - 1) // n * k + 1
    pushes = _push_unevenly(stream, seq, seed=12 if start == "truth" else 19)
    # each push returns the steps of the windows it completed, no later
    done, parts = 0, []
    for end, res in pushes:
        windows = max(0, (end - 1) // n)
        expect = (windows - done) * k + (1 if done == 0 and windows else 0)
        assert res.poses.shape[0] == expect and res.steps.shape[0] == (windows - done) * k
        done = windows
        parts.append(res)
    sizes = {r.steps.shape[0] for r in parts}
    assert {0, k} <= sizes and max(sizes) >= 2 * k  # none, one and several windows a push
    got = FilterResult(*(np.concatenate([getattr(r, f) for r in parts if r.times.size])
                         for f in ARRAYS), init=parts[-1].init, sigma_source=parts[-1].sigma_source)
    _assert_equal_results(got, ref)
    _assert_equal_results(stream.result, ref)
    np.testing.assert_array_equal(stream.times, ref.times)


@pytest.mark.slow  # runs the filters (compiled by the test above when run together)
def test_static_alignment_waits_for_its_samples(model_and_seq, monkeypatch):
    p, seq = model_and_seq
    n = p.window
    monkeypatch.setattr(pr, "ALIGN_SAMPLES", n + n // 2)  # more than the first window holds
    ref = p.filter(seq.t, seq.gyro, seq.acc, check_inputs=False)
    stream = p.stream(filter=True)
    first = stream.push(seq.t[: n + 1], seq.gyro[: n + 1], seq.acc[: n + 1])
    assert first.times.size == 0  # the window is complete, the alignment's samples are not
    m = n + n // 2  # the alignment's last sample is m - 1
    second = stream.push(seq.t[n + 1 : m - 1], seq.gyro[n + 1 : m - 1], seq.acc[n + 1 : m - 1])
    assert second.times.size == 0
    third = stream.push(seq.t[m - 1 : m], seq.gyro[m - 1 : m], seq.acc[m - 1 : m])
    assert third.times.size == p.steps + 1
    stream.push(seq.t[m:], seq.gyro[m:], seq.acc[m:])
    _assert_equal_results(stream.result, ref)


def test_stream_arguments_are_checked():
    """On an untrained predictor (:func:`helpers.tiny_predictor`): the arguments are checked
    before anything runs."""
    p = tiny_predictor("accurate")
    with pytest.raises(RecordingError, match=r"initial_pose must be \(4, 4\)"):
        p.stream(np.eye(3), filter=True)
    with pytest.raises(RecordingError, match=r"initial_velocity must be \(3,\)"):
        p.stream(filter=True, initial_velocity=[0.0, 1.0])
    with pytest.raises(UserError, match="stream\\(..., filter=True\\)"):
        p.stream(initial_velocity=[0.0, 0.0, 1.0])
