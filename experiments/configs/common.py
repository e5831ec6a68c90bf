"""Shared builder of the experiment configs (big_vision style: ``get_config(arg)``).

The domain configs (``synthetic_driving.py``, ``synthetic_handheld.py``,
``synthetic_aggressive.py``, ``kitti.py``, ``oxiod.py``, ``euroc.py``) call :func:`build_config`
with their data source name. ``arg`` is a
comma-separated string: the first item is the input mode (``raw`` | ``forster`` | ``accurate``),
later items are variants:

- ``quick``: a run of about a minute on 2 CPU cores (small synthetic data, few epochs, a random
  subset of the training windows); for smoke runs, not for results.
- ``main``: the recommended main job (a few minutes on 2 CPU cores, shows raw vs PI).
- ``paper``: the paper's protocol with validation-based early stopping: hidden 128, every
  training window (stride 10), Adam 1e-3, dropout 0.25, up to 100 epochs, stopping after
  ``PAPER_PATIENCE`` epochs without a lower validation loss (the best checkpoint is evaluated).
- ``e2e`` (PI modes): the end-to-end PI-Net (``model.pi_layer=True``): raw windows in, PI
  features and a learned IMU calibration inside the model; combines with the others
  (``accurate,paper,e2e``).

Every field can be overridden on the command line, e.g. ``--config.num_epochs=10`` or
``--config.data.size=medium``. ``--config.data.rate_hz=20`` (synthetic sources: 10, 20, 50, 100,
200, 250, 500 or 1000 Hz) changes the IMU rate, and with it ``data.window`` (2 s),
``data.chunk`` and ``data.stride_train`` (0.1 s) and ``data.stride_eval`` (2 s), which are
references to the rate (see :func:`pidio_jax.data.get_data_config`); a field set explicitly
keeps its value. The ``paper`` variant's every-window training stride is one 0.1 s step at the
rate too.
"""

from __future__ import annotations

import ml_collections

from pidio_jax import schema
from pidio_jax.data import sources
from pidio_jax.errors import ConfigError
from pidio_jax.schema import MODES

VARIANTS = ("quick", "main", "paper", "e2e")
#: The ``quick`` variant of the synthetic domains: the medium size.
SYNTHETIC_QUICK = {"data.size": "medium"}


def main_job(size: str) -> dict:
    """The ``main`` variant's overrides of the synthetic domains (the same settings for every
    domain and model): data size ``size``, a random 4096-window subset of the training
    windows, 10 epochs with a cosine learning rate, hidden 64."""
    return {
        "data.size": size, "num_epochs": 10, "max_train_windows": 4096, "batch_size": 32,
        "max_val_windows": 512, "model.hidden": 64, "model.fc_features": (64,),
        "optim.schedule": "cosine",
    }
#: Early-stopping patience (epochs) of the ``paper`` variant. The paper trains 100 epochs and
#: does not say how it picked the model; 5 epochs keeps a 3-seed table near the CPU budget.
PAPER_PATIENCE = 5
#: The package's data sources (experiments/configs/<domain>.py), named the same in every flag
#: and file: the registry's (:data:`pidio_jax.registry.REGISTRY`) when this module loads.
DOMAINS = sources.names()


def parse_arg(arg: str | None) -> tuple[str, set[str]]:
    """Splits ``"accurate,quick"`` into ("accurate", {"quick"})."""
    items = [a.strip() for a in (arg or "accurate").split(",") if a.strip()]
    mode, variants = (items[0] if items else "accurate"), set(items[1:])
    if mode not in MODES:
        raise ConfigError(f"config arg: first item must be one of {MODES}, got {mode!r}")
    if "e2e" in variants and mode == "raw":
        raise ConfigError("config arg: variant 'e2e' (the end-to-end PI-Net) needs mode "
                          "'forster' or 'accurate', not 'raw'")
    unknown = variants - set(VARIANTS)
    if unknown:
        raise ConfigError(f"config arg: unknown variants {sorted(unknown)}; known: {VARIANTS}")
    return mode, variants


def _data_config(source: str) -> ml_collections.ConfigDict:
    from pidio_jax import data  # the source's block is its registry entry's (data.sources)

    return data.get_data_config(source)


