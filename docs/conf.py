"""Sphinx configuration: markdown pages (myst-parser) and the API reference from the docstrings
(autodoc with napoleon for the Google style). Build: ``python -m sphinx -W -b html docs OUT``."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

project = "pidio_jax"
author = "the pidio_jax authors"
copyright = "the pidio_jax authors"  # noqa: A001 (Sphinx's name)

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "runs", "results", "**/runs", "**/results", "Thumbs.db",
                    ".DS_Store"]

myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3

napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": False}

html_theme = "alabaster"

napoleon_use_ivar = True  # NamedTuple fields: autodoc documents them as members already
napoleon_custom_sections = [("Fields", "params_style")]


def _escape_bars(app, what, name, obj, options, lines):
    """Docstrings write norms as plain text, ``|x|`` and ``||v||``; outside inline literals a
    ``|`` would start an RST substitution reference, so it is escaped."""
    for i, line in enumerate(lines):
        if "|" not in line or line.lstrip().startswith(("|", "+")):
            continue
        parts = line.split("``")
        lines[i] = "``".join(p if k % 2 else p.replace("|", "\\|") for k, p in enumerate(parts))


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
