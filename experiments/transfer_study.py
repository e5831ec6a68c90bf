"""The transfer and data-efficiency study of the shipped pretrained models.

    python -m experiments.transfer_study [--domain=test|dev|within|within_dev] \\
        [--sizes=1,5,20] [--seeds=3] \\
        [--kinds=zeroshot,finetune,scratch,finetune_handheld,finetune_as_scratch,
                 finetune_handheld_data] \\
        [--protocol=full|tiny] \\
        [--workdir=runs/transfer_study] [--results=results/transfer_study]
    python -m experiments.tables --figures  # docs/pretrained.md's tables and the figure

**The held-out domain.** The randomized synthetic source of the ``general`` model
(``experiments/configs/synthetic_general.py``, ``data.randomize``) with what no shipped model
saw: the data seed :data:`HELD_OUT_SEED` (every shipped model trained on data seed 0), the
IMU at :data:`HELD_OUT_RATE_HZ` Hz (the models are 100 Hz), handheld motion only, and the
sensors and mountings of :data:`HELD_OUT_RANDOMIZE`: noise densities, turn-on biases and bias
random walks drawn from the consumer end of the pretraining ranges
(:class:`pidio_jax.data.synthetic.Randomize`'s defaults) up to about three times beyond it,
twice the scale-factor and misalignment errors, a lever arm of 0.3 to 0.5 m (pretraining: up
to 0.3 m), any mounting rotation, twice the clock offset and jitter. The domain is the
synthetic handheld layout at :data:`HELD_OUT_SIZE` size (17 training recordings, 1750 s; 7
test recordings, 450 s), generated once through the source's own ``load`` (cached in
``data.cache_dir``, ``$PIDIO_CACHE``).

**The development domain.** The same block with the data seed :data:`DEV_SEED` instead
(``--domain=dev``; its own recordings, none shared with the test domain): the fine-tuning
recipe is chosen there (:func:`choose`), and the test domain scores the chosen recipe.
Its runs go to ``runs/transfer_study_dev`` and ``results/transfer_study_dev`` by default.

**The within-distribution pair.** ``--domain=within`` (data seed :data:`WITHIN_SEED`) and its
development domain ``--domain=within_dev`` (:data:`WITHIN_DEV_SEED`): handheld motion with
sensors, mountings, gravity and timing drawn from the pretraining ranges themselves
(:data:`WITHIN_RANDOMIZE`: every other field of :class:`pidio_jax.data.synthetic.Randomize`
its default, as ``general`` trained), at 200 Hz: other sensors and mountings of the kind
``general`` saw, where the first pair's are beyond them. The recipe is chosen on the
development domain by the same rule; the test domain then scores the zero-shot models, scratch
and the chosen arm.

**Recording folders at the models' rate.** Every held-out sequence is resampled to 100 Hz by
:func:`pidio_jax.resample.resample_sequence` (the library's tested method: each new sample the
mean of the held input over its interval) and written as ``NAME.csv`` + ``NAME.tum``
(:func:`pidio_jax.data.tum.write_csv_tum`) under ``<workdir>/data``: ``test/`` (the held-out
test split) and, per data size m minutes and seed k, ``train_<m>min_seed<k>/`` holding exactly
``m * 60 * 100`` samples of training recordings (:func:`take_minutes`: whole recordings in
layout order, starting at recording ``k * n // seeds`` of the n and wrapping round, the last
one cut to fit), so that seeds differ in their data as well as in their initialisation. Of
each recording the last 10 % validates (``data.val_fraction``, the recordings source's
default), the rest trains. A folder is written once: ``<folder>.json`` beside it (written
last: its recordings and their samples) marks it done, and a rerun reuses it.

**Runs.** Per data size m and seed k, on the folder ``train_<m>min_seed<k>``:

- ``finetune``: the first fine-tuning recipe, the shipped normalisation (:data:`FINETUNE`: the
  ``recordings.py:accurate`` config, ``init_from=pretrained:general``, hidden 64, fc (64,),
  the covariance head, the NLL loss after 2 geodesic epochs, a constant 3e-4, 10 epochs);
- ``scratch``: the same config, data and epochs without ``init_from``, at the from-scratch
  rate 1e-3 (:data:`SCRATCH`);

- ``finetune_handheld`` (added after the first two): the first recipe from
  ``pretrained:handheld``, the model docs/pretrained.md recommends for a phone
  (:data:`FINETUNE_HANDHELD`);
- ``finetune_as_scratch`` (added after the first three): the ``scratch`` recipe (1e-3, the
  normalisation of the run's own data) from ``pretrained:general``'s weights, so that it
  differs from ``scratch`` in the initial weights alone (:data:`FINETUNE_AS_SCRATCH`);
- ``finetune_handheld_data`` (added with the development domain, and chosen there: the
  recipe docs/pretrained.md gives): the ``scratch`` recipe from ``pretrained:handheld``'s
  weights (:data:`FINETUNE_HANDHELD_DATA`);

all with ``seed=k`` and ``eval_checkpoint=latest`` (the end of the likelihood epochs, as the
shipped models keep: the validation loss is a geodesic one, so the lowest can fall in the
warm-up epochs, whose covariance head is untrained; and 1 minute of data validates on 6 s,
two windows). No early stopping (the recipe's optional ``early_stopping_patience`` is left
off in both arms). ``zeroshot``: each shipped model (``pretrained:NAME``) as it is.

Each run is scored on its domain's ``test/`` folder without and with the filter
(:func:`score`): what ``experiments.evaluate --data`` does (the displacement error, ATE and
RTE 60 s of the handheld domain, averaged over the test recordings, for every model: the
``driving`` model's own metrics would be KITTI's) and
:func:`pidio_jax.predictor.filter_comparison` on every test recording (the filter, the chained
network, the IMU alone and standing still, from the first true pose; ATE, RTE 60 s, NEES),
averaged over the recordings as :func:`pidio_jax.predictor.evaluate_filter` averages (NaN
dropped). The filter's parameters are the model's config block ``filter`` (the ``mems``
preset in every model and run here).

A run's workdir is ``<workdir>/<kind>/<name>`` (training resumes there; ``name``
``<m>min_seed<k>``, or the model's for ``zeroshot``), its summary
``<results>/<kind>/<name>/summary.json``, written atomically when the run is done
(:func:`pidio_jax.fileio.write_json`): a rerun skips every run whose summary exists
(idempotent; delete a summary to redo it).
"""

