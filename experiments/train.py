"""Trains IO-Net / PI-Net.

    python -m experiments.train --config=experiments/configs/synthetic_driving.py:accurate,quick \
        --workdir=/tmp/pidio/quick

Rerunning the same command on the same workdir resumes from the latest checkpoint. Override
any config field with ``--config.<field>=value`` (e.g. ``--config.num_epochs=20``).
"""

from absl import app, flags
from ml_collections import config_flags

from pidio_jax import training

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file("config", None, "Training config file (path[:arg]).",
                                lock_config=True)
flags.DEFINE_string("workdir", None, "Directory for checkpoints, metrics and the config.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    training.train_and_evaluate(FLAGS.config, FLAGS.workdir)


if __name__ == "__main__":
    app.run(main)
