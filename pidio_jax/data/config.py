"""Per-domain ml_collections data configs and split loading."""

from __future__ import annotations

import logging
import os

import ml_collections
import numpy as np

from pidio_jax import schema
from pidio_jax.data import sources
from pidio_jax.data.types import ImuSequence
from pidio_jax.data.windows import split_validation
from pidio_jax.errors import ConfigError
from pidio_jax.schema import STEP_S, WINDOW_S

log = logging.getLogger(__name__)


def _noise_cfg(noise) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(noise.as_dict())


def get_data_config(name: str) -> ml_collections.ConfigDict:
    """The data block of the source ``name`` (one of :func:`pidio_jax.data.sources.names`:
    synthetic_driving, synthetic_handheld, synthetic_aggressive, kitti, oxiod, euroc,
    recordings, or the name of a module that declares its source,
    :func:`pidio_jax.data.sources.find_module`): the fields every source shares, the defaults
    of the source's own fields (:attr:`pidio_jax.registry.Source.fields`), then its splits
    (:attr:`pidio_jax.registry.Source.data_block`).

    Fields:
      source: same as ``name``.
      root: dataset root for the real sources (default: the source's environment variable,
        :attr:`pidio_jax.data.sources.Source.root_env`; "" for synthetic).
      splits: ``train``/``val``/``test`` tuples of sequence ids (val empty: use val_fraction);
        ``--config.data.splits.test="('drive_05',)"`` sets one from the command line.
      val_fraction: tail fraction of each training sequence held out for validation.
      rate_hz: IMU rate, Hz, the default of the source's rate rule
        (:attr:`pidio_jax.registry.Source.rate`: 100; euroc 200; recordings 0 until measured).
        Synthetic sources: any of :data:`pidio_jax.schema.RATE_OPTIONS` (10, 20, 50, 100, 200,
        250, 500, 1000), point samples of the 1 kHz truth (see
        :func:`pidio_jax.data.synthetic.simulate_sequence`); real sources: their recordings'
        rate only.
      window (200), chunk (10), stride_train (10), stride_eval (200) at 100 Hz: by default
        they follow ``rate_hz`` (ml_collections references: window = stride_eval = 2 s =
        2 rate_hz samples, chunk = stride_train = 0.1 s = rate_hz / 10 samples), so
        ``--config.data.rate_hz=20`` alone gives window 40, chunk 2, stride_train 2,
        stride_eval 40, and euroc (200 Hz) window 400, chunk 20, stride_train 20, stride_eval
        400. A field set explicitly (``--config.data.window=40``) keeps its value whatever the
        rate.
      size: synthetic size ("full" | "medium" | "small" | float scale).
      seed: synthetic generation seed.
      noise: synthetic sensor model (see :class:`pidio_jax.data.sensors.SensorNoise`).
      intrinsics: synthetic device errors, "none" (default) | "device": "device" applies the
        domain's fixed scale-factor, misalignment and bias errors
        (:data:`pidio_jax.data.sensors.DEVICE_INTRINSICS`), the same for every sequence;
        the real sources accept only "none" (their recordings carry their device's own errors).
      sampling: synthetic IMU samples, "point" (default) | "average" (see
        :func:`pidio_jax.data.synthetic.simulate_sequence`); the real sources accept only
        "point" (this option does not resample recordings).
      cache_dir: cache folder ("" disables caching); default ``$PIDIO_CACHE`` or
        ``~/.cache/pidio_jax``.
      gap_threshold: KITTI gap split threshold, s.
      max_bridge_s: OxIOD Vicon dropouts up to this long (s) are bridged by interpolation.
      domain: "driving" | "handheld" | "aggressive" | "mav" (euroc).
      align_vicon (oxiod only): estimate and remove the Vicon-to-IMU rotation and time offset
        (default True; see :func:`pidio_jax.data.oxiod.read_oxiod_recording`).

    The defaults that are the same for every source are :mod:`pidio_jax.schema`'s.
    """
    source = sources.get(name)
    common = schema.defaults("data")  # size, seed, intrinsics, ..., max_bridge_s
    c = ml_collections.ConfigDict()
    c.source = name
    c.root = ""
    # IMU rate (Hz); the window, chunk and strides below follow it (2 s / 0.1 s) unless set.
    c.rate_hz = source.rate.default
    rate = c.get_ref("rate_hz")
    steps = int(round(1.0 / STEP_S))  # odometry steps per second (10)
    c.window = rate * int(round(WINDOW_S))
    c.chunk = rate // steps
    c.stride_train = rate // steps
    c.stride_eval = rate * int(round(WINDOW_S))
    for field in ("size", "seed", "intrinsics", "sampling", "val_fraction"):
        c[field] = common[field]
    c.cache_dir = os.environ.get(
        "PIDIO_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "pidio_jax")
    )
    c.gap_threshold = common["gap_threshold"]
    c.max_bridge_s = common["max_bridge_s"]
    c.splits = ml_collections.ConfigDict()
    c.splits.val = tuple(schema.BY_PATH["data.splits.val"].default)
    c.domain = source.domain
    c.noise = _noise_cfg(source.noise)  # unused by the real sources
    for f in source.fields:  # the source's own fields, at their defaults
        *parents, last = f.path.split(".")[1:]
        node = c
        for p in parents:
            if p not in node:
                node[p] = ml_collections.ConfigDict()
            node = node[p]
        node[last] = f.default
    source.data_block(c)
    c.root = sources.default_root(source)
    return c