from __future__ import annotations

import functools
import json
import os
import time

import numpy as np
from absl import app, flags

from experiments import cli
from pidio_jax import fileio

FLAGS = flags.FLAGS
#: The data seed of the held-out domain (every shipped model trained on data seed 0).
HELD_OUT_SEED = 11
#: The data seed of the development domain (``--domain=dev``): the held-out block's
#: distribution, other recordings; the fine-tuning recipe is chosen on it.
DEV_SEED = 12
#: The IMU rate the held-out domain is generated at (Hz); the models are 100 Hz.
HELD_OUT_RATE_HZ = 200
#: The rate of the shipped models, and of the recording folders (Hz).
MODEL_RATE_HZ = 100
#: The synthetic size of the held-out domain (17 training recordings, 1750 s; 7 test, 450 s).
HELD_OUT_SIZE = "medium"
#: The held-out domain's ``data.randomize`` block (the other fields keep the defaults of
#: :class:`pidio_jax.data.synthetic.Randomize`: speed scale 0.7-1.3, vibration scale 0.5-2,
#: gravity 9.78-9.835 m/s^2). Pretraining's ranges (the defaults) in the comments.
HELD_OUT_RANDOMIZE = {
    "enabled": True,
    "motions": ("handheld",),             # pretraining: driving, handheld, aggressive
    "gyro_noise_density": (3e-4, 1e-3),   # rad/s/sqrt(Hz); pretraining 3e-6 .. 3e-4
    "acc_noise_density": (4e-3, 1.2e-2),  # m/s^2/sqrt(Hz); 3e-5 .. 4e-3
    "gyro_bias_sigma": (1e-2, 3e-2),      # rad/s, turn-on bias; 1e-5 .. 1e-2
    "acc_bias_sigma": (0.1, 0.3),         # m/s^2; 1e-3 .. 0.1
    "gyro_bias_rw": (5e-5, 1.5e-4),       # rad/s^2/sqrt(Hz), bias instability; 1e-7 .. 5e-5
    "acc_bias_rw": (3e-3, 9e-3),          # m/s^3/sqrt(Hz); 1e-6 .. 3e-3
    "scale_error": 0.02,                  # +-2 % per axis; +-1 %
    "misalignment_deg": 2.0,              # +-2 deg per axis pair; +-1 deg
    "mount_deg": (0.0, 180.0),            # any rotation (as pretraining)
    "lever_arm_m": (0.3, 0.5),            # m; 0 .. 0.3
    "time_offset_s": 0.01,                # +-10 ms; +-5 ms
    "jitter_s": 0.001,                    # std up to 1 ms; 0.5 ms
}
#: The within-distribution held-out domain's block: handheld motion drawn from the pretraining
#: ranges themselves (every other field the default), so other sensors and mountings of the
#: kind ``general`` saw, at another rate and from other data seeds.
WITHIN_RANDOMIZE = {"enabled": True, "motions": ("handheld",)}
#: The data seeds of the within-distribution domain, test and development.
WITHIN_SEED, WITHIN_DEV_SEED = 13, 14


