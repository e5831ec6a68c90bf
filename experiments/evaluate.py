"""Evaluates a trained workdir on its test split.

    python -m experiments.evaluate --workdir=runs/quick [--checkpoint=best|latest|<step>] \\
        [--filter]

Writes trajectories/ (KITTI pose format), results.json, results.md and plots/ into the workdir
(see pidio_jax.evaluation) and prints the path of each file it wrote. ``best`` and ``latest``
fall back to the newest checkpoint that restores when the asked one is damaged (with a warning
naming it); a step number is used as is.

The data are checked first against the workdir's ``data_manifest.json`` (what it trained on,
:mod:`pidio_jax.data.manifest`): a recording that changed, vanished or moved between splits is
one ``error: ...`` line naming it (exit 2) and nothing is written; ``--accept_changed_data``
evaluates on the data as it is and says so (a warning line, ``data_changed`` in results.json).

``--filter`` also runs the error-state EKF on every test sequence
(:func:`pidio_jax.predictor.evaluate_filter`: the filter, the chained network, the IMU alone and
standing still, each from the first true pose; ATE, RTE and the poses' NEES), adds them to
``results.json`` under ``"filter"`` and prints their table (the average over the sequences).
"""

from absl import app, flags

from experiments import cli
from pidio_jax import evaluation

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train.")
flags.DEFINE_string("checkpoint", None, "best | latest | <step>; default the config's choice.")
flags.DEFINE_bool("accept_changed_data", False, "Evaluate although the data differs from what "
                  "the workdir trained on (data_manifest.json); recorded in results.json.")
flags.DEFINE_bool("filter", False, "Also score the error-state EKF (results.json 'filter').")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    results = evaluation.evaluate(FLAGS.workdir, which=FLAGS.checkpoint,
                                  accept_changed_data=FLAGS.accept_changed_data)
    print(evaluation.results_markdown(results))
    print(evaluation.files_written(results))
    if FLAGS.filter:
        from pidio_jax import evaluation_io
        from pidio_jax.predictor import FILTER_METRICS_NOTE, evaluate_filter

        rows = evaluate_filter(FLAGS.workdir, FLAGS.checkpoint)["average"]
        keys = list(rows["filter"])
        labels = {**evaluation.METRIC_LABELS, "nees": "NEES"}
        body = [[name, *("n/a" if v[k] != v[k] else f"{v[k]:.3f}" for k in keys)]
                for name, v in rows.items()]
        print(evaluation_io.markdown_table(["trajectory (average over the test sequences)",
                                            *(labels[k] for k in keys)], body))
        print(FILTER_METRICS_NOTE)


if __name__ == "__main__":
    cli.run(main, config_flag=None)
