"""Synthetic driving domain (KITTI-like, embedded generator, no downloads).

Launch (from the repo root):

    python -m experiments.train --config=experiments/configs/synthetic_driving.py:accurate \
        --workdir=/tmp/pidio/driving_accurate
    python -m experiments.evaluate --workdir=/tmp/pidio/driving_accurate

The arg is ``<mode>[,quick|,main]`` with mode raw | forster | accurate; ``quick`` is a
one-minute smoke run, ``main`` the recommended few-minute job on 2 CPU cores (see
``experiments/configs/common.py``). Override any field with ``--config.<field>=value``.
"""

from experiments.configs import common

QUICK = common.SYNTHETIC_QUICK
# Main job (~7 min for the three models on 2 CPU cores with a warm data cache): the full-size
# test sequences (KITTI-length drives, long enough for the 100-800 m segments), a
# random 4096-window subset of the training windows, 10 epochs with a cosine learning rate,
# hidden 64. Same settings for all three models (equal epochs and windows).
MAIN = common.main_job("full")


def get_config(arg: str | None = None):
    return common.build_config("synthetic_driving", arg, quick_overrides=QUICK,
                               main_overrides=MAIN)
