"""Trains and evaluates the three models (IO-Net raw, PI-Net Forster, PI-Net accurate) on one
domain and writes the paper-style table (Tables I/II) to DIR/results.md.

    python -m experiments.reproduce --domain=synthetic_driving --workdir=runs/repro \
        [--seeds=3] [--quick | --variant=main] [--config.num_epochs=20 ...]

Domains: synthetic_driving, synthetic_handheld (no downloads), kitti, oxiod (the paper's real
datasets) and euroc (EuRoC MAV, beyond the paper; 200 Hz, chunk 20 / window 400); the real ones
read their root from KITTI_RAW_ROOT / OXIOD_ROOT / EUROC_ROOT or ``--config.data.root=/path``:

    EUROC_ROOT=/data/euroc python -m experiments.reproduce --domain=euroc --workdir=runs/euroc

Each (model, seed) trains in DIR/<mode>_seed<k> (reruns resume interrupted runs and leave
finished ones as they are). ``--config.<field>=value`` overrides a field of every model's
config, as in ``experiments.train``. With several seeds the table shows mean ± std over seeds.
"""

import importlib
import os
import time

import numpy as np
from absl import app, flags, logging

from experiments import cli
from experiments.configs import common
from pidio_jax import evaluation, evaluation_io, training
from pidio_jax import workdir as wd

FLAGS = flags.FLAGS
flags.DEFINE_enum("domain", None, list(common.DOMAINS),
                  "Domain (config file experiments/configs/<domain>.py).")
flags.DEFINE_string("workdir", None, "Output folder.")
flags.DEFINE_integer("seeds", 1, "Number of seeds per model.")
flags.DEFINE_bool("quick", False, "Use the quick variant of the configs.")
flags.DEFINE_enum("variant", "", ["", *common.VARIANTS],
                  "Config variant; --quick sets 'quick'; 'paper': the paper's protocol with "
                  "early stopping; empty: the config defaults (100 epochs, no early stopping).")
flags.mark_flags_as_required(["domain", "workdir"])

MODELS = (("raw", "IO-Net"), ("forster", "PI-Net (Forster)"), ("accurate", "PI-Net (Accurate PI)"))


def _config(domain: str, mode: str, variant: str, seed: int, overrides: dict):
    mod = importlib.import_module(f"experiments.configs.{domain}")
    cfg = mod.get_config(mode + (f",{variant}" if variant else ""))
    common.override(cfg, overrides)
    cfg.seed = seed
    return cfg


def _fmt(values) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], np.float64)
    if not len(v):
        return "n/a"
    return f"{v.mean():.4g}" if len(v) == 1 else f"{v.mean():.4g} ± {v.std(ddof=1):.2g}"


def paper_table(runs: dict, title: str) -> str:
    """runs: {mode: [results dict per seed]} -> markdown table (rows sequences, groups models)."""
    first = next(iter(runs.values()))[0]
    keys = list(first["average"])
    labels = [evaluation.METRIC_LABELS.get(k, k) for k in keys]
    modes = [m for m, _ in MODELS if m in runs]
    header = ["test seq."] + [f"{name} {lab}" for m, name in MODELS if m in runs
                              for lab in labels]
    rows = [[seq] + [_fmt([r["sequences"][seq][k] for r in runs[m]]) for m in modes
                     for k in keys] for seq in first["sequences"]]
    rows.append(["**avg.**"] + [_fmt([r["average"][k] for r in runs[m]]) for m in modes
                                for k in keys])
    return evaluation_io.markdown_table(header, rows, title=title)


def _machine() -> str:
    import jax

    return (f"{cli.cpu_name()}, {os.cpu_count()} cores visible, jax {jax.__version__} "
            f"({jax.default_backend()})")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    variant = "quick" if FLAGS.quick else FLAGS.variant
    overrides = cli.present_overrides()
    os.makedirs(FLAGS.workdir, exist_ok=True)
    runs, timing = {}, {}
    t_start = time.time()
    train_s, n_epochs = {}, {}  # summed over the invocations that trained each model
    for mode, _ in MODELS:
        for seed in range(FLAGS.seeds):
            run_dir = os.path.join(FLAGS.workdir, f"{mode}_seed{seed}")
            t0 = time.time()
            training.train_and_evaluate(
                _config(FLAGS.domain, mode, variant, seed, overrides), run_dir)
            res = evaluation.evaluate(run_dir)
            name = f"{mode}_seed{seed}"
            timing[name] = time.time() - t0
            train_s[name], n_epochs[name] = wd.training_time(run_dir)
            logging.info("%s seed %d: %s (%.0fs)", mode, seed, res["average"],
                         timing[f"{mode}_seed{seed}"])
            runs.setdefault(mode, []).append(res)
    title = (f"{FLAGS.domain}: {FLAGS.seeds} seed(s), variant {variant or 'default'}"
             + (f", overrides {overrides}" if overrides else ""))
    table = paper_table(runs, title)
    total = time.time() - t_start
    table += (f"\nSeeds {list(range(FLAGS.seeds))} (parameter init, shuffling, dropout; data seed "
              f"{_config(FLAGS.domain, 'raw', variant, 0, overrides).data.seed}); "
              f"wall time {total:.0f} s in all ("
              + ", ".join(f"{k} {v:.0f} s" for k, v in timing.items())
              + "); training time summed over all invocations (epochs): "
              + ", ".join(f"{k} {v:.0f} s ({n_epochs[k]})" for k, v in train_s.items())
              + f"; machine: {_machine()}.\n")
    with open(os.path.join(FLAGS.workdir, "results.md"), "w") as f:
        f.write(table)
    wd.write_json(os.path.join(FLAGS.workdir, "results.json"),
                  {"runs": runs, "seconds": timing, "total_seconds": total,
                   "train_seconds": train_s, "epochs": n_epochs,
                   "machine": _machine(), "seeds": FLAGS.seeds, "variant": variant,
                   "overrides": overrides})
    print(table)


if __name__ == "__main__":
    # The fields every domain's config has, so that --config.<field>=value parses as in train.
    cli.define_config_dict("config", common.build_config("synthetic_driving", "raw"),
                           "Field overrides for every model: --config.<field>=value.")
    cli.run(main)
