"""The PIFeatures layer: identity at init, gradients reach the calibration, bias recovery."""

import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

import pidio_jax as pj
from pidio_jax.layers import PIFeatures


def _motion(seed, batch=16, n=100):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    freqs = rng.uniform(0.3, 3.0, size=(batch, 1, 6))
    phase = rng.uniform(0, 2 * np.pi, size=(batch, 1, 6))
    sig = np.sin(2 * np.pi * freqs * t[None, :, None] + phase)
    gyro = (sig[..., :3] * 1.5).astype(np.float32)
    acc = (sig[..., 3:] * 3.0 + np.array([0, 0, 9.81])).astype(np.float32)
    return gyro, acc, np.float32(0.01)


def test_uncalibrated_and_initial_layer_equal_pi_features():
    gyro, acc, dt = _motion(0)
    ref = pj.pi_features(gyro, acc, dt, method="forster")
    for calibrate in (False, True):
        layer = PIFeatures(method="forster", calibrate=calibrate)
        np.testing.assert_allclose(layer(gyro, acc, dt), ref, rtol=1e-6, atol=1e-7)
    assert len(nnx.state(PIFeatures(calibrate=False), nnx.Param)) == 0
    with pytest.raises(ValueError, match="unknown preintegration method"):
        PIFeatures(method="rk4")


def test_gradients_reach_every_calibration_parameter():
    gyro, acc, dt = _motion(1)
    layer = PIFeatures(calibrate=True)
    weights = jnp.asarray(np.random.default_rng(2).normal(size=(10, 9)), jnp.float32)

    def loss(model):
        return jnp.sum(model(gyro, acc, dt) * weights)

    grads = nnx.grad(loss)(layer)
    for name in ("gyro_bias", "acc_bias", "gyro_matrix", "acc_matrix"):
        g = np.asarray(getattr(grads, name)[...])
        assert np.all(np.isfinite(g)) and np.abs(g).max() > 1e-3, name


def test_fit_recovers_a_planted_gyro_bias():
    gyro, acc, dt = _motion(3, batch=32)
    target = pj.pi_features(gyro, acc, dt)  # features of the true motion
    planted = np.array([0.02, -0.015, 0.03], np.float32)  # rad/s
    measured = gyro + planted
    layer = PIFeatures(calibrate=True)
    opt = nnx.Optimizer(layer, optax.adam(3e-3), wrt=nnx.Param)

    @nnx.jit
    def train_step(model, opt):
        def loss(m):
            return jnp.mean((m(measured, acc, dt) - target) ** 2)

        value, grads = nnx.value_and_grad(loss)(model)
        opt.update(model, grads)
        return value

    first = float(train_step(layer, opt))
    for _ in range(600):
        last = float(train_step(layer, opt))
    assert last < 1e-3 * first
    np.testing.assert_allclose(layer.gyro_bias[...], planted, atol=2e-3)
    np.testing.assert_allclose(layer.gyro_matrix[...], np.eye(3), atol=2e-2)