def _domain(seed: int, randomize: dict, suffix: str) -> dict:
    return {"seed": seed, "randomize": randomize,
            "workdir": os.path.join("runs", f"transfer_study{suffix}"),
            "results": os.path.join("results", f"transfer_study{suffix}")}


#: ``--domain`` -> its data seed, its ``data.randomize`` block and the default workdir and
#: results folder of its runs.
DOMAINS = {
    "test": _domain(HELD_OUT_SEED, HELD_OUT_RANDOMIZE, ""),
    "dev": _domain(DEV_SEED, HELD_OUT_RANDOMIZE, "_dev"),
    "within": _domain(WITHIN_SEED, WITHIN_RANDOMIZE, "_within"),
    "within_dev": _domain(WITHIN_DEV_SEED, WITHIN_RANDOMIZE, "_within_dev"),
}
#: The data sizes (minutes of training recordings) and the shipped models.
SIZES = (1, 5, 20)
MODELS = ("handheld", "driving", "flight", "general")
KINDS = ("zeroshot", "finetune", "scratch", "finetune_handheld", "finetune_as_scratch",
         "finetune_handheld_data")
#: The model fine-tuned.
SOURCE_MODEL = "general"
#: The first fine-tuning recipe (the shipped normalisation, a third of the rate), on
#: ``experiments/configs/recordings.py:accurate``; ``eval_checkpoint`` latest (module docstring).
FINETUNE = {
    "init_from": f"pretrained:{SOURCE_MODEL}", "model.hidden": 64, "model.fc_features": (64,),
    "model.uncertainty": "diagonal", "loss": "nll", "nll_warmup_epochs": 2, "optim.lr": 3e-4,
    "optim.schedule": "constant", "num_epochs": 10, "eval_checkpoint": "latest",
}
#: From scratch: the same without ``init_from``, at the default from-scratch rate.
SCRATCH = {**{k: v for k, v in FINETUNE.items() if k != "init_from"}, "optim.lr": 1e-3}
#: An arm added after the first two: the same recipe from ``handheld``, the model
#: docs/pretrained.md recommends for a phone ("Which model"), the held-out domain's motion.
FINETUNE_HANDHELD = {**FINETUNE, "init_from": "pretrained:handheld"}
#: An arm added after the first three: the scratch arm's recipe (1e-3, the normalisation of the
#: run's own data: ``init_from_normalization=data``) started from ``general``'s weights, so that
#: it differs from ``scratch`` in the initial weights alone.
FINETUNE_AS_SCRATCH = {**SCRATCH, "init_from": f"pretrained:{SOURCE_MODEL}",
                       "init_from_normalization": "data"}
#: The same from ``handheld``'s weights: the held-out motion's model, re-centred on the data.
FINETUNE_HANDHELD_DATA = {**FINETUNE_AS_SCRATCH, "init_from": "pretrained:handheld"}
#: The training arms: kind -> overrides.
ARMS = {"finetune": FINETUNE, "scratch": SCRATCH, "finetune_handheld": FINETUNE_HANDHELD,
        "finetune_as_scratch": FINETUNE_AS_SCRATCH,
        "finetune_handheld_data": FINETUNE_HANDHELD_DATA}
