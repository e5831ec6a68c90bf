"""The calibration's Gauss-Newton step (``optim.calib_optimizer="gauss_newton"``,
``calibration.calibration_curvature``, ``layers.precondition``), the per-recording bias offsets
(``optim.calib_sequence_biases``) and the velocity-consistency term inside a run: the config
checks, one Gauss-Newton step against a planted device on noise-free data, and a run with all
of them that resumes bitwise."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx
from helpers import stopped_and_resumed, tiny_config

from pidio_jax import calibration, layers, losses, models, schema, training
from pidio_jax import checkpoint as ckpt
from pidio_jax.data import SensorNoise, make_windows, sensors, simulate_sequence
from pidio_jax.errors import ConfigError


@pytest.mark.parametrize("fields, match", [
    ({"optim.calib_velocity_weight": 1.0}, "calib_velocity_weight"),
    ({"optim.calib_sequence_biases": True}, "calib_sequence_biases"),
    ({"optim.calib_optimizer": "gauss_newton"}, "calib_optimizer"),
    ({"model.pi_layer": True, "optim.calib_optimizer": "gauss_newton"}, "calib_optimizer"),
    ({"model.pi_layer": True, "optim.calib_sequence_biases": True}, "calib_sequence_biases"),
    ({"model.pi_layer": True, "optim.calib_rotation_weight": 1.0,
      "optim.calib_optimizer": "gauss_newton", "optim.calib_lr": 2.0}, "calib_optimizer"),
    ({"model.pi_layer": True, "optim.calib_optimizer": "newton"}, "calib_optimizer"),
    ({"optim.calib_gn_damping": 0.0}, "calib_gn_damping"),
    ({"optim.calib_velocity_weight": -1.0}, "calib_velocity_weight"),
])
def test_config_checks_of_the_calibration_solver(fields, match):
    """Each option needs an end-to-end model and (offsets, Gauss-Newton) a consistency term:
    without one the offsets would never be trained and the curvature would be zero."""
    c = tiny_config()
    for path, v in fields.items():
        node, key = path.split(".")
        c[node][key] = v
    with pytest.raises(ConfigError, match=match):
        schema.validate(c)


@pytest.fixture(scope="module")
def planted():
    """Noise-free averaged samples of the phone with its planted intrinsics (2 recordings,
    30 s), an untrained end-to-end model on them and the consistency weights of a run."""
    seqs = [simulate_sequence("handheld", 30.0, seed=0, index=i, noise=SensorNoise(),
                              intrinsics="device", sampling="average") for i in range(2)]
    w = make_windows(seqs, window=200, chunk=10, stride=40)
    model = models.IONet("accurate", hidden=8, fc_features=(8,), pi_layer=True,
                         rngs=nnx.Rngs(params=0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    sigma_inv = np.linalg.inv(losses.regularized_covariance(
        np.cov(w.per_window("label_log").reshape(-1, 6).astype(np.float64), rowvar=False), 0.1))
    metric = np.linalg.inv(losses.regularized_covariance(
        np.cov(w.per_window("label_pi").reshape(-1, 6).astype(np.float64), rowvar=False), 0.1))
    return w, graphdef, params, other, sigma_inv, metric


@pytest.mark.slow
def test_a_gauss_newton_step_recovers_a_planted_device(planted):
    """On noise-free data the consistency terms' least-squares optimum is the planted device's
    inverse (up to the averaged samples' ~1e-5 m/s integration error), and the problem is
    nearly linear in the calibration: one full Gauss-Newton step (lr 1, the preconditioner the
    inverse of calibration_curvature) from the identity lands 100x closer to it than the
    identity is; what remains is the bilinearity of M (a - b). This checks the curvature (its
    factor 2, its weights) and that the preconditioner flattens the calibration in the order
    the optimizer's updates have. The plain gradient step, scaled by the largest curvature
    (the fastest stable gradient descent), does not get there: the condition number is
    ~1e5. (A stale curvature slows later steps along the weakest direction: training takes
    many damped steps, ``calib_lr`` ~0.1.)"""
    w, graphdef, params, other, sigma_inv, metric = planted
    x = jnp.asarray(w.inputs("accurate", pi_layer=True))
    y, y_pi = (jnp.asarray(w.per_window(k)) for k in ("label_se3", "label_pi"))

    def loss(p, x, y, y_pi):  # the windows as arguments: as constants XLA would fold them
        f = nnx.merge(graphdef, p, other).pi_features(x)
        return (3.0 * losses.rotation_consistency(f[..., :3], y, sigma_inv)
                + 2.0 * losses.velocity_consistency(f[..., 3:], y_pi, metric))

    h = calibration.calibration_curvature(graphdef, {"model": params}, other, np.asarray(x),
                                          sigma_inv=sigma_inv, rotation_weight=3.0,
                                          velocity_weight=2.0, velocity_metric=metric)
    assert h.shape == (24, 24) and np.allclose(h, h.T)
    ev = np.linalg.eigvalsh(h)
    assert ev[0] > 0 and ev[-1] / ev[0] > 1e4
    dev = sensors.DEVICE_INTRINSICS["handheld"]
    want = dev.calibration()

    grads = jax.jit(jax.grad(loss))(params, x, y, y_pi)  # one gradient, two preconditioners

    @jax.jit  # one program for both preconditioners (an argument, not a constant)
    def update(preconditioner):
        tx = layers.calibration_optimizer(optax.set_to_zero(), lr=1.0,
                                          preconditioner=preconditioner)
        u, _ = tx.update(grads, tx.init(params), params)
        return optax.apply_updates(params, u)

    def step(preconditioner):
        p = update(jnp.asarray(preconditioner, jnp.float32))
        return {k: np.asarray(p["pi"][k][...], np.float64) for k in layers.CALIBRATION_PARAMS}

    got = step(np.linalg.inv(h))
    t_g, t_a = dev.matrices()
    for k, t in (("gyro_matrix", t_g), ("acc_matrix", t_a)):
        assert np.abs(got[k] - want[k]).max() < 3e-4, (k, got[k] - want[k])
        assert np.abs(t - np.eye(3)).max() > 0.01  # the identity's error, 30x the bound
    np.testing.assert_allclose(got["gyro_bias"], want["gyro_bias"], atol=2e-4)  # of 4e-3 rad/s
    np.testing.assert_allclose(got["acc_bias"], want["acc_bias"], atol=0.015)  # of 0.48 m/s^2
    plain = step(np.eye(24) / ev[-1])
    assert np.linalg.norm(plain["acc_bias"] - want["acc_bias"]) > 0.5 * np.linalg.norm(
        want["acc_bias"])


def test_precondition_checks_its_size():
    tx = layers.precondition(np.eye(3))
    with pytest.raises(ValueError, match=r"preconditioner is \(3, 3\) for 4 update scalars"):
        tx.update({"a": jnp.zeros(4)}, tx.init(None))


@pytest.fixture(scope="module")
def solver_config(data_cache):
    """:func:`helpers.tiny_config` end to end with every calibration solver option, on 32
    training windows: 2 epochs of 2 steps, checkpoints at steps 2 and 4."""
    c = tiny_config(cache_dir=data_cache)
    c.max_train_windows = 32
    c.model.pi_layer = True
    c.optim.update(calib_rotation_weight=10.0, calib_velocity_weight=10.0,
                   calib_sequence_biases=True, calib_optimizer="gauss_newton", calib_lr=0.1)
    return c


@pytest.mark.slow
def test_run_with_offsets_and_gauss_newton_resumes_bitwise(solver_config, tmp_path):
    """A run with the velocity term, per-recording offsets and the Gauss-Newton step trains
    its offsets (saved in the checkpoint beside the model), and stopping and resuming it gives
    the uninterrupted run's parameters and offsets bit for bit (the preconditioner is rebuilt
    from the initial calibration, the same every time): stopped after step 3, the rerun
    restores the checkpoint of epoch 1 (step 2) and trains steps 3 and 4 again."""
    ref = training.train_and_evaluate(solver_config, str(tmp_path / "a"),
                                      extension=calibration.extension_for(solver_config))
    offsets = {k: np.asarray(v) for k, v in ref["sequence_biases"].items()}
    assert set(offsets) == set(layers.SEQUENCE_BIAS_PARAMS)
    assert all(np.abs(v).max() > 0 for v in offsets.values())
    workdir = str(tmp_path / "b")
    second = stopped_and_resumed(solver_config, workdir, stop_after=3)
    assert second["step"] == ref["step"] == 4
    assert [h["epoch"] for h in second["history"]] == [1]  # resumed after epoch 1
    for a, b in zip(jax.tree.leaves(ref["params"]), jax.tree.leaves(second["params"]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for k, v in offsets.items():
        np.testing.assert_array_equal(np.asarray(second["sequence_biases"][k]), v)
    model, _ = ckpt.load_model(workdir, which="latest")  # the model restores without the offsets
    np.testing.assert_array_equal(model.pi.acc_bias[...], ref["params"]["pi"]["acc_bias"][...])
