"""Does a PI-Net depend on how exact its features are? Swap the features at test time.

    python -m experiments.feature_swap --study=runs/avg_handheld \
        --out=results/feature_swap/avg_handheld.json

For every seed of a ``reproduce`` directory that holds both PI-Nets (``forster_seed<k>`` and
``accurate_seed<k>``, with their checkpoints), each trained network is evaluated on the test
split twice: on the features it was trained with and on the other method's features of the same
windows (same normalisation, same checkpoint: only the preintegration changes). If the main
metric moves by much less than the seed spread when the features are swapped, the networks do
not resolve the difference between the two feature sets, and so cannot profit from the exact
one; if it moves by more, each network has learned the systematic error of its own features.

Writes a JSON summary (``--out``) with, per seed, ``{trained: {fed: {metric: value}}}`` for the
main metric and the trajectory errors, and prints a table.
"""

from __future__ import annotations

import os

from absl import flags

from experiments import cli
from pidio_jax import checkpoint as ckpt
from pidio_jax import evaluation, fileio
from pidio_jax import workdir as wd
from pidio_jax.errors import UserError

FLAGS = flags.FLAGS
flags.DEFINE_string("study", None, "A reproduce directory with forster_seed<k> and "
                    "accurate_seed<k> workdirs that hold checkpoints.")
flags.DEFINE_string("out", None, "The JSON summary to write.")
flags.DEFINE_string("checkpoint", "best", "Which checkpoint of each workdir: best, latest or N.")

METHODS = ("forster", "accurate")
#: The metrics kept per evaluation (the main one of each domain and the trajectory errors).
METRICS = ("t_rel", "r_rel", "disp_err", "ate", "rte_60s")


def swap_metrics(workdir: str, which: str = "best") -> dict:
    """``{fed method: {metric: value}}`` of one PI-Net workdir evaluated on each method's
    features of its test split (nothing written into the workdir)."""
    config = wd.load_config(workdir)
    config.data.cache_dir = fileio.environment_cache_dir()
    if config.mode not in METHODS or config.model.get("pi_layer", False):
        raise UserError(f"{workdir}: a fixed-feature PI-Net is needed (mode forster or "
                            f"accurate, model.pi_layer False), got mode {config.mode!r}")
    model, info = ckpt.load_model(workdir, which=which)
    predict = evaluation.make_predict_fn(model, int(config.eval_batch_size))
    out = {}
    for fed in METHODS:
        res = evaluation.evaluate_predictor(
            lambda w, fed=fed: predict(w.input_view(fed)), config, workdir,
            checkpoint=which, step=info["step"], write=False)
        out[fed] = {k: float(v) for k, v in res["average"].items() if k in METRICS}
    return out


def seeds_of(study: str) -> list[int]:
    """The seeds k for which both ``forster_seed<k>`` and ``accurate_seed<k>`` exist."""
    found = []
    for name in sorted(os.listdir(study)):
        if name.startswith("accurate_seed") and name[len("accurate_seed"):].isdigit():
            k = int(name[len("accurate_seed"):])
            if os.path.isdir(os.path.join(study, f"forster_seed{k}")):
                found.append(k)
    return found


def main(argv):
    del argv
    if not FLAGS.study or not FLAGS.out:
        raise UserError("--study and --out are required")
    seeds = seeds_of(FLAGS.study)
    if not seeds:
        raise UserError(f"{FLAGS.study}: no seed with both forster_seed<k> and "
                            "accurate_seed<k>")
    config = wd.load_config(os.path.join(FLAGS.study, f"accurate_seed{seeds[0]}"))
    summary = {"study": os.path.basename(os.path.normpath(FLAGS.study)),
               "domain": config.data.domain, "rate_hz": int(config.data.rate_hz),
               "sampling": config.data.get("sampling", "point"), "checkpoint": FLAGS.checkpoint,
               "command": "python -m experiments.feature_swap " + " ".join(
                   f"--{k}={FLAGS[k].value}" for k in ("study", "out", "checkpoint")),
               "seeds": {}}
    key = "t_rel" if config.data.domain == "driving" else "disp_err"
    print(f"{summary['study']}: {key} of each trained PI-Net (rows) on each method's features")
    for k in seeds:
        per = {}
        for trained in METHODS:
            per[trained] = swap_metrics(os.path.join(FLAGS.study, f"{trained}_seed{k}"),
                                        FLAGS.checkpoint)
            print(f"  seed {k}, trained {trained:8s}: " + ", ".join(
                f"on {fed} {per[trained][fed][key]:.4g}" for fed in METHODS), flush=True)
        summary["seeds"][str(k)] = per
    os.makedirs(os.path.dirname(os.path.abspath(FLAGS.out)), exist_ok=True)
    fileio.write_json(FLAGS.out, summary)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    cli.run(main, config_flag=None)
