"""Runs a trained model over a whole recording and writes its trajectory.

    python -m experiments.predict --workdir=runs/quick --input=PATH --out=FILE \\
        [--format=auto|euroc|oxiod|kitti|csv|recording] [--checkpoint=best|latest|<step>] [--filter]
        [--overwrite]

Inputs (``--format=auto`` tells them apart by their layout; they are read by
:func:`pidio_jax.data.inputs.read_input`):

- ``euroc``: an EuRoC/ASL folder holding ``mav0/imu0/data.csv`` (truth from
  ``mav0/state_groundtruth_estimate0/data.csv`` when present);
- ``oxiod``: an OxIOD ``imuN.csv`` (truth from the ``viN.csv`` beside it when present);
- ``kitti``: a KITTI raw extract drive folder (``oxts/``, truth from the OXTS poses);
- ``csv``: a plain CSV ``t,wx,wy,wz,ax,ay,az`` (s, rad/s, m/s^2; header optional; no truth);
- ``recording``: a ROS 1 bag ``NAME.bag``, a ROS 2 bag folder (``metadata.yaml``) or a plain
  CSV with its truth ``NAME.tum`` beside it (:func:`pidio_jax.data.read_recording`, with the
  topics, frames, clock offset and units of a model trained on recordings).

The trajectory is :meth:`pidio_jax.predictor.Predictor.trajectory`: consecutive 2 s windows,
one pose per 0.1 s step, as ``evaluate`` chains a test sequence. ``FILE`` ending in ``.tum`` is
written in TUM format (``timestamp tx ty tz qx qy qz qw``, timestamps on the recording's clock:
EuRoC's in seconds since its epoch, the others' as read) and starts at the recording's first
true pose when it has truth, otherwise at the identity; ``.txt`` is the KITTI pose format and
starts at the identity (the devkit's convention, as ``evaluate`` writes it), after predict's
header line (which the KITTI devkit's C++ reader does not skip: ``tail -n +2 FILE`` gives the
poses alone). With truth, the
ATE and RTE against it are printed (:func:`pidio_jax.evaluation.trajectory_errors`).

The readers split a recording where its data break (KITTI timestamp gaps, OxIOD Vicon
dropouts, plain-CSV time gaps longer than the model's ``data.max_bridge_s`` and twice the
median sample interval, with one warning; an EuRoC truth gap is an error): each part gets its
own trajectory, written to ``<stem>_part<k><ext>`` (k from 1) when there are several parts; a
recording in one piece goes to ``FILE``. A recording sampled at a rate more than 1 % off the
model's is resampled to the model's rate (:meth:`pidio_jax.predictor.Predictor.to_model_rate`,
one line says so); with ``--noresample`` it is an error naming both rates (exit 2).

Every file predict writes starts with its header line, ``# pidio_jax predict <kind> v1
--out="<name>"`` (:func:`pidio_jax.evaluation_io.predict_header`: kind ``tum``, ``kitti`` or
``sigma``, name the ``--out`` asked for; a ``#`` comment to evo, ``numpy.loadtxt`` and the
project's readers). Before anything is written, every output path (``FILE``, each part's, each
σ file) is checked (:func:`pidio_jax.evaluation_io.check_predict_outputs`), and one refused is
one line naming it and why (exit 2):

- an existing path is replaced only when it holds predict's header: a recording, its truth, a
  table of numbers, a symbolic link, a folder or a path under a file are refused;
- never written, existing or not: the ``--input`` (a folder: anything inside it), any
  ``NAME.tum`` beside a ``NAME.csv`` (a recording's truth: the ``--input``'s, or another's),
  anything inside the model's ``data.root`` (a bag's truth is inside the bag, an EuRoC or
  KITTI truth inside the recording's folder, an OxIOD ``viN.csv`` never a ``.tum`` or
  ``.txt``);
- inside a workdir (a folder holding ``config.json``): only its top level, and never at the
  names of its own files (:data:`pidio_jax.fileio.WORKDIR_NAMES`);
- predict's earlier output at ``FILE`` is replaced; at a part or σ file it is replaced when
  its header records the same ``--out`` name (a rerun of the same command), else only with
  ``--overwrite`` (a file another run wrote, which this ``--out`` would replace unasked).

Each file is written to a temporary file beside it and renamed, never through a link.

A recording that holds the IMU alone (a bag without a truth topic, a CSV without its TUM file,
an EuRoC folder without its ground truth: :mod:`pidio_jax.data.inputs`) is predicted from the
identity (``--filter``: from the static alignment) and predict says, in one line, that there
is no truth to score against (no ATE or RTE).

A recording whose inputs are unlike the model's training data (a channel's mean more than 4
training spreads from the training mean, or its spread more than 4 times or under a quarter of
the training spread: :meth:`pidio_jax.predictor.Predictor.input_mismatch`) is predicted with
one warning naming the channels, e.g. a handheld recording given a driving model.

With ``--filter`` (``--out`` a ``.tum``) the network's steps are fused with the IMU by the
error-state EKF (:meth:`pidio_jax.predictor.Predictor.filter`, the model's config block
``filter``; the steps' covariance predicted by the model's head, else its fixed Σ): the filtered
trajectory goes to ``FILE``, starting from the first true pose when there is truth (else from a
static alignment: roll and pitch from gravity, yaw 0, at the origin; the σ file says which),
and beside it ``<stem>_sigma.txt``: a line per pose, the columns named in its second ``#``
line (:data:`SIGMA_COLUMNS`: the orientation and position standard deviations, the bias estimates
and theirs). With truth one table is printed: ATE and RTE of the filter, the chained network,
the IMU alone (the filter without updates) and standing still, the metrics defined under it.

``--workdir`` an ``experiments.reproduce`` output folder (which holds one model workdir per
model and seed) is an error naming the model workdirs inside it.
"""