def _filter_block() -> ml_collections.ConfigDict:
    """The ``filter`` block: the schema's defaults, its None overrides typed as floats so that
    ``--config.filter.gyro_noise_density=1e-4`` parses."""
    from ml_collections import config_dict

    block = ml_collections.ConfigDict()
    for key, value in schema.defaults("filter").items():
        block[key] = config_dict.placeholder(float) if value is None else value
    return block


def build_config(source: str, arg: str | None, *, quick_overrides=None, main_overrides=None):
    """The config of one domain and one input mode (paper defaults unless a variant says)."""
    mode, variants = parse_arg(arg)
    config = ml_collections.ConfigDict()
    # Input mode: "raw" (IO-Net), "forster" or "accurate" (PI-Net).
    config.mode = mode
    # Seed of the parameter init, the shuffling and the dropout.
    config.seed = schema.BY_PATH["seed"].default
    # Data block of pidio_jax.data.get_data_config: source, root, splits, rate_hz (100),
    # window (200), chunk (10), stride_train (10), stride_eval (200) (the last four follow
    # rate_hz: 2 s / 0.1 s / 0.1 s / 2 s), size, seed, noise, intrinsics, cache_dir.
    config.data = _data_config(source)
    # Network (paper Sec. IV-A): bi-LSTM with 128 units per direction, dropout 0.25 before the
    # FC head; fc_features are the hidden FC widths; unroll only changes speed. pi_layer (PI
    # modes): the end-to-end PI-Net, which computes its PI features from raw windows inside the
    # model through a learned IMU calibration (pidio_jax.layers.PIFeatures, calibrate=True).
    config.model = schema.defaults("model")
    # Adam 1e-3 (paper); schedule constant|cosine|exponential (decay: the exponential
    # schedule's factor over the run), clip_norm 0 = no clipping. calib_*: the learned
    # calibration of model.pi_layer (its own Adam rate and decay towards the identity, the
    # weights of the rotation / velocity consistency terms, per-recording bias offsets, and
    # "adam" or "gauss_newton"; pidio_jax.calibration).
    config.optim = schema.defaults("optim")
    # The error-state EKF of predict/evaluate --filter (pidio_jax.filter): a parameter preset
    # and its fields overridden (None: the preset's value).
    config.filter = _filter_block()
    # The run: batch_size 64 windows (not given in the paper), eval_batch_size 256, 100 epochs
    # ("our models converged after 100 epochs"), no early stopping, every window, the loss Σ
    # floor sigma_floor 0.1 (pidio_jax.losses.regularized_covariance: the empirical Σ of
    # driving labels has a condition number ~1e7), log every 50 steps, no step limit,
    # allow_config_change False, eval_checkpoint "best", init_from "" (from scratch; a workdir
    # [:best|:latest|:N] initialises the network from its checkpoint) and
    # init_from_normalization "source". Each field's rule and doc: pidio_jax.schema.FIELDS.
    for key, value in schema.defaults("").items():
        if key != "seed":
            config[key] = value

    if "quick" in variants:
        override(config, dict(
            num_epochs=3, max_train_windows=1024, max_val_windows=256, log_every_steps=8,
            batch_size=32,
        ))
        override(config, quick_overrides or {})
    if "main" in variants:
        override(config, main_overrides or {})
    if "paper" in variants:
        override(config, dict(num_epochs=100, max_train_windows=-1, max_val_windows=-1,
                              early_stopping_patience=PAPER_PATIENCE))
        # every training window: stride one 0.1 s step at the data rate (10 samples at 100 Hz)
        step = config.data.get_ref("rate_hz") // 10
        override(config, {"model.hidden": 128, "model.dropout": 0.25, "optim.lr": 1e-3,
                          "optim.schedule": "constant", "data.stride_train": step})
    if "e2e" in variants:
        override(config, {"model.pi_layer": True})
    return config


def override(config: ml_collections.ConfigDict, overrides: dict) -> ml_collections.ConfigDict:
    """Sets ``{"a.b": value}`` fields of ``config`` in place (the one override path: variants
    here, ``--config.a.b=value`` flags in the mains). An unknown field is a ConfigError."""
    for key, value in overrides.items():
        node = config
        *path, last = key.split(".")
        for i, p in enumerate(path + [last]):
            if not hasattr(node, "keys") or p not in node:
                raise ConfigError(f"the config has no field {'.'.join(path[:i] + [p])!r}")
            if i < len(path):
                node = node[p]
        node[last] = value
    return config
