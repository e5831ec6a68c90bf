"""Tests of pidio_jax.models (IO-Net / PI-Net bi-LSTM)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from pidio_jax import models
from tests.reference import features_nnx

SHAPES = {"raw": (3, 200, 6), "forster": (3, 20, 9), "accurate": (3, 20, 9)}


def _model(mode, **kw):
    kw.setdefault("hidden", 8)
    kw.setdefault("fc_features", (8,))
    return models.IONet(mode, rngs=nnx.Rngs(0), **kw)


@pytest.mark.slow
@pytest.mark.parametrize("mode", models.MODES)
def test_output_shapes(mode):
    m = _model(mode)
    x = jax.random.normal(jax.random.key(1), SHAPES[mode])
    y = m(x)
    assert y.shape == (3, 20, 6) and y.dtype == jnp.float32
    y_drop = m(x, deterministic=False, rngs=jax.random.key(2))
    assert y_drop.shape == (3, 20, 6)
    assert not np.allclose(y, y_drop)  # dropout is active in training mode
    np.testing.assert_array_equal(m(x), y)  # and off in eval mode


@pytest.mark.parametrize("mode", [pytest.param("raw", marks=pytest.mark.slow), "accurate"])
def test_wrong_input_shape_raises(mode):
    m = _model(mode)
    bad = (2, 20, 9) if mode == "raw" else (2, 200, 6)
    with pytest.raises(ValueError, match="expects input"):
        m(jnp.zeros(bad))


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
@pytest.mark.parametrize("mode", models.MODES)
def test_learned_initial_states_are_params_with_gradients(mode):
    m = _model(mode)
    graphdef, params, rest = nnx.split(m, nnx.Param, ...)
    for direction in ("carry_fwd", "carry_bwd"):
        for name in ("c0", "h0"):
            var = getattr(getattr(m, direction), name)
            assert isinstance(var, nnx.Param)
            assert var.shape == (8,)
    x = jax.random.normal(jax.random.key(1), SHAPES[mode])

    def loss(p):
        return jnp.sum(nnx.merge(graphdef, p, rest)(x) ** 2)

    grads = jax.grad(loss)(params)
    for direction in ("carry_fwd", "carry_bwd"):
        for name in ("c0", "h0"):
            g = np.asarray(grads[direction][name][...])
            assert np.all(np.isfinite(g)) and np.abs(g).max() > 0, (direction, name)


def test_normalization_is_state_but_not_param():
    m = _model("accurate")
    m.set_normalization(np.arange(9.0), np.full(9, 2.0), np.ones(6), np.full(6, 3.0))
    params = nnx.state(m, nnx.Param)
    norm = nnx.state(m, models.Normalization)
    assert "input_mean" not in params and "input_mean" in norm
    np.testing.assert_array_equal(norm["input_mean"][...], np.arange(9.0))
    np.testing.assert_array_equal(norm["output_std"][...], np.full(6, 3.0))


def test_normalization_applied():
    """Shifting the inputs and their mean together leaves the output unchanged."""
    m = _model("forster")
    x = jax.random.normal(jax.random.key(3), SHAPES["forster"])
    y0 = m(x)
    m.set_normalization(np.full(9, 5.0), np.ones(9), np.zeros(6), np.ones(6))
    np.testing.assert_allclose(m(x + 5.0), y0, atol=1e-5)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_raw_readout_uses_chunk_boundaries():
    """Step i reads the forward state after sample 10i+9 and the backward one after 10i.

    (Gradients are taken w.r.t. the model state too: nnx's scan refuses variables created at
    an outer trace level than the one differentiated.)
    """
    graphdef, state = nnx.split(_model("raw"))
    x = jax.random.normal(jax.random.key(4), SHAPES["raw"])
    h = 8

    def fwd_step(x, state, i):
        return jnp.sum(nnx.merge(graphdef, state).features(x)[:, i, :h])

    def bwd_step(x, state, i):
        return jnp.sum(nnx.merge(graphdef, state).features(x)[:, i, h:])

    for i in (0, 7, 19):
        gf = np.abs(np.asarray(jax.grad(fwd_step, argnums=(0, 1))(x, state, i)[0])).sum(axis=(0, 2))
        gb = np.abs(np.asarray(jax.grad(bwd_step, argnums=(0, 1))(x, state, i)[0])).sum(axis=(0, 2))
        # forward: depends on samples 0 .. 10i+9 only, and on the chunk's last sample
        assert np.all(gf[10 * i + 10 :] == 0) and gf[10 * i + 9] > 0
        # backward: depends on samples 10i .. 199 only, and on the chunk's first sample
        assert np.all(gb[: 10 * i] == 0) and gb[10 * i] > 0


def test_pi_readout_is_per_step():
    graphdef, state = nnx.split(_model("accurate"))
    x = jax.random.normal(jax.random.key(5), SHAPES["accurate"])
    def head(x, st):
        return jnp.sum(nnx.merge(graphdef, st).features(x)[:, 4, :8])

    g = jax.grad(head, argnums=(0, 1))(x, state)[0]
    g = np.abs(np.asarray(g)).sum(axis=(0, 2))
    assert np.all(g[5:] == 0) and g[4] > 0


# ------------------------------------------------- the fused bi-LSTM against independent references

# Parameter paths and shapes of the checkpoint layout (the nnx.Bidirectional / nnx.RNN /
# nnx.OptimizedLSTMCell tree of the first IONet), hidden 8, fc (8,), raw inputs (6 channels).
OLD_LAYOUT = {
    "carry_bwd/c0": (8,), "carry_bwd/h0": (8,), "carry_fwd/c0": (8,), "carry_fwd/h0": (8,),
    "fc/0/bias": (8,), "fc/0/kernel": (16, 8),
    "lstm/backward_rnn/cell/dense_h/bias": (32,),
    "lstm/backward_rnn/cell/dense_h/kernel": (8, 32),
    "lstm/backward_rnn/cell/dense_i/kernel": (6, 32),
    "lstm/forward_rnn/cell/dense_h/bias": (32,),
    "lstm/forward_rnn/cell/dense_h/kernel": (8, 32),
    "lstm/forward_rnn/cell/dense_i/kernel": (6, 32),
    "out/bias": (6,), "out/kernel": (8, 6),
}


def _np_lstm(x, w_i, w_h, b, c0, h0, reverse):
    """Plain float64 LSTM loop (gates [i, f, g, o]); returns h after every step, (B, T, H) in
    the original time order."""
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))  # noqa: E731
    bsz, t, _ = x.shape
    c = np.broadcast_to(c0, (bsz, c0.size)).copy()
    h = np.broadcast_to(h0, (bsz, h0.size)).copy()
    n = c0.size
    out = np.zeros((bsz, t, n))
    for s in reversed(range(t)) if reverse else range(t):
        z = x[:, s] @ w_i + h @ w_h + b
        i, f, g, o = sig(z[:, :n]), sig(z[:, n : 2 * n]), np.tanh(z[:, 2 * n : 3 * n]), sig(
            z[:, 3 * n :])
        c = f * c + i * g
        h = o * np.tanh(c)
        out[:, s] = h
    return out


def _np_features(m, x):
    """IONet.features in float64 numpy, from the model's parameter tree."""
    p = lambda v: np.asarray(v[...], np.float64)  # noqa: E731
    x = (np.asarray(x, np.float64) - p(m.input_mean)) / p(m.input_std)
    outs = []
    for cell, carry, reverse in ((m.lstm.forward_rnn.cell, m.carry_fwd, False),
                                 (m.lstm.backward_rnn.cell, m.carry_bwd, True)):
        outs.append(_np_lstm(x, p(cell.dense_i.kernel), p(cell.dense_h.kernel),
                             p(cell.dense_h.bias), p(carry.c0), p(carry.h0), reverse))
    fwd, bwd = outs
    if m.mode == "raw":
        fwd, bwd = fwd[:, 9::10], bwd[:, ::10]
    return np.concatenate([fwd, bwd], -1)


