"""The registry of data sources: one :class:`Source` per name a config's ``data.source`` takes.

A :class:`Source` declares everything about its source in one place: its name, description and
motion domain, its own config fields (:class:`pidio_jax.schema.Field`: default, rule, doc, the
value of configs saved before the field), its IMU-rate rule (:class:`Rate`), whether it is
generated, its root variable, the values older configs of it read for the fields every source
shares, and its data-layer functions (``data_block``, ``load``, ``resolve``).

This module sits below the config schema, which asks it for a source's fields, rate rule and
values for older configs (:mod:`pidio_jax.schema` names no source), and below the data
package, which registers its sources (:mod:`pidio_jax.data.sources`) and adds the finder that
imports a source module by its name (:func:`add_finder`): a source written outside the package
is found from its ``data.source`` alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any


@dataclasses.dataclass(frozen=True)
class Rate:
    """The rule of a source's IMU rate (``data.rate_hz``, Hz).

    Attributes:
      kind: "fixed" (recordings at one native rate, not resampled), "grid" (generated at any
        rate of ``options``) or "measured" (from the files when the source resolves a config;
        0 until then).
      default: the ``data.rate_hz`` of the source's configs (the native rate; the grid's
        default; 0 for a measured rate).
      options: the rates of a grid, Hz.
    """

    kind: str
    default: int
    options: tuple[int, ...] = ()

    @classmethod
    def fixed(cls, hz: int) -> Rate:
        """Recordings at ``hz`` Hz, not resampled: ``data.rate_hz`` must be ``hz``."""
        return cls("fixed", int(hz))

    @classmethod
    def grid(cls, options: tuple[int, ...], default: int) -> Rate:
        """Generated data at any rate of ``options`` (Hz), ``default`` unless set."""
        if default not in options:
            raise ValueError(f"grid rate default {default} is not one of {options}")
        return cls("grid", int(default), tuple(int(o) for o in options))

    @classmethod
    def measured(cls) -> Rate:
        """A rate measured from the files (:attr:`Source.resolve` sets it); 0 until then."""
        return cls("measured", 0)

    def describe(self) -> str:
        """The rule in words, for the docs' table."""
        if self.kind == "fixed":
            return f"{self.default} Hz (not resampled)"
        if self.kind == "grid":
            return f"one of {self.options} (default {self.default})"
        return "measured from the files"


