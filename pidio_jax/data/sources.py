"""The registry of data sources: one :class:`Source` per name a config's ``data.source`` can take.

:func:`pidio_jax.data.get_data_config` builds a source's data block and
:func:`pidio_jax.data.load_splits` loads its splits through its entry here; the experiment
configs and ``experiments.describe_data`` list the sources from it. A source is one module
that reads its files and defines the two functions of its entry (``data_block`` and ``load``),
and one entry in :data:`REGISTRY` (see "Add a source" in ``docs/datasets.md``); its name is
also one of :data:`pidio_jax.schema.SOURCES`, the names the config schema accepts.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable, Mapping, Sequence

from pidio_jax.data import euroc, kitti, oxiod, recordings, synthetic
from pidio_jax.data.sensors import AGGRESSIVE_NOISE, DRIVING_NOISE, HANDHELD_NOISE, SensorNoise
from pidio_jax.data.types import ImuSequence
from pidio_jax.errors import DataRootError

#: What a source's ``load`` returns: the sequences of each split, keys "train", "test", "val".
Splits = dict[str, list[ImuSequence]]


@dataclasses.dataclass(frozen=True)
class Source:
    """One data source.

    Attributes:
      name: the ``data.source`` value (and the config file ``experiments/configs/<name>.py``).
      description: one line saying what the source is.
      domain: ``data.domain``, one of :data:`pidio_jax.schema.DATA_DOMAINS`.
      noise: ``data.noise``, the synthetic sensor model of the domain (a real source's
        recordings carry their own noise; the field is still part of its config).
      data_block: ``data_block(c)`` sets the source's own fields of a data config ``c`` (at
        least ``c.splits.train`` and ``c.splits.test``, tuples of sequence ids) after
        :func:`pidio_jax.data.get_data_config` has set the fields every source shares.
      load: ``load(data_cfg, ids) -> {"train": [...], "test": [...], "val": [...]}``, the
        :class:`~pidio_jax.data.types.ImuSequence` lists of the sequence ids ``ids[split]``
        (tuples of str; ``ids["val"]`` may be empty, and then
        :func:`pidio_jax.data.load_splits` takes validation tails of the training sequences).
      root_env: environment variable of the default ``data.root`` (None: the source reads no
        files, ``data.root`` stays ""); :func:`check_root` checks the root before ``load``.
      root_what: what the root folder holds, for the messages of :func:`check_root`.
      synthetic: the sequences are generated (``data.size``, ``data.seed``, ``data.intrinsics``,
        ``data.sampling`` apply), not read from recordings.
      resolve: ``resolve(data_cfg)`` fills the fields the source measures from its files (the
        recordings' rate) before a run validates its config; None: nothing to measure.
    """

    name: str
    description: str
    domain: str
    noise: SensorNoise
    data_block: Callable[[object], None]
    load: Callable[[object, Mapping[str, Sequence[str]]], Splits]
    root_env: str | None = None
    root_what: str = ""
    synthetic: bool = False
    resolve: Callable[[object], None] | None = None


def _synthetic(domain: str, noise: SensorNoise, description: str) -> Source:
    return Source(f"synthetic_{domain}", description, domain, noise, synthetic.data_block,
                  functools.partial(synthetic.load, domain), synthetic=True)


#: Every source by name, in the order of :data:`pidio_jax.schema.SOURCES`.
REGISTRY: dict[str, Source] = {s.name: s for s in (
    _synthetic("driving", DRIVING_NOISE, "synthetic car drives mirroring KITTI's odometry "
               "sequences (exact truth, any rate of RATE_OPTIONS)"),
    _synthetic("handheld", HANDHELD_NOISE, "a synthetic pedestrian carrying a phone, mirroring "
               "OxIOD's handheld recordings"),
    _synthetic("aggressive", AGGRESSIVE_NOISE, "synthetic aggressive multirotor flights "
               "(drone-racing-like, an ADIS16448-class IMU)"),
    Source("kitti", "KITTI raw: the 100 Hz OXTS of the unsynced extracts of odometry sequences "
           "00-10", "driving", DRIVING_NOISE, kitti.data_block, kitti.load,
           root_env="KITTI_RAW_ROOT",
           root_what="KITTI raw root (the folder holding the <date> folders)"),
    Source("oxiod", "OxIOD: phone IMU with Vicon truth (100 Hz syn files)", "handheld",
           HANDHELD_NOISE, oxiod.data_block, oxiod.load, root_env="OXIOD_ROOT",
           root_what="OxIOD root (the folder holding the <domain>/data*/syn folders)"),
    Source("euroc", "EuRoC MAV: a micro aerial vehicle's 200 Hz IMU with motion-capture / laser "
           "tracker truth (ASL format)", "mav", HANDHELD_NOISE, euroc.data_block, euroc.load,
           root_env="EUROC_ROOT",
           root_what="EuRoC root (the folder holding the MH_01.../V2_03... sequence folders)"),
    Source("recordings", "your own recordings: every ROS 1 bag, ROS 2 bag folder, CSV + TUM pair "
           "and EuRoC-layout folder of data.root, at their measured rate", "handheld",
           HANDHELD_NOISE, recordings.data_block, recordings.load,
           root_env="PIDIO_RECORDINGS",
           root_what="recordings folder (holding NAME.bag, ROS 2 bag folders, NAME.csv + "
           "NAME.tum or NAME/mav0/)", resolve=recordings.resolve),
)}


def names() -> tuple[str, ...]:
    """The registered source names, in registry order."""
    return tuple(REGISTRY)


def get(name: str) -> Source:
    """The :class:`Source` named ``name``.

    Raises:
      ValueError: naming the known sources when there is none of that name.
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown data config {name!r}; expected one of {names()}")
    return REGISTRY[name]


def default_root(source: Source) -> str:
    """The default ``data.root`` of a source: ``$<root_env>`` ("" when unset, or for a source
    that reads no files)."""
    return os.environ.get(source.root_env, "") if source.root_env else ""


def check_root(name: str, root: str) -> str:
    """The dataset root of the source ``name`` that reads files, checked to be a folder.

    Raises:
      DataRootError: when ``root`` is empty or is not an existing folder; the message names the
        path tried and both ways to set it (the environment variable and
        ``--config.data.root=/path``).
    """
    source = get(name)
    how = (f"set the environment variable {source.root_env}=/path or pass "
           "--config.data.root=/path")
    if not root:
        raise DataRootError(f"{name}: the {source.root_what} is not set; {how}")
    if not os.path.isdir(root):
        raise DataRootError(
            f"{name}: the {source.root_what} {root!r} does not exist or is not a folder; {how}"
        )
    return root
