"""Evaluates a trained workdir on its test split.

    python -m experiments.evaluate --workdir=runs/quick [--checkpoint=best|latest|<step>]

Writes trajectories/ (KITTI pose format), results.json, results.md and plots/ into the workdir
(see pidio_jax.evaluation). ``best`` and ``latest`` fall back to the newest checkpoint that
restores when the asked one is damaged (with a warning naming it); a step number is used as is.
"""

from absl import app, flags

from experiments import cli
from pidio_jax import evaluation

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train.")
flags.DEFINE_string("checkpoint", None, "best | latest | <step>; default the config's choice.")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    results = evaluation.evaluate(FLAGS.workdir, which=FLAGS.checkpoint)
    print(evaluation.results_markdown(results))


if __name__ == "__main__":
    cli.run(main, config_flag=None)
