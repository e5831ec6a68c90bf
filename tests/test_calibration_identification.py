"""The end-to-end PI-Net's learned calibration against a planted device: the consistency terms
(``optim.calib_rotation_weight``, ``optim.calib_velocity_weight``) with per-recording bias
offsets and the Gauss-Newton step identify the gyro and the accelerometer (the odometry loss
alone does not: the README's study rows). Its own module, so that the training runs beside
test_calibration_end_to_end.py's under ``pytest -n 3 --dist loadscope``."""

import numpy as np
import pytest

from pidio_jax import (
    calibration,
    layers,
    training,
)


def _handheld_calibration_residual(data_cache, tmp_path, weight: float, epochs: int,
                                   **solver) -> dict:
    """The planted-device residual of the calibration learned by an end-to-end PI-Net on the
    small handheld domain with the phone's intrinsics and averaged IMU samples (64 steps an
    epoch), its learned layer, the config and the run's output; ``weight`` is that of both
    consistency terms, ``solver`` other ``optim`` fields."""
    from experiments.configs import synthetic_handheld

    c = synthetic_handheld.get_config("accurate,e2e")
    c.data.update(intrinsics="device", sampling="average", size="small", cache_dir=data_cache)
    c.model.update(hidden=32, fc_features=(32,))
    c.update(max_train_windows=2048, max_val_windows=64, num_epochs=epochs, batch_size=32,
             log_every_steps=1000)
    c.optim.update({"calib_lr": 3e-4, "calib_rotation_weight": weight,
                    "calib_velocity_weight": weight, **solver})
    out = training.train_and_evaluate(c, str(tmp_path / f"w{weight}"),
                                      extension=calibration.extension_for(c))
    layer = layers.PIFeatures(calibrate=True)
    for name in layers.CALIBRATION_PARAMS:
        getattr(layer, name)[...] = out["params"]["pi"][name][...]
    return calibration.calibration_report(layer, c)["planted"], layer, c, out


@pytest.mark.slow  # trains 192 steps on the handheld domain
@pytest.mark.optimized  # the 192 steps' run time, not their compilation, is most of the test
def test_consistency_terms_identify_the_gyro_and_accelerometer_calibration(tmp_path):
    """Inside IO-Net the odometry loss alone lets the calibration drift (the LSTM absorbs an
    input bias or scale; README: the residual ends above the device's own error). With both
    consistency terms, per-recording bias offsets and the Gauss-Newton step (``calib_lr`` 0.1,
    its curvature over 512 windows here) the calibration converges to what the data determine,
    in 192 steps: asserted, gyro scale within 0.02 % and misalignment within 0.02 deg,
    accelerometer within 0.1 % and 0.05 deg (the 3-seed study on the
    medium domain reaches 0.026 % and 0.008 deg), both biases within 3 % of the shared bias
    the data determine (the device's plus the training recordings' mean turn-on bias), the
    accelerometer's within 10 % of the device's own, and the learned offsets
    within 20 % of the recordings' own turn-on biases. Without the offsets the recordings'
    turn-on biases (0.05 m/s^2 each, gravity at another attitude in each) pull the shared
    scale-misalignment (checked: the test fails without them, or without the velocity term)."""
    from pidio_jax.data import config as data_config
    from pidio_jax.data import sensors

    dev = sensors.DEVICE_INTRINSICS["handheld"]
    t_g, t_a = dev.matrices()
    b_dev = {k: np.asarray(dev.calibration()[k]) for k in ("gyro_bias", "acc_bias")}
    # a data cache of its own: the domain generated with XLA's optimisation on (the suite's
    # shared cache holds data generated with it off, which differs in last bits)
    tied, layer, c, out = _handheld_calibration_residual(
        str(tmp_path / "data"), tmp_path, 10.0, epochs=3, calib_lr=0.1,
        calib_optimizer="gauss_newton", calib_sequence_biases=True)
    for name, t, scale, mis in (("gyro", t_g, 2e-4, 0.02), ("acc", t_a, 1e-3, 0.05)):
        assert tied["residual"][f"{name}_matrix_fro"] < 0.06 * np.linalg.norm(t - np.eye(3))
        e = calibration.calibration_errors(getattr(layer, f"{name}_matrix")[...], t)
        got_scale, got_mis = e["scale"], e["misalignment_deg"]
        assert got_scale < scale and got_mis < mis, (name, got_scale, got_mis)
    # the biases: against the shared bias the data determine and the device's own
    train = data_config.load_splits(c.data)["train"]
    report = calibration.calibration_report(layer, c, train=train)["planted"]  # as evaluate's
    for name in ("gyro", "acc"):
        b_data = b_dev[f"{name}_bias"] + np.concatenate(
            [s.meta[f"{name}_bias"] for s in train]).mean(axis=0)
        b = np.asarray(getattr(layer, f"{name}_bias")[...], np.float64)
        np.testing.assert_allclose(report["data_bias"][f"{name}_bias"], b_data, rtol=1e-12)
        assert np.linalg.norm(b - b_data) < 0.03 * np.linalg.norm(b_dev[f"{name}_bias"])
    # the phone's accelerometer bias (0.48 m/s^2) is 10x its recordings' turn-on biases, so
    # the data's shared bias is near the device's; its gyro's (4e-3 rad/s) is not (5e-3 each)
    b = np.asarray(layer.acc_bias[...], np.float64)
    assert np.linalg.norm(b - b_dev["acc_bias"]) < 0.1 * np.linalg.norm(b_dev["acc_bias"])
    # the learned offsets (centred) against the recordings' mean turn-on biases (centred)
    true = np.stack([s.meta["acc_bias"].mean(axis=0) for s in train])
    learned = np.asarray(out["sequence_biases"]["acc_sequence_bias"], np.float64)
    d_true, d_learned = true - true.mean(0), learned - learned.mean(0)
    assert np.linalg.norm(d_learned - d_true) < 0.2 * np.linalg.norm(d_true)


