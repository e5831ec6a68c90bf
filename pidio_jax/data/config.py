"""Per-domain ml_collections data configs and split loading."""

from __future__ import annotations

import os

import ml_collections

from pidio_jax.data import readers, synthetic
from pidio_jax.data.types import ImuSequence
from pidio_jax.data.windows import split_validation

SOURCES = ("synthetic_driving", "synthetic_handheld", "kitti", "oxiod")


def _noise_cfg(noise: synthetic.SensorNoise) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(noise.as_dict())


def get_data_config(name: str) -> ml_collections.ConfigDict:
    """The data block for ``name`` in {"synthetic_driving", "synthetic_handheld", "kitti", "oxiod"}.

    Fields:
      source: same as ``name``.
      root: dataset root for the real sources ("" for synthetic).
      splits: ``train``/``val``/``test`` lists of sequence ids (val empty: use val_fraction).
      val_fraction: tail fraction of each training sequence held out for validation.
      window (200), chunk (10), stride_train (10), stride_eval (200).
      size: synthetic size ("full" | "medium" | "small" | float scale).
      seed: synthetic generation seed.
      noise: synthetic sensor model (see :class:`pidio_jax.data.synthetic.SensorNoise`).
      cache_dir: cache folder ("" disables caching); default ``$PIDIO_CACHE`` or
        ``~/.cache/pidio_jax``.
      gap_threshold: KITTI gap split threshold, s.
      domain: "driving" | "handheld".
    """
    if name not in SOURCES:
        raise ValueError(f"unknown data config {name!r}; expected one of {SOURCES}")
    c = ml_collections.ConfigDict()
    c.source = name
    c.root = ""
    c.window = 200
    c.chunk = 10
    c.stride_train = 10
    c.stride_eval = 200
    c.size = "full"
    c.seed = 0
    c.val_fraction = 0.1
    c.cache_dir = os.environ.get("PIDIO_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "pidio_jax"))
    c.gap_threshold = 0.1
    c.splits = ml_collections.ConfigDict()
    c.splits.val = []
    if name in ("synthetic_driving", "kitti"):
        c.domain = "driving"
        c.noise = _noise_cfg(synthetic.DRIVING_NOISE)
        ids = ["00", "01", "02", "04", "05", "06", "07", "08", "09", "10"]
        test = ["05", "07", "10"]
        prefix = "drive_" if name == "synthetic_driving" else ""
        c.splits.train = [prefix + i for i in ids if i not in test]
        c.splits.test = [prefix + i for i in test]
        if name == "kitti":
            c.root = os.environ.get("KITTI_RAW_ROOT", "")
    else:
        c.domain = "handheld"
        c.noise = _noise_cfg(synthetic.HANDHELD_NOISE)
        test = [f"{d}/imu{j}" for d, j in readers.OXIOD_HANDHELD_TEST]
        c.splits.test = test
        if name == "synthetic_handheld":
            c.splits.train = [
                n.split("/", 1)[1] for n, _, s in synthetic.domain_layout("handheld") if s == "train"
            ]
        else:
            c.splits.train = []  # empty: every sequence found on disk that is not a test one
            c.root = os.environ.get("OXIOD_ROOT", "")
    return c


def _parse_oxiod_id(s: str) -> tuple[str, int]:
    folder, imu = s.split("/")
    return folder, int(imu.replace("imu", ""))


def load_splits(data_cfg: ml_collections.ConfigDict) -> dict[str, list[ImuSequence]]:
    """Load the train/val/test sequences described by a data config.

    Validation: the sequences named in ``splits.val`` when non-empty, otherwise the last
    ``val_fraction`` of every training sequence (a contiguous tail, see
    :func:`pidio_jax.data.windows.split_validation`).

    Returns:
      {"train": [...], "val": [...], "test": [...]} lists of ImuSequence.
    """
    src = data_cfg.source
    cache = data_cfg.get("cache_dir") or None
    val_ids = list(data_cfg.splits.get("val", []) or [])
    if src.startswith("synthetic_"):
        domain = src.split("_", 1)[1]
        seqs = synthetic.generate_domain(
            domain, size=data_cfg.size, seed=data_cfg.seed, noise=dict(data_cfg.noise), cache_dir=cache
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
        if not data_cfg.root:
            raise ValueError("kitti: data_cfg.root (KITTI raw root) is not set")

        def pick(ids):
            out = []
            for i in ids:
                out += readers.load_kitti_odometry_sequence(data_cfg.root, i, gap_threshold=data_cfg.gap_threshold)
            return out

        train, test, val = pick(data_cfg.splits.train), pick(data_cfg.splits.test), pick(val_ids)
    elif src == "oxiod":
        if not data_cfg.root:
            raise ValueError("oxiod: data_cfg.root (OxIOD root) is not set")
        test_ids = [_parse_oxiod_id(s) for s in data_cfg.splits.test]
        val_items = [_parse_oxiod_id(s) for s in val_ids]
        if data_cfg.splits.train:
            train_items = [_parse_oxiod_id(s) for s in data_cfg.splits.train]
        else:
            found = readers.list_oxiod_sequences(data_cfg.root, data_cfg.domain)
            train_items = [x for x in found if x not in test_ids and x not in val_items]
        train = readers.load_oxiod(data_cfg.root, train_items, data_cfg.domain)
        test = readers.load_oxiod(data_cfg.root, test_ids, data_cfg.domain)
        val = readers.load_oxiod(data_cfg.root, val_items, data_cfg.domain)
    else:
        raise ValueError(f"unknown data source {src!r}; expected one of {SOURCES}")
    if not val_ids:
        train, val = split_validation(train, float(data_cfg.val_fraction))
    return {"train": train, "val": val, "test": test}
