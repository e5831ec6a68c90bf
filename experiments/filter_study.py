"""The filter study: chained network vs filter vs IMU alone vs standing still, per synthetic
domain, seed and model variant.

    python -m experiments.filter_study [--domains=driving,handheld,aggressive] [--seeds=3] \\
        [--variants=fixed,head_geodesic,head_nll] [--protocol=quick|tiny] \\
        [--workdir=runs/filter_study] [--results=results/filter_study]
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
"""

from __future__ import annotations

import importlib
import os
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

def _define_flags() -> None:
    """The command's flags (defined when it runs, so that importing this module, as
    ``experiments.tables`` does, defines none)."""
    flags.DEFINE_list("domains", list(DOMAINS), f"Synthetic domains, of {DOMAINS}.")
    flags.DEFINE_integer("seeds", 3, "Seeds 0 .. seeds - 1.")
    flags.DEFINE_list("variants", list(VARIANTS), f"Model variants, of {tuple(VARIANTS)}.")
    flags.DEFINE_enum("protocol", "quick", list(PROTOCOLS), "Training protocol (module docstring).")
    flags.DEFINE_string("workdir", os.path.join("runs", "filter_study"),
                        "Where the runs' workdirs live (<workdir>/<domain>/<variant>_seed<k>).")
    flags.DEFINE_string("results", os.path.join("results", "filter_study"),
                        "Where the summaries go "
                        "(<results>/<domain>/<variant>_seed<k>/summary.json).")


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


def run_one(domain: str, variant: str, seed: int, protocol: str, workdir: str) -> dict:
    """Trains (or resumes) and evaluates one run; returns its summary."""
    from pidio_jax import evaluation, schema, training
    from pidio_jax.predictor import evaluate_filter

    config = make_config(domain, variant, seed, protocol)
    schema.validate(config)
    t0 = time.time()
    training.train_and_evaluate(config, workdir)
    results = evaluation.evaluate(workdir)
    filt = evaluate_filter(workdir)
    unc = results.get("uncertainty") or {}
    return {
        "domain": domain, "variant": variant, "seed": seed, "protocol": protocol,
        "overrides": overrides(domain, variant, seed, protocol), "workdir": workdir,
        "step": filt["step"], "sigma_source": filt["sigma_source"], "init": filt["init"],
        "average": filt["average"], "sequences": filt["sequences"],
        "step_nees": unc.get("nees"), "elapsed_s": round(time.time() - t0, 1),
    }


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    from pidio_jax.errors import UserError

    for name, given, known in (("domains", FLAGS.domains, DOMAINS),
                               ("variants", FLAGS.variants, tuple(VARIANTS))):
        bad = sorted(set(given) - set(known))
        if bad:
            raise UserError(f"--{name}: unknown {bad}; expected some of {known}")
    if FLAGS.seeds < 1:
        raise UserError(f"--seeds={FLAGS.seeds}: want at least 1")
    done = skipped = 0
    for domain in FLAGS.domains:
        for seed in range(FLAGS.seeds):
            for variant in FLAGS.variants:
                path = summary_path(FLAGS.results, domain, variant, seed)
                if os.path.isfile(path):
                    skipped += 1
                    print(f"{domain} {run_name(variant, seed)}: done ({path}), skipped")
                    continue
                wdir = os.path.join(FLAGS.workdir, domain, run_name(variant, seed))
                summary = run_one(domain, variant, seed, FLAGS.protocol, wdir)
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
