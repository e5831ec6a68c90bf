"""Evaluation outputs: KITTI pose files, results.json / results.md, and PNG plots.

- Pose files use the KITTI odometry format that the devkit and evo read: one pose per line,
  the top 3x4 block of the 4x4 matrix in row-major order, 12 numbers separated by spaces.
- TUM trajectory files (evo's ``tum`` format, the one with timestamps): one pose per line,
  ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, a unit Hamilton quaternion with w last).
- ``results.json`` has exactly the shape
  ``{"sequences": {name: {metric: value}}, "average": {metric: value}}``;
  ``results.md`` is the same numbers as a markdown table (a row per sequence, then the average).
- Plots are drawn with matplotlib's Agg canvas on ``matplotlib.figure.Figure`` objects, never
  through ``pyplot``: nothing needs a display, and the global backend of a caller (a notebook, an
  interactive session) is left alone, which a ``matplotlib.use("Agg")`` call would change.
- ``experiments.predict``'s files start with a header line, ``# pidio_jax predict <kind> v1
  --out="<name>"`` (:func:`predict_header`; kind ``tum``, ``kitti`` or ``sigma``, name the
  ``--out`` asked for), which the readers here, evo and ``numpy.loadtxt`` skip as a comment; it
  is how predict tells its own earlier output from any other file
  (:func:`check_predict_outputs`). ``evaluate``'s files have no header (the KITTI devkit
  reads them as they are).
- Every file is written atomically (:mod:`pidio_jax.fileio`: a temporary file in the same
  folder renamed over the target), so a crash or a full disk leaves no torn file and a
  symbolic link at the target is replaced, never written through.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping

import numpy as np

from pidio_jax import fileio, lie
from pidio_jax.data import tum
from pidio_jax.errors import UserError
from pidio_jax.metrics import check_poses, umeyama_alignment

__all__ = [
    "write_kitti_poses",
    "read_kitti_poses",
    "write_tum",
    "read_tum",
    "predict_header",
    "check_predict_outputs",
    "predict_keep",
    "write_results",
    "format_results_markdown",
    "markdown_table",
    "format_stat",
    "plot_trajectory",
    "plot_segment_errors",
    "new_figure",
    "save_figure",
]


def _header_line(header: str | None) -> str:
    if header is None:
        return ""
    if not header.startswith("#") or "\n" in header or not header.isascii():
        raise ValueError(f"header must be one ASCII line starting with '#', got {header!r}")
    return header + "\n"


def write_kitti_poses(path: str | os.PathLike, poses, *, header: str | None = None) -> None:
    """Writes (N, 4, 4) poses as a KITTI pose file: 12 '%.9e' numbers per line.

    Args:
      path: output file; missing parent directories are created.
      poses: (N, 4, 4) rigid transforms (translation in m); only the top 3x4 block is written.
      header: a first line starting with ``#`` (:func:`predict_header`), or None for none (the
        devkit's format exactly).

    Raises:
      ValueError: if ``poses`` is not (N, 4, 4), or ``header`` is not one ``#`` line.
    """
    poses = check_poses(poses, finite=False)
    head = _header_line(header)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with fileio.atomic_open(path, "w", encoding="ascii") as f:
        f.write(head)
        for pose in poses:
            f.write(" ".join(f"{x:.9e}" for x in pose[:3].reshape(12)) + "\n")


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """Reads a KITTI pose file into (N, 4, 4) float64 poses (bottom row [0, 0, 0, 1]).

    Blank lines and lines starting with ``#`` (a header) are skipped. Every other line must
    hold exactly 12 finite numbers.

    Raises:
      ValueError: naming the file and the 1-based line number, for a line with the wrong count
        of numbers or with a field that is not a finite number.
    """
    rows = []
    with open(path, encoding="ascii", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            if len(fields) != 12:
                raise ValueError(f"{path}:{lineno}: expected 12 numbers, got {len(fields)}")
            try:
                values = [float(x) for x in fields]
            except ValueError:
                bad = next(x for x in fields if not _is_float(x))
                raise ValueError(f"{path}:{lineno}: {bad!r} is not a number") from None
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"{path}:{lineno}: non-finite value in {line.strip()!r}")
            rows.append(values)
    poses = np.zeros((len(rows), 4, 4))
    if rows:
        poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    return poses


def write_tum(path: str | os.PathLike, timestamps, poses, *, header: str | None = None
              ) -> None:
    """Writes a TUM trajectory file: ``timestamp tx ty tz qx qy qz qw`` a line.

    The format of the TUM RGB-D benchmark and evo (``evo_ape tum gt.tum pred.tum``): timestamp in
    seconds ('%.9f'), translation in m and the rotation as a unit Hamilton quaternion (x, y, z, w),
    w last and >= 0 ('%.9e').

    Args:
      path: output file; missing parent directories are created.
      timestamps: (N,) seconds, one per pose.
      poses: (N, 4, 4) rigid transforms (world-from-body, translation in m).
      header: a first line starting with ``#`` (:func:`predict_header`), or None for none.

    Raises:
      ValueError: if ``poses`` is not (N, 4, 4), ``timestamps`` is not (N,), or ``header`` is
        not one ``#`` line.
    """
    poses = check_poses(poses, finite=False)
    head = _header_line(header)
    t = np.asarray(timestamps, np.float64)
    if t.shape != poses.shape[:1]:
        raise ValueError(f"timestamps must have shape ({poses.shape[0]},), got {t.shape}")
    quat = lie.matrix_to_quat_xyzw_f64(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with fileio.atomic_open(path, "w", encoding="ascii") as f:
        f.write(head)
        for ti, pose, q in zip(t, poses, quat, strict=True):
            f.write(f"{ti:.9f} " + " ".join(f"{x:.9e}" for x in (*pose[:3, 3], *q)) + "\n")


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Reads a TUM trajectory file (see :func:`write_tum`) with
    :func:`pidio_jax.data.tum.read_tum`: every line that is not blank or a ``#`` comment holds
    8 finite numbers, ``timestamp tx ty tz qx qy qz qw``, with a quaternion of norm within
    :data:`pidio_jax.data.parsing.UNIT_QUAT_TOLERANCE` of one (it is normalised); a file
    without poses gives none.

    Returns:
      (timestamps (N,) float64 seconds, poses (N, 4, 4) float64).

    Raises:
      DataFormatError: naming the file and the 1-based line, for a line with the wrong count of
        numbers, a field that is not a finite number, or a quaternion that is not unit.
    """
    t, pos, quat = tum.read_tum(path, unit_quaternion=True, increasing=False, allow_empty=True)
    poses = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    if len(t):
        poses[:, :3, :3] = lie.quat_xyzw_to_matrix_f64(quat)
        poses[:, :3, 3] = pos
    return t, poses


