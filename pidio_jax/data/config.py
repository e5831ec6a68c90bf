"""Per-domain ml_collections data configs and split loading."""

from __future__ import annotations

import logging
import os

import ml_collections
import numpy as np

from pidio_jax import schema
from pidio_jax.data import readers, splits, synthetic
from pidio_jax.data.types import ImuSequence
from pidio_jax.data.windows import split_validation
from pidio_jax.errors import ConfigError, DataRootError
from pidio_jax.schema import IMU_RATE_HZ, NATIVE_RATE_HZ, SOURCES, STEP_S, WINDOW_S

log = logging.getLogger(__name__)

#: Environment variable read for the default root of each real source.
ROOT_ENV = {"kitti": "KITTI_RAW_ROOT", "oxiod": "OXIOD_ROOT", "euroc": "EUROC_ROOT"}
_ROOT_WHAT = {"kitti": "KITTI raw root (the folder holding the <date> folders)",
              "oxiod": "OxIOD root (the folder holding the <domain>/data*/syn folders)",
              "euroc": "EuRoC root (the folder holding the MH_01.../V2_03... sequence folders)"}


def _noise_cfg(noise: synthetic.SensorNoise) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(noise.as_dict())


def get_data_config(name: str) -> ml_collections.ConfigDict:
    """The data block for ``name`` in :data:`SOURCES` (synthetic_driving, synthetic_handheld,
    synthetic_aggressive, kitti, oxiod, euroc).

    Fields:
      source: same as ``name``.
      root: dataset root for the real sources ("" for synthetic).
      splits: ``train``/``val``/``test`` tuples of sequence ids (val empty: use val_fraction);
        ``--config.data.splits.test="('drive_05',)"`` sets one from the command line.
      val_fraction: tail fraction of each training sequence held out for validation.
      rate_hz: IMU rate, Hz (default 100; euroc 200). Synthetic sources: any of
        :data:`pidio_jax.schema.RATE_OPTIONS` (10, 20, 50, 100, 200, 250, 500, 1000),
        point samples of the 1 kHz truth (see :func:`pidio_jax.data.synthetic.simulate_sequence`);
        real sources: their recordings' rate (:data:`NATIVE_RATE_HZ`) only.
      window (200), chunk (10), stride_train (10), stride_eval (200) at 100 Hz: by default
        they follow ``rate_hz`` (ml_collections references: window = stride_eval = 2 s =
        2 rate_hz samples, chunk = stride_train = 0.1 s = rate_hz / 10 samples), so
        ``--config.data.rate_hz=20`` alone gives window 40, chunk 2, stride_train 2,
        stride_eval 40, and euroc (200 Hz) window 400, chunk 20, stride_train 20, stride_eval
        400. A field set explicitly (``--config.data.window=40``) keeps its value whatever the
        rate.
      size: synthetic size ("full" | "medium" | "small" | float scale).
      seed: synthetic generation seed.
      noise: synthetic sensor model (see :class:`pidio_jax.data.synthetic.SensorNoise`).
      intrinsics: synthetic device errors, "none" (default) | "device": "device" applies the
        domain's fixed scale-factor, misalignment and bias errors
        (:data:`pidio_jax.data.synthetic.DEVICE_INTRINSICS`), the same for every sequence;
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
        (default True; see :func:`pidio_jax.data.readers.read_oxiod_recording`).

    The defaults that are the same for every source are :mod:`pidio_jax.schema`'s.
    """
    if name not in SOURCES:
        raise ValueError(f"unknown data config {name!r}; expected one of {SOURCES}")
    common = schema.defaults("data")  # size, seed, intrinsics, ..., max_bridge_s
    c = ml_collections.ConfigDict()
    c.source = name
    c.root = ""
    # IMU rate (Hz); the window, chunk and strides below follow it (2 s / 0.1 s) unless set.
    c.rate_hz = 100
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
    _SOURCE_BLOCKS[name](c)
    return c


