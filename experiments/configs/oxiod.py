"""OxIOD handheld: test on data1/imu2, imu5, imu6, data3/imu1, data4/imu1, imu3, data5/imu1
(the paper's Table II), train/validate on the other handheld sequences.

Point ``data.root`` at the extracted ``Oxford Inertial Odometry Dataset`` folder:

    python -m experiments.train --config=experiments/configs/oxiod.py:accurate \
        --config.data.root=/data/oxiod --workdir=/tmp/pidio/oxiod_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/oxiod_accurate

The arg is ``<mode>[,quick]`` with mode raw | forster | accurate (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``.
"""

from experiments.configs import common


def get_config(arg: str | None = None):
    return common.build_config("oxiod", arg)
