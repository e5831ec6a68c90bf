"""Tables and figures of a multi-model, multi-seed comparison (what ``experiments.reproduce``
writes into its DIR), built only from the run dirs' ``results.json`` and trajectory files.

- :func:`paper_table`: the paper-style table (Tables I/II): a row per test sequence, a column
  group per model, each cell mean ± std over seeds of the paper's metrics (t_rel / r_rel for
  driving, the displacement error for handheld);
- :func:`trajectory_table`: the same layout for the trajectory errors ATE and RTE (m);
- :func:`row_cells` / :func:`best_cells`: the cells of such a table, shared with the README's
  headline tables (``experiments.tables``): the one number format (:func:`stat_text`) and the
  one bold rule (the row's lowest mean, ties as printed sharing the bold);
- :func:`plot_sequence_trajectories`: one PNG per test sequence overlaying every model's
  predicted trajectory (seed 0 bold, other seeds faint; Forster's PI-Net dashed) on the
  ground truth, top view of the world x-y plane;
- :func:`plot_average_bars`: a bar per model of the table's main average metric, ±1 std over
  seeds as error bars (none, and "1 seed" in the title, for one seed) and each seed's value as
  a dot.

No absl flags are defined here (tests import several experiment modules into one process, and
a flag defined twice is an error); plots go through :mod:`pidio_jax.evaluation_io`'s Agg
figures, never pyplot.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence

import numpy as np
from absl import logging

from pidio_jax import calibration, evaluation, evaluation_io
from pidio_jax.data.types import DataFormatError
from pidio_jax.errors import UserError

#: (model, display name) of the models reproduce can train, in table order.
MODELS = (("raw", "IO-Net"), ("forster", "PI-Net (Forster)"), ("accurate", "PI-Net (Accurate PI)"),
          ("forster_e2e", "PI-Net (Forster, end-to-end)"),
          ("accurate_e2e", "PI-Net (Accurate PI, end-to-end)"))
#: Display names of the models.
MODEL_NAMES = dict(MODELS)
#: Column names of the README's headline tables.
HEADLINE_NAMES = {"raw": "IO-Net", "forster": "PI-Net (Forster)", "accurate": "PI-Net (Accurate)"}
#: The paper's three models (reproduce's default --models).
PAPER_MODELS = ("raw", "forster", "accurate")
#: Colours of the models in the figures.
COLORS = {"raw": "tab:red", "forster": "tab:blue", "accurate": "tab:green",
          "forster_e2e": "tab:purple", "accurate_e2e": "tab:olive"}
#: Line styles of the models in the trajectory figures: the Forster and accurate PI-Nets often
#: predict nearly the same path, so Forster's is dashed and drawn above the accurate one.
LINESTYLES = {"forster": (0, (5, 3)), "forster_e2e": (0, (5, 3)), "raw": "-", "accurate": "-",
              "accurate_e2e": "-"}
ZORDER = {"forster": 2.5, "forster_e2e": 2.5}


def config_for(domain: str, model: str, variant: str, seed: int, overrides: dict):
    """The training config of one (model, seed) of a reproduce run: the domain's config file
    (experiments/configs/<domain>.py) for the model's mode and ``variant``, the model's own
    overrides (:func:`model_config`), then ``overrides`` (the --config.<field> flags)."""
    import importlib

    from experiments.configs import common

    mode, own = model_config(model)
    mod = importlib.import_module(f"experiments.configs.{domain}")
    cfg = mod.get_config(mode + (f",{variant}" if variant else ""))
    common.override(cfg, {**own, **overrides})
    cfg.seed = seed
    return cfg


def model_config(model: str) -> tuple[str, dict]:
    """(input mode, config overrides) of a model name of :data:`MODELS`: "<mode>_e2e" is the
    end-to-end PI-Net of that mode (``model.pi_layer=True``)."""
    if model not in dict(MODELS):
        raise ValueError(f"unknown model {model!r}; expected one of {[m for m, _ in MODELS]}")
    if model.endswith("_e2e"):
        return model[: -len("_e2e")], {"model.pi_layer": True}
    return model, {}
#: Trajectory-error keys of results.json (the second table); the other keys are the paper's.
TRAJECTORY_METRICS = evaluation.TRAJECTORY_METRICS


def run_dir_name(mode: str, seed: int) -> str:
    """The folder of one (model, seed) run inside a reproduce DIR."""
    return f"{mode}_seed{seed}"


#: The paper's values (real KITTI, Table I; real OxIOD, Table II): {metric: {sequence or
#: "average": {model: value}}}; "average" is the mean over exactly the sequences listed.
PAPER = {
    "t_rel": {"drive_05": {"raw": 18.6, "forster": 8.8, "accurate": 8.77},
              "drive_07": {"raw": 20.91, "forster": 8.52, "accurate": 5.82},
              "drive_10": {"raw": 11.37, "forster": 10.23, "accurate": 10.6},
              "average": {"raw": 16.96, "forster": 9.18, "accurate": 8.3}},
    "r_rel": {"drive_05": {"raw": 0.035, "forster": 0.021, "accurate": 0.019},
              "drive_07": {"raw": 0.016, "forster": 0.013, "accurate": 0.014},
              "drive_10": {"raw": 0.018, "forster": 0.015, "accurate": 0.019},
              "average": {"raw": 0.023, "forster": 0.0163, "accurate": 0.017}},
    "disp_err": {"handheld/data1/imu2": {"raw": 6.5, "forster": 4.94, "accurate": 5.0},
                 "handheld/data1/imu5": {"raw": 3.33, "forster": 2.91, "accurate": 2.67},
                 "handheld/data1/imu6": {"raw": 3.12, "forster": 2.82, "accurate": 2.91},
                 "handheld/data3/imu1": {"raw": 4.48, "forster": 3.42, "accurate": 3.6},
                 "handheld/data4/imu1": {"raw": 4.32, "forster": 4.28, "accurate": 3.92},
                 "handheld/data4/imu3": {"raw": 4.6, "forster": 4.05, "accurate": 4.14},
                 "handheld/data5/imu1": {"raw": 3.64, "forster": 3.53, "accurate": 3.42},
                 "average": {"raw": 4.35, "forster": 3.71, "accurate": 3.66}},
}
#: Where the paper's values come from, per metric.
PAPER_SOURCE = {"t_rel": "Table I, real KITTI", "r_rel": "Table I, real KITTI",
                "disp_err": "Table II, real OxIOD"}


def paper_value(metric: str, seq: str, mode: str, sequences: Sequence[str] = ()) -> float | None:
    """The paper's value of ``metric`` for test sequence ``seq`` (or "average") and model
    ``mode``, or None where the paper has none. The paper's average applies only when
    ``sequences`` (the run's test sequences) are exactly the paper's."""
    table = PAPER.get(metric, {})
    if seq == "average" and set(sequences) != set(table) - {"average"}:
        return None
    return table.get(seq, {}).get(mode)


def paper_text(value: float) -> str:
    """A paper value as the paper prints it (``5.0``, ``0.0163``)."""
    return f"{value:.1f}" if float(value).is_integer() else f"{value:g}"


# ------------------------------------------------------------------------ table cells


def seed_values(seeds: Sequence[Mapping], metric: str, seq: str = "average") -> list:
    """``metric`` of test sequence ``seq`` (or "average") in each seed's results, None where a
    seed has none."""
    return [(r["average"] if seq == "average" else r["sequences"].get(seq, {})).get(metric)
            for r in seeds]


def finite_mean(values: Sequence) -> float:
    """The mean of the finite values (None and non-finite dropped); inf when none is left."""
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else np.inf


def stat_text(values) -> str:
    """The number format of a comparison cell: the mean ± sample std over seeds
    (:func:`pidio_jax.evaluation_io.format_stat`), 3 significant digits for the mean (the
    paper's precision), 2 for the std, trailing zeros kept ("8.60 ± 0.34"); "n/a" without a
    finite value."""
    return evaluation_io.format_stat(values, digits=3, zeros=True)


def best_cells(values: Mapping[str, Sequence]) -> dict[str, str]:
    """The bold rule: {model: :func:`stat_text` of its per-seed values} of one metric in one
    row, in bold where the model's mean prints as the row's lowest mean does (ties as printed
    share the bold). Nothing is bold in a row of one model or without a finite value."""
    texts = {m: stat_text(v) for m, v in values.items()}
    low = min((finite_mean(v) for v in values.values()), default=np.inf)
    if len(values) < 2 or not np.isfinite(low):
        return texts
    low_text = stat_text(low)
    return {m: f"**{t}**" if stat_text(finite_mean(values[m])) == low_text else t
            for m, t in texts.items()}


def row_cells(runs: Mapping, keys: Sequence[str]) -> list[tuple[str, dict]]:
    """The rows of a comparison table: a (test sequence, {(model, metric): cell}) per test
    sequence of the first run, then ("average", ...); each cell one :func:`best_cells` text.

    Args:
      runs: {model: [results dict per seed]}.
      keys: the metrics.
    """
    seqs = list(next(iter(runs.values()))[0]["sequences"])
    rows = []
    for seq in [*seqs, "average"]:
        cells = {}
        for k in keys:
            texts = best_cells({m: seed_values(v, k, seq) for m, v in runs.items()})
            cells.update({(m, k): t for m, t in texts.items()})
        rows.append((seq, cells))
    return rows


def _modes(runs: Mapping) -> list[str]:
    known = [m for m, _ in MODELS if m in runs]
    return known + [m for m in runs if m not in known]


def _name(mode: str) -> str:
    return dict(MODELS).get(mode, mode)


def paper_metrics(runs: Mapping) -> list[str]:
    """The paper's metric keys of ``runs`` (those of the first run's average, in order, that
    are not trajectory errors), e.g. ["t_rel", "r_rel"] or ["disp_err"]."""
    first = next(iter(runs.values()))[0]
    return [k for k in first["average"] if k not in TRAJECTORY_METRICS]


def trajectory_metrics(runs: Mapping) -> list[str]:
    """The trajectory-error keys present in the first run's average (results.json written
    before ATE/RTE existed have none)."""
    first = next(iter(runs.values()))[0]
    return [k for k in TRAJECTORY_METRICS if k in first["average"]]


def _table(runs: Mapping, keys: Sequence[str], title: str) -> str:
    labels = [evaluation.METRIC_LABELS.get(k, k) for k in keys]
    modes = _modes(runs)
    seqs = list(next(iter(runs.values()))[0]["sequences"])
    header = ["test seq."] + [f"{_name(m)} {lab}" for m in modes for lab in labels]
    rows = []
    for seq, cells in row_cells({m: runs[m] for m in modes}, keys):
        row = ["**avg.**" if seq == "average" else seq]
        for m in modes:
            for k in keys:
                ref = paper_value(k, seq, m, seqs)
                row.append(cells[m, k] + (f" [{paper_text(ref)}]" if ref is not None else ""))
        rows.append(row)
    notes = ["Lower is better for every column; **bold**: the best of the row (ties as printed "
             "all bold)."]
    sources = sorted({PAPER_SOURCE[k] for k in keys if k in PAPER_SOURCE
                      and any(paper_value(k, s, m, seqs) is not None
                              for s in [*seqs, "average"] for m in modes)})
    if sources:
        notes.append(f"[brackets]: the paper's value ({'; '.join(sources)}).")
    n = max(len(v) for v in runs.values())
    notes.append("One seed per model." if n == 1 else
                 f"Mean ± sample std over {n} seeds (parameter init, shuffling, dropout).")
    known = evaluation.METRIC_DEFINITIONS
    defs = "".join(f"- {lab}: {known[k]}\n"
                   for k, lab in zip(keys, labels, strict=True) if k in known)
    return evaluation_io.markdown_table(header, rows, title=title) + "\n" + " ".join(notes) \
        + "\n" + ("\n" + defs if defs else "")


def paper_table(runs: Mapping, title: str) -> str:
    """runs: {mode: [results dict per seed]} -> markdown table of the paper's metrics.

    A row per test sequence (those of the first run), then the average; a column per model and
    metric; each cell the mean ± std (ddof 1) over seeds of the finite values ("n/a" if none,
    :func:`stat_text`), the row's best in bold (:func:`best_cells`), the paper's value in
    brackets where it has one.
    """
    return _table(runs, paper_metrics(runs), title)


def trajectory_table(runs: Mapping, title: str) -> str:
    """As :func:`paper_table` for the trajectory errors: ATE, RTE over 60 s and (driving) RTE
    over 100 m, in metres (see :mod:`pidio_jax.metrics`); "" when the results have none."""
    keys = trajectory_metrics(runs)
    return _table(runs, keys, title) if keys else ""


def best_val_loss(run_dir: str) -> float | None:
    """The lowest validation loss in ``run_dir``'s metrics.jsonl (None without epochs)."""
    from pidio_jax import workdir as wd

    vals = [r["val_loss"] for r in wd.read_metrics(os.path.join(run_dir, wd.METRICS_FILE))
            if r.get("split") == "epoch" and "val_loss" in r]
    return min(vals) if vals else None


