"""The pretrained models shipped in the package, named ``pretrained:NAME`` wherever a workdir is
read (``predict``, ``stream``, ``export``, ``evaluate``, :func:`pidio_jax.predictor.
load_predictor`, ``config.init_from``).

Each model is a minimal workdir in the package folder ``pidio_jax/pretrained/NAME/``
(``config.json``, ``normalization.json`` and one checkpoint with its metrics), recorded in
``pidio_jax/pretrained/manifest.json``: ``{"models": {NAME: {"description", "config",
"recipe", "training_data", "commit", "digest", "size_bytes", "files", "test", ...}}}``.
:func:`resolve` turns ``pretrained:NAME`` into that folder after checking the files' content
digest (:func:`content_digest`) against the manifest's; any other string is returned as it is.
The package's files are only read: every command that writes (``evaluate``, a fine-tuning run)
writes into a folder of its own.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import os

from pidio_jax.errors import WorkdirError

#: The prefix of a shipped model's name where a workdir is expected.
PREFIX = "pretrained:"
#: The package holding the models (a folder per model) and the manifest.
PACKAGE = "pidio_jax.pretrained"
MANIFEST_FILE = "manifest.json"
#: The files of a workdir a shipped model keeps (the checkpoint folder of one step besides).
WORKDIR_FILES = ("config.json", "normalization.json")


def package_dir() -> str:
    """The folder of the shipped models (``pidio_jax/pretrained``) on disk."""
    return str(importlib.resources.files(PACKAGE))


def is_pretrained(spec: str) -> bool:
    """Whether ``spec`` names a shipped model (``pretrained:NAME``)."""
    return isinstance(spec, str) and spec.startswith(PREFIX)


def manifest() -> dict:
    """The manifest ``{"models": {name: {...}}}`` (an empty one when none is shipped)."""
    path = os.path.join(package_dir(), MANIFEST_FILE)
    if not os.path.isfile(path):
        return {"models": {}}
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def names() -> list[str]:
    """The shipped models' names, sorted."""
    return sorted(manifest()["models"])


def files_of(folder: str) -> list[str]:
    """The relative paths (``/``-separated, sorted) of every file under ``folder``."""
    out = []
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in files:
            rel = os.path.relpath(os.path.join(root, name), folder)
            out.append(rel.replace(os.sep, "/"))
    return sorted(out)


def content_digest(folder: str) -> tuple[str, int]:
    """``("sha256:<hex>", total bytes)`` of the files under ``folder``: the SHA-256 of each
    file's relative path and bytes, in sorted path order (the same on every platform)."""
    h, size = hashlib.sha256(), 0
    for rel in files_of(folder):
        with open(os.path.join(folder, *rel.split("/")), "rb") as f:
            data = f.read()
        h.update(rel.encode() + b"\0" + str(len(data)).encode() + b"\0")
        h.update(data)
        size += len(data)
    return "sha256:" + h.hexdigest(), size


def unknown_message(name: str) -> str:
    """The one line of an unknown model name, listing the shipped ones."""
    shipped = names()
    return (f"unknown pretrained model {name!r}; the shipped models are "
            f"{', '.join(PREFIX + n for n in shipped) if shipped else 'none'}")


def folder(name: str, *, check: bool = True) -> str:
    """The folder of the shipped model ``name`` (digest checked unless ``check`` is False).

    Raises:
      WorkdirError: an unknown name (listing the shipped ones), a missing folder, or files
        whose content digest differs from the manifest's.
    """
    models = manifest()["models"]
    if name not in models:
        raise WorkdirError(unknown_message(name))
    path = os.path.join(package_dir(), name)
    if not os.path.isdir(path):
        raise WorkdirError(f"pretrained model {name!r}: its folder {path} is missing from the "
                           "installed package; reinstall pidio_jax")
    if check:
        digest, _ = content_digest(path)
        if digest != models[name]["digest"]:
            raise WorkdirError(
                f"pretrained model {name!r}: the files in {path} have content digest {digest}, "
                f"the manifest says {models[name]['digest']}; the package's files were changed, "
                "reinstall pidio_jax")
    return path


def resolve(spec: str) -> str:
    """``pretrained:NAME`` -> the model's folder (:func:`folder`, digest checked); any other
    workdir string is returned unchanged."""
    if not is_pretrained(spec):
        return spec
    return folder(spec[len(PREFIX):])


def inside_package(path: str) -> bool:
    """Whether ``path`` lies in a shipped model's folder (where nothing may be written)."""
    root = os.path.realpath(package_dir())
    real = os.path.realpath(path)
    return real != root and os.path.commonpath([root, real]) == root


def listing() -> str:
    """The shipped models, one line each: ``pretrained:NAME  SIZE  description``."""
    models = manifest()["models"]
    if not models:
        return "no pretrained models are shipped in this package"
    width = max(len(PREFIX + n) for n in models)
    lines = [f"{PREFIX + n:<{width}}  {models[n]['size_bytes'] / 1e6:5.2f} MB  "
             f"{models[n]['description']}" for n in sorted(models)]
    return "\n".join(lines)
