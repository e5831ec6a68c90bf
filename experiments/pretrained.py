"""The shipped pretrained models: list them, train one from scratch, ship a trained workdir.

    python -m experiments.pretrained                      # the shipped models, one line each
    python -m experiments.pretrained --train=handheld --workdir=/tmp/pidio/pretrained_handheld
    python -m experiments.pretrained --ship=handheld --workdir=/tmp/pidio/pretrained_handheld
    python -m experiments.pretrained --table              # their numbers, markdown

``--train=NAME`` trains the model ``NAME`` of :data:`MODELS` into ``--workdir`` with the
recipe it was shipped with (a synthetic domain's config and its overrides), resumable and
idempotent (rerunning the same command resumes the workdir; a finished run returns at once),
then evaluates it on the test split of every synthetic domain and prints the numbers and the
content digest of the files :func:`pidio_jax.pretrained.minimal_files` would ship.

``--ship=NAME`` copies those files of a trained ``--workdir`` (``config.json``,
``normalization.json``, the evaluated checkpoint and its metrics) into
``pidio_jax/pretrained/NAME/`` and records the model in ``pidio_jax/pretrained/manifest.json``:
its recipe, its training data (synthetic only), the commit it was trained at, the content
digest and size of its files, and its numbers on every synthetic test domain.

Every shipped model predicts with the PI-Net accurate features and the covariance head
(``model.uncertainty="diagonal"``), trained with the Gaussian likelihood of the predicted
covariance after epochs of the geodesic loss (``loss="nll"``, ``nll_warmup_epochs``). Any
workdir flag of the other commands takes ``pretrained:NAME`` (see docs/pretrained.md).
"""

from __future__ import annotations

import importlib
import json
import os
import shutil

from absl import app, flags

from experiments import cli
from experiments.configs import common
from pidio_jax import fileio, pretrained
from pidio_jax.errors import ConfigError, WorkdirError

FLAGS = flags.FLAGS
flags.DEFINE_string("train", None, "Train this shipped model from scratch into --workdir.")
flags.DEFINE_string("ship", None, "Copy a trained --workdir into the package as this model "
                    "and record it in the manifest.")
flags.DEFINE_string("workdir", None, "The training workdir of --train / --ship.")
flags.DEFINE_bool("table", False, "Print the shipped models' numbers on every synthetic test "
                  "domain (from the manifest) as a markdown table.")

#: The recipe shared by the shipped models (on top of the domain's ``main`` variant: hidden 64,
#: a cosine rate): PI-Net accurate features, the covariance head trained with the likelihood
#: after geodesic warm-up epochs, every training window of the full-size domain, batches of 64.
#: The epochs give the handheld and driving models about 450 000 training windows (about 10
#: minutes on 2 loaded CPU cores); the flight domain (1220 s of training flights) overfits
#: beyond a few epochs and trains 12.
COMMON = {
    "model.uncertainty": "diagonal", "loss": "nll", "max_train_windows": -1,
    "data.size": "full", "batch_size": 64,
}
#: name -> the model's recipe: ``config`` (a config file and its arg), ``overrides`` (on top of
#: :data:`COMMON`), ``description`` (one line), ``data`` (what it trained on, in words).
MODELS = {
    "handheld": {
        "config": "experiments/configs/synthetic_handheld.py:accurate,main",
        "overrides": {**COMMON, "num_epochs": 8, "nll_warmup_epochs": 3},
        "description": "a phone carried by a walking person (OxIOD-like, 100 Hz)",
        "data": "synthetic handheld domain, full size (7000 s of training walks), no real data",
    },
    "driving": {
        "config": "experiments/configs/synthetic_driving.py:accurate,main",
        "overrides": {**COMMON, "num_epochs": 30, "nll_warmup_epochs": 8},
        "description": "an IMU in a car (KITTI-like, 100 Hz)",
        "data": "synthetic driving domain, full size (KITTI-length training drives), "
                "no real data",
    },
    "flight": {
        "config": "experiments/configs/synthetic_aggressive.py:accurate,main",
        "overrides": {**COMMON, "num_epochs": 12, "nll_warmup_epochs": 3},
        "description": "a multirotor flown hard (aggressive flight, 100 Hz)",
        "data": "synthetic aggressive-flight domain, full size (1220 s of training flights), "
                "no real data",
    },
    "general": {
        "config": "experiments/configs/synthetic_general.py:accurate,main",
        "overrides": {**COMMON, "num_epochs": 8, "nll_warmup_epochs": 3},
        "description": "any of the three motions, sensors and mountings (a randomized mixture, "
                       "100 Hz)",
        "data": "synthetic randomized mixture (data.randomize: per recording a drawn motion of "
                "driving, handheld or flight, sensor, mounting, gravity and timing), full size "
                "(7000 s of training recordings), no real data",
    },
}
#: The synthetic test domains every model is scored on: name -> config file of the domain
#: (its ``main`` variant's test split at full size).
TEST_DOMAINS = {
    "handheld": "experiments/configs/synthetic_handheld.py",
    "driving": "experiments/configs/synthetic_driving.py",
    "flight": "experiments/configs/synthetic_aggressive.py",
}
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_config_file(spec: str):
    """``path.py:arg`` -> the config of ``path``'s ``get_config(arg)``."""
    path, _, arg = spec.partition(":")
    module = os.path.splitext(os.path.relpath(path, REPO) if os.path.isabs(path) else path)[0]
    return importlib.import_module(module.replace(os.sep, ".")).get_config(arg or None)