def test_the_planted_residual_is_zero_at_the_exact_calibration_and_the_devices_error_at_none():
    """The yardstick of the identification test: the planted-device residual of
    :func:`pidio_jax.calibration.calibration_report` is zero for a layer holding the device's
    exact inverse (M = T^-1, b) and, for the untrained layer (M = I, b = 0), the device's own
    error ||T - I||_F and ||b||, computed here from the device's matrices."""
    from experiments.configs import synthetic_handheld
    from pidio_jax.data import sensors

    c = synthetic_handheld.get_config("accurate,e2e")
    c.data.intrinsics = "device"
    dev = sensors.DEVICE_INTRINSICS["handheld"]
    (t_g, t_a), (b_g, b_a) = dev.matrices(), dev.biases()
    layer = layers.PIFeatures(calibrate=True)
    none = calibration.calibration_report(layer, c)["planted"]["residual"]
    np.testing.assert_allclose(none["gyro_matrix_fro"], np.linalg.norm(t_g - np.eye(3)),
                               rtol=1e-6)
    np.testing.assert_allclose(none["acc_matrix_fro"], np.linalg.norm(t_a - np.eye(3)),
                               rtol=1e-6)
    np.testing.assert_allclose([none["gyro_bias_err"], none["acc_bias_err"]],
                               [np.linalg.norm(b_g), np.linalg.norm(b_a)], rtol=1e-6)
    assert none["gyro_matrix_fro"] > 1e-3 and none["acc_bias_err"] > 1e-3  # a real device
    exact = {"gyro_matrix": np.linalg.inv(t_g), "gyro_bias": b_g,
             "acc_matrix": np.linalg.inv(t_a), "acc_bias": b_a}
    for name in layers.CALIBRATION_PARAMS:
        getattr(layer, name)[...] = np.asarray(exact[name], np.float32)
    res = calibration.calibration_report(layer, c)["planted"]["residual"]
    for key in ("gyro_matrix_fro", "acc_matrix_fro", "gyro_bias_err", "acc_bias_err"):
        assert res[key] < 1e-5, (key, res[key])
