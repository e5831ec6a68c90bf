"""The end-to-end PI-Net's learned gyro calibration against a planted device: the
rotation-consistency term (``optim.calib_rotation_weight``) identifies it, the odometry loss
alone does not. Its own module, so that the two trainings run beside test_pi_layer.py's under
``pytest -n 2 --dist loadscope``."""

import numpy as np

from pidio_jax import evaluation, layers, training


def _handheld_calibration_residual(data_cache, tmp_path, weight: float, epochs: int) -> dict:
    """The planted-device residual of the calibration learned by an end-to-end PI-Net on the
    small handheld domain with the phone's intrinsics and averaged IMU samples (64 steps an
    epoch), and its learned gyro matrix."""
    from experiments.configs import synthetic_handheld

    c = synthetic_handheld.get_config("accurate,e2e")
    c.data.update(intrinsics="device", sampling="average", size="small", cache_dir=data_cache)
    c.model.update(hidden=32, fc_features=(32,))
    c.update(max_train_windows=2048, max_val_windows=64, num_epochs=epochs, batch_size=32,
             log_every_steps=1000)
    c.optim.update(calib_lr=3e-4, calib_rotation_weight=weight)
    out = training.train_and_evaluate(c, str(tmp_path / f"w{weight}"))
    layer = layers.PIFeatures(calibrate=True)
    for name in layers.CALIBRATION_PARAMS:
        getattr(layer, name)[...] = out["params"]["pi"][name][...]
    return evaluation.calibration_report(layer, c)["planted"], layer, c


def test_rotation_consistency_identifies_the_gyro_calibration(data_cache, tmp_path):
    """Inside IO-Net the odometry loss alone lets the calibration drift (the LSTM absorbs an
    input bias or scale): ||M_g T_g - I|| ends above the planted device's own ||T_g - I||. With
    the rotation-consistency term (optim.calib_rotation_weight) the learned gyro calibration
    converges to what the data determine. Reached here in 384 steps on averaged samples:
    residual ~0.15 of the device's error, scale within ~0.3 %, misalignment within ~0.07 deg
    (the 16-epoch study reaches 0.13 % and 0.034 deg), and the bias within ~6 % of the shared
    bias the data determine: the device's plus the mean turn-on bias of the training sequences
    (5e-3 rad/s each, larger than the phone's 4e-3, so the device's own bias is off by their
    mean, ~30 %). On point samples the hand jitter's sampling error (1.7 mrad per chunk) stops
    the matrix at ~0.45 of the device's error (README)."""
    from pidio_jax.data import config as data_config
    from pidio_jax.data import synthetic

    dev = synthetic.DEVICE_INTRINSICS["handheld"]
    t_g = dev.matrices()[0]
    device_error = np.linalg.norm(t_g - np.eye(3))
    b_dev = np.asarray(dev.calibration()["gyro_bias"])
    free, _, _ = _handheld_calibration_residual(data_cache, tmp_path, 0.0, epochs=3)
    tied, layer, c = _handheld_calibration_residual(data_cache, tmp_path, 10.0, epochs=6)
    assert free["residual"]["gyro_matrix_fro"] > device_error, free
    assert tied["residual"]["gyro_matrix_fro"] < 0.25 * device_error, tied
    err = np.asarray(layer.gyro_matrix[...], np.float64) @ t_g - np.eye(3)
    assert np.abs(np.diag(err)).max() < 5e-3  # scale within 0.5 %
    assert np.degrees(np.abs(err - np.diag(np.diag(err))).max()) < 0.15  # misalignment, deg
    # the shared bias the data determine: the device's + the training sequences' mean turn-on
    train = data_config.load_splits(c.data)["train"]
    b_data = b_dev + np.concatenate([s.meta["gyro_bias"] for s in train]).mean(axis=0)
    b = np.asarray(layer.gyro_bias[...], np.float64)
    assert np.linalg.norm(b - b_data) < 0.2 * np.linalg.norm(b_dev), (b, b_data)
    report = evaluation.calibration_report(layer, c, train=train)["planted"]  # as evaluate's
    np.testing.assert_allclose(report["data_bias"]["gyro_bias"], b_data, rtol=1e-12)
    np.testing.assert_allclose(report["residual"]["gyro_bias_err_data"],
                               np.linalg.norm(b - b_data), rtol=1e-6)
    assert tied["residual"]["gyro_bias_err"] < 0.5 * np.linalg.norm(b_dev)
    assert free["residual"]["gyro_bias_err"] > 0.5 * np.linalg.norm(b_dev)
