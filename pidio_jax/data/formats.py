"""The format of a recording file or folder, from its layout (one rule for every reader and
command: training's recordings folder, ``describe_data``, ``evaluate`` and ``predict``).

* ``ros1``: a file ``NAME.bag``;
* ``ros2``: a folder holding ``metadata.yaml``, or a bare ``NAME.mcap`` file;
* ``euroc``: a folder holding ``mav0/`` (the EuRoC / ASL layout), or that ``mav0`` folder itself
  (holding ``imu0/``);
* ``kitti``: a folder holding ``oxts/`` (a KITTI raw extract drive);
* ``csv_tum``: a file ``NAME.csv`` with its truth ``NAME.tum`` beside it;
* ``oxiod``: a file ``imuN.csv`` (an OxIOD IMU file; its truth ``viN.csv`` beside it);
* ``csv``: any other file (a plain IMU CSV, :mod:`pidio_jax.data.plain_csv`).
"""

from __future__ import annotations

import os

from pidio_jax.data.rosbag import is_ros2_bag
from pidio_jax.data.tum import tum_path_for

#: The formats :func:`detect_format` tells apart.
FORMATS = ("ros1", "ros2", "euroc", "kitti", "csv_tum", "oxiod", "csv")


def detect_format(path: str | os.PathLike) -> str | None:
    """The format (one of :data:`FORMATS`, see the module docstring) of the file or folder at
    ``path``, or None: a folder of none of the layouts, or nothing there (a dangling link)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        if is_ros2_bag(path):
            return "ros2"
        if os.path.isdir(os.path.join(path, "mav0")) or (
                os.path.basename(os.path.normpath(path)) == "mav0"
                and os.path.isdir(os.path.join(path, "imu0"))):
            return "euroc"
        if os.path.isdir(os.path.join(path, "oxts")):
            return "kitti"
        return None
    if not os.path.isfile(path):
        return None
    base = os.path.basename(path)
    ext = os.path.splitext(base)[1].lower()
    if ext == ".bag":
        return "ros1"
    if ext == ".mcap":
        return "ros2"
    if ext == ".csv" and os.path.isfile(tum_path_for(path)):
        return "csv_tum"
    if base.startswith("imu") and base.endswith(".csv") and base[3:-4].isdigit():
        return "oxiod"
    return "csv"