def recipe_config(name: str):
    """The training config of the shipped model ``name`` (its recipe of :data:`MODELS`)."""
    if name not in MODELS:
        raise ConfigError(f"unknown model {name!r}; the recipes are {', '.join(MODELS)}")
    config = _load_config_file(MODELS[name]["config"])
    return common.override(config, dict(MODELS[name]["overrides"]))


def provenance() -> dict:
    """The commit the training code is at and whether the working tree was clean."""
    from experiments import provenance as prov

    return prov.provenance()


def domain_numbers(workdir: str) -> dict:
    """The evaluated checkpoint of ``workdir`` on the test split of every synthetic domain of
    :data:`TEST_DOMAINS` at full size (nothing written): ``{domain: {"average": {metric:
    value}, "nees": the mean NEES of the predicted steps}}``."""
    from pidio_jax import checkpoint as ckpt
    from pidio_jax import data, evaluation, fileio
    from pidio_jax import workdir as wd

    config = wd.load_valid_config(workdir)
    model, info = ckpt.load_model(workdir, which=SHIPPED_CHECKPOINT)
    predict = evaluation.make_predict_fn(model, int(config.eval_batch_size), log_sigma=True)
    out = {}
    for domain, path in TEST_DOMAINS.items():
        d = _load_config_file(f"{path}:accurate").data
        d.size = "full"
        d.rate_hz = int(config.data.rate_hz)
        d.cache_dir = fileio.environment_cache_dir()
        test_cfg = config.copy_and_resolve_references()
        test_cfg.data = d
        splits = data.load_splits(d)
        res = evaluation.evaluate_predictor(
            lambda w: predict(w.input_view(config.mode, pi_layer=model.pi_layer)), test_cfg,
            workdir, step=info["step"], write=False, splits=splits,
            covariance={"source": "head"})
        unc = res.get("uncertainty") or {}
        out[domain] = {"source": d.source, "test_sequences": sorted(res["sequences"]),
                       "average": {k: float(v) for k, v in res["average"].items()},
                       "nees": _mean_nees(unc)}
    return out


def _mean_nees(report: dict) -> float | None:
    avg = report.get("average", report) if isinstance(report, dict) else {}
    for key in ("nees", "mean_nees", "nees_mean"):
        if isinstance(avg.get(key), (int, float)):
            return float(avg[key])
    return None


#: The checkpoint a shipped model keeps: the last one, at the end of the likelihood epochs (the
#: lowest validation loss, a geodesic one, may fall in the warm-up epochs, whose covariance
#: head is still untrained). The shipped folder holds that one checkpoint only, so its
#: ``best`` and ``latest`` are the same.
SHIPPED_CHECKPOINT = "latest"