#: The training protocols: overrides on top of an arm's (the same for both arms). ``tiny``:
#: 2 epochs of 64 windows, for smoke runs only.
PROTOCOLS = {
    "full": {},
    "tiny": {"num_epochs": 2, "nll_warmup_epochs": 1, "max_train_windows": 64,
             "max_val_windows": 16, "log_every_steps": 2},
}
SUMMARY_FILE = "summary.json"


def _define_flags() -> None:
    """The command's flags (defined when it runs, so that importing this module, as
    ``experiments.tables`` does, defines none)."""
    flags.DEFINE_enum("domain", "test", list(DOMAINS), "The held-out test domain, its "
                      "development domain the fine-tuning recipe is chosen on, or the "
                      "within-distribution pair (module docstring).")
    flags.DEFINE_list("sizes", [str(m) for m in SIZES], "Minutes of held-out training data.")
    flags.DEFINE_integer("seeds", 3, "Seeds 0 .. seeds - 1.")
    flags.DEFINE_list("kinds", list(KINDS), f"Run kinds, of {KINDS}.")
    flags.DEFINE_list("models", list(MODELS), "The shipped models of the zeroshot runs.")
    flags.DEFINE_enum("protocol", "full", list(PROTOCOLS), "Training protocol (module doc).")
    flags.DEFINE_string("workdir", None,
                        "The recording folders (<workdir>/data) and the runs' workdirs "
                        "(<workdir>/<kind>/<name>); default the domain's "
                        "(runs/transfer_study, runs/transfer_study_dev, ...: DOMAINS).")
    flags.DEFINE_string("results", None,
                        "Where the summaries go (<results>/<kind>/<name>/summary.json); "
                        "default the domain's (results/transfer_study, "
                        "results/transfer_study_dev, ...: DOMAINS).")


# ------------------------------------------------------------------------- the data


def held_out_data_config(seed: int = HELD_OUT_SEED, randomize: dict | None = None):
    """The data block of the held-out domain (module docstring) with data seed ``seed``
    (:data:`DEV_SEED`: the development domain) and the ``data.randomize`` block
    ``randomize`` (default :data:`HELD_OUT_RANDOMIZE`), cached in ``$PIDIO_CACHE``."""
    from experiments.configs import common, synthetic_general

    config = synthetic_general.get_config("accurate")
    common.override(config, {"data.seed": int(seed), "data.rate_hz": HELD_OUT_RATE_HZ,
                             "data.size": HELD_OUT_SIZE, "data.cache_dir":
                             fileio.environment_cache_dir()})
    block = HELD_OUT_RANDOMIZE if randomize is None else randomize
    common.override(config, {f"data.randomize.{k}": v for k, v in block.items()})
    return config.data


def held_out_sequences(seed: int = HELD_OUT_SEED, randomize: dict | None = None) -> dict:
    """{"train": [...], "test": [...]}: the held-out domain's whole sequences (no validation
    tail split off) at :data:`HELD_OUT_RATE_HZ`, through the synthetic source's ``load``, with
    data seed ``seed`` and the block ``randomize`` (:func:`held_out_data_config`)."""
    from pidio_jax import schema
    from pidio_jax.data import sources

    d = held_out_data_config(seed, randomize)
    schema.check_data(d)
    ids = {"train": tuple(d.splits.train), "test": tuple(d.splits.test), "val": ()}
    seqs = sources.get(d.source).load(d, ids)
    return {"train": seqs["train"], "test": seqs["test"]}


def take_minutes(lengths, minutes: float, rate_hz: float, start: int = 0) -> list[tuple[int, int]]:
    """Which samples of the recordings of ``lengths`` (samples each) make exactly ``minutes``
    of data at ``rate_hz`` (``round(minutes * 60 * rate_hz)`` samples): whole recordings from
    index ``start`` on, wrapping round, the last one cut to fit.

    Returns:
      [(recording index, samples taken from its start), ...] in the order taken.

    Raises:
      ValueError: the recordings hold fewer samples than asked.
    """
    want = int(round(float(minutes) * 60.0 * float(rate_hz)))
    lengths = [int(n) for n in lengths]
    if want > sum(lengths):
        raise ValueError(f"{minutes} min at {rate_hz:g} Hz is {want} samples; the recordings "
                         f"hold {sum(lengths)}")
    out, left = [], want
    for j in range(len(lengths)):
        if left <= 0:
            break
        i = (int(start) + j) % len(lengths)
        n = min(lengths[i], left)
        out.append((i, n))
        left -= n
    return out


