"""The filter study: chained network vs filter vs IMU alone vs standing still, per synthetic
domain (and on a folder of recordings), seed and model variant.

    python -m experiments.filter_study [--domains=driving,handheld,aggressive] [--seeds=3] \\
        [--variants=fixed,head_geodesic,head_nll] [--protocol=quick|tiny] \\
        [--workdir=runs/filter_study] [--results=results/filter_study]
    python -m experiments.filter_study --domains=recordings [--recordings_folder=DIR]
    python -m experiments.tables            # writes docs/filter.md's tables from the summaries

Each run trains a PI-Net (accurate features) on the domain's ``accurate,quick`` config
(``--protocol=quick``: the medium synthetic size, 3 epochs of a 1024-window subset, about a
minute or two on 2 CPU cores; ``tiny``: the small size, hidden 16, 2 epochs of 64 windows, for
smoke runs only) with ``seed=k`` and the ``filter`` block's preset of the domain (its own sensor
model), then evaluates it (``results.json``, with the steps' calibration) and runs
:func:`pidio_jax.predictor.evaluate_filter` on every test sequence. The variants:

- ``fixed``: no covariance head, the geodesic loss; the filter uses the fixed Σ of the
  validation residuals;
- ``head_geodesic``: the covariance head (``model.uncertainty=diagonal``) trained with the
  geodesic loss (the head learns nothing: its log σ stays at its initialisation);
- ``head_nll``: the head trained with the Gaussian NLL after one epoch of the geodesic loss
  (``nll_warmup_epochs=1``).

A run's workdir is ``<workdir>/<domain>/<variant>_seed<k>`` (training resumes there), its
summary ``<results>/<domain>/<variant>_seed<k>/summary.json``, written atomically when the run
is done: a rerun skips every run whose summary exists (idempotent; delete a summary to redo
it). The summary holds the average over the test sequences of each trajectory's ATE, RTE 60 s
(and RTE 100 m on driving) and NEES (:data:`pidio_jax.predictor.FILTER_METRICS_NOTE`), the
steps' mean NEES under the Σ the filter used (``step_nees``), the per-sequence rows, the
config overrides and the wall time.

The domain ``recordings`` (not in the default ``--domains``) runs the same variants through the
recordings source (``experiments/configs/recordings.py:accurate,quick``, ``filter.preset=
handheld``) on a folder that :func:`write_recording_folder` writes first (once: its marker
``<folder>.json`` says it is complete; default folder ``<workdir>/recordings/folder``):
:data:`RECORDING_COUNT` handheld recordings of :data:`RECORDING_S` s at 100 Hz
(``simulate_sequence("handheld", ..., seed=RECORDING_SEED + k)``, truth at the IMU instants),
the formats of :data:`RECORDING_FORMATS` in turn (ROS 1 bag, ROS 2 sqlite3 and mcap bags,
CSV + TUM, EuRoC folder); the last :data:`RECORDING_TEST` by name test
(``data.splits.test``), the others train, the last 10 % of each validating.
"""

from __future__ import annotations

import importlib
import os
import shutil
import time

from absl import app, flags

from experiments import cli
from pidio_jax import fileio

FLAGS = flags.FLAGS
#: The synthetic domains of the study (``experiments/configs/synthetic_<domain>.py``).
DOMAINS = ("driving", "handheld", "aggressive")
#: The model variants: config overrides of each.
VARIANTS = {
    "fixed": {"model.uncertainty": "none", "loss": "geodesic"},
    "head_geodesic": {"model.uncertainty": "diagonal", "loss": "geodesic"},
    "head_nll": {"model.uncertainty": "diagonal", "loss": "nll", "nll_warmup_epochs": 1},
}
#: The training protocols: overrides of the ``accurate,quick`` config.
PROTOCOLS = {
    "quick": {},
    "tiny": {"data.size": "small", "model.hidden": 16, "model.fc_features": (16,),
             "batch_size": 16, "max_train_windows": 64, "max_val_windows": 16,
             "num_epochs": 2, "log_every_steps": 2},
}
SUMMARY_FILE = "summary.json"