def new_load_state(data_cfg: ml_collections.ConfigDict):
    """The object one load of ``data_cfg``'s source shares between its :func:`resolve` and
    :func:`load_splits` (:attr:`pidio_jax.registry.Source.load_state`: what it read and said),
    or None for a source that shares nothing. Drop it once the load is done: it may hold what
    the resolve read."""
    source = schema.source_of(data_cfg.get("source"))
    return None if source is None or source.load_state is None else source.load_state()


def take_saved_rate(data_cfg: ml_collections.ConfigDict, saved: dict | None) -> bool:
    """For a source whose rate is measured from its files (``data.rate_hz=0``), sets
    ``data_cfg.rate_hz`` to the rate of ``saved`` (the data block a workdir's run saved, of the
    same source), so that a rerun of a finished run is recognised without reading a file; True
    when it did (the caller sets ``rate_hz`` back to 0 and calls :func:`resolve` when the run
    is not finished). False, changing nothing, for any other source, a set rate, or no usable
    saved rate."""
    source = schema.source_of(data_cfg.get("source"))
    if source is None or source.rate.kind != "measured" or int(data_cfg.rate_hz) != 0:
        return False
    rate = (saved or {}).get("rate_hz")
    if (saved or {}).get("source") != data_cfg.source or type(rate) is not int or rate <= 0:
        return False
    data_cfg.rate_hz = rate
    return True


def resolve(data_cfg: ml_collections.ConfigDict, state=None) -> None:
    """Fills, in place, the fields of a data block that its source measures from its files
    (:attr:`pidio_jax.registry.Source.resolve`: the recordings' ``rate_hz``, and with it
    the window, chunk and strides); nothing for the other sources. ``state``: the load's
    :func:`new_load_state`, so that the files read here are not read again by
    :func:`load_splits` given the same state.

    Raises:
      DataRootError: a measuring source's root is not set or not a folder.
      DataFormatError, ConfigError: the source's own (recordings at different rates).
    """
    source = schema.source_of(data_cfg.get("source"))  # a source module found by its name
    if source is None:
        return  # the config check names an unknown source
    if source.resolve is None:
        return
    if source.root_env:
        sources.check_root(source.name, data_cfg.root)
    if source.load_state is not None and state is not None:
        source.resolve(data_cfg, state)
    else:
        source.resolve(data_cfg)


def load_splits(data_cfg: ml_collections.ConfigDict, state=None) -> dict[str, list[ImuSequence]]:
    """Load the train/val/test sequences described by a data config (``state``: the load's
    :func:`new_load_state`, given to :func:`resolve` too; default: a new one).

    The source's :attr:`~pidio_jax.data.sources.Source.load` reads (or generates) the sequences
    of the ids in ``splits.train``, ``splits.test`` and ``splits.val``.

    Validation: the sequences named in ``splits.val`` when non-empty, otherwise the last
    ``val_fraction`` of every training sequence (a contiguous tail, see
    :func:`pidio_jax.data.windows.split_validation`; only tails of at least 2 s + 1 sample at
    ``data.rate_hz``, 201 samples at 100 Hz).

    Returns:
      {"train": [...], "val": [...], "test": [...]} lists of ImuSequence.

    Raises:
      ConfigError: a bad ``data.intrinsics`` (see :func:`check_intrinsics`) or
        ``data.rate_hz`` (see :func:`check_rate`).
      DataRootError: a real source's root is not set or does not exist (see
        :func:`pidio_jax.data.sources.check_root`).
      ValueError: an unknown source, or a sequence id the source does not have.
    """
    state = new_load_state(data_cfg) if state is None else state
    resolve(data_cfg, state)
    schema.check_data(data_cfg)  # once per run: training's validation ran it already
    source = sources.get(data_cfg.source)
    if source.root_env:
        sources.check_root(source.name, data_cfg.root)
    val_ids = tuple(data_cfg.splits.get("val", []) or [])
    ids = {"train": tuple(data_cfg.splits.train), "test": tuple(data_cfg.splits.test),
           "val": val_ids}
    seqs = (source.load(data_cfg, ids) if source.load_state is None or state is None
            else source.load(data_cfg, ids, state))
    train, test, val = seqs["train"], seqs["test"], seqs["val"]
    if not val_ids:  # tails that hold at least one window (201 samples at 100 Hz)
        min_tail = int(data_cfg.window) + 1
        train, val = split_validation(train, float(data_cfg.val_fraction), min_samples=min_tail)
        if not val and train:
            raise ConfigError(
                f"config field data.val_fraction={data_cfg.val_fraction!r}: must leave at least "
                f"one validation window ({min_tail} samples at the end of a training sequence); "
                "no training sequence has a tail that long")
    return {"train": train, "val": val, "test": test}