# ------------------------------------------------------------------ predict's own files

#: The start of the first line of every file ``experiments.predict`` writes.
PREDICT_MARK = "# pidio_jax predict "
#: The version of that header line's format.
PREDICT_VERSION = "v1"
#: The kinds of file predict writes: TUM and KITTI trajectories, the filter's σ file.
PREDICT_KINDS = ("tum", "kitti", "sigma")


def predict_header(kind: str, out: str | os.PathLike) -> str:
    """The first line of a file ``experiments.predict`` writes for ``--out=out``:
    ``# pidio_jax predict <kind> v1 --out="<basename of out>"`` (the name as a JSON string).

    Raises:
      ValueError: ``kind`` is not one of :data:`PREDICT_KINDS`.
    """
    if kind not in PREDICT_KINDS:
        raise ValueError(f"kind {kind!r}: want one of {PREDICT_KINDS}")
    name = json.dumps(os.path.basename(os.fspath(out)))  # ASCII, one line, any file name
    return f"{PREDICT_MARK}{kind} {PREDICT_VERSION} --out={name}"


def _header_out(line: bytes) -> str | None:
    """The ``--out`` name a predict header line records, or None when it records none."""
    _, sep, rest = line.decode("ascii", "replace").partition(" --out=")
    try:
        name = json.loads(rest) if sep else None
    except ValueError:
        return None
    return name if isinstance(name, str) else None


def predict_keep(input_path: str, data_root: str | None = None) -> list[tuple[str, str]]:
    """What predict never writes, as :func:`pidio_jax.fileio.check_replace`'s ``keep``: the
    recording ``input_path`` (a folder: anything inside it) and the model's recordings folder
    ``data_root`` (``data.root``; relative to the working folder, ``~`` expanded). (A truth
    file beside a CSV is refused by its name: :func:`check_predict_outputs`.)"""
    keep = [(os.fspath(input_path), "the --input")]
    if data_root:
        keep.append((os.path.abspath(os.path.expanduser(data_root)),
                     "the recordings folder data.root of --workdir"))
    return keep