from __future__ import annotations

import os
import types

import numpy as np
from absl import app, flags, logging

from experiments import cli
from pidio_jax import evaluation, evaluation_io
from pidio_jax.data.inputs import INPUT_FORMATS, Part, read_input
from pidio_jax.errors import UserError

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", None, "A workdir written by experiments.train, or pretrained:NAME.")
flags.DEFINE_string("input", None, "The recording: a folder or a file (see --format).")
flags.DEFINE_string("out", None, "Output trajectory: .tum (TUM) or .txt (KITTI poses).")
flags.DEFINE_enum("format", "auto", list(INPUT_FORMATS),
                  "Input format; auto tells them apart by their layout.")
flags.DEFINE_string("checkpoint", "best", "best | latest | <step>.")
flags.DEFINE_bool("filter", False,
                  "Fuse the network's steps with the IMU (error-state EKF): write the filtered "
                  "trajectory to --out (.tum) and its sigmas and biases beside it "
                  "(<stem>_sigma.txt); with truth, print the filter / network / IMU alone / "
                  "standing still table.")
flags.DEFINE_bool("overwrite", False,
                  "Also replace predict's earlier output at a part or σ file that was written "
                  "for another --out (module docstring).")
flags.DEFINE_bool("resample", True,
                  "Resample a recording at another rate than the model's to the model's rate "
                  "(pidio_jax.resample; one line says so); --noresample: such a recording is "
                  "an error.")
flags.mark_flags_as_required(["workdir", "input", "out"])

OUT_FORMATS = (".tum", ".txt")


def part_paths(out: str, count: int) -> list[str]:
    """``[out]`` for one part, else ``<stem>_part<k><ext>``, k = 1 .. count."""
    if count == 1:
        return [out]
    stem, ext = os.path.splitext(out)
    return [f"{stem}_part{k}{ext}" for k in range(1, count + 1)]


def output_paths(out: str, count: int, sigma: bool) -> list[str]:
    """Every file a run writes: :func:`part_paths`, each followed by its :func:`sigma_path`
    when ``sigma`` (``--filter``)."""
    paths = []
    for path in part_paths(out, count):
        paths += [path, sigma_path(path)] if sigma else [path]
    return paths


def true_poses(part: Part, index: np.ndarray) -> np.ndarray:
    """(len(index), 4, 4) world-from-body truth at the samples ``index``."""
    poses = np.tile(np.eye(4), (len(index), 1, 1))
    poses[:, :3, :3] = part.rot[index]
    poses[:, :3, 3] = part.pos[index]
    return poses


