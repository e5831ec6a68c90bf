"""Trains IO-Net / PI-Net.

    python -m experiments.train --config=experiments/configs/synthetic_driving.py:accurate,quick \
        --workdir=runs/quick

Rerunning the same command on the same workdir resumes from the newest checkpoint that restores
(a damaged one is skipped with a warning); a finished run is left as it is. One run at a time
holds a workdir (a second exits at once, naming the running process). Override any config field
with ``--config.<field>=value`` (e.g. ``--config.num_epochs=20``, ``--config.optim.lr=3e-4``).
``--evaluate`` also evaluates the result (as ``experiments.evaluate``). Several processes (hosts)
train one model with ``--coordinator_address=HOST:PORT --num_processes=N --process_id=I``
(see :mod:`pidio_jax.distributed`). Mistakes (an unknown field, a missing dataset root, a
workdir holding another config, data that differs from the workdir's ``data_manifest.json``
without ``--accept_changed_data``) end with one ``error: ...`` line and exit status 2; a
diverging run stops with exit status 1. Rerunning a finished run says so at once, without
loading its data.
"""

from absl import app, flags
from ml_collections import config_flags

from experiments import cli
from pidio_jax import (
    calibration,
    distributed,
    evaluation,
    training,
)

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file("config", None, "Training config file (path[:mode,variant]).",
                                lock_config=True)
flags.DEFINE_string("workdir", None, "Directory for checkpoints, metrics and the config.")
flags.DEFINE_bool("evaluate", False, "Evaluate the trained model on the test split afterwards "
                  "(results.json, results.md, trajectories/, plots/), as experiments.evaluate.")
flags.DEFINE_bool("accept_changed_data", False, "Resume (and --evaluate) although the data "
                  "differs from what the workdir trained on (data_manifest.json); recorded "
                  "there and in results.json.")
flags.DEFINE_string("coordinator_address", None, "Multi-process runs: HOST:PORT of process 0 "
                    "(default $JAX_COORDINATOR_ADDRESS).")
flags.DEFINE_integer("num_processes", None, "Multi-process runs: the number of processes "
                     "(default $JAX_NUM_PROCESSES, else 1; -1: detect the cluster).")
flags.DEFINE_integer("process_id", None, "Multi-process runs: this process, 0..N-1 (default "
                     "$JAX_PROCESS_ID).")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    distributed.initialize(FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)
    out = training.train_and_evaluate(FLAGS.config, FLAGS.workdir,
                                      extension=calibration.extension_for(FLAGS.config),
                                      accept_changed_data=FLAGS.accept_changed_data)
    if FLAGS.evaluate:
        results = evaluation.evaluate(FLAGS.workdir,
                                      accept_changed_data=FLAGS.accept_changed_data)
    if distributed.is_primary():
        print(f"trained {FLAGS.workdir}: step {out['step']}, best checkpoint {out['best_step']}")
        if FLAGS.evaluate:
            print(evaluation.results_markdown(results))
            print(evaluation.files_written(results))


if __name__ == "__main__":
    cli.run(main)