def check_predict_outputs(out: str, paths: list[str], *, input_path: str,
                          data_root: str | None = None, overwrite: bool = False,
                          flag: str = "--out") -> None:
    """Refuses, before anything is written, every file of a predict run that would replace
    what predict did not write, or its output for another ``--out`` without ``overwrite``.

    Each of ``paths`` (``out`` itself, or its part files ``<stem>_part<k><ext>``, and the σ
    files ``<stem>_sigma.txt``) must pass :func:`pidio_jax.fileio.check_replace` with predict's
    header (:data:`PREDICT_MARK`), keeping :func:`predict_keep`; a ``NAME.tum`` beside a
    ``NAME.csv`` (a recording's truth, existing or not) is refused too. An earlier predict
    output at ``out`` is replaced; one at another of ``paths`` is replaced when its header
    records the same ``--out`` name (an earlier run of the same command), else only with
    ``overwrite``.

    Args:
      out: the ``--out`` asked for.
      paths: every file the run writes.
      input_path: the ``--input`` recording.
      data_root: the model's ``data.root`` ("" or None: none).
      overwrite: replace predict's output made for another ``--out`` (``--overwrite``).
      flag: named in the messages.

    Raises:
      UserError: one line naming the first path refused and why.
    """
    keep = predict_keep(input_path, data_root)
    for path in paths:
        csv = _csv_of(path)
        if csv is not None:
            raise UserError(f"{flag}={path} is the truth file of the recording {csv} (a "
                            "NAME.tum beside a NAME.csv is read as its truth); refusing to "
                            f"write it: choose another {flag}, e.g. "
                            f"{os.path.splitext(path)[0]}_pred.tum")
        first = fileio.check_replace(path, mark=PREDICT_MARK.encode(), writer="predict",
                                     keep=keep, flag=flag)
        if first is None or path == out or overwrite:
            continue
        recorded = _header_out(first)
        if recorded != os.path.basename(out):
            made = f"--out={recorded}" if recorded is not None else "another --out"
            raise UserError(f"{path} holds predict's output for {made}, and {flag}={out} "
                            "would replace it (a part or σ file of it); pass --overwrite to "
                            f"replace it, or choose another {flag}")