def _driving_block(c: ml_collections.ConfigDict) -> None:
    """synthetic_driving and kitti: every odometry sequence with a 100 Hz extract (not 03),
    the paper's test split."""
    c.domain = "driving"
    c.noise = _noise_cfg(synthetic.DRIVING_NOISE)
    ids = [i for i in splits.KITTI_ODOMETRY_IDS if i not in readers.KITTI_NO_EXTRACT]
    test = list(splits.KITTI_TEST)
    prefix = "drive_" if c.source == "synthetic_driving" else ""
    c.splits.train = tuple(prefix + i for i in ids if i not in test)
    c.splits.test = tuple(prefix + i for i in test)
    if c.source == "kitti":
        c.root = os.environ.get(ROOT_ENV["kitti"], "")


def _euroc_block(c: ml_collections.ConfigDict) -> None:
    c.domain = "mav"
    c.noise = _noise_cfg(synthetic.HANDHELD_NOISE)  # unused by the real sources
    c.rate_hz = NATIVE_RATE_HZ["euroc"]  # window 400, chunk 20, strides 20 / 400
    c.splits.train = tuple(i for i in splits.EUROC_SEQUENCES if i not in splits.EUROC_TEST)
    c.splits.test = tuple(splits.EUROC_TEST)
    c.root = os.environ.get(ROOT_ENV["euroc"], "")


def _aggressive_block(c: ml_collections.ConfigDict) -> None:
    c.domain = "aggressive"
    c.noise = _noise_cfg(synthetic.AGGRESSIVE_NOISE)
    layout = synthetic.domain_layout("aggressive")
    c.splits.train = tuple(n for n, _, s in layout if s == "train")
    c.splits.test = tuple(n for n, _, s in layout if s == "test")


def _handheld_block(c: ml_collections.ConfigDict) -> None:
    """synthetic_handheld and oxiod: the paper's OxIOD handheld test recordings."""
    c.domain = "handheld"
    c.noise = _noise_cfg(synthetic.HANDHELD_NOISE)
    c.splits.test = tuple(f"{d}/imu{j}" for d, j in splits.OXIOD_HANDHELD_TEST)
    if c.source == "synthetic_handheld":
        layout = synthetic.domain_layout("handheld")
        c.splits.train = tuple(n.split("/", 1)[1] for n, _, s in layout if s == "train")
    else:
        c.splits.train = ()  # empty: every sequence found on disk that is not a test one
        c.root = os.environ.get(ROOT_ENV["oxiod"], "")
        # estimate and remove the Vicon-to-IMU rotation and time offset per recording
        # (readers.read_oxiod_recording); False keeps the Vicon object frame as it is
        c.align_vicon = True


_SOURCE_BLOCKS = {"synthetic_driving": _driving_block, "kitti": _driving_block,
                  "euroc": _euroc_block, "synthetic_aggressive": _aggressive_block,
                  "synthetic_handheld": _handheld_block, "oxiod": _handheld_block}


def _parse_oxiod_id(s: str) -> tuple[str, int]:
    folder, imu = s.split("/")
    return folder, int(imu.replace("imu", ""))


def check_root(source: str, root: str) -> str:
    """The dataset root of a real ``source`` ("kitti" | "oxiod" | "euroc"), checked to be a
    folder.

    Raises:
      DataRootError: when ``root`` is empty or is not an existing folder; the message names the
        path tried and both ways to set it (the environment variable and
        ``--config.data.root=/path``).
    """
    how = (f"set the environment variable {ROOT_ENV[source]}=/path or pass "
           "--config.data.root=/path")
    if not root:
        raise DataRootError(f"{source}: the {_ROOT_WHAT[source]} is not set; {how}")
    if not os.path.isdir(root):
        raise DataRootError(
            f"{source}: the {_ROOT_WHAT[source]} {root!r} does not exist or is not a folder; {how}"
        )
    return root


