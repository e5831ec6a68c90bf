"""What ``experiments.evaluate`` does with a shipped model or another output folder: where it
writes (:func:`output_dir`), a folder of recordings as the test split (:func:`recordings_data`)
and the evaluation into that folder (:func:`evaluate_into`). A module without flags, so that
tests and other commands can call it in one process with any command's flags defined."""

from __future__ import annotations

import os

from pidio_jax import evaluation, pretrained
from pidio_jax.errors import ConfigError


def output_dir(spec: str, workdir: str, out: str | None) -> str:
    """Where the evaluation of ``spec`` (resolved to ``workdir``) writes: ``out``, else the
    workdir itself; a shipped model (``pretrained:NAME``) needs an ``out`` outside the
    package's models.

    Raises:
      ConfigError: a shipped model without ``out``, or an ``out`` inside a shipped model.
    """
    if out and pretrained.inside_package(out):
        raise ConfigError(f"--out={out} is inside a model shipped in the package; the "
                          "package's files are never written: give a folder of your own")
    if not out:
        if pretrained.is_pretrained(spec) or pretrained.inside_package(workdir):
            raise ConfigError(f"--workdir={spec} is a model shipped in the package, whose "
                              "files are never written: give --out=DIR for the evaluation "
                              "files")
        return workdir
    return os.path.abspath(out) if os.path.abspath(out) != os.path.abspath(workdir) \
        else workdir


def recordings_data(config, folder: str, *, resample: bool = True):
    """The data block of every recording in ``folder`` as the test split, at the rate, window
    and chunk of the model of ``config`` and with its metrics (``data.domain``): recordings
    more than 1 % off the model's rate are resampled to it when they load
    (``data.resample_hz``, one log line says so), or with ``resample=False`` refused.

    Raises:
      ConfigError: with ``resample=False``, the recordings are sampled at another rate than
        the model's.
      DataRootError, DataFormatError: the folder or a recording cannot be read.
    """
    from pidio_jax import data
    from pidio_jax.data import recordings

    d = data.get_data_config("recordings")
    d.root = folder
    d.domain = "driving" if config.data.domain == "driving" else "handheld"
    d.cache_dir = config.data.cache_dir
    d.resample_hz = int(config.data.rate_hz) if resample else -1
    state = data.new_load_state(d)  # the recordings' LoadLog: what is skipped is said once
    d.splits.test = tuple(name for name, *_ in recordings.list_recordings(folder, state))
    data.resolve(d, state)
    if int(d.rate_hz) != int(config.data.rate_hz):
        raise ConfigError(f"--data={folder}: the recordings are sampled at {d.rate_hz} Hz, "
                          f"the model at {config.data.rate_hz} Hz (--noresample: not "
                          "resampled)")
    d.window, d.chunk = int(config.data.window), int(config.data.chunk)
    d.stride_eval = int(config.data.stride_eval)
    return d, state


def evaluate_into(workdir: str, out: str, *, which: str | None = None,
                  recordings: str | None = None, accept_changed_data: bool = False,
                  resample: bool = True) -> dict:
    """Evaluates the checkpoint ``which`` of ``workdir`` and writes the evaluation files into
    ``out`` (never into ``workdir``): on its own test split (its data record checked, not
    written), or with ``recordings`` on every recording of that folder
    (:func:`recordings_data`). Returns :func:`pidio_jax.evaluation.evaluate`'s dict."""
    from pidio_jax import checkpoint as ckpt
    from pidio_jax import data, fileio, uncertainty
    from pidio_jax import workdir as wd
    from pidio_jax.data import manifest

    config = wd.load_valid_config(workdir)
    config.data.cache_dir = fileio.environment_cache_dir()
    which = str(which or config.eval_checkpoint)
    model, info = ckpt.load_model(workdir, which=which)
    head = model.uncertainty == "diagonal"

    def covariance():  # a model without the head: the fixed Σ of its own validation data
        return {"source": "head"} if head else {
            "source": "fixed", "step": info["step"],
            "sigma": uncertainty.fixed_sigma(workdir, model, info["step"], config, write=False)}

    changed = None
    if recordings:
        cov = covariance()  # before the data block is the folder's
        d, state = recordings_data(config, recordings, resample=resample)
        config.data = d
        splits = data.load_splits(d, state)
    else:
        splits = data.load_splits(config.data)
        if not pretrained.inside_package(workdir):
            changed = manifest.check(workdir, manifest.describe(splits, config.data),
                                     accept=accept_changed_data, record=False)
        cov = covariance()
    predict = evaluation.make_predict_fn(model, int(config.eval_batch_size), log_sigma=head)
    fileio.ensure_dir(out)
    return evaluation.evaluate_predictor(
        lambda w: predict(w.input_view(config.mode, pi_layer=model.pi_layer)), config, out,
        checkpoint=which, step=info["step"], write=True, splits=splits, covariance=cov,
        data_changed=changed)