def planted_errors(cal: Mapping, sensor: str) -> dict:
    """:func:`pidio_jax.calibration.calibration_errors` of a learned calibration (a
    results.json's ``calibration``, with a ``planted`` device) of ``sensor`` ("gyro" or "acc")
    against the planted device, and the bias errors relative to the device's bias size:
    ``"bias_dev"`` (against the device's bias) and ``"bias_data"`` (against the data's shared
    bias, device + mean turn-on bias; None where results.json has none)."""
    p = cal["planted"]
    t = np.linalg.inv(np.asarray(p["calibration"][f"{sensor}_matrix"], np.float64))
    e = calibration.calibration_errors(cal["learned"][f"{sensor}_matrix"], t)
    b = np.asarray(cal["learned"][f"{sensor}_bias"], np.float64)
    b_dev = np.asarray(p["calibration"][f"{sensor}_bias"], np.float64)
    size = max(float(np.linalg.norm(b_dev)), 1e-300)
    data = p.get("data_bias", {}).get(f"{sensor}_bias")
    e["bias_dev"] = float(np.linalg.norm(b - b_dev)) / size
    e["bias_data"] = None if data is None else float(np.linalg.norm(b - data)) / size
    return e


def calibration_table(runs: Mapping, run_dirs: Mapping, title: str) -> str:
    """The learned calibrations of the end-to-end runs against the planted device, a row per
    (model, seed): for gyro and accelerometer ``||M T - I||_F`` (the device's own ``||T - I||``
    in the header), the largest scale error and misalignment, the bias error relative to the
    device's bias against the data's shared bias and against the device's
    (:func:`planted_errors`); then the run's best validation loss. "" when no run holds a
    planted device. Computed from results.json (``calibration``) and metrics.jsonl."""
    rows, dev_err = [], None
    for m in _modes(runs):
        for seed, (res, run_dir) in enumerate(zip(runs[m], run_dirs[m], strict=True)):
            cal = res.get("calibration") or {}
            if not cal.get("planted"):
                continue
            row = [_name(m), str(seed)]
            dev_err = cal["planted"]["device_matrix_minus_I_fro"]
            for s in ("gyro", "acc"):
                e = planted_errors(cal, s)
                row += [f"{e['fro']:.2g}", f"{100 * e['scale']:.2g}",
                        f"{e['misalignment_deg']:.2g}",
                        "n/a" if e["bias_data"] is None else f"{e['bias_data']:.2g}",
                        f"{e['bias_dev']:.2g}"]
            best = best_val_loss(run_dir)
            rows.append(row + ["n/a" if best is None else f"{best:.4g}"])
    if not rows:
        return ""
    header = ["model", "seed"]
    for s in ("gyro", "acc"):
        header += [f"{s} ‖MT−I‖ (device {dev_err[s]:.2g})", f"{s} scale (%)",
                   f"{s} misalign. (°)", f"{s} ‖b−b_data‖/‖b‖", f"{s} ‖b−b_dev‖/‖b‖"]
    return evaluation_io.markdown_table(header + ["best val loss"], rows, title=title)