def _csv_of(path: str) -> str | None:
    """The IMU CSV (``NAME.csv``, any case of ``.csv``) whose truth ``path`` is, if it is a
    ``NAME.tum`` with such a file beside it."""
    stem, ext = os.path.splitext(path)
    if ext != ".tum":
        return None
    folder, name = os.path.split(stem)
    try:
        entries = os.listdir(folder or ".")
    except OSError:
        return None
    for entry in sorted(entries):
        base, e = os.path.splitext(entry)
        if base == name and e.lower() == ".csv" and tum.tum_path_for(entry) == name + ".tum":
            return os.path.join(folder, entry)
    return None


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _to_json_value(value, where: str):
    """float/int/None for JSON; NaN and infinities become None (null)."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{where}: expected a number, got a bool")
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return _to_json_value(value.item(), where)
    raise ValueError(f"{where}: expected a number or None, got {type(value).__name__}")


def _normalise_results(results: Mapping) -> dict:
    if not isinstance(results, Mapping) or "sequences" not in results:
        raise ValueError('results must be a dict with a "sequences" entry')
    extra = set(results) - {"sequences", "average"}
    if extra:
        raise ValueError(f'results may only hold "sequences" and "average", got also {extra}')
    sequences = {}
    for name, metrics in results["sequences"].items():
        if not isinstance(metrics, Mapping):
            raise ValueError(f"results['sequences'][{name!r}] must be a dict of metrics")
        sequences[str(name)] = {
            str(k): _to_json_value(v, f"sequences/{name}/{k}") for k, v in metrics.items()
        }
    if results.get("average") is not None:
        average = {
            str(k): _to_json_value(v, f"average/{k}") for k, v in results["average"].items()
        }
    else:
        average = {}
        for metric in _metric_names(sequences):
            vals = [s[metric] for s in sequences.values() if s.get(metric) is not None]
            average[metric] = float(np.mean(vals)) if vals else None
    return {"sequences": sequences, "average": average}


def _metric_names(sequences: Mapping) -> list[str]:
    """Metric names in order of first appearance over the sequences."""
    names: dict[str, None] = {}
    for metrics in sequences.values():
        names.update(dict.fromkeys(metrics))
    return list(names)


#: Metric names of results.json that are errors (lower is better): the paper's relative errors
#: and the trajectory errors.
ERROR_METRICS = frozenset({"t_rel", "r_rel", "disp_err", "ate", "rte_60s", "rte_100m"})


def format_stat(values, *, digits: int = 4, std_digits: int = 2, zeros: bool = False) -> str:
    """The one number format of the project's tables: a value, or the mean ± sample std
    (ddof 1) of several.

    Args:
      values: a number, None, or a sequence of them; None and non-finite values are dropped.
      digits: significant digits of the value or mean.
      std_digits: significant digits of the std.
      zeros: keep trailing zeros (``8.60``, not ``8.6``).

    Returns:
      "n/a" when no finite value is left; an integer alone as is; one value as
      ``f"{x:.{digits}g}"``; several as ``"mean ± std"`` (``± 0`` when the std is below
      1e-9 of the mean: equal values up to float rounding).
    """
    if values is None or isinstance(values, numbers.Number):
        if isinstance(values, numbers.Integral) and not isinstance(values, bool):
            return str(values)
        values = [values]
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], np.float64)
    if not len(v):
        return "n/a"
    alt = "#" if zeros else ""
    mean = _strip_point(f"{v.mean():{alt}.{digits}g}")
    if len(v) == 1:
        return mean
    std = v.std(ddof=1)
    if std <= 1e-9 * abs(v.mean()):
        std = 0.0
    return f"{mean} ± {_strip_point(f'{std:{alt}.{std_digits}g}')}"


def _strip_point(text: str) -> str:
    """'28.' -> '28' (the '#' format keeps a bare trailing point)."""
    return text[:-1] if text.endswith(".") else text


def _fmt(value) -> str:
    return format_stat(value)


def markdown_table(header: list[str], rows: list[list[str]], *, title: str = "") -> str:
    """A markdown table (first column left-aligned, the others right-aligned), with an optional
    ``# title`` line above; the one table writer of the project."""
    lines = [f"# {title}", ""] if title else []
    lines += ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def format_results_markdown(
    results: Mapping, *, title: str = "", labels: Mapping[str, str] | None = None,
    definitions: Mapping[str, str] | None = None,
) -> str:
    """The markdown table of :func:`write_results`: a row per sequence, then the average.

    Args:
      results: as for :func:`write_results`.
      title: optional heading line (``# title``) above the table.
      labels: optional column headers per metric name (e.g. ``{"t_rel": "t_rel (%)"}``).
      definitions: optional definition per metric name, listed under the table as
        ``- <header>: <definition>`` for each column that has one.
    """
    results = _normalise_results(results)
    sequences, average = results["sequences"], results["average"]
    labels = labels or {}
    names = _metric_names(sequences)
    names += [m for m in average if m not in names]
    rows = [[seq] + [_fmt(metrics.get(m)) for m in names] for seq, metrics in sequences.items()]
    rows.append(["**average**"] + [_fmt(average.get(m)) for m in names])
    text = markdown_table(["sequence"] + [labels.get(m, m) for m in names], rows, title=title)
    if names and all(m in ERROR_METRICS for m in names):
        text += "\nEvery column is an error: lower is better.\n"
    defined = [m for m in names if (definitions or {}).get(m)]
    if defined:
        text += "\n" + "".join(f"- {labels.get(m, m)}: {definitions[m]}\n" for m in defined)
    return text


