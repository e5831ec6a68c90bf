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

``--workdir=pretrained:NAME`` evaluates a model shipped in the package
(:mod:`pidio_jax.pretrained`) and needs ``--out``: the package's files are never written, and an
``--out`` inside a shipped model's folder is refused. ``--out=DIR`` writes the evaluation files
of any workdir into ``DIR`` instead of the workdir (the workdir's data record is checked, not
written). ``--data=FOLDER`` evaluates on every recording of a folder of your own recordings
(the formats of ``experiments/configs/recordings.py``; recordings at another rate than the
model's are resampled to it, one line says so, and with ``--noresample`` refused naming both
rates) instead of the model's test split, with the model's metrics (its ``data.domain``):

    python -m experiments.evaluate --workdir=pretrained:handheld --data=/data/my_walks \
        --out=/tmp/pidio/handheld_on_my_walks
"""


from absl import app, flags

from experiments import cli
from experiments.evaluating import evaluate_into, output_dir
from pidio_jax import evaluation, pretrained
from pidio_jax.errors import ConfigError

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train, or "
                    "pretrained:NAME (a model shipped in the package; needs --out).")
flags.DEFINE_string("out", None, "Write the evaluation files here instead of the workdir.")
flags.DEFINE_string("data", None, "Evaluate on every recording of this folder instead of the "
                    "model's test split.")
flags.DEFINE_string("checkpoint", None, "best | latest | <step>; default the config's choice.")
flags.DEFINE_bool("accept_changed_data", False, "Evaluate although the data differs from what "
                  "the workdir trained on (data_manifest.json); recorded in results.json.")
flags.DEFINE_bool("resample", True, "--data: resample recordings at another rate than the "
                  "model's to its rate (pidio_jax.resample); --noresample: refuse them.")
flags.DEFINE_bool("filter", False, "Also score the error-state EKF (results.json 'filter').")
flags.mark_flags_as_required(["workdir"])


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    if FLAGS.filter and FLAGS.data:
        raise ConfigError("--filter scores the model's own test split; give it without --data")
    workdir = pretrained.resolve(FLAGS.workdir)
    out = output_dir(FLAGS.workdir, workdir, FLAGS.out)
    if out == workdir and not FLAGS.data:
        results = evaluation.evaluate(workdir, which=FLAGS.checkpoint,
                                      accept_changed_data=FLAGS.accept_changed_data)
    else:
        results = evaluate_into(workdir, out, which=FLAGS.checkpoint, recordings=FLAGS.data,
                                resample=FLAGS.resample,
                                accept_changed_data=FLAGS.accept_changed_data)
    print(evaluation.results_markdown(results))
    print(evaluation.files_written(results))
    if FLAGS.filter:
        from pidio_jax import evaluation_io
        from pidio_jax.predictor import FILTER_METRICS_NOTE, evaluate_filter

        rows = evaluate_filter(workdir, FLAGS.checkpoint, write=out == workdir)["average"]
        keys = list(rows["filter"])
        labels = {**evaluation.METRIC_LABELS, "nees": "NEES"}
        body = [[name, *("n/a" if v[k] != v[k] else f"{v[k]:.3f}" for k in keys)]
                for name, v in rows.items()]
        print(evaluation_io.markdown_table(["trajectory (average over the test sequences)",
                                            *(labels[k] for k in keys)], body))
        print(FILTER_METRICS_NOTE)


if __name__ == "__main__":
    cli.run(main, config_flag=None)
