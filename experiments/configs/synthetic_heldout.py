"""A randomized synthetic domain held out from the ``general`` mixture
(``experiments/configs/synthetic_general.py``), for transfer and fine-tuning studies.

The same three motion models, with wider speed and vibration spreads, but other sensors (noisier
than the mixture's noisiest: gyro white noise 3e-4 to 1e-3 rad/s/sqrt(Hz), accelerometer 4e-3
to 1e-2 m/s^2/sqrt(Hz), larger bias random walks, scale factors to 2 %, misalignments to
2 deg), other mountings (lever arms 0.3-0.6 m, beyond the mixture's 0.3 m), larger clock
offsets and jitter, other draws (``data.seed`` 1000) and another rate (200 Hz). See
docs/datasets.md.

    python -m experiments.describe_data --config=experiments/configs/synthetic_heldout.py
"""

from experiments.configs import common, synthetic_general

#: The held-out domain's data.randomize overrides (beside enabled and motions).
HELDOUT = {
    "data.seed": 1000,
    "data.rate_hz": 200,
    "data.randomize.speed_scale": (0.6, 1.4),
    "data.randomize.vibration_scale": (0.5, 2.5),
    "data.randomize.gyro_noise_density": (3e-4, 1e-3),
    "data.randomize.acc_noise_density": (4e-3, 1e-2),
    "data.randomize.gyro_bias_rw": (5e-5, 2e-4),
    "data.randomize.acc_bias_rw": (3e-3, 1e-2),
    "data.randomize.scale_error": 0.02,
    "data.randomize.misalignment_deg": 2.0,
    "data.randomize.lever_arm_m": (0.3, 0.6),
    "data.randomize.time_offset_s": 0.01,
    "data.randomize.jitter_s": 0.001,
}


def get_config(arg: str | None = None):
    config = synthetic_general.get_config(arg)
    common.override(config, HELDOUT)
    return config
