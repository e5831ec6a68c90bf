"""Evaluates a trained workdir on its test split.

    python -m experiments.evaluate --workdir=runs/quick [--checkpoint=best|latest|<step>]

Writes trajectories/ (KITTI pose format), results.json, results.md and plots/ into the workdir
(see pidio_jax.evaluation) and prints the path of each file it wrote. ``best`` and ``latest``
fall back to the newest checkpoint that restores when the asked one is damaged (with a warning
naming it); a step number is used as is.

The data are checked first against the workdir's ``data_manifest.json`` (what it trained on,
:mod:`pidio_jax.data.manifest`): a recording that changed, vanished or moved between splits is
one ``error: ...`` line naming it (exit 2) and nothing is written; ``--accept_changed_data``
evaluates on the data as it is and says so (a warning line, ``data_changed`` in results.json).
"""

from absl import app, flags

from experiments import cli
from pidio_jax import evaluation

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train.")
flags.DEFINE_string("checkpoint", None, "best | latest | <step>; default the config's choice.")
flags.DEFINE_bool("accept_changed_data", False, "Evaluate although the data differs from what "
                  "the workdir trained on (data_manifest.json); recorded in results.json.")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    results = evaluation.evaluate(FLAGS.workdir, which=FLAGS.checkpoint,
                                  accept_changed_data=FLAGS.accept_changed_data)
    print(evaluation.results_markdown(results))
    print(evaluation.files_written(results))


if __name__ == "__main__":
    cli.run(main, config_flag=None)
