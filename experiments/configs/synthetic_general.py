"""Randomized synthetic mixture (the ``general`` pretrained model's training data).

Every recording of the synthetic handheld layout (24 recordings, 7000 s train / 1800 s test at
full size) draws its own motion model (driving, handheld or aggressive flight, with their
speeds and vibration scaled), its own sensor (white noise, turn-on biases and bias random walks
from tactical-grade to consumer MEMS, scale factors and misalignments), its own mounting (any
body-to-IMU rotation and a lever arm up to 0.3 m), gravity magnitude, clock offset and sampling
jitter, from ``data.seed`` (``data.randomize``, docs/datasets.md). 100 Hz.

Launch (from the repo root):

    python -m experiments.train --config=experiments/configs/synthetic_general.py:accurate \
        --workdir=/tmp/pidio/general_accurate
    python -m experiments.describe_data --config=experiments/configs/synthetic_general.py

The arg is ``<mode>[,quick|,main]`` as for the other configs
(``experiments/configs/common.py``); any ``data.randomize`` field is a ``--config.`` override.
"""

from experiments.configs import common

#: The motion models the mixture draws from (pidio_jax.data.synthetic.MOTIONS).
MOTIONS = ("driving", "handheld", "aggressive")
QUICK = common.SYNTHETIC_QUICK
MAIN = common.main_job("medium")


def get_config(arg: str | None = None):
    config = common.build_config("synthetic_handheld", arg, quick_overrides=QUICK,
                                 main_overrides=MAIN)
    common.override(config, {"data.randomize.enabled": True,
                             "data.randomize.motions": MOTIONS})
    return config
