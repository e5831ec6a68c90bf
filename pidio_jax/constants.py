"""Physical constants shared by the physics and the data code (one definition each)."""

#: Standard gravity, m/s^2 (CGPM 1901; GTSAM's and the KITTI/OxIOD tools' value).
STANDARD_GRAVITY = 9.80665

#: Units of the fields of :class:`pidio_jax.data.ImuSequence` (``meta["units"]``).
UNITS = {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "pos": "m", "vel": "m/s"}

#: Default learning rate of a learned IMU calibration (``pidio_jax.layers``; config field
#: ``optim.calib_lr``): constant, a tenth of the paper's Adam 1e-3, since the calibration is a
#: handful of parameters that every window's gradient agrees on.
CALIB_LR = 1e-4
#: Default decoupled decay of a learned calibration towards the identity (``optim.
#: calib_weight_decay``; 0: none).
CALIB_WEIGHT_DECAY = 0.0
#: Default weight of the calibration's rotation-consistency term (``optim.
#: calib_rotation_weight``; :func:`pidio_jax.losses.rotation_consistency`; 0: none).
CALIB_ROTATION_WEIGHT = 0.0
#: Default weight of the calibration's velocity-consistency term (``optim.
#: calib_velocity_weight``; :func:`pidio_jax.losses.velocity_consistency`; 0: none).
CALIB_VELOCITY_WEIGHT = 0.0
#: Default of ``optim.calib_sequence_biases``: learn no per-recording bias offsets.
CALIB_SEQUENCE_BIASES = False
#: Default optimizer of a learned calibration (``optim.calib_optimizer``).
CALIB_OPTIMIZER = "adam"
#: Default damping of the calibration's Gauss-Newton matrix (``optim.calib_gn_damping``),
#: times its mean eigenvalue: bounds the step along directions the data do not excite.
CALIB_GN_DAMPING = 1e-4