@dataclasses.dataclass(frozen=True)
class Source:
    """One data source.

    Attributes:
      name: the ``data.source`` value (the name a config file passes to
        ``experiments.configs.common.build_config``). A source declared in a module outside
        the package is named as the module is imported (``__name__``), so that a saved config
        finds it again.
      description: one line saying what the source is.
      domain: ``data.domain``, one of :data:`pidio_jax.schema.DATA_DOMAINS`.
      noise: ``data.noise``, the synthetic sensor model of the domain
        (:class:`pidio_jax.data.sensors.SensorNoise`; a real source's recordings carry their
        own noise, the field is still part of its config).
      data_block: ``data_block(c)`` sets the source's splits in a data config ``c``
        (``c.splits.train`` and ``c.splits.test``, tuples of sequence ids) after
        :func:`pidio_jax.data.get_data_config` has set the fields every source shares and the
        defaults of :attr:`fields`.
      load: ``load(data_cfg, ids) -> {"train": [...], "test": [...], "val": [...]}``, the
        :class:`~pidio_jax.data.types.ImuSequence` lists of the sequence ids ``ids[split]``
        (tuples of str; ``ids["val"]`` may be empty, and then
        :func:`pidio_jax.data.load_splits` takes validation tails of the training sequences).
      root_env: environment variable of the default ``data.root`` (None: the source reads no
        files, ``data.root`` stays ""); :func:`pidio_jax.data.sources.check_root` checks the
        root before ``load``.
      root_what: what the root folder holds, for the messages of the root check.
      synthetic: the sequences are generated (a ``data.intrinsics`` or ``data.sampling`` other
        than the default applies), not read from recordings.
      resolve: ``resolve(data_cfg)`` fills the fields the source measures from its files (a
        measured rate) before a run validates its config; None: nothing to measure.
      load_state: ``load_state()`` makes the object one load's ``resolve`` and ``load`` share
        (what the load read and said, so that each file is read once), passed to both as their
        last argument, ``resolve(data_cfg, state)`` and ``load(data_cfg, ids, state)``; None:
        the source shares nothing between them.
      rate: the rule of ``data.rate_hz`` (default: recordings at 100 Hz).
      fields: the source's own config fields (:class:`pidio_jax.schema.Field`, paths
        ``data.<name>``): their defaults are set in its data configs, the schema validates them
        in a config of this source and documents them.
      since: {path of a field every source shares: the value a config of this source saved
        before that field existed reads}, where it is not the field's own ``since``.
    """

    name: str
    description: str
    domain: str
    noise: Any
    data_block: Callable[[Any], None]
    load: Callable[[Any, Mapping[str, Any]], dict]
    root_env: str | None = None
    root_what: str = ""
    synthetic: bool = False
    resolve: Callable[..., None] | None = None
    load_state: Callable[[], Any] | None = None
    rate: Rate = Rate("fixed", 100)
    fields: tuple = ()
    since: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a source's name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.rate, Rate):
            raise ValueError(f"source {self.name!r}: rate must be a registry.Rate, got "
                             f"{self.rate!r}")
        for f in self.fields:
            if not str(getattr(f, "path", "")).startswith("data."):
                raise ValueError(f"source {self.name!r}: its field {getattr(f, 'path', f)!r} "
                                 "is not in the data block (data.<name>)")
        for path in self.since:
            if not path.startswith("data."):
                raise ValueError(f"source {self.name!r}: since names {path!r}, not a field of "
                                 "the data block")


#: Every registered source by name, in registration order (the built-in sources first:
#: :mod:`pidio_jax.data.sources` registers them).
REGISTRY: dict[str, Source] = {}
#: Functions ``finder(name) -> Source | None`` :func:`find` asks for a name not registered
#: (the data package adds the one that imports a source module by name).
FINDERS: list[Callable[[str], Source | None]] = []


def register(*entries: Source) -> None:
    """Adds each source under its name (a source of the same name is replaced)."""
    for s in entries:
        if not isinstance(s, Source):
            raise TypeError(f"expected a pidio_jax.registry.Source, got {type(s).__name__}")
        REGISTRY[s.name] = s


def add_finder(finder: Callable[[str], Source | None]) -> None:
    """Adds ``finder`` to :data:`FINDERS` (once)."""
    if finder not in FINDERS:
        FINDERS.append(finder)


def names() -> tuple[str, ...]:
    """The registered source names, in registry order."""
    return tuple(REGISTRY)


def find(name: Any) -> Source | None:
    """The source named ``name``: registered, or found (and then registered) by a finder;
    None when there is none.

    Raises:
      RuntimeError: no source is registered and no finder added (the data package, which
        registers the sources, was not imported).
    """
    if not isinstance(name, str):
        return None
    if name in REGISTRY:
        return REGISTRY[name]
    if not REGISTRY and not FINDERS:
        raise RuntimeError("no data source is registered: import pidio_jax.data (it registers "
                           "the sources and finds a source module by its name)")
    for finder in FINDERS:
        s = finder(name)
        if s is not None:
            register(s)
            return s
    return None


def get(name: str) -> Source:
    """The :class:`Source` named ``name`` (:func:`find`).

    Raises:
      ValueError: naming the known sources when there is none of that name.
    """
    s = find(name)
    if s is None:
        raise ValueError(f"unknown data config {name!r}; expected one of {names()} or the name "
                         "of a module that declares its SOURCE")
    return s