def predict_part(predictor, part: Part, out: str, *, check_inputs: bool = True,
                 asked: str | None = None) -> str:
    """Predicts one part, writes ``out``; returns its summary line. ``check_inputs``: warn
    when the part is unlike the training data (:meth:`pidio_jax.predictor.Predictor.
    input_mismatch`); ``asked``: the ``--out`` the header records (default ``out``)."""
    ext = os.path.splitext(out)[1]
    truth = part.rot is not None
    start = evaluation.start_pose(types.SimpleNamespace(rot=part.rot, pos=part.pos), 0) \
        if truth else None
    times, chain = predictor.trajectory(part.t, part.gyro, part.acc, check_inputs=check_inputs)
    n = part.t.size
    head = f"{n} samples, {part.t[-1] - part.t[0]:.1f} s"
    if not times.size:
        return f"{head}: shorter than one {predictor.window}-sample window, nothing written"
    poses = chain if start is None else start @ chain
    asked = out if asked is None else asked
    if ext == ".tum":
        evaluation_io.write_tum(out, times + part.t0, poses,
                                header=evaluation_io.predict_header("tum", asked))
    else:
        evaluation_io.write_kitti_poses(out, chain,
                                        header=evaluation_io.predict_header("kitti", asked))
    length = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=-1).sum())
    line = f"{head}, {poses.shape[0]} poses, path length {length:.1f} m -> {out}"
    if truth:
        gt = true_poses(part, np.arange(poses.shape[0]) * predictor.chunk)
        err = evaluation.trajectory_errors(poses, gt, times, driving=part.driving)
        line += "; " + ", ".join(f"{evaluation.METRIC_LABELS[k]} {_fmt(v)}"
                                 for k, v in err.items())
    return line


#: The columns of a ``<stem>_sigma.txt`` file (``--filter``), with their units: each pose's
#: time, the standard deviations of its orientation error (the filter's right-perturbation
#: dθ, body frame) and of its position (world frame), the bias estimates and their standard
#: deviations (square roots of the diagonal of the filter's covariance).
SIGMA_COLUMNS = (
    "timestamp(s)", "sigma_rot_x(rad)", "sigma_rot_y(rad)", "sigma_rot_z(rad)",
    "sigma_pos_x(m)", "sigma_pos_y(m)", "sigma_pos_z(m)",
    "gyro_bias_x(rad/s)", "gyro_bias_y(rad/s)", "gyro_bias_z(rad/s)",
    "acc_bias_x(m/s^2)", "acc_bias_y(m/s^2)", "acc_bias_z(m/s^2)",
    "sigma_gyro_bias_x(rad/s)", "sigma_gyro_bias_y(rad/s)", "sigma_gyro_bias_z(rad/s)",
    "sigma_acc_bias_x(m/s^2)", "sigma_acc_bias_y(m/s^2)", "sigma_acc_bias_z(m/s^2)",
)
def sigma_path(out: str) -> str:
    """``<stem>_sigma.txt`` beside a trajectory ``out``."""
    return os.path.splitext(out)[0] + "_sigma.txt"


def write_sigma(path: str, times: np.ndarray, result, asked: str | None = None) -> None:
    """Writes the σ file of a :class:`pidio_jax.predictor.FilterResult`, atomically: predict's
    header line (:func:`pidio_jax.evaluation_io.predict_header`, recording the ``--out``
    ``asked``, default ``path``), a ``#`` line naming the columns (:data:`SIGMA_COLUMNS`), a
    ``#`` line with the initial state and the steps' covariance, then a line per pose."""
    from pidio_jax import fileio

    std = np.sqrt(np.maximum(np.diagonal(result.cov, axis1=-2, axis2=-1), 0.0))  # (P, 15)
    table = np.concatenate([times[:, None], std[:, 0:3], std[:, 6:9], result.gyro_bias,
                            result.acc_bias, std[:, 9:12], std[:, 12:15]], axis=1)
    with fileio.atomic_open(path, "w", encoding="ascii") as f:
        f.write(evaluation_io.predict_header("sigma", path if asked is None else asked) + "\n")
        f.write("# " + " ".join(SIGMA_COLUMNS) + f"\n# initial state: {result.init}; "
                f"network step covariance: {result.sigma_source}\n")
        for row in table:
            f.write(f"{row[0]:.9f} " + " ".join(f"{x:.9e}" for x in row[1:]) + "\n")