def write_results(
    workdir: str | os.PathLike,
    results: Mapping,
    *,
    title: str = "",
    labels: Mapping[str, str] | None = None,
    extra: Mapping | None = None,
    extra_markdown: str = "",
    definitions: Mapping[str, str] | None = None,
) -> tuple[str, str]:
    """Writes ``results.json`` and ``results.md`` into ``workdir``.

    Args:
      workdir: output directory (created if missing).
      results: ``{"sequences": {name: {metric: value}}, "average": {metric: value}}``; values
        are numbers or None. If "average" is missing or None it is the mean over the sequences
        of each metric's finite values. NaN and infinities are written as JSON ``null`` (strict
        JSON) and as "n/a" in the table. Other top-level keys are refused: put run metadata
        (checkpoint, mode) in ``title``.
      title: optional heading of results.md.
      labels: optional column headers of results.md per metric name.
      extra: further top-level entries of results.json that are not metrics (e.g. the
        learned calibration of an end-to-end PI-Net), JSON-serialisable.
      extra_markdown: appended to results.md after the table.
      definitions: the metrics' definitions, listed under the table
        (:func:`format_results_markdown`).

    Returns:
      (path of results.json, path of results.md).

    Raises:
      ValueError: if ``results`` does not have that shape or a value is not a number or None.
    """
    results = _normalise_results(results)
    os.makedirs(workdir, exist_ok=True)
    json_path = os.path.join(workdir, "results.json")
    md_path = os.path.join(workdir, "results.md")
    clash = set(extra or {}) & set(results)
    if clash:
        raise ValueError(f"extra entries {sorted(clash)} clash with the metrics' keys")
    with fileio.atomic_open(json_path, "w", encoding="utf-8") as f:
        json.dump({**results, **(extra or {})}, f, indent=2, allow_nan=False)
        f.write("\n")
    fileio.atomic_write_text(
        md_path, format_results_markdown(results, title=title, labels=labels,
                                         definitions=definitions) + extra_markdown)
    return json_path, md_path


def uncertainty_markdown(report: dict) -> str:
    """The results.md section of a :func:`pidio_jax.uncertainty.calibration_report`: the mean
    NEES, the coverage of each component against the Gaussian's, the NEES of each sequence."""
    where = ("predicted per step by the covariance head" if report["source"] == "head" else
             f"fixed, from the validation residuals of checkpoint step {report['step']}")
    levels = report["levels"]
    header = ["component"] + [f"within {format_stat(v)} σ (%)" for v in levels]
    rows = [[c] + [format_stat(100 * v) for v in report["coverage"][c]]
            for c in report["components"]]
    rows.append(["*Gaussian*"] + [format_stat(100 * v) for v in report["expected"]])
    seq_rows = [[k, format_stat(v["nees"]), str(v["steps"])]
                for k, v in report["sequences"].items()]
    return ("\n## Uncertainty\n\n"
            f"Σ of the steps: {where}. Mean NEES of the {report['steps']} test steps: "
            f"{format_stat(report['nees'])} ({report['nees_expected']} when calibrated).\n\n"
            + markdown_table(header, rows) + "\n"
            + markdown_table(["sequence", "NEES", "steps"], seq_rows))