# ------------------------------------------------------------------------- reading runs


def load_runs(workdir: str, modes: Sequence[str], seeds: int) -> tuple[dict, dict]:
    """Reads ``results.json`` of every ``<workdir>/<mode>_seed<k>``.

    Returns:
      (runs {mode: [results per seed]}, run_dirs {mode: [run dir per seed]}).

    Raises:
      UserError: naming the first run dir (or its results.json) that is missing.
    """
    runs, run_dirs = {}, {}
    for mode in modes:
        for seed in range(seeds):
            run_dir = os.path.join(workdir, run_dir_name(mode, seed))
            path = os.path.join(run_dir, "results.json")
            if not os.path.isdir(run_dir):
                raise UserError(f"run dir {run_dir} is missing (model {mode}, seed {seed}); "
                                "train it first (without --figures_only)")
            if not os.path.isfile(path):
                raise UserError(f"{path} is missing: run dir {run_dir} was not evaluated "
                                f"(python -m experiments.evaluate --workdir={run_dir})")
            try:
                with open(path, encoding="utf-8") as f:
                    res = json.load(f)
            except json.JSONDecodeError as e:
                raise UserError(f"{path}: not valid JSON ({e})") from None
            except UnicodeDecodeError as e:
                raise UserError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") \
                    from None
            res = validate_results(res, path)
            runs.setdefault(mode, []).append(res)
            run_dirs.setdefault(mode, []).append(run_dir)
    return runs, run_dirs


