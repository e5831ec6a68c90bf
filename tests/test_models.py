"""Tests of pidio_jax.models (IO-Net / PI-Net bi-LSTM)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from pidio_jax import models

SHAPES = {"raw": (3, 200, 6), "forster": (3, 20, 9), "accurate": (3, 20, 9)}


def _model(mode, **kw):
    kw.setdefault("hidden", 8)
    kw.setdefault("fc_features", (8,))
    return models.IONet(mode, rngs=nnx.Rngs(0), **kw)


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


@pytest.mark.parametrize("mode", ["raw", "accurate"])
def test_wrong_input_shape_raises(mode):
    m = _model(mode)
    bad = (2, 20, 9) if mode == "raw" else (2, 200, 6)
    with pytest.raises(ValueError, match="expects input"):
        m(jnp.zeros(bad))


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
