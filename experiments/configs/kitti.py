"""KITTI raw (driving): train on odometry sequences 00-10 minus {03, 05, 07, 10}, test on
05, 07, 10 (03 has no raw IMU), as in the paper.

Point ``data.root`` at the folder of KITTI raw drives (see ``pidio_jax.data`` for the layout):

    python -m experiments.train --config=experiments/configs/kitti.py:accurate \
        --config.data.root=/data/kitti_raw --workdir=/tmp/pidio/kitti_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/kitti_accurate

The arg is ``<mode>[,quick]`` with mode raw | forster | accurate (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``.
"""

from experiments.configs import common


def get_config(arg: str | None = None):
    return common.build_config("kitti", arg)
