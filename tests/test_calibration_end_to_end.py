"""The end-to-end PI-Net (``model.pi_layer``): the PIFeatures layer inside IO-Net, its learned
calibration's own optimizer, and a run that trains, resumes bitwise and evaluates."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx
from helpers import stopped_and_resumed, tiny_config

import pidio_jax as pj
from experiments.configs import common, synthetic_driving
from pidio_jax import calibration, data, evaluation, fileio, layers, models, schema, training
from pidio_jax import checkpoint as ckpt
from pidio_jax.errors import ConfigError


def _windows(batch=4, seed=0, still=False):
    """Raw windows (B, 200, 7) [gyro, acc, dt] and the same as (gyro, acc, dt)."""
    rng = np.random.default_rng(seed)
    if still:  # exactly zero rotation, gravity only
        gyro = np.zeros((batch, 200, 3), np.float32)
        acc = np.broadcast_to(np.float32([0.0, 0.0, 9.81]), (batch, 200, 3)).copy()
    else:
        gyro = rng.normal(0, 0.3, (batch, 200, 3)).astype(np.float32)
        acc = (rng.normal(0, 1.0, (batch, 200, 3)) + [0, 0, 9.81]).astype(np.float32)
    dt = np.full((batch, 200), 0.01, np.float32)
    return np.concatenate([gyro, acc, dt[..., None]], -1), (gyro, acc, dt)


@pytest.mark.slow  # eager preintegration and LSTM calls of both methods (~5 s)
@pytest.mark.parametrize("mode", ["forster", "accurate"])
def test_untrained_end_to_end_model_is_the_fixed_feature_pi_net(mode):
    x, (gyro, acc, dt) = _windows()
    feats = pj.pi_features(gyro, acc, dt, method=mode)
    layer = layers.PIFeatures(method=mode, calibrate=True)
    np.testing.assert_array_equal(layer(gyro, acc, dt), feats)  # identity calibration, exactly
    e2e = models.IONet(mode, hidden=8, fc_features=(8,), pi_layer=True, rngs=nnx.Rngs(params=3))
    fixed = models.IONet(mode, hidden=8, fc_features=(8,), rngs=nnx.Rngs(params=3))
    np.testing.assert_array_equal(e2e(jnp.asarray(x)), fixed(feats))
    assert e2e.input_shape() == (200, 7) and fixed.input_shape() == (20, 9)
    with pytest.raises(ValueError, match=r"expects input \(B, 200, 7\)"):
        e2e(feats)


@pytest.mark.slow  # loads the tiny run's windows and preintegrates them eagerly (~3 s)
def test_untrained_layer_on_the_trainers_inputs_is_the_trainers_features(data_cache):
    """What the end-to-end PI-Net's layer computes from its training inputs (raw + dt windows)
    is exactly the fixed-feature PI-Net's training inputs (the cached windows' features)."""
    w = data.load_windows(tiny_config(cache_dir=data_cache))["train"]
    idx = np.arange(0, len(w), max(len(w) // 16, 1))[:16]
    for mode in ("forster", "accurate"):
        x = w.inputs(mode, pi_layer=True, index=idx)
        layer = layers.PIFeatures(method=mode, calibrate=True)
        np.testing.assert_array_equal(layer(x[..., :3], x[..., 3:6], x[..., 6]),
                                      w.inputs(mode, index=idx))


def test_pi_layer_needs_a_pi_mode():
    with pytest.raises(ValueError, match="needs a PI mode"):
        models.IONet("raw", pi_layer=True, rngs=nnx.Rngs(params=0))
    with pytest.raises(ConfigError, match="'e2e'.*needs mode"):
        synthetic_driving.get_config("raw,e2e")
    c = synthetic_driving.get_config("raw")
    c.model.pi_layer = True
    with pytest.raises(ConfigError, match="model.pi_layer=True"):
        schema.validate(c)
    c = synthetic_driving.get_config("accurate,e2e")
    assert c.model.pi_layer and c.optim.calib_lr == schema.CALIB_LR
    schema.validate(c)
    c.optim.calib_lr = 0.0
    with pytest.raises(ConfigError, match="optim.calib_lr"):
        schema.validate(c)
    assert "e2e" in common.VARIANTS


@pytest.mark.slow  # compiles jit(grad) through both preintegration methods (~8 s)
def test_gradients_reach_the_calibration_at_exactly_zero_rotation():
    """jit(grad) through the layer of both methods, on windows with zero gyro: finite, and
    non-zero for the biases and the accelerometer matrix (the gyro matrix multiplies
    gyro - b_g = 0 there, so its gradient is exactly zero). The whole model's gradient path
    is the end-to-end run's below."""
    _, (gyro, acc, dt) = _windows(batch=2, still=True)
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(2, 20, 9)), jnp.float32)
    for mode in ("forster", "accurate"):
        graphdef, params = nnx.split(layers.PIFeatures(method=mode, calibrate=True), nnx.Param)

        def loss(p, graphdef=graphdef):
            return jnp.sum(nnx.merge(graphdef, p)(gyro, acc, dt) * weights)

        g = jax.jit(jax.grad(loss))(params)
        for name in layers.CALIBRATION_PARAMS:
            v = np.asarray(g[name][...])
            assert np.all(np.isfinite(v)), (mode, name)
            assert (np.abs(v).max() > 0) == (name != "gyro_matrix"), (mode, name)


