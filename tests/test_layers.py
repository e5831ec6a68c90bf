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


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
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


@pytest.mark.slow  # 600 Adam steps of the layer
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


@pytest.mark.slow  # 3000 Adam steps of the layer
@pytest.mark.optimized  # the 3000 steps' run time, not their compilation, is most of the test
def test_fit_recovers_a_planted_device():
    """Fitting the layer's features to those of the true motion recovers the phone's planted
    intrinsics (scale, misalignment, bias of both sensors): measured M T - I and b - b_planted
    (asserted: scale within 0.1 %, misalignment within 0.05 deg, bias within 20 % of its size;
    reached here: ~0.001 %, <= 0.025 deg, <= 1.2 %). The slowest to converge is the accelerometer's
    misalignment towards z against its bias (gravity makes acc_z nearly constant): with other
    motions (seed 4) it is still 0.09 deg after 2500 steps."""
    from pidio_jax.data import sensors

    gyro, acc, dt = _motion(0, batch=32)
    dev = sensors.DEVICE_INTRINSICS["handheld"]
    meas_g, meas_a = (np.asarray(x, np.float32).reshape(gyro.shape)
                      for x in dev.apply(gyro.reshape(-1, 3), acc.reshape(-1, 3)))
    target = pj.pi_features(gyro, acc, dt)
    scale = jnp.asarray(np.asarray(target).reshape(-1, 9).std(0), jnp.float32)
    layer = PIFeatures(calibrate=True)
    opt = nnx.Optimizer(layer, optax.adam(1e-3), wrt=nnx.Param)

    @nnx.jit
    def train_step(model, opt):
        def loss(m):
            return jnp.mean(((m(meas_g, meas_a, dt) - target) / scale) ** 2)

        value, grads = nnx.value_and_grad(loss)(model)
        opt.update(model, grads)
        return value

    for _ in range(3000):
        train_step(layer, opt)
    (t_g, t_a), (b_g, b_a) = dev.matrices(), dev.biases()
    for m, t, b, b_true in ((layer.gyro_matrix, t_g, layer.gyro_bias, b_g),
                            (layer.acc_matrix, t_a, layer.acc_bias, b_a)):
        err = np.asarray(m[...], np.float64) @ t - np.eye(3)
        assert np.abs(np.diag(err)).max() < 1e-3  # scale within 0.1 %
        assert np.degrees(np.abs(err - np.diag(np.diag(err))).max()) < 0.05  # misalignment
        assert np.all(np.abs(np.asarray(b[...]) - b_true) < 0.2 * np.abs(b_true))  # bias