@pytest.mark.parametrize("mode", [pytest.param("raw", marks=pytest.mark.slow), "accurate"])
def test_fused_lstm_matches_float64_numpy_loop(mode):
    m = _model(mode, hidden=16)
    m.set_normalization(np.full(m.input_mean.shape, 0.3), np.full(m.input_std.shape, 1.7),
                        np.zeros(6), np.ones(6))
    x = 2.0 * jax.random.normal(jax.random.key(7), SHAPES[mode])
    got = np.asarray(m.features(x))
    ref = _np_features(m, x)
    assert got.shape == (3, 20, 32)
    np.testing.assert_allclose(got, ref, atol=2e-6, rtol=0)
    # the whole model: fused features vs the flax-cell path through the same head
    np.testing.assert_allclose(m(x), m.head(features_nnx(m, x)), atol=2e-6, rtol=0)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
@pytest.mark.parametrize("mode", ["raw", "accurate"])
def test_fused_lstm_gradients_match_autodiff_of_flax_cells(mode):
    """The hand-written VJP against jax autodiff of the nnx.OptimizedLSTMCell scans."""
    graphdef, state = nnx.split(_model(mode, hidden=16))
    x = jax.random.normal(jax.random.key(8), SHAPES[mode])
    r = jax.random.normal(jax.random.key(9), (3, 20, 32))

    def loss(state, x, features):
        feats = features(nnx.merge(graphdef, state), x)
        return jnp.sum(jnp.sin(3.0 * feats) * r)

    got = jax.grad(loss, argnums=(0, 1))(state, x, models.IONet.features)
    ref = jax.grad(loss, argnums=(0, 1))(state, x, features_nnx)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(ref)]
    for path, g, g_ref in zip(paths, jax.tree.leaves(got), jax.tree.leaves(ref), strict=True):
        g, g_ref = np.asarray(g), np.asarray(g_ref)
        scale = max(np.abs(g_ref).max(), 1e-30)
        assert np.abs(g - g_ref).max() <= 1e-5 * scale, path
    for direction in ("forward_rnn", "backward_rnn"):
        kernel = got[0]["lstm"][direction]["cell"]["dense_h"]["kernel"][...]
        assert np.abs(np.asarray(kernel)).max() > 0