def new_figure(figsize):
    """A ``matplotlib.figure.Figure`` (dpi 100) on its own Agg canvas; no pyplot state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path_png) -> None:
    """Saves ``fig`` as a PNG atomically (:func:`pidio_jax.fileio.atomic_open`), creating
    missing parent directories."""
    os.makedirs(os.path.dirname(os.path.abspath(path_png)), exist_ok=True)
    with fileio.atomic_open(path_png, "wb") as f:
        fig.savefig(f, format="png")


def plot_trajectory(
    path_png: str | os.PathLike,
    pred,
    gt,
    title: str = "",
    *,
    axes: tuple[int, int] = (0, 1),
    align: bool = False,
    ate: float | None = None,
) -> None:
    """Top-down plot of a predicted and a ground-truth trajectory, equal axis scales.

    Args:
      path_png: output PNG file.
      pred: (N, 4, 4) predicted poses (m).
      gt: (M, 4, 4) ground-truth poses (m).
      title: plot title.
      axes: the two translation components plotted, x-y by default (for KITTI poses in the
        camera frame, where y points down, pass (0, 2) for x-z).
      align: draw the prediction after the rigid alignment the ATE uses
        (:func:`pidio_jax.metrics.ate`: :func:`pidio_jax.metrics.umeyama_alignment` of its
        positions to the truth's, rotation and translation, no scale; needs N == M), said in
        the legend; otherwise as predicted, both starting at the first pose.
      ate: the ATE (m) of the pair, added to the legend's label of the prediction.
    """
    pred = check_poses(pred, "pred", finite=False)
    gt = check_poses(gt, "gt", finite=False)
    label = "predicted"
    if align:
        if len(pred) != len(gt):
            raise ValueError(f"align needs poses at the same times; got {len(pred)} predicted "
                             f"and {len(gt)} true poses")
        rot, t = umeyama_alignment(pred[:, :3, 3], gt[:, :3, 3])
        pred = pred.copy()
        pred[:, :3, 3] = pred[:, :3, 3] @ rot.T + t
        label += ", rigidly aligned as for the ATE (SE(3) Umeyama, no scale)"
    if ate is not None:
        label += f"; ATE {format_stat(ate)} m"
    _plot_top_down(path_png, gt, [(label, pred, "r-")], title, axes)


def _plot_top_down(path_png, gt, curves, title: str, axes: tuple[int, int]) -> None:
    """The top-down figure of :func:`plot_trajectory` and :func:`plot_trajectories`: the
    ground truth (M, 4, 4), each curve (label, (N, 4, 4) poses, matplotlib style) and the
    start, equal axis scales."""
    i, j = axes
    fig = new_figure((6, 6))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(gt[:, i, 3], gt[:, j, 3], "k-", lw=1.5, label="ground truth")
    for label, poses, style in curves:
        ax.plot(poses[:, i, 3], poses[:, j, 3], style, lw=1.0, label=label)
    ax.plot(gt[:1, i, 3], gt[:1, j, 3], "ko", ms=5, label="start")
    ax.set_xlabel(f"{'xyz'[i]} (m)")
    ax.set_ylabel(f"{'xyz'[j]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path_png)


def plot_trajectories(path_png: str | os.PathLike, trajectories: Mapping, gt, title: str = "",
                      *, axes: tuple[int, int] = (0, 1)) -> None:
    """Top-down plot of several trajectories {label: (N, 4, 4) poses (m)} and the ground truth
    (M, 4, 4), equal axis scales (as :func:`plot_trajectory`)."""
    gt = check_poses(gt, "gt", finite=False)
    curves = [(label, check_poses(poses, label, finite=False), "-")
              for label, poses in trajectories.items()]
    _plot_top_down(path_png, gt, curves, title, axes)


def plot_segment_errors(
    path_png: str | os.PathLike, per_length: Mapping[str, Mapping], title: str = ""
) -> None:
    """t_rel (%) and r_rel (deg/m) against segment length, one line per model or sequence.

    Args:
      path_png: output PNG file.
      per_length: {label: {length (m, number or numeric string): (t_rel %, r_rel deg/m)}}, e.g.
        ``{name: kitti_relative_error(...)["per_length"]}``.
      title: figure title.

    Raises:
      ValueError: if ``per_length`` is empty.
    """
    if not per_length:
        raise ValueError("per_length is empty: nothing to plot")
    fig = new_figure((10, 4))
    ax_t = fig.add_subplot(1, 2, 1)
    ax_r = fig.add_subplot(1, 2, 2)
    for label, table in per_length.items():
        items = sorted((float(k), v) for k, v in table.items())
        if not items:
            continue
        lengths = [k for k, _ in items]
        ax_t.plot(lengths, [v[0] for _, v in items], "o-", label=str(label))
        ax_r.plot(lengths, [v[1] for _, v in items], "o-", label=str(label))
    ax_t.set_xlabel("segment length (m)")
    ax_t.set_ylabel("translation error t_rel (%)")
    ax_r.set_xlabel("segment length (m)")
    ax_r.set_ylabel("rotation error r_rel (deg/m)")
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
        if ax.get_lines():
            ax.legend(loc="best")
        else:  # no segment fitted any sequence (all shorter than the shortest length)
            ax.text(0.5, 0.5, "no segment fits", ha="center", va="center",
                    transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path_png)


def plot_coverage(path_png: str | os.PathLike, curve: Mapping, title: str = "") -> None:
    """Calibration figure: the observed share of residuals within n σ against the share a
    Gaussian has (``erf(n / √2)``), one line per component, the diagonal for a calibrated Σ.

    Args:
      path_png: output PNG file.
      curve: ``{"sigmas": [n...], "expected": [...], "observed": {component: [...]}}`` (the
        ``"curve"`` of :func:`pidio_jax.uncertainty.calibration_report`).
      title: plot title.
    """
    expected = np.asarray(curve["expected"], np.float64)
    fig = new_figure((5.5, 5.5))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1], "k--", lw=1.0, label="calibrated")
    for name, observed in curve["observed"].items():
        ax.plot(expected, np.asarray(observed, np.float64), "-", lw=1.2, label=str(name))
    ax.set_xlabel("expected share within n σ (Gaussian)")
    ax.set_ylabel("observed share within n σ")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path_png)