def seed_start(seed: int, n_recordings: int, seeds: int) -> int:
    """The recording seed ``seed`` of ``seeds`` starts its minutes at."""
    return (int(seed) * int(n_recordings)) // max(int(seeds), 1)


def recording_name(seq_name: str) -> str:
    """A file stem for a sequence name ("handheld/data1/imu2" -> "data1_imu2")."""
    name = seq_name.split("/", 1)[1] if seq_name.startswith("handheld/") else seq_name
    return name.replace("/", "_")


def mark_path(folder: str) -> str:
    """The mark of a recording folder: ``<folder>.json`` beside it (inside, the recordings
    source would name it as a file of no recording format)."""
    return os.path.normpath(folder) + ".json"


def folder_done(folder: str) -> dict | None:
    """The mark (:func:`mark_path`) of a written recording folder, or None when it is not
    written."""
    path = mark_path(folder)
    return fileio.read_json(path) if os.path.isfile(path) else None


def write_folder(folder: str, pieces: list[tuple[str, object]], about: dict) -> dict:
    """Writes each ``(name, ImuSequence)`` of ``pieces`` as ``NAME.csv`` + ``NAME.tum`` into
    ``folder``, then its mark ``<folder>.json`` (:func:`mark_path`: ``about`` and each
    recording's samples and seconds); a folder already marked written is reused as it is.
    Returns its mark."""
    from pidio_jax import lie
    from pidio_jax.data import tum

    done = folder_done(folder)
    if done is not None:
        return done
    fileio.ensure_dir(folder)
    rows = []
    for name, seq in pieces:
        quat = np.asarray(lie.matrix_to_quat_xyzw(np.asarray(seq.rot, np.float64)), np.float64)
        tum.write_csv_tum(os.path.join(folder, f"{name}.csv"), seq.t, seq.gyro, seq.acc,
                          seq.t, seq.pos, quat)
        rows.append({"name": name, "samples": int(seq.t.size),
                     "seconds": float(seq.t.size) / float(MODEL_RATE_HZ)})
    mark = {**about, "recordings": rows,
            "samples": int(sum(r["samples"] for r in rows)),
            "minutes": float(sum(r["samples"] for r in rows)) / (60.0 * MODEL_RATE_HZ)}
    fileio.write_json(mark_path(folder), mark)
    return mark


def train_folder_name(minutes: int, seed: int) -> str:
    return f"train_{minutes}min_seed{seed}"