@pytest.mark.slow  # builds a model and compiles the optimizer's update
def test_calibration_has_its_own_learning_rate_and_decay_to_identity():
    """One step of the trainer's optimizer against Adam's first step written out: each entry
    moves by -lr * sign(g) (bias-corrected m / sqrt(v) = g / |g|), plus the decoupled decay
    -calib_lr * wd * (p - identity) for the calibration."""
    c = synthetic_driving.get_config("accurate,e2e")
    c.optim.lr, c.optim.calib_lr, c.optim.calib_weight_decay = 1e-3, 1e-4, 0.5
    tx, _ = calibration.make_optimizer(c.optim, 100, calibration=True)
    model = models.IONet("accurate", hidden=8, fc_features=(8,), pi_layer=True,
                         rngs=nnx.Rngs(params=0))
    rng = np.random.default_rng(0)
    off = {"gyro_matrix": np.eye(3) + 0.01 * rng.normal(size=(3, 3)),
           "acc_matrix": np.eye(3) + 0.01 * rng.normal(size=(3, 3)),
           "gyro_bias": 0.01 * rng.normal(size=3), "acc_bias": 0.01 * rng.normal(size=3)}
    for name, v in off.items():
        getattr(model.pi, name)[...] = jnp.asarray(v, jnp.float32)
    params = nnx.state(model, nnx.Param)
    grads = jax.tree.map(lambda p: jnp.asarray(rng.normal(size=p.shape), p.dtype), params)

    @jax.jit  # one program for the whole update (eagerly, one per op)
    def one_step(grads, params):
        updates, _ = tx.update(grads, tx.init(params), params)
        return optax.apply_updates(params, updates)

    new = one_step(grads, params)
    for name, p0 in off.items():
        g = np.asarray(grads["pi"][name][...], np.float64)
        identity = np.eye(3) if p0.ndim == 2 else np.zeros(3)
        want = p0 - 1e-4 * (g / (np.abs(g) + 1e-8) + 0.5 * (p0 - identity))
        np.testing.assert_allclose(new["pi"][name][...], want, rtol=0, atol=2e-7)
    k0 = np.asarray(params["out"]["kernel"][...], np.float64)
    gk = np.asarray(grads["out"]["kernel"][...], np.float64)
    np.testing.assert_allclose(new["out"]["kernel"][...], k0 - 1e-3 * gk / (np.abs(gk) + 1e-8),
                               rtol=0, atol=2e-7)


def _leaves(params):
    return [np.asarray(x) for x in jax.tree.leaves(params)]


@pytest.fixture(scope="module")
def e2e_config(data_cache):
    c = tiny_config(cache_dir=data_cache)
    c.model.pi_layer = True
    c.optim.calib_lr = 1e-5  # a hundredth of the model's: the bound below tells them apart
    return c


