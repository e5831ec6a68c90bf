"""Synthetic aggressive-flight domain (a multirotor flown hard; embedded generator, no
downloads; beyond the paper).

Body rates of several rad/s (median / p90 rotation per 100 Hz sample 1.13 / 2.21 deg, 4.3x /
4.7x the handheld domain's), tilts up to ~60 deg, dynamic acceleration p90 5.9 m/s^2, an
ADIS16448-class IMU
(see :func:`pidio_jax.data.motion.design_aggressive` and
:data:`pidio_jax.data.sensors.AGGRESSIVE_NOISE`); 14 flights, test = flight_03, 07, 10, 13
(1220 s train, 400 s test at full size). Evaluated like the handheld domain (displacement error
per window, ATE, RTE over 60 s).

Launch (from the repo root):

    python -m experiments.train --config=experiments/configs/synthetic_aggressive.py:accurate \
        --workdir=/tmp/pidio/aggressive_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/aggressive_accurate

The arg is ``<mode>[,quick|,main|,paper|,e2e]`` with mode raw | forster | accurate (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``, e.g.
``--config.data.rate_hz=20`` (window 40, chunk 2).
"""

from experiments.configs import common

QUICK = common.SYNTHETIC_QUICK
# Main job: the full size (1220 s of training flights, less than the handheld main job's medium
# size, 1750 s), a random 4096-window subset of the training windows, 10 epochs with a cosine
# learning rate, hidden 64; the same settings as the other domains' main jobs.
MAIN = common.main_job("full")


def get_config(arg: str | None = None):
    return common.build_config("synthetic_aggressive", arg, quick_overrides=QUICK,
                               main_overrides=MAIN)