def load_splits(data_cfg: ml_collections.ConfigDict) -> dict[str, list[ImuSequence]]:
    """Load the train/val/test sequences described by a data config.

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
        :func:`check_root`).
    """
    src = data_cfg.source
    schema.check_data(data_cfg)  # once per run: training's validation ran it already
    intrinsics = data_cfg.get("intrinsics", "none")
    sampling = data_cfg.get("sampling", "point")
    rate = int(data_cfg.get("rate_hz", NATIVE_RATE_HZ.get(src, IMU_RATE_HZ)))
    cache = data_cfg.get("cache_dir") or None
    val_ids = list(data_cfg.splits.get("val", []) or [])
    if src.startswith("synthetic_"):
        domain = src.split("_", 1)[1]
        seqs = synthetic.generate_domain(
            domain, size=data_cfg.size, seed=data_cfg.seed, noise=dict(data_cfg.noise),
            intrinsics=intrinsics, rate_hz=rate, sampling=sampling, cache_dir=cache,
        )
        prefix = "handheld/" if domain == "handheld" else ""
        by_name = {s.name: s for s in seqs}

        def pick(ids):
            missing = [i for i in ids if prefix + i not in by_name]
            if missing:
                raise ValueError(f"{src}: unknown sequence ids {missing}")
            return [by_name[prefix + i] for i in ids]

        train, test, val = pick(data_cfg.splits.train), pick(data_cfg.splits.test), pick(val_ids)
    elif src == "kitti":
        check_root(src, data_cfg.root)

        def pick(ids):
            out = []
            for i in ids:
                out += readers.load_kitti_odometry_sequence(
                    data_cfg.root, i, gap_threshold=data_cfg.gap_threshold
                )
            return out

        train, test, val = pick(data_cfg.splits.train), pick(data_cfg.splits.test), pick(val_ids)
    elif src == "oxiod":
        check_root(src, data_cfg.root)
        test_ids = [_parse_oxiod_id(s) for s in data_cfg.splits.test]
        val_items = [_parse_oxiod_id(s) for s in val_ids]
        if data_cfg.splits.train:
            train_items = [_parse_oxiod_id(s) for s in data_cfg.splits.train]
        else:
            found = readers.list_oxiod_sequences(data_cfg.root, data_cfg.domain)
            train_items = [x for x in found if x not in test_ids and x not in val_items]
        align = bool(data_cfg.get("align_vicon", True))
        bridge = float(data_cfg.get("max_bridge_s", 0.2))
        train = readers.load_oxiod(data_cfg.root, train_items, data_cfg.domain, align=align,
                                   max_bridge_s=bridge)
        test = readers.load_oxiod(data_cfg.root, test_ids, data_cfg.domain, align=align,
                                   max_bridge_s=bridge)
        val = readers.load_oxiod(data_cfg.root, val_items, data_cfg.domain, align=align,
                                   max_bridge_s=bridge)
    elif src == "euroc":
        check_root(src, data_cfg.root)
        train, test, val = (readers.load_euroc(data_cfg.root, list(ids)) for ids in
                            (data_cfg.splits.train, data_cfg.splits.test, val_ids))
    else:
        raise ValueError(f"unknown data source {src!r}; expected one of {SOURCES}")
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


def load_windows(config, *, sequences: bool = True) -> dict:
    """Windows of the train / val splits of a training config and the sequences of all splits:
    {"train": Windows, "val": Windows, "sequences": :func:`load_splits`}. With ``sequences``
    False the sequences are left out, so their float64 arrays are released once the windows'
    float32 streams exist."""
    from pidio_jax.data.windows import make_windows

    d = config.data
    splits = load_splits(d)
    cache = d.cache_dir or None
    out = {}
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


def training_arrays(config) -> dict:
    """The train and val windows of a training config and the subsets it trains and validates
    on (``max_train_windows``, ``max_val_windows``); the float64 sequences are released.

    Returns:
      dict with ``train`` / ``val``: :class:`pidio_jax.data.Windows` (flat streams), and
      ``train_index`` / ``val_index``: (W',) int64 the subsets' windows, ascending (what the
      loop trains and validates on, and what a :class:`pidio_jax.steps.Extension` takes its
      arrays from).
    """
    windows = load_windows(config, sequences=False)
    seed = int(config.seed)
    out = {}
    for split, limit, s in (("train", config.max_train_windows, seed),
                            ("val", config.max_val_windows, seed + 1)):
        w = windows[split]
        out[split], out[f"{split}_index"] = w, subset(len(w), int(limit), s)
    check_window_counts(config, out["train_index"].size, out["val_index"].size)
    return out
