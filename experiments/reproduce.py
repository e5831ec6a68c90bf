"""Trains and evaluates the three models (IO-Net raw, PI-Net Forster, PI-Net accurate) on one
domain and writes the paper-style table (Tables I/II) to DIR/results.md.

    python -m experiments.reproduce --domain=synthetic_driving --workdir=runs/repro \
        [--seeds=3] [--quick | --variant=main] [--config.num_epochs=20 ...]

Domains: synthetic_driving, synthetic_handheld (no downloads), kitti, oxiod (the paper's real
datasets) and euroc (EuRoC MAV, beyond the paper; 200 Hz, chunk 20 / window 400); the real ones
read their root from KITTI_RAW_ROOT / OXIOD_ROOT / EUROC_ROOT or ``--config.data.root=/path``:

    EUROC_ROOT=/data/euroc python -m experiments.reproduce --domain=euroc --workdir=runs/euroc

``--models`` picks the models (default the paper's three, ``raw,forster,accurate``; also
``forster_e2e`` and ``accurate_e2e``, the end-to-end PI-Nets with the PI features and a learned
IMU calibration inside the model, ``model.pi_layer``). Each (model, seed) trains in
DIR/<model>_seed<k> (reruns resume interrupted runs and leave
finished ones as they are). ``--config.<field>=value`` overrides a field of every model's
config, as in ``experiments.train``. With several seeds the tables show mean ± std over seeds.

DIR/results.md holds the paper table, then a second table of the trajectory errors (ATE, RTE,
in m); DIR/figures/ one PNG per test sequence with every model's trajectories over the ground
truth and a bar chart of the main average metric per model (``experiments.reporting``).
``--figures_only`` rebuilds DIR/results.md and DIR/figures/ from the run dirs' results.json
and trajectory files, without training or evaluating (the same --domain, --seeds, --variant,
--models).
"""

import json
import os
import time

from absl import app, flags, logging

from experiments import cli, reporting
from experiments.configs import common
from experiments.reporting import MODELS
from pidio_jax import (
    calibration,
    data,
    evaluation,
    evaluation_io,
    fileio,
    schema,
    training,
)
from pidio_jax import workdir as wd
from pidio_jax.errors import UserError

FLAGS = flags.FLAGS
flags.DEFINE_enum("domain", None, list(common.DOMAINS),
                  "Domain (config file experiments/configs/<domain>.py).")
flags.DEFINE_string("workdir", None, "Output folder.")
flags.DEFINE_integer("seeds", 1, "Number of seeds per model.")
flags.DEFINE_bool("quick", False, "Use the quick variant of the configs.")
flags.DEFINE_enum("variant", "", ["", *common.VARIANTS],
                  "Config variant; --quick sets 'quick'; 'paper': the paper's protocol with "
                  "early stopping; empty: the config defaults (100 epochs, no early stopping).")
flags.DEFINE_list("models", list(reporting.PAPER_MODELS),
                  "Models to train: " + ", ".join(f"{m} ({n})" for m, n in MODELS) + ".")
flags.DEFINE_bool("figures_only", False,
                  "Only rebuild DIR/results.md and DIR/figures/ from the existing run dirs' "
                  "results.json and trajectories (no training, no evaluation).")
flags.DEFINE_bool("accept_changed_data", False, "Resume and evaluate the run dirs although "
                  "their data differs from what they trained on (data_manifest.json).")
flags.mark_flags_as_required(["domain", "workdir"])


def _machine() -> str:
    import jax

    return (f"{cli.cpu_name()}, {os.cpu_count()} cores visible, jax {jax.__version__} "
            f"({jax.default_backend()})")


