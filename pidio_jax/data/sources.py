"""The data sources of the package and how a source module is found by its name.

A source is one module that reads its files and declares its :class:`Source` (name, domain,
its own config fields, its rate rule, its root variable, its data block and loader; see
:class:`pidio_jax.registry.Source`) as the module's ``SOURCE`` (or ``SOURCES``, several).
This module registers the package's sources (:data:`BUILTIN`) in :data:`REGISTRY`, in order,
and adds the finder of :func:`find_module`: a config whose ``data.source`` names a module
(``pidio_jax.data.<name>``, or any importable module, e.g. ``my_npz_source`` on ``sys.path``)
finds the source that module declares, so a source written outside the package needs no entry
in any other file (see "Add a source" in ``docs/datasets.md``).
:func:`pidio_jax.data.get_data_config` builds a source's data block and
:func:`pidio_jax.data.load_splits` loads its splits through its entry; the schema validates its
fields (:mod:`pidio_jax.schema`).
"""

from __future__ import annotations

import importlib
import os
import re
import types

from pidio_jax import registry
from pidio_jax.data import euroc, kitti, oxiod, recordings, synthetic
from pidio_jax.data.types import ImuSequence
from pidio_jax.errors import DataRootError
from pidio_jax.registry import REGISTRY, Rate, Source, get, names

__all__ = ["BUILTIN", "REGISTRY", "Rate", "Source", "Splits", "check_root", "default_root",
           "entries", "find_module", "get", "names", "register"]

#: What a source's ``load`` returns: the sequences of each split, keys "train", "test", "val".
Splits = dict[str, list[ImuSequence]]
#: The package's source modules, in the order their sources are registered.
BUILTIN = (synthetic, kitti, oxiod, euroc, recordings)
_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def register(*sources: Source) -> None:
    """Registers sources declared outside a module found by name (e.g. pasted into a
    session): :func:`pidio_jax.registry.register`."""
    registry.register(*sources)


def entries(module: types.ModuleType) -> tuple[Source, ...]:
    """The sources a module declares: its ``SOURCES`` (a tuple) or its ``SOURCE``."""
    found = getattr(module, "SOURCES", None)
    if found is None:
        found = (getattr(module, "SOURCE", None),) if hasattr(module, "SOURCE") else ()
    return tuple(found)


def find_module(name: str) -> Source | None:
    """The source ``name`` declared by the module ``pidio_jax.data.<name>`` or the module
    ``name`` (imported by name; None when neither exists or declares it).

    Raises:
      ValueError: the module declares sources but none of that name.
      ImportError, SyntaxError: the module exists but does not import.
    """
    if not isinstance(name, str) or not _MODULE_NAME.fullmatch(name):
        return None
    for module_name in (f"pidio_jax.data.{name}", name):
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name and (module_name == e.name or module_name.startswith(e.name + ".")):
                continue  # no such module (its own imports failing is the error below)
            raise
        declared = entries(module)
        for s in declared:
            if isinstance(s, Source) and s.name == name:
                return s
        if declared:
            raise ValueError(
                f"module {module_name!r} declares the sources "
                f"{[getattr(s, 'name', s) for s in declared]}, none named {name!r} (a source "
                "found by its module's name is named so: Source(__name__, ...))")
    return None


for _module in BUILTIN:
    registry.register(*entries(_module))
registry.add_finder(find_module)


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