@pytest.mark.slow
def test_end_to_end_run_trains_resumes_bitwise_and_evaluates(e2e_config, tmp_path):
    ref = training.train_and_evaluate(e2e_config, str(tmp_path / "a"),
                                      extension=calibration.extension_for(e2e_config))
    assert ref["history"][-1]["train_loss"] < ref["history"][0]["train_loss"]
    gb = np.asarray(ref["params"]["pi"]["gyro_bias"][...])
    # Adam moves each entry by at most ~lr a step: the calibration's own rate, not the model's
    assert 0 < np.abs(gb).max() <= 8 * 1e-5 * 1.01
    workdir = str(tmp_path / "b")
    second = stopped_and_resumed(e2e_config, workdir)
    assert second["step"] == 8
    for a, b in zip(_leaves(ref["params"]), _leaves(second["params"]), strict=True):
        np.testing.assert_array_equal(a, b)
    model, _ = ckpt.load_model(workdir, which="latest")  # the calibration is in the checkpoint
    np.testing.assert_array_equal(model.pi.gyro_bias[...], gb)
    res = evaluation.evaluate(workdir)
    assert res["mode"] == "accurate" and len(res["sequences"]) > 0
    saved = fileio.read_json(os.path.join(workdir, "results.json"))["calibration"]
    np.testing.assert_allclose(saved["learned"]["gyro_bias"], gb, rtol=1e-6)
    np.testing.assert_allclose(saved["distance"]["gyro_bias_norm"], np.linalg.norm(gb),
                               rtol=1e-5)
    assert saved["planted"] is None  # data.intrinsics="none"
    md = open(os.path.join(workdir, "results.md")).read()
    assert "Learned IMU calibration" in md and "‖M − I‖_F" in md


def test_calibration_report_against_a_planted_device():
    """The report of a layer holding exactly the planted device's inverse has zero residual;
    the identity layer's residual is the device's own error."""
    from pidio_jax.data import sensors

    c = synthetic_driving.get_config("accurate,e2e")
    c.data.intrinsics = "device"
    dev = sensors.DEVICE_INTRINSICS["driving"]
    layer = layers.PIFeatures(calibrate=True)
    ident = calibration.calibration_report(layer, c)["planted"]["residual"]
    t_g, t_a = dev.matrices()
    np.testing.assert_allclose(ident["gyro_matrix_fro"], np.linalg.norm(t_g - np.eye(3)),
                               rtol=1e-6)
    np.testing.assert_allclose(ident["acc_bias_err"], np.linalg.norm(dev.acc_bias), rtol=1e-6)
    for name, v in dev.calibration().items():
        getattr(layer, name)[...] = jnp.asarray(v, jnp.float32)
    exact = calibration.calibration_report(layer, c)["planted"]["residual"]
    assert max(exact.values()) < 1e-6, exact
    # a matrix that does not commute with T: the residual is M T - I, not T M - I
    m = np.asarray(dev.calibration()["gyro_matrix"]) @ (np.eye(3) + 0.01 * np.triu(np.ones((3, 3))))
    layer.gyro_matrix[...] = jnp.asarray(m, jnp.float32)
    got = calibration.calibration_report(layer, c)["planted"]["residual"]["gyro_matrix_fro"]
    np.testing.assert_allclose(got, np.linalg.norm(m @ t_g - np.eye(3)), rtol=1e-4)
    assert abs(np.linalg.norm(t_g @ m - np.eye(3)) - got) > 1e-4 * got


def test_reproduce_models_include_the_end_to_end_pi_nets():
    from experiments import reporting  # reproduce itself defines flags: not imported here

    assert reporting.model_config("accurate_e2e") == ("accurate", {"model.pi_layer": True})
    assert reporting.model_config("forster") == ("forster", {})
    with pytest.raises(ValueError, match="unknown model"):
        reporting.model_config("raw_e2e")
    cfg = reporting.config_for("synthetic_handheld", "forster_e2e", "paper", 2, {})
    assert (cfg.mode, cfg.model.pi_layer, cfg.seed, cfg.early_stopping_patience) == (
        "forster", True, 2, common.PAPER_PATIENCE)
    assert not reporting.config_for("synthetic_handheld", "forster", "paper", 0,
                                    {}).model.pi_layer


def test_rotation_weight_needs_the_pi_layer():
    c = synthetic_driving.get_config("accurate")
    c.optim.calib_rotation_weight = 1.0
    with pytest.raises(ConfigError, match="calib_rotation_weight"):
        schema.validate(c)
    c.model.pi_layer = True
    schema.validate(c)
    c.optim.calib_rotation_weight = -1.0
    with pytest.raises(ConfigError, match="calib_rotation_weight"):
        schema.validate(c)