def test_parameter_tree_keeps_the_checkpoint_layout():
    """Checkpoints of the flax-cell layout restore unchanged: same paths, shapes, dtypes."""
    params = nnx.state(_model("raw"), nnx.Param)
    flat = jax.tree_util.tree_leaves_with_path(nnx.to_pure_dict(params))
    got = {"/".join(str(k.key) for k in path): v.shape for path, v in flat}
    assert got == OLD_LAYOUT
    assert all(v.dtype == jnp.float32 for _, v in flat)


def test_dropout_keeps_each_element_independently_with_probability_one_minus_rate():
    """models.dropout against the definition: kept elements are x / (1 - rate), the others 0;
    the kept fraction is 1 - rate (binomial, 5 sigma), pairs of elements drawn from the two
    halves of one random word are independent, and the mask is a function of the key."""
    x = jnp.asarray(np.random.default_rng(0).uniform(1.0, 2.0, (64, 20, 256)), jnp.float32)
    n = x.size
    y = np.asarray(models.dropout(x, 0.25, jax.random.key(3)))
    keep = y != 0
    np.testing.assert_allclose(y[keep], np.asarray(x)[keep] / 0.75, rtol=1e-6)
    sigma = np.sqrt(0.75 * 0.25 / n)
    assert abs(keep.mean() - 0.75) < 5 * sigma
    # element i and element i + n/2 come from the low and high half of the same 32-bit word
    flat = keep.reshape(-1)
    both = np.mean(flat[: n // 2] & flat[n // 2 :])
    assert abs(both - 0.75**2) < 5 * np.sqrt(0.5625 * 0.4375 / (n // 2))
    # neighbouring elements too (different words)
    assert abs(np.mean(flat[:-1] & flat[1:]) - 0.75**2) < 5 * np.sqrt(0.5625 * 0.4375 / n)
    # rate 0.1: another threshold
    keep_01 = np.asarray(models.dropout(x, 0.1, jax.random.key(4))) != 0
    assert abs(keep_01.mean() - 0.9) < 5 * np.sqrt(0.09 / n)
    np.testing.assert_array_equal(models.dropout(x, 0.25, jax.random.key(3)), y)
    assert not np.array_equal(np.asarray(models.dropout(x, 0.25, jax.random.key(5))) != 0, keep)
    np.testing.assert_array_equal(models.dropout(x, 0.0, jax.random.key(3)), x)
    np.testing.assert_array_equal(models.dropout(x, 1.0, jax.random.key(3)), np.zeros_like(x))
    # odd sizes
    odd = models.dropout(jnp.ones((3, 7)), 0.5, jax.random.key(0))
    assert odd.shape == (3, 7) and set(np.unique(np.asarray(odd))) <= {0.0, 2.0}


def test_training_mode_without_rngs_is_a_clear_error():
    m = _model("accurate")
    with pytest.raises(ValueError, match="needs rngs"):
        m(jnp.zeros((2, 20, 9)), deterministic=False)


# ------------------------------------------------------------------------- the covariance head


def _pure(model):
    return {"/".join(str(k.key) for k in p): np.asarray(v) for p, v in
            jax.tree_util.tree_leaves_with_path(nnx.to_pure_dict(nnx.state(model, nnx.Param)))}


def test_default_model_is_unchanged_by_the_head_option():
    """uncertainty="none" has no head parameter; "diagonal" adds only ``log_sigma/*`` and
    every other parameter, and ξ, is bit for bit that of the model without it."""
    plain, head = _model("accurate"), _model("accurate", uncertainty="diagonal")
    p, h = _pure(plain), _pure(head)
    assert set(p) == set(OLD_LAYOUT) and set(h) - set(p) == {"log_sigma/kernel",
                                                                "log_sigma/bias"}
    for k, v in p.items():
        np.testing.assert_array_equal(h[k], v, err_msg=k)
    x = jax.random.normal(jax.random.key(1), SHAPES["accurate"])
    xi, _ = head(x, log_sigma=True)
    np.testing.assert_array_equal(np.asarray(xi), np.asarray(plain(x)))
    np.testing.assert_array_equal(np.asarray(head(x)), np.asarray(plain(x)))


def test_clamp_log_sigma_is_bounded_and_near_identity_inside():
    lo, hi = models.LOG_SIGMA_MIN, models.LOG_SIGMA_MAX
    u = np.array([-1e4, -50.0, -7.0, -3.5, 0.0, 50.0, 1e4], np.float32)
    got = np.asarray(models.clamp_log_sigma(jnp.asarray(u)), np.float64)
    ref = lo + np.logaddexp(0, u - lo) - np.logaddexp(0, u - hi)  # numpy softplus
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    assert np.all(got >= lo) and np.all(got <= hi)
    assert got[0] == lo and got[-1] == hi
    assert np.all(np.abs(got[2:5] - u[2:5]) < 0.05)  # about u for u in [-7, 0]
    g = jax.vmap(jax.grad(models.clamp_log_sigma))(jnp.asarray(u))
    assert np.all(np.isfinite(g)) and np.all((g >= 0) & (g <= 1))


@pytest.mark.slow
@pytest.mark.parametrize("mode,pi_layer", [("raw", False), ("forster", False),
                                           ("accurate", False), ("accurate", True)])
def test_head_outputs_under_jit_and_vmap(mode, pi_layer):
    m = _model(mode, uncertainty="diagonal", pi_layer=pi_layer, window=40, chunk=10)
    rng = np.random.default_rng(0)
    std = rng.uniform(0.01, 0.1, 6)
    m.set_normalization(np.zeros(models.in_features(mode)), np.ones(models.in_features(mode)),
                        np.zeros(6), std)
    k = m.log_sigma.kernel
    k[...] = jnp.asarray(rng.normal(0, 0.3, k.shape), jnp.float32)  # away from the zero init
    shape = (3, 40, 7) if pi_layer else ((3, 40, 6) if mode == "raw" else (3, 4, 9))
    x = jnp.asarray(rng.normal(0, 1, shape), jnp.float32)
    if pi_layer:
        x = x.at[..., 6].set(0.01)
    xi, ls = m(x, log_sigma=True)
    assert xi.shape == ls.shape == (3, 4, 6)
    assert np.all(ls >= models.LOG_SIGMA_MIN) and np.all(ls <= models.LOG_SIGMA_MAX)
    assert np.unique(np.round(np.asarray(ls), 4)).size > 6  # depends on the input
    graphdef, state = nnx.split(m)
    f = jax.jit(lambda s, x: nnx.merge(graphdef, s)(x, log_sigma=True))
    xi_j, ls_j = f(state, x)
    xi_v, ls_v = jax.vmap(lambda w: jax.tree.map(lambda o: o[0], f(state, w[None])))(x)
    for a, b in ((xi_j, xi), (ls_j, ls), (xi_v, xi), (ls_v, ls)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-5)
    # the head is standardised like ξ: zero weights give the labels' own standard deviations
    k[...] = jnp.zeros(k.shape)
    m.log_sigma.bias[...] = jnp.zeros(6)
    _, ls0 = m(x, log_sigma=True)
    np.testing.assert_allclose(np.asarray(ls0), np.broadcast_to(
        models.clamp_log_sigma(jnp.log(jnp.asarray(std, jnp.float32))), (3, 4, 6)), atol=1e-6)


def test_log_sigma_without_the_head_is_a_clear_error():
    with pytest.raises(ValueError, match="uncertainty='diagonal'"):
        _model("accurate")(jnp.zeros(SHAPES["accurate"]), log_sigma=True)
    with pytest.raises(ValueError, match="uncertainty="):
        _model("accurate", uncertainty="full")