def validate_results(res, path: str) -> dict:
    """Checks a run's results.json (``{"sequences": {seq: {metric: number or null}},
    "average": {...}}``) and returns it with the average recomputed from the per-sequence rows
    (the mean of each metric's finite values), so a table's average row cannot contradict its
    rows.

    Raises:
      UserError: ``<path>: <field>: ...`` for the first malformed entry.
    """
    if not isinstance(res, dict):
        raise UserError(f"{path}: expected a JSON object, got {type(res).__name__}")
    for key in ("sequences", "average"):
        if not isinstance(res.get(key), dict):
            raise UserError(f"{path}: {key}: expected an object of metrics, got "
                            f"{type(res.get(key)).__name__ if key in res else 'nothing'}")
    for seq, metrics in res["sequences"].items():
        if not isinstance(metrics, dict):
            raise UserError(f"{path}: sequences/{seq}: expected an object of metrics, got "
                            f"{type(metrics).__name__}")
        for k, v in metrics.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise UserError(f"{path}: sequences/{seq}/{k}: expected a number or null, got "
                                f"{v!r}")
    names = list(dict.fromkeys(k for m in res["sequences"].values() for k in m))
    average = {}
    for k in names:
        vals = [m[k] for m in res["sequences"].values()
                if m.get(k) is not None and np.isfinite(m[k])]
        average[k] = float(np.mean(vals)) if vals else None
    return {**res, "average": average}