def prepare_data(root: str, sizes, seeds: int, data_seed: int = HELD_OUT_SEED,
                 randomize: dict | None = None) -> dict:
    """The recording folders of the study under ``root`` (module docstring) from the domain
    of data seed ``data_seed`` and block ``randomize`` (default :data:`HELD_OUT_RANDOMIZE`),
    each written once: {"test": folder, (minutes, seed): folder}.

    Raises:
      UserError: ``root`` holds folders written from another domain (another data seed or
        ``data.randomize`` block).
    """
    from pidio_jax import resample
    from pidio_jax.errors import UserError

    test = os.path.join(root, "test")
    wanted = {(m, k): os.path.join(root, train_folder_name(m, k))
              for m in sizes for k in range(seeds)}
    out = {"test": test, **wanted}

    block = HELD_OUT_RANDOMIZE if randomize is None else randomize
    about = {"held_out": {"seed": int(data_seed), "rate_hz": HELD_OUT_RATE_HZ,
                          "size": HELD_OUT_SIZE, "randomize": block},
             "resampled_to_hz": MODEL_RATE_HZ}
    want = json.loads(json.dumps(about["held_out"]))  # as a mark holds it (tuples as lists)
    for folder in (test, *wanted.values()):
        have = (folder_done(folder) or {}).get("held_out")
        if have is None or have == want:
            continue
        if int(have.get("seed", -1)) != int(data_seed):
            why = f"the domain of data seed {have.get('seed')}, not {data_seed}"
        else:
            why = "another data.randomize block"
        raise UserError(f"{folder}: written from {why}; use another --workdir for this domain")
    if folder_done(test) is not None and all(folder_done(f) is not None
                                             for f in wanted.values()):
        return out
    t0 = time.time()
    seqs = held_out_sequences(data_seed, block)
    at_rate = {split: [resample.resample_sequence(s, MODEL_RATE_HZ) for s in seqs[split]]
               for split in ("train", "test")}
    print(f"held-out domain: {len(at_rate['train'])} training and {len(at_rate['test'])} "
          f"test recordings at {HELD_OUT_RATE_HZ} Hz, resampled to {MODEL_RATE_HZ} Hz "
          f"({time.time() - t0:.0f} s)", flush=True)
    write_folder(test, [(recording_name(s.name), s) for s in at_rate["test"]],
                 {**about, "split": "test"})
    train = at_rate["train"]
    lengths = [s.t.size for s in train]
    for (m, k), folder in wanted.items():
        taken = take_minutes(lengths, m, MODEL_RATE_HZ, seed_start(k, len(train), seeds))
        pieces = [(f"{j:02d}_{recording_name(train[i].name)}", train[i].slice(0, n))
                  for j, (i, n) in enumerate(taken)]
        write_folder(folder, pieces, {**about, "split": "train", "minutes_asked": m,
                                      "seed": k, "start_recording": seed_start(
                                          k, len(train), seeds)})
    return out


# ------------------------------------------------------------------------- runs


def run_name(kind: str, minutes: int | None = None, seed: int | None = None,
             model: str | None = None) -> str:
    return model if kind == "zeroshot" else f"{minutes}min_seed{seed}"


def summary_path(results: str, kind: str, name: str) -> str:
    return os.path.join(results, kind, name, SUMMARY_FILE)


def overrides(kind: str, folder: str, names, seed: int, protocol: str) -> dict:
    """The config overrides of a training run on ``recordings.py:accurate``."""
    return {**ARMS[kind], **PROTOCOLS[protocol], "seed": int(seed), "data.root": folder,
            "data.splits.train": tuple(names)}


def make_config(kind: str, folder: str, names, seed: int, protocol: str):
    from experiments.configs import common, recordings

    return common.override(recordings.get_config("accurate"),
                           overrides(kind, folder, names, seed, protocol))


@functools.lru_cache(maxsize=1)
def provenance() -> dict:
    """The commit the code is at and whether the tracked files are unchanged, when first
    asked (:func:`main` asks before its first run: the code the process runs, whatever is
    committed while it runs)."""
    from experiments import provenance as prov

    return prov.provenance()


def score(workdir: str, which: str, test_folder: str, out: str) -> dict:
    """A model (a workdir or ``pretrained:NAME``) on every recording of ``test_folder``, with
    the metrics of the held-out domain (handheld: displacement error, ATE, RTE 60 s) whatever
    the model's own ``data.domain`` (the ``driving`` model's is driving):
    ``{"metrics": the averages over the recordings, "sequences": per recording, "step_nees":
    the mean NEES of the predicted steps, "filter": {"average": {row: {ate, rte_60s, nees}},
    "sequences": ...}, "step"}``.

    What ``experiments.evaluate --data=test_folder --out=out`` does
    (:func:`experiments.evaluating.evaluate_into`: the test split the folder's recordings at
    the model's rate, window and chunk, :func:`pidio_jax.evaluation.evaluate_predictor` with
    the head's covariance), then :func:`pidio_jax.predictor.filter_comparison` on each
    recording, averaged over them (:func:`pidio_jax.predictor.average_rows`, as
    :func:`pidio_jax.predictor.evaluate_filter` averages)."""
    from experiments import evaluating
    from pidio_jax import checkpoint as ckpt
    from pidio_jax import data, evaluation, pretrained
    from pidio_jax import workdir as wd
    from pidio_jax.predictor import average_rows, filter_comparison, load_predictor

    path = pretrained.resolve(workdir)
    config = wd.load_valid_config(path)
    config.data.cache_dir = fileio.environment_cache_dir()
    config.data.domain = "handheld"  # the held-out domain's metrics for every model
    d, state = evaluating.recordings_data(config, test_folder)
    config.data = d
    splits = data.load_splits(d, state)
    model, info = ckpt.load_model(path, which=which)
    if model.uncertainty != "diagonal":
        raise ValueError(f"{workdir}: the study's models have the covariance head")
    predict = evaluation.make_predict_fn(model, int(config.eval_batch_size), log_sigma=True)
    fileio.ensure_dir(out)
    res = evaluation.evaluate_predictor(
        lambda w: predict(w.input_view(config.mode, pi_layer=model.pi_layer)), config, out,
        checkpoint=which, step=info["step"], write=True, splits=splits,
        covariance={"source": "head"})
    predictor = load_predictor(path, which)
    per_seq = {}
    for seq in splits["test"]:
        _, rows = filter_comparison(predictor, seq.t, seq.gyro, seq.acc, seq.rot, seq.pos,
                                    driving=False, check_inputs=False)
        if rows:
            per_seq[seq.name] = rows
    average = average_rows(per_seq)
    unc = res.get("uncertainty") or {}
    nees = (unc.get("average") or unc).get("nees")
    return {"metrics": dict(res["average"]), "sequences": res["sequences"],
            "step_nees": nees, "step": int(res["step"]),
            "filter": {"average": average, "sequences": per_seq, "sigma_source": "head",
                       "init": "truth"}}


