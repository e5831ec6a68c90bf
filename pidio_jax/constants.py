"""Physical constants shared by the physics and the data code (one definition each)."""

#: Standard gravity, m/s^2 (CGPM 1901; GTSAM's and the KITTI/OxIOD tools' value).
STANDARD_GRAVITY = 9.80665

#: Units of the fields of :class:`pidio_jax.data.ImuSequence` (``meta["units"]``).
UNITS = {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "pos": "m", "vel": "m/s"}

#: Deprecated names of config defaults, now declared in :mod:`pidio_jax.schema`.
_MOVED_TO_SCHEMA = ("CALIB_LR", "CALIB_WEIGHT_DECAY", "CALIB_ROTATION_WEIGHT",
                    "CALIB_VELOCITY_WEIGHT", "CALIB_SEQUENCE_BIASES", "CALIB_OPTIMIZER",
                    "CALIB_GN_DAMPING")


def __getattr__(name: str):
    if name in _MOVED_TO_SCHEMA:
        import warnings

        from pidio_jax import schema

        warnings.warn(f"pidio_jax.constants.{name} is deprecated; use pidio_jax.schema.{name}",
                      DeprecationWarning, stacklevel=2)
        return getattr(schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