#: The domain of the recordings folder (:func:`write_recording_folder`), beside :data:`DOMAINS`.
RECORDINGS = "recordings"
#: Every domain the command runs.
ALL_DOMAINS = (*DOMAINS, RECORDINGS)
#: The folder's formats, in turn (``pidio_jax.data.rosbag.STORAGES``, then CSV + TUM, EuRoC).
RECORDING_FORMATS = ("ros1", "sqlite3", "mcap", "csv_tum", "euroc")
#: Number of recordings, each one's length (s) and IMU rate (Hz).
RECORDING_COUNT, RECORDING_S, RECORDING_RATE_HZ = 12, 120.0, 100
#: Recording k is ``simulate_sequence("handheld", ...)`` of seed ``RECORDING_SEED + k``.
RECORDING_SEED = 100
#: The last this many recordings (by name) are the test split.
RECORDING_TEST = 2
#: Start of the written clocks, ns (1000 s).
RECORDING_T0_NS = 1_000_000_000_000

def _define_flags() -> None:
    """The command's flags (defined when it runs, so that importing this module, as
    ``experiments.tables`` does, defines none)."""
    flags.DEFINE_list("domains", list(DOMAINS), f"Domains, of {ALL_DOMAINS} (the synthetic "
                      f"ones by default; {RECORDINGS!r}: the recordings folder).")
    flags.DEFINE_integer("seeds", 3, "Seeds 0 .. seeds - 1.")
    flags.DEFINE_list("variants", list(VARIANTS), f"Model variants, of {tuple(VARIANTS)}.")
    flags.DEFINE_enum("protocol", "quick", list(PROTOCOLS), "Training protocol (module docstring).")
    flags.DEFINE_string("workdir", os.path.join("runs", "filter_study"),
                        "Where the runs' workdirs live (<workdir>/<domain>/<variant>_seed<k>).")
    flags.DEFINE_string("results", os.path.join("results", "filter_study"),
                        "Where the summaries go "
                        "(<results>/<domain>/<variant>_seed<k>/summary.json).")
    flags.DEFINE_string("recordings_folder", "",
                        "The recordings folder of the domain 'recordings' (written first when "
                        "its marker <folder>.json is missing); default <workdir>/recordings/"
                        "folder.")


def run_name(variant: str, seed: int) -> str:
    return f"{variant}_seed{seed}"


def summary_path(results: str, domain: str, variant: str, seed: int) -> str:
    return os.path.join(results, domain, run_name(variant, seed), SUMMARY_FILE)


def overrides(domain: str, variant: str, seed: int, protocol: str) -> dict:
    """The config overrides of one run (on ``synthetic_<domain>``'s ``accurate,quick``)."""
    return {**PROTOCOLS[protocol], **VARIANTS[variant], "seed": seed, "filter.preset": domain}


def make_config(domain: str, variant: str, seed: int, protocol: str):
    from experiments.configs import common

    mod = importlib.import_module(f"experiments.configs.synthetic_{domain}")
    return common.override(mod.get_config("accurate,quick"),
                           overrides(domain, variant, seed, protocol))


def recording_names(count: int = RECORDING_COUNT) -> list[tuple[str, str]]:
    """[(name, format)] of the folder's recordings, sorted by name: ``rec<k>_<format>``, the
    formats of :data:`RECORDING_FORMATS` in turn."""
    return [(f"rec{k:02d}_{RECORDING_FORMATS[k % len(RECORDING_FORMATS)]}",
             RECORDING_FORMATS[k % len(RECORDING_FORMATS)]) for k in range(count)]


def recording_splits(count: int = RECORDING_COUNT) -> dict[str, tuple[str, ...]]:
    """{"train": names, "test": names} of the folder: the last :data:`RECORDING_TEST` test."""
    names = [n for n, _ in recording_names(count)]
    return {"train": tuple(names[:-RECORDING_TEST]), "test": tuple(names[-RECORDING_TEST:])}


def _recording_path(folder: str, name: str, fmt: str) -> str:
    """The path of a recording as :func:`write_recording_folder` writes it."""
    base = os.path.join(folder, name)
    return {"ros1": f"{base}.bag", "csv_tum": f"{base}.csv"}.get(fmt, base)


def write_euroc_folder(seq_dir: str, t_ns, gyro, acc, pos, quat_xyzw) -> str:
    """Writes ``<seq_dir>/mav0/imu0/data.csv`` and ``mav0/state_groundtruth_estimate0/
    data.csv`` as EuRoC (ASL) folders hold them (``repr`` of the float64 values, read back
    bitwise; truth velocity and biases zero), the truth at the IMU stamps ``t_ns``; returns
    ``seq_dir``."""
    import numpy as np

    mav0 = os.path.join(seq_dir, "mav0")
    imu_dir = os.path.join(mav0, "imu0")
    gt_dir = os.path.join(mav0, "state_groundtruth_estimate0")
    os.makedirs(imu_dir)
    os.makedirs(gt_dir)
    t_ns = np.asarray(t_ns, np.int64)
    with open(os.path.join(imu_dir, "data.csv"), "w", newline="") as f:
        f.write("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\r\n")
        for t, g, a in zip(t_ns, np.asarray(gyro, np.float64), np.asarray(acc, np.float64),
                           strict=True):
            f.write(f"{int(t)}," + ",".join(repr(float(x)) for x in (*g, *a)) + "\r\n")
    with open(os.path.join(gt_dir, "data.csv"), "w", newline="") as f:
        f.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
                "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
                "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n")
        for t, p, q in zip(t_ns, np.asarray(pos, np.float64), np.asarray(quat_xyzw, np.float64),
                           strict=True):
            vals = (*p, q[3], q[0], q[1], q[2], *[0.0] * 9)
            f.write(f"{int(t)}," + ",".join(repr(float(x)) for x in vals) + "\n")
    return seq_dir