def run_training(kind: str, minutes: int, seed: int, folders: dict, protocol: str,
                 workdir: str) -> dict:
    """Trains (or resumes) and scores one fine-tuned or from-scratch run; its summary."""
    from pidio_jax import data, schema, training
    from pidio_jax import workdir as wd

    folder = folders[(minutes, seed)]
    mark = folder_done(folder)
    names = [r["name"] for r in mark["recordings"]]
    config = make_config(kind, folder, names, seed, protocol)
    data.resolve(config.data)  # the recordings' rate (measured), then the whole config checked
    schema.validate(config)
    t0 = time.time()
    out = training.train_and_evaluate(config, workdir)
    trained_s = time.time() - t0
    seconds, epochs = wd.training_time(workdir)
    scored = score(workdir, "latest", folders["test"], workdir + "_heldout")
    return {
        "kind": kind, "minutes": minutes, "seed": seed, "protocol": protocol,
        "overrides": overrides(kind, folder, names, seed, protocol), "workdir": workdir,
        "data": {"folder": folder, "minutes": mark["minutes"], "samples": mark["samples"],
                 "recordings": mark["recordings"], "start_recording": mark["start_recording"]},
        "test_folder": folders["test"], "epochs": epochs, "best_step": out.get("best_step"),
        "training_time_s": round(seconds, 1), "train_call_s": round(trained_s, 1),
        **scored, "elapsed_s": round(time.time() - t0, 1), "code": provenance(),
    }


def run_zeroshot(model: str, folders: dict, workdir: str) -> dict:
    """Scores the shipped model ``model`` on the held-out test folder; its summary."""
    t0 = time.time()
    scored = score(f"pretrained:{model}", "latest", folders["test"], workdir)
    return {"kind": "zeroshot", "model": model, "test_folder": folders["test"], **scored,
            "elapsed_s": round(time.time() - t0, 1), "code": provenance()}


def choose(runs: dict) -> tuple[str | None, dict]:
    """The rule that chooses the fine-tuning recipe on the development domain's runs: of
    the pretrained arms, the one better than ``scratch`` (a lower displacement error at the
    same size and seed) on the most (size, seed) pairs, ties broken by the lower mean
    displacement error over those pairs.

    Args:
      runs: ``{kind: {(minutes, seed): summary}}`` (``scratch`` and any pretrained arms).

    Returns:
      (the chosen kind, or None without a pretrained arm compared with ``scratch``;
      ``{kind: (wins, pairs compared, mean displacement error over them)}``).
    """
    scratch = runs.get("scratch", {})
    score = {}
    for kind, mine in runs.items():
        if kind in ("scratch", "zeroshot") or kind not in ARMS:
            continue
        pairs = [(s["metrics"]["disp_err"], scratch[key]["metrics"]["disp_err"])
                 for key, s in mine.items() if key in scratch]
        if pairs:
            score[kind] = (sum(int(a < b) for a, b in pairs), len(pairs),
                           float(np.mean([a for a, _ in pairs])))
    if not score:
        return None, score
    return min(score, key=lambda k: (-score[k][0], score[k][2])), score