def filter_part(predictor, part: Part, out: str, *, check_inputs: bool = True,
                asked: str | None = None) -> tuple[str, dict | None]:
    """Filters one part (:meth:`pidio_jax.predictor.Predictor.filter`), writes ``out`` (TUM)
    and its σ file, their headers recording the ``--out`` ``asked`` (default ``out``); returns
    the summary line and, with truth, the rows of :func:`pidio_jax.predictor.filter_comparison`."""
    from pidio_jax.predictor import filter_comparison

    truth = part.rot is not None
    if truth:
        res, rows = filter_comparison(predictor, part.t, part.gyro, part.acc, part.rot,
                                      part.pos, driving=part.driving, check_inputs=check_inputs)
    else:
        res, rows = predictor.filter(part.t, part.gyro, part.acc, check_inputs=check_inputs), None
    n = part.t.size
    head = f"{n} samples, {part.t[-1] - part.t[0]:.1f} s"
    if not res.times.size:
        return f"{head}: shorter than one {predictor.window}-sample window, nothing written", None
    asked = out if asked is None else asked
    evaluation_io.write_tum(out, res.times + part.t0, res.poses,
                            header=evaluation_io.predict_header("tum", asked))
    spath = sigma_path(out)
    write_sigma(spath, res.times + part.t0, res, asked)
    how = "predicted by the head" if res.sigma_source == "head" else "the fixed Σ"
    line = (f"{head}, {res.poses.shape[0]} filtered poses (initial state: {res.init}; the "
            f"steps' covariance {how}) -> {out}, {spath}")
    return line, rows


def filter_table(rows: dict) -> str:
    """The markdown table of :func:`pidio_jax.predictor.filter_comparison`'s rows, the
    metrics' definition under it."""
    from pidio_jax.predictor import FILTER_METRICS_NOTE

    keys = list(next(iter(rows.values())))
    labels = {**evaluation.METRIC_LABELS, "nees": "NEES"}
    body = [[name, *(_fmt(v[k]) for k in keys)] for name, v in rows.items()]
    return (evaluation_io.markdown_table(["trajectory", *(labels[k] for k in keys)], body)
            + "\n" + FILTER_METRICS_NOTE + "\n")


def _fmt(v: float) -> str:
    return "n/a" if not np.isfinite(v) else f"{v:.3f}"


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    ext = os.path.splitext(FLAGS.out)[1]
    if ext not in OUT_FORMATS:
        raise UserError(f"--out={FLAGS.out}: want a .tum (TUM) or .txt (KITTI poses) file")
    from pidio_jax.predictor import load_predictor

    if FLAGS.filter and ext != ".tum":
        raise UserError(f"--filter writes a TUM trajectory: want --out ending in .tum, got "
                        f"{FLAGS.out}")
    evaluation_io.check_predict_outputs(FLAGS.out, [FLAGS.out], input_path=FLAGS.input,
                                        overwrite=FLAGS.overwrite)  # before the model loads
    predictor = load_predictor(FLAGS.workdir, FLAGS.checkpoint)
    data_cfg = predictor.info["config"].data
    opts = None
    if data_cfg.source == "recordings":  # the topics, frames and units the model learned with
        from pidio_jax.data import recordings

        opts = recordings.options(data_cfg)
    parts = read_input(FLAGS.input, FLAGS.format, float(data_cfg.max_bridge_s), opts)
    parts = predictor.to_model_rate(parts, resample=FLAGS.resample, name=FLAGS.input)
    paths = part_paths(FLAGS.out, len(parts))
    evaluation_io.check_predict_outputs(
        FLAGS.out, output_paths(FLAGS.out, len(parts), FLAGS.filter), input_path=FLAGS.input,
        data_root=data_cfg.get("root", ""), overwrite=FLAGS.overwrite)
    if len(parts) > 1:
        print(f"{FLAGS.input}: {len(parts)} parts (the reader split it where its data break)")
    warn_unlike_training(predictor, parts, FLAGS.input)
    if all(part.rot is None for part in parts):
        print(f"{FLAGS.input}: no truth to score against (the recording holds the IMU alone): "
              "no ATE or RTE", flush=True)
    for part, path in zip(parts, paths, strict=True):
        if not FLAGS.filter:
            print(predict_part(predictor, part, path, check_inputs=False, asked=FLAGS.out),
                  flush=True)
            continue
        line, rows = filter_part(predictor, part, path, check_inputs=False, asked=FLAGS.out)
        print(line, flush=True)
        if rows is not None:
            print(filter_table(rows), flush=True)


def warn_unlike_training(predictor, parts: list[Part], name: str) -> str | None:
    """Logs one warning, naming the recording ``name``, when its parts together are unlike
    the model's training data (:meth:`pidio_jax.predictor.Predictor.input_mismatch`); returns
    the reason or None. A rate off the model's is an error first (``check_recording``)."""
    for part in parts:
        predictor.check_recording(part.t, part.gyro, part.acc)
    reason = predictor.input_mismatch(*((p.t, p.gyro, p.acc) for p in parts))
    if reason:
        logging.warning("%s: %s", name, reason)
    return reason


if __name__ == "__main__":
    cli.run(main, config_flag=None)