def load_trajectory(run_dir: str, seq: str, kind: str) -> np.ndarray | None:
    """(N, 4, 4) poses of ``<run_dir>/trajectories/<seq>_<kind>`` (kind "pred" or "gt"): the TUM
    file (world frame) if there is one, else the KITTI file (first frame at the identity, from
    evaluations before TUM files existed), else None (also for a file of non-finite poses, which
    a diverged prediction writes)."""
    base = os.path.join(run_dir, "trajectories", f"{seq.replace('/', '_')}_{kind}")
    if os.path.isfile(base + ".tum"):
        try:
            return evaluation_io.read_tum(base + ".tum")[1]
        except DataFormatError as e:  # a diverged prediction's NaN poses: not drawn
            logging.warning("%s: %s; not drawn", base + ".tum", e)
            return None
    if os.path.isfile(base + ".txt"):
        try:
            return evaluation_io.read_kitti_poses(base + ".txt")
        except ValueError as e:  # a torn or edited file: named, not drawn
            raise UserError(str(e)) from None
    return None


# ------------------------------------------------------------------------------ figures


def plot_sequence_trajectories(
    path_png: str, seq: str, preds: Mapping[str, Sequence[np.ndarray | None]], gt: np.ndarray,
    *, title: str = "", axes: tuple[int, int] = (0, 1),
):
    """One sequence: every model's predicted trajectories over the ground truth, top view.

    Args:
      path_png: output PNG.
      seq: sequence name (the default title).
      preds: {mode: [(N, 4, 4) poses per seed, or None for a missing file]}; seed 0 is drawn
        bold, the other seeds faint; each model in its colour and line style
        (:data:`COLORS`, :data:`LINESTYLES`).
      gt: (M, 4, 4) ground-truth poses (m).
      title: figure title (default ``seq``).
      axes: the two translation components drawn, the world x-y (horizontal) plane by default.

    Returns:
      the ``matplotlib.figure.Figure`` (already saved).
    """
    i, j = axes
    fig = evaluation_io.new_figure((7, 6))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(gt[:, i, 3], gt[:, j, 3], "k-", lw=2.0, label="ground truth", zorder=3)
    ax.plot(gt[:1, i, 3], gt[:1, j, 3], "ko", ms=5, zorder=4)
    for mode in _modes(preds):
        color = COLORS.get(mode)
        for seed, poses in enumerate(preds[mode]):
            if poses is None:
                continue
            ax.plot(poses[:, i, 3], poses[:, j, 3], color=color,
                    linestyle=LINESTYLES.get(mode, "-"), zorder=ZORDER.get(mode, 2.0),
                    lw=1.6 if seed == 0 else 0.8, alpha=1.0 if seed == 0 else 0.3,
                    label=_name(mode) if seed == 0 else None)
    ax.set_xlabel(f"{'xyz'[i]} (m)")
    ax.set_ylabel(f"{'xyz'[j]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    n_seeds = max((len(v) for v in preds.values()), default=0)
    ax.set_title((title or seq) + (f" (seed 0 bold, seeds 1-{n_seeds - 1} faint)"
                                   if n_seeds > 1 else ""), fontsize=9)
    fig.tight_layout()
    evaluation_io.save_figure(fig, path_png)
    return fig


def plot_average_bars(path_png: str, runs: Mapping, metric: str, *, title: str = ""):
    """A bar per model: the mean over seeds of ``average[metric]``, ±1 std (ddof 1) error bars
    (none with one seed), and each seed's value as a dot; a model without a finite value gets
    "n/a" instead of a bar.

    Args:
      path_png: output PNG.
      runs: {mode: [results dict per seed]}.
      metric: a key of the results' "average" (e.g. "t_rel").
      title: figure title.

    Returns:
      the ``matplotlib.figure.Figure`` (already saved).
    """
    modes = _modes(runs)
    fig = evaluation_io.new_figure((6, 4))
    ax = fig.add_subplot(1, 1, 1)
    for x, mode in enumerate(modes):
        vals = np.asarray([r["average"].get(metric) for r in runs[mode]], dtype=float)
        vals = vals[np.isfinite(vals)]
        if not len(vals):
            ax.text(x, 0, "n/a", ha="center", va="bottom")
            continue
        std = vals.std(ddof=1) if len(vals) > 1 else 0.0
        ax.bar(x, vals.mean(), width=0.6, color=COLORS.get(mode, "tab:gray"), alpha=0.6,
               yerr=std if len(vals) > 1 else None, capsize=6, edgecolor="k")
        jitter = np.linspace(-0.12, 0.12, len(vals)) if len(vals) > 1 else np.zeros(1)
        ax.plot(x + jitter, vals, "ko", ms=4, zorder=3)  # each seed, spread to stay visible
    ax.set_xticks(range(len(modes)), [_name(m) for m in modes])
    ax.set_ylabel(evaluation.METRIC_LABELS.get(metric, metric))
    ax.grid(True, axis="y", alpha=0.3)
    n = max((len(v) for v in runs.values()), default=0)
    spread = "1 seed" if n == 1 else f"{n} seeds, bars ±1 std"
    ax.set_title((title + ": " if title else "")
                 + f"average over test sequences, {spread} (lower is better)", fontsize=9)
    fig.tight_layout()
    evaluation_io.save_figure(fig, path_png)
    return fig


def write_figures(out_dir: str, runs: Mapping, run_dirs: Mapping, *, title: str = "") -> list:
    """Writes ``<out_dir>/trajectories_<seq>.png`` per test sequence and
    ``<out_dir>/average_<metric>.png`` (the main metric, the first of :func:`paper_metrics`).

    Args:
      out_dir: output folder (created).
      runs: {mode: [results per seed]} (the sequences are those of the first run).
      run_dirs: {mode: [run dir per seed]}, where the trajectory files are read.
      title: prefix of the figure titles (domain, variant).

    Returns:
      the paths written. A sequence whose ground truth no run holds is skipped.
    """
    os.makedirs(out_dir, exist_ok=True)
    files = []
    first = next(iter(runs.values()))[0]
    for seq in first["sequences"]:
        preds = {m: [load_trajectory(d, seq, "pred") for d in run_dirs[m]] for m in _modes(runs)}
        gt = next((g for m in _modes(runs) for d in run_dirs[m]
                   if (g := load_trajectory(d, seq, "gt")) is not None), None)
        if gt is None:
            continue
        path = os.path.join(out_dir, f"trajectories_{seq.replace('/', '_')}.png")
        plot_sequence_trajectories(path, seq, preds, gt,
                                   title=f"{title}: {seq}" if title else seq)
        files.append(path)
    keys = paper_metrics(runs)
    if keys:
        path = os.path.join(out_dir, f"average_{keys[0]}.png")
        plot_average_bars(path, runs, keys[0], title=title)
        files.append(path)
    return files
