"""Physical constants shared by the physics and the data code (one definition each)."""

#: Standard gravity, m/s^2 (CGPM 1901; GTSAM's and the KITTI/OxIOD tools' value).
STANDARD_GRAVITY = 9.80665

#: Units of the fields of :class:`pidio_jax.data.ImuSequence` (``meta["units"]``).
UNITS = {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "pos": "m", "vel": "m/s"}

#: ROS 2 distributions whose standard message definitions read a bag that stores none
#: (rosbags' ``Stores.ROS2_<NAME>``), in release order; the data config's ``data.ros_distro``.
ROS_DISTROS = ("dashing", "eloquent", "foxy", "galactic", "humble", "iron", "jazzy", "kilted",
               "lyrical")