def describe(s: dict) -> str:
    """One line of a run's numbers."""
    m, f = s["metrics"], s["filter"]["average"]
    return (f"disp. err. {m['disp_err']:.2f} %, ATE {m['ate']:.2f} m, RTE 60 s "
            f"{m['rte_60s']:.2f} m; filter ATE {f['filter']['ate']:.2f} m, RTE 60 s "
            f"{f['filter']['rte_60s']:.2f} m; IMU alone ATE {f['IMU alone']['ate']:.2f} m "
            f"({s['elapsed_s']:.0f} s)")


def plan(kinds, sizes, seeds: int, models) -> list[tuple[str, str, dict]]:
    """The runs, in order: (kind, name, arguments)."""
    out = []
    if "zeroshot" in kinds:
        out += [("zeroshot", run_name("zeroshot", model=m), {"model": m}) for m in models]
    for m in sizes:
        for k in range(seeds):
            for kind in ARMS:
                if kind in kinds:
                    out.append((kind, run_name(kind, m, k), {"minutes": m, "seed": k}))
    return out


def pending(runs, results: str) -> tuple[list, list]:
    """(runs without a summary, runs with one) of :func:`plan`'s list."""
    todo, done = [], []
    for run in runs:
        (done if os.path.isfile(summary_path(results, run[0], run[1])) else todo).append(run)
    return todo, done


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"Too many command-line arguments: {argv[1:]}")
    from pidio_jax.errors import UserError

    for name, given, known in (("kinds", FLAGS.kinds, KINDS), ("models", FLAGS.models, MODELS)):
        bad = sorted(set(given) - set(known))
        if bad:
            raise UserError(f"--{name}: unknown {bad}; expected some of {known}")
    try:
        sizes = [int(m) for m in FLAGS.sizes]
    except ValueError:
        raise UserError(f"--sizes={','.join(FLAGS.sizes)}: want whole minutes") from None
    if FLAGS.seeds < 1 or any(m < 1 for m in sizes):
        raise UserError("--seeds and --sizes: want at least 1")
    runs = plan(FLAGS.kinds, sizes, FLAGS.seeds, FLAGS.models)
    domain = DOMAINS[FLAGS.domain]
    data_seed = domain["seed"]
    workdir, results = FLAGS.workdir or domain["workdir"], FLAGS.results or domain["results"]
    code = provenance()  # the commit of the code this process runs
    print(f"code at {code['commit']} (tracked files unchanged: {code['tree_clean']}); the "
          f"{FLAGS.domain} domain (data seed {data_seed})")
    todo, done = pending(runs, results)
    for kind, name, _ in done:
        print(f"{kind} {name}: done ({summary_path(results, kind, name)}), skipped")
    if not todo:
        print(f"0 runs done, {len(done)} skipped (summaries under {results})")
        return
    folders = prepare_data(os.path.join(workdir, "data"), sizes, FLAGS.seeds, data_seed,
                           domain["randomize"])
    t_start = time.time()
    for i, (kind, name, args) in enumerate(todo):
        wdir = os.path.join(workdir, kind, name)
        if kind == "zeroshot":
            summary = run_zeroshot(args["model"], folders, wdir)
        else:
            summary = run_training(kind, args["minutes"], args["seed"], folders,
                                   FLAGS.protocol, wdir)
        summary = {**summary, "domain": FLAGS.domain, "data_seed": data_seed}
        path = summary_path(results, kind, name)
        fileio.ensure_dir(os.path.dirname(path))
        fileio.write_json(path, summary)
        print(f"[{i + 1}/{len(todo)}, {time.time() - t_start:.0f} s] {kind} {name}: "
              f"{describe(summary)} -> {path}", flush=True)
    print(f"{len(todo)} runs done, {len(done)} skipped (summaries under {results})")


if __name__ == "__main__":
    _define_flags()
    cli.run(main, config_flag=None)