def _write_recording(path: str, fmt: str, seq) -> None:
    import jax
    import numpy as np

    from pidio_jax import lie
    from pidio_jax.data import rosbag, tum

    t_ns = RECORDING_T0_NS + np.round(np.asarray(seq.t, np.float64) * 1e9).astype(np.int64)
    with jax.enable_x64(True):
        quat = np.asarray(lie.matrix_to_quat_xyzw(np.asarray(seq.rot, np.float64)), np.float64)
    gyro, acc = np.asarray(seq.gyro, np.float64), np.asarray(seq.acc, np.float64)
    pos = np.asarray(seq.pos, np.float64)
    if fmt in rosbag.STORAGES:
        rosbag.write_bag(path, [
            rosbag.Stream("/imu", rosbag.IMU_TYPE, t_ns, np.column_stack([gyro, acc])),
            rosbag.Stream("/truth", "geometry_msgs/msg/PoseStamped", t_ns,
                          np.column_stack([pos, quat]))], storage=fmt)
    elif fmt == "csv_tum":
        t = t_ns / 1e9
        tum.write_csv_tum(path, t, gyro, acc, t, pos, quat)
    else:
        assert fmt == "euroc", fmt
        write_euroc_folder(path, t_ns, gyro, acc, pos, quat)


def write_recording_folder(folder: str, *, count: int = RECORDING_COUNT,
                           duration_s: float = RECORDING_S) -> dict:
    """Writes the recordings folder of the domain ``recordings`` (the module docstring), once.

    The marker ``<folder>.json`` (beside the folder, not in it: every entry of a recordings
    folder must be a recording) is written last and lists the recordings; when it is there and
    describes the same folder nothing is written. Without it, recordings of the folder's own
    names left by an interrupted write are removed and written again; any other entry in the
    folder is an error.

    Returns:
      the marker's content: ``count``, ``duration_s``, ``rate_hz``, ``splits`` and
      ``recordings`` ({name: {"format", "path" (relative to the folder), "seed",
      "samples"}}), with ``written`` True when this call wrote the folder.
    """
    from pidio_jax.data import synthetic
    from pidio_jax.errors import UserError

    marker = f"{os.path.normpath(folder)}.json"
    spec = {"count": count, "duration_s": float(duration_s), "rate_hz": RECORDING_RATE_HZ,
            "domain": "handheld", "seed0": RECORDING_SEED, "formats": list(RECORDING_FORMATS),
            "splits": {k: list(v) for k, v in recording_splits(count).items()}}
    if os.path.isfile(marker):
        done = fileio.read_json(marker)
        if {k: done.get(k) for k in spec} != fileio.jsonable(spec):
            raise UserError(f"{marker}: describes another recordings folder than the one asked "
                            f"for ({count} of {duration_s:g} s); delete {folder} and the marker "
                            "to write it again")
        return {**done, "written": False}
    names = recording_names(count)
    os.makedirs(folder, exist_ok=True)
    ours = {n for n, _ in names}
    for entry in sorted(os.listdir(folder)):
        stem = entry.split(".", 1)[0]
        if stem not in ours:
            raise UserError(f"{os.path.join(folder, entry)}: not a recording of the study's "
                            f"folder; write the folder where nothing else is")
        path = os.path.join(folder, entry)
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
    recordings = {}
    for k, (name, fmt) in enumerate(names):
        seq = synthetic.simulate_sequence("handheld", duration_s, rate_hz=RECORDING_RATE_HZ,
                                          seed=RECORDING_SEED + k)
        path = _recording_path(folder, name, fmt)
        _write_recording(path, fmt, seq)
        recordings[name] = {"format": fmt, "path": os.path.relpath(path, folder),
                            "seed": RECORDING_SEED + k, "samples": int(len(seq.t))}
    done = {**spec, "recordings": recordings}
    fileio.write_json(marker, done)
    return {**fileio.read_json(marker), "written": True}