def check_window_counts(config, n_train: int, n_val: int) -> None:
    """Checks a config against the number of windows its data gave (after the subsets of
    ``max_train_windows`` / ``max_val_windows``).

    Raises:
      ConfigError: no validation window (naming ``data.val_fraction``), or no training window.

    Logs one warning when ``batch_size`` exceeds the training windows (the batch is then all
    of them).
    """
    if n_val < 1:
        raise ConfigError(
            f"config field data.val_fraction={config.data.val_fraction!r}: must leave at least "
            f"one validation window of data.window={config.data.window} samples (got none)")
    if n_train < 1:
        raise ConfigError("the training split holds no window of data.window="
                          f"{config.data.window} samples")
    if int(config.batch_size) > n_train:
        log.warning("config field batch_size=%s is larger than the %d training windows; each "
                    "batch holds all of them", config.batch_size, n_train)


def load_windows(config, *, sequences: bool = True, state=None) -> dict:
    """Windows of the train / val splits of a training config and the sequences of all splits:
    {"train": Windows, "val": Windows, "sequences": :func:`load_splits`, "manifest": what the
    splits hold (:func:`pidio_jax.data.manifest.describe`)}. With ``sequences`` False the
    sequences are left out, so their float64 arrays are released once the windows' float32
    streams exist. ``state``: as :func:`load_splits`."""
    from pidio_jax.data import manifest
    from pidio_jax.data.windows import make_windows

    d = config.data
    splits = load_splits(d, state)
    cache = d.cache_dir or None
    out = {"manifest": manifest.describe(splits, d)}
    for split, stride in (("train", d.stride_train), ("val", d.stride_eval)):
        if not splits[split]:
            raise ConfigError(f"the {split!r} split of data source {d.source!r} is empty")
        out[split] = make_windows(
            splits[split], window=d.window, chunk=d.chunk, stride=stride, cache_dir=cache
        )
        splits[split] = None if not sequences else splits[split]
    if sequences:
        out["sequences"] = splits
    return out


def subset(n: int, limit: int, seed: int) -> np.ndarray:
    """Deterministic subset of ``limit`` indices of range(n) (all when limit <= 0)."""
    if limit <= 0 or limit >= n:
        return np.arange(n)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    return np.sort(rng.choice(n, size=limit, replace=False))


def training_arrays(config, state=None) -> dict:
    """The train and val windows of a training config and the subsets it trains and validates
    on (``max_train_windows``, ``max_val_windows``); the float64 sequences are released.
    ``state``: as :func:`load_splits`.

    Returns:
      dict with ``train`` / ``val``: :class:`pidio_jax.data.Windows` (flat streams),
      ``train_index`` / ``val_index``: (W',) int64 the subsets' windows, ascending (what the
      loop trains and validates on, and what a :class:`pidio_jax.steps.Extension` takes its
      arrays from), and ``manifest`` (:func:`pidio_jax.data.manifest.describe`).
    """
    windows = load_windows(config, sequences=False, state=state)
    seed = int(config.seed)
    out = {"manifest": windows["manifest"]}
    for split, limit, s in (("train", config.max_train_windows, seed),
                            ("val", config.max_val_windows, seed + 1)):
        w = windows[split]
        out[split], out[f"{split}_index"] = w, subset(len(w), int(limit), s)
    check_window_counts(config, out["train_index"].size, out["val_index"].size)
    return out