def _report(runs: dict, run_dirs: dict, title: str, footer: str, variant: str) -> str:
    """Writes DIR/results.md (paper table, footer, ATE/RTE table) and DIR/figures/; returns the
    markdown."""
    text = reporting.paper_table(runs, title) + footer
    traj = reporting.trajectory_table(runs, f"{title}: trajectory errors")
    if traj:
        text += "\n" + traj
    cal = reporting.calibration_table(runs, run_dirs, f"{title}: learned calibration")
    if cal:
        text += "\n" + cal
    with open(os.path.join(FLAGS.workdir, "results.md"), "w") as f:
        f.write(text)
    files = reporting.write_figures(os.path.join(FLAGS.workdir, "figures"), runs, run_dirs,
                                    title=f"{FLAGS.domain} ({variant or 'default'})")
    logging.info("wrote %s", ", ".join(files))
    return text


def _check_run_configs(run_dirs: dict, variant: str) -> None:
    """Refuses a --domain / --variant that disagrees with the run dirs' config.json."""
    for dirs in run_dirs.values():
        for d in dirs:
            path = os.path.join(d, "config.json")
            if not os.path.isfile(path):
                continue
            try:
                with open(path, encoding="utf-8") as f:
                    cfg = json.load(f)
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise UserError(f"{path}: cannot read ({e})") from None
            data = cfg.get("data") if isinstance(cfg, dict) else None
            domain = data.get("source") if isinstance(data, dict) else None
            if isinstance(domain, str) and domain.startswith("synthetic_") \
                    and FLAGS.domain.startswith("synthetic_") and domain != FLAGS.domain:
                raise UserError(f"{path}: domain {domain!r} disagrees with "
                                f"--domain={FLAGS.domain}")
            recorded = cfg.get("variant") if isinstance(cfg, dict) else None
            if isinstance(recorded, str) and variant and recorded != variant:
                raise UserError(f"{path}: variant {recorded!r} disagrees with "
                                f"--variant={variant}")


def _old_footer(summary: str) -> str:
    """The footer (seeds, wall and training times, machine) of the run that trained the
    models, rebuilt from DIR/results.json; "" when it is absent or malformed."""
    if not os.path.isfile(summary):
        return ""
    try:
        with open(summary, encoding="utf-8") as f:
            old = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{summary}: cannot read ({e})") from None
    if not isinstance(old, dict):
        raise UserError(f"{summary}: expected a JSON object")
    for key in ("seconds", "train_seconds", "epochs"):
        val = old.get(key, {})
        if not isinstance(val, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in val.values()):
            raise UserError(f"{summary}: {key}: expected an object of numbers")
    parts = []
    if isinstance(old.get("seeds"), int):
        parts.append(f"Seeds {list(range(old['seeds']))} (parameter init, shuffling, dropout)")
    if old.get("seconds"):
        parts.append("wall time of the training run " + ", ".join(
            f"{k} {v:.0f} s" for k, v in old["seconds"].items()))
    if old.get("train_seconds"):
        ep = old.get("epochs", {})
        parts.append("training time summed over all invocations (epochs): " + ", ".join(
            f"{k} {v:.0f} s ({ep.get(k, '?')})" for k, v in old["train_seconds"].items()))
    if isinstance(old.get("machine"), str):
        parts.append(f"machine: {old['machine']}")
    return "\n" + "; ".join(parts) + ".\n" if parts else ""


def _figures_only(title: str, variant: str) -> None:
    runs, run_dirs = reporting.load_runs(FLAGS.workdir, FLAGS.models, FLAGS.seeds)
    _check_run_configs(run_dirs, variant)
    footer = _old_footer(os.path.join(FLAGS.workdir, "results.json"))
    footer = (footer or "\n") + "Tables and figures rebuilt by --figures_only.\n"
    print(_report(runs, run_dirs, title, footer, variant))