def recordings_overrides(variant: str, seed: int, protocol: str, root: str) -> dict:
    """The config overrides of one run of the domain ``recordings`` (on
    ``recordings.py``'s ``accurate,quick``): the protocol's (not its synthetic data size),
    the folder and its splits, the handheld filter preset, the variant's, the seed."""
    proto = {k: v for k, v in PROTOCOLS[protocol].items() if k != "data.size"}
    splits = recording_splits()
    return {**proto, "data.root": os.path.abspath(root), "data.splits.train": splits["train"],
            "data.splits.test": splits["test"], **VARIANTS[variant], "seed": seed,
            "filter.preset": "handheld"}


def make_recordings_config(variant: str, seed: int, protocol: str, root: str):
    from experiments.configs import common, recordings

    return common.override(recordings.get_config("accurate,quick"),
                           recordings_overrides(variant, seed, protocol, root))


def run_one(domain: str, variant: str, seed: int, protocol: str, workdir: str,
            root: str | None = None) -> dict:
    """Trains (or resumes) and evaluates one run; returns its summary (``root``: the
    recordings folder of the domain ``recordings``)."""
    from pidio_jax import evaluation, schema, training
    from pidio_jax.predictor import evaluate_filter

    if domain == RECORDINGS:
        config = make_recordings_config(variant, seed, protocol, root)
        over = recordings_overrides(variant, seed, protocol, root)
    else:
        config = make_config(domain, variant, seed, protocol)
        over = overrides(domain, variant, seed, protocol)
        schema.validate(config)  # (a recordings config validates once its rate is measured)
    t0 = time.time()
    training.train_and_evaluate(config, workdir)
    results = evaluation.evaluate(workdir)
    filt = evaluate_filter(workdir)
    unc = results.get("uncertainty") or {}
    return {
        "domain": domain, "variant": variant, "seed": seed, "protocol": protocol,
        "overrides": over, "workdir": workdir,
        "step": filt["step"], "sigma_source": filt["sigma_source"], "init": filt["init"],
        "average": filt["average"], "sequences": filt["sequences"],
        "step_nees": unc.get("nees"), "elapsed_s": round(time.time() - t0, 1),
    }


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    from pidio_jax.errors import UserError

    for name, given, known in (("domains", FLAGS.domains, ALL_DOMAINS),
                               ("variants", FLAGS.variants, tuple(VARIANTS))):
        bad = sorted(set(given) - set(known))
        if bad:
            raise UserError(f"--{name}: unknown {bad}; expected some of {known}")
    if FLAGS.seeds < 1:
        raise UserError(f"--seeds={FLAGS.seeds}: want at least 1")
    done = skipped = 0
    for domain in FLAGS.domains:
        root = None
        if domain == RECORDINGS:
            root = FLAGS.recordings_folder or os.path.join(FLAGS.workdir, RECORDINGS, "folder")
            t0 = time.time()
            folder = write_recording_folder(root)
            how = (f"written in {time.time() - t0:.0f} s" if folder["written"] else
                   "already written")
            print(f"{RECORDINGS}: {folder['count']} recordings of {folder['duration_s']:g} s in "
                  f"{root} ({how})", flush=True)
        for seed in range(FLAGS.seeds):
            for variant in FLAGS.variants:
                path = summary_path(FLAGS.results, domain, variant, seed)
                if os.path.isfile(path):
                    skipped += 1
                    print(f"{domain} {run_name(variant, seed)}: done ({path}), skipped")
                    continue
                wdir = os.path.join(FLAGS.workdir, domain, run_name(variant, seed))
                summary = run_one(domain, variant, seed, FLAGS.protocol, wdir, root)
                os.makedirs(os.path.dirname(path), exist_ok=True)
                fileio.write_json(path, summary)
                done += 1
                avg = summary["average"]
                print(f"{domain} {run_name(variant, seed)}: ATE filter "
                      f"{avg['filter']['ate']:.3f} m, network "
                      f"{avg['network (chained)']['ate']:.3f} m, IMU alone "
                      f"{avg['IMU alone']['ate']:.3f} m, standing still "
                      f"{avg['standing still']['ate']:.3f} m ({summary['elapsed_s']:.0f} s) "
                      f"-> {path}", flush=True)
    print(f"{done} runs done, {skipped} skipped (summaries under {FLAGS.results})")


if __name__ == "__main__":
    _define_flags()
    cli.run(main, config_flag=None)
