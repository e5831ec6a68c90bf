"""EuRoC MAV (a third real domain, beyond the paper): the 200 Hz ADIS16448 IMU of the ASL
format with the ``state_groundtruth_estimate0`` truth (interpolated to the IMU instants).

Split (``pidio_jax.data.splits``): test MH_04, MH_05, V1_03, V2_03; train MH_01, MH_02, MH_03,
V1_01, V1_02, V2_01, V2_02 (validation: the last 10 % of each training sequence). At 200 Hz the
data block uses chunk 20 and window 400 (strides 20 / 400), so that one odometry step is 0.1 s
and one window 2 s, as for KITTI and OxIOD at 100 Hz.

Point ``data.root`` (or ``EUROC_ROOT``) at the folder holding the sequence folders
(``MH_01`` or ``MH_01_easy``, each with ``mav0/imu0`` and ``mav0/state_groundtruth_estimate0``):

    EUROC_ROOT=/data/euroc python -m experiments.reproduce --domain=euroc --workdir=runs/euroc
    python -m experiments.train --config=experiments/configs/euroc.py:accurate \
        --config.data.root=/data/euroc --workdir=/tmp/pidio/euroc_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/euroc_accurate

The arg is ``<mode>[,quick]`` with mode raw | forster | accurate (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``.
"""

from experiments.configs import common


def get_config(arg: str | None = None):
    return common.build_config("euroc", arg)
