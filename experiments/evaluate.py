"""Evaluates a trained workdir on its test split.

    python -m experiments.evaluate --workdir=/tmp/pidio/driving_accurate [--checkpoint=latest]

Writes trajectories/ (KITTI pose format), results.json, results.md and plots/ into the workdir
(see pidio_jax.evaluation).
"""

from absl import app, flags, logging

from pidio_jax import evaluation

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train.")
flags.DEFINE_string("checkpoint", None, "best | latest | <step>; default the config's choice.")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    results = evaluation.evaluate(FLAGS.workdir, which=FLAGS.checkpoint)
    logging.info("average: %s", results["average"])
    print(evaluation.results_markdown(results))


if __name__ == "__main__":
    app.run(main)