def _result_line(res: dict) -> str:
    return ", ".join(f"{evaluation.METRIC_LABELS.get(k, k)} {evaluation_io.format_stat(v)}"
                     for k, v in res["average"].items())


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    variant = "quick" if FLAGS.quick else FLAGS.variant
    unknown = [m for m in FLAGS.models if m not in dict(MODELS)]
    if unknown:
        raise app.UsageError(f"--models: unknown {unknown}; known: {[m for m, _ in MODELS]}")
    overrides = cli.present_overrides()
    title = (f"{FLAGS.domain}: {FLAGS.seeds} seed(s), variant {variant or 'default'}"
             + (f", overrides {overrides}" if overrides else ""))
    if FLAGS.figures_only:
        _figures_only(title, variant)
        return
    configs = {(m, seed): reporting.config_for(FLAGS.domain, m, variant, seed, overrides)
               for m in FLAGS.models for seed in range(FLAGS.seeds)}
    for (mode, seed), cfg in configs.items():  # every model's config and saved config.json,
        data.resolve(cfg.data)  # before the first one trains (a measured rate first, as train)
        schema.validate(cfg)
        run_dir = os.path.join(FLAGS.workdir, reporting.run_dir_name(mode, seed))
        if os.path.isdir(run_dir):
            wd.check_saved_config(run_dir)
    os.makedirs(FLAGS.workdir, exist_ok=True)
    runs, run_dirs, timing = {}, {}, {}
    t_start = time.time()
    train_s, n_epochs = {}, {}  # summed over the invocations that trained each model
    for mode in FLAGS.models:
        for seed in range(FLAGS.seeds):
            run_dir = os.path.join(FLAGS.workdir, reporting.run_dir_name(mode, seed))
            t0 = time.time()
            cfg = configs[mode, seed]
            logging.info("%s seed %d: training (up to %d epochs) in %s",
                         reporting.MODEL_NAMES[mode], seed, cfg.num_epochs, run_dir)
            training.train_and_evaluate(cfg, run_dir, extension=calibration.extension_for(cfg),
                                        accept_changed_data=FLAGS.accept_changed_data)
            res = evaluation.evaluate(run_dir, accept_changed_data=FLAGS.accept_changed_data)
            name = f"{mode}_seed{seed}"
            timing[name] = time.time() - t0
            train_s[name], n_epochs[name] = wd.training_time(run_dir)
            logging.info("%s seed %d: done, %d epochs, %.0f s: %s",
                         reporting.MODEL_NAMES[mode], seed, n_epochs[name], timing[name],
                         _result_line(res))
            runs.setdefault(mode, []).append(res)
            run_dirs.setdefault(mode, []).append(run_dir)
    total = time.time() - t_start
    data_seed = reporting.config_for(FLAGS.domain, FLAGS.models[0], variant, 0,
                                     overrides).data.seed
    footer = (f"\nSeeds {list(range(FLAGS.seeds))} (parameter init, shuffling, dropout; data "
              f"seed {data_seed}); "
              f"wall time {total:.0f} s in all ("
              + ", ".join(f"{k} {v:.0f} s" for k, v in timing.items())
              + "); training time summed over all invocations (epochs): "
              + ", ".join(f"{k} {v:.0f} s ({n_epochs[k]})" for k, v in train_s.items())
              + f"; machine: {_machine()}.\n")
    fileio.write_json(os.path.join(FLAGS.workdir, "results.json"),
                  {"runs": runs, "seconds": timing, "total_seconds": total,
                   "train_seconds": train_s, "epochs": n_epochs,
                   "machine": _machine(), "seeds": FLAGS.seeds, "variant": variant,
                   "overrides": overrides})
    print(_report(runs, run_dirs, title, footer, variant))


def _domain_of(argv: list[str]) -> str:
    """The ``--domain`` of a command line (``--domain=X`` or ``--domain X``), or
    synthetic_driving when it names none of :data:`common.DOMAINS` (the flag parser then
    reports it)."""
    for i, a in enumerate(argv):
        if a.startswith("--domain="):
            value = a.split("=", 1)[1]
        elif a == "--domain" and i + 1 < len(argv):
            value = argv[i + 1]
        else:
            continue
        return value if value in common.DOMAINS else "synthetic_driving"
    return "synthetic_driving"


if __name__ == "__main__":
    import sys

    # The fields of the chosen domain's config, so that --config.<field>=value parses as in
    # train (e.g. --config.data.align_vicon for oxiod, --config.data.splits.test="('01',)").
    cli.define_config_dict("config", common.build_config(_domain_of(sys.argv[1:]), "raw"),
                           "Field overrides for every model: --config.<field>=value.")
    cli.run(main)
