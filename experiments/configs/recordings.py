"""Your own recordings: every ROS 1 bag, ROS 2 bag folder, CSV + TUM pair and EuRoC-layout
folder in ``data.root`` (or ``$PIDIO_RECORDINGS``) is one recording, named by its stem
(``pidio_jax.data.read_recording`` reads each; docs/own_data.md shows the whole way).

The IMU rate is measured from the recordings (they must agree within 1 %); the window (2 s)
and the odometry step (0.1 s) follow it. By default every recording but the last (by name)
trains, with the last 10 % of each held out for validation, and the last one tests;
``--config.data.splits.train="('walk_1', 'walk_2')"`` and ``.test`` choose by name (names
match exactly: no patterns).

    python -m experiments.train --config=experiments/configs/recordings.py:accurate \\
        --config.data.root=/data/my_bags --workdir=runs/mine
    python -m experiments.evaluate --workdir=runs/mine
    python -m experiments.predict --workdir=runs/mine --input=/data/my_bags/walk_09.bag \\
        --out=walk_09.tum

Bags: ``--config.data.imu_topic=/imu/data`` / ``--config.data.truth_topic=/vicon/body``
when a bag holds several of a kind; ``--config.data.use_receive_time=True`` for the bag's
receive times. Truth of another body (a marker body, an antenna):
``--config.data.imu_from_truth="(qx, qy, qz, qw, tx, ty, tz)"``; a clock offset:
``--config.data.truth_time_offset_s``; units: ``--config.data.acc_scale=9.80665`` (g),
``--config.data.gyro_scale=0.017453292519943295`` (deg/s). Metrics: ``data.domain`` handheld
(displacement error, ATE, RTE) or driving (KITTI relative errors).

The arg is ``<mode>[,variant]``: mode raw | forster | accurate, variants quick, main, paper,
e2e (see ``experiments/configs/common.py``).
"""

from experiments.configs import common


def get_config(arg: str | None = None):
    return common.build_config("recordings", arg)