def stage(workdir: str, dest: str) -> str:
    """Copies the files a shipped model keeps (:data:`pidio_jax.pretrained.WORKDIR_FILES` and
    the folder of its :data:`SHIPPED_CHECKPOINT`, metrics included) of ``workdir`` into the new
    folder ``dest``; returns ``dest``."""
    from pidio_jax import checkpoint as ckpt

    steps = ckpt.checkpoint_steps(workdir)
    if not steps:
        raise WorkdirError(f"{workdir} holds no checkpoint to ship: train it first")
    _, info = ckpt.load_model(workdir, which=SHIPPED_CHECKPOINT)  # the newest that restores
    step = info["step"]
    os.makedirs(dest)
    for name in pretrained.WORKDIR_FILES:
        shutil.copy2(os.path.join(workdir, name), os.path.join(dest, name))
    shutil.copytree(os.path.join(workdir, ckpt.CHECKPOINT_DIR, str(step)),
                    os.path.join(dest, ckpt.CHECKPOINT_DIR, str(step)))
    return dest


def digest_of(workdir: str) -> tuple[str, int]:
    """The content digest and size (:func:`pidio_jax.pretrained.content_digest`) of the files
    :func:`stage` would ship from ``workdir``."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        return pretrained.content_digest(stage(workdir, os.path.join(tmp, "model")))


#: The file of a ``--train`` workdir with what ``--ship`` records: provenance, time, numbers.
RECORD_FILE = "pretrained.json"


def train(name: str, workdir: str) -> dict:
    """Trains (or resumes, or finds finished) the shipped model ``name`` in ``workdir``,
    scores it on every synthetic test domain and writes ``workdir/pretrained.json``; returns
    that record."""
    from pidio_jax import training
    from pidio_jax import workdir as wd

    config = recipe_config(name)
    record_path = os.path.join(workdir, RECORD_FILE)
    before = None
    if os.path.isfile(record_path):
        with open(record_path, encoding="utf-8") as f:
            before = json.load(f)
    start_info = before["trained_at"] if before else provenance()
    out = training.train_and_evaluate(config, workdir)
    seconds, epochs = wd.training_time(workdir)
    digest, size = digest_of(workdir)
    if before and before.get("digest") == digest and "shipped_step" in before:
        return before
    record = {
        "name": name, "description": MODELS[name]["description"],
        "config": MODELS[name]["config"], "recipe": dict(MODELS[name]["overrides"]),
        "training_data": MODELS[name]["data"], "trained_at": start_info,
        "command": command(name), "training_time_s": round(seconds, 1), "epochs": epochs,
        "step": out["step"], "best_step": out["best_step"], "digest": digest,
        "shipped_step": _shipped_step(workdir),
        "size_bytes": size, "test": domain_numbers(workdir),
    }
    fileio.write_json(record_path, record)
    return record


def _shipped_step(workdir: str) -> int:
    from pidio_jax import checkpoint as ckpt

    return int(ckpt.load_model(workdir, which=SHIPPED_CHECKPOINT)[1]["step"])


def describe(record: dict) -> str:
    """The lines ``--train`` prints: the digest, size, time and the numbers per domain."""
    lines = [f"{record['name']}: digest {record['digest']}, {record['size_bytes'] / 1e6:.2f} MB, "
             f"trained {record['training_time_s']:.0f} s ({record['epochs']} epochs, shipped "
             f"step {record['shipped_step']}, lowest validation loss at step "
             f"{record['best_step']})"]
    for domain, r in record["test"].items():
        nums = ", ".join(f"{k} {v:.3f}" for k, v in r["average"].items())
        nees = "" if r["nees"] is None else f", NEES {r['nees']:.2f}"
        lines.append(f"  on the {domain} test domain: {nums}{nees}")
    return "\n".join(lines)


def ship(name: str, workdir: str, package: str | None = None) -> dict:
    """Copies the shipped files of the ``--train`` workdir ``workdir`` into the package folder
    ``package/name`` (default :func:`pidio_jax.pretrained.package_dir`; an older copy is
    replaced) and records the model in the manifest there; returns its manifest entry.

    Raises:
      WorkdirError: the workdir has no ``pretrained.json`` (run ``--train`` first), or its
        files changed after it (another digest).
    """
    package = package or pretrained.package_dir()
    record_path = os.path.join(workdir, RECORD_FILE)
    if not os.path.isfile(record_path):
        raise WorkdirError(f"{workdir} has no {RECORD_FILE}: run --train={name} on it first")
    with open(record_path, encoding="utf-8") as f:
        record = json.load(f)
    if record["name"] != name:
        raise WorkdirError(f"{workdir} holds the model {record['name']!r}, not {name!r}")
    dest = os.path.join(package, name)
    staged = stage(workdir, f"{dest}.staged")
    digest, size = pretrained.content_digest(staged)
    if digest != record["digest"]:
        shutil.rmtree(staged)
        raise WorkdirError(f"{workdir}: its files changed after --train (digest {digest}, "
                           f"recorded {record['digest']}); rerun --train={name}")
    if os.path.isdir(dest):
        shutil.rmtree(dest)
    os.replace(staged, dest)
    path = os.path.join(package, pretrained.MANIFEST_FILE)
    manifest = {"models": {}}
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as f:
            manifest = json.load(f)
    entry = {k: record[k] for k in ("description", "config", "recipe", "training_data",
                                    "trained_at", "command", "training_time_s", "epochs",
                                    "shipped_step", "best_step", "digest", "size_bytes",
                                    "test")}
    entry["files"] = pretrained.files_of(dest)
    manifest["models"][name] = entry
    manifest["models"] = dict(sorted(manifest["models"].items()))
    fileio.write_json(path, manifest)
    return entry


#: The columns of :func:`numbers_table`: (test domain, metric).
TABLE_COLUMNS = (("handheld", "disp_err"), ("handheld", "ate"), ("driving", "t_rel"),
                 ("driving", "ate"), ("flight", "disp_err"), ("flight", "ate"))


def numbers_table(models: dict) -> str:
    """The manifest's models (``{name: entry}``) on every synthetic test domain, markdown: per
    domain its headline metric and the ATE, and the mean NEES of the predicted covariance."""
    from pidio_jax import evaluation, evaluation_io

    head = ["model", *(f"{d}: {evaluation.METRIC_LABELS[m]}" for d, m in TABLE_COLUMNS),
            *(f"{d}: NEES" for d in TEST_DOMAINS)]
    rows = []
    for name, entry in models.items():
        test = entry["test"]
        rows.append([name, *(f"{test[d]['average'][m]:.2f}" for d, m in TABLE_COLUMNS),
                     *("n/a" if test[d]["nees"] is None else f"{test[d]['nees']:.1f}"
                       for d in TEST_DOMAINS)])
    return evaluation_io.markdown_table(head, rows)


def command(name: str) -> str:
    """The command line that trains ``name`` (docs/pretrained.md)."""
    return (f"python -m experiments.pretrained --train={name} "
            f"--workdir=/tmp/pidio/pretrained_{name}")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    if FLAGS.train and FLAGS.ship:
        raise ConfigError("give --train or --ship, not both")
    if FLAGS.table:
        print(numbers_table(pretrained.manifest()["models"]))
        return
    if not (FLAGS.train or FLAGS.ship):
        print(pretrained.listing())
        return
    if not FLAGS.workdir:
        raise ConfigError("--train and --ship need --workdir")
    if FLAGS.train:
        print(describe(train(FLAGS.train, FLAGS.workdir)))
    else:
        entry = ship(FLAGS.ship, FLAGS.workdir)
        print(f"shipped {pretrained.PREFIX}{FLAGS.ship}: {entry['digest']}, "
              f"{entry['size_bytes'] / 1e6:.2f} MB, {len(entry['files'])} files")


if __name__ == "__main__":
    cli.run(main, config_flag=None)
