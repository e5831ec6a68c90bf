"""The import graph of ``pidio_jax``: its layers, its cycles, and the module map of the docs.

    python -m experiments.modules            # rewrite docs/modules.md's generated parts
    python -m experiments.modules --check    # exit 1 naming what is stale or broken

Every module of ``pidio_jax/`` and ``experiments/`` is parsed with :mod:`ast` (nothing is
imported). Every import counts: top level and inside functions, absolute and relative, and
``importlib.import_module("...")`` with a literal name. :data:`LAYERS` is the order the package
is built in: a module may import modules of its own layer or of the layers before it, never of a
later one, and the whole graph has no cycle. ``docs/modules.md`` shows the layers as a diagram
(the region ``<!-- generated:module_layers -->``) and, in its module table, the column "Imports
from", both written from the code by this module (``tests/test_imports.py`` fails when they are
stale).
"""

from __future__ import annotations

import ast
import os
import pathlib
import re
import sys
from collections.abc import Iterable

from absl import app, flags

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("pidio_jax", "experiments")
DOC = ROOT / "docs" / "modules.md"

#: The layers of ``pidio_jax``, first to last (names relative to the package; ``data`` is the
#: data package with every module in it; ``pidio_jax`` the package's own ``__init__``, the
#: public API). A module imports only from its own layer and the layers before it.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "constants", "fileio", "version", "distributed", "hostmem", "pretrained"),
    ("registry",),
    ("schema",),
    ("lie",),
    ("resample",),
    ("preintegration",),
    ("covariance",),
    ("filter",),
    ("layers",),
    ("models",),
    ("losses", "metrics"),
    ("data",),
    ("workdir",),
    ("checkpoint",),
    ("steps",),
    ("uncertainty",),
    ("training",),
    ("calibration",),
    ("evaluation_io",),
    ("evaluation",),
    ("predictor",),
    ("pidio_jax",),
)


def module_name(path: pathlib.Path, root: pathlib.Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: pathlib.Path = ROOT, packages: Iterable[str] = PACKAGES) -> dict:
    """{dotted module name: path} of every ``.py`` file under ``packages`` of ``root``."""
    return {module_name(p, root): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute name of the module a ``from ... import`` reads from."""
    if not node.level:
        return node.module
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_import_module(node: ast.Call) -> bool:
    f = node.func
    return ((isinstance(f, ast.Attribute) and f.attr == "import_module")
            or (isinstance(f, ast.Name) and f.id == "import_module"))


def imports_of(path: pathlib.Path, module: str, known: set[str]) -> list[tuple[str, int]]:
    """(imported module, line) for every import anywhere in the file.

    ``from a import b`` counts as importing ``a.b`` when that is a module of ``known`` or ``a``
    is a package of ``known`` (so a module that does not exist yet still counts), else ``a``;
    ``importlib.import_module("x.y")`` with a literal name counts as importing ``x.y``.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node, module, is_package)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                package = base in known and f"{base}.__init__" in known
                out.append((sub if sub in known or package else base, node.lineno))
        elif (isinstance(node, ast.Call) and _is_import_module(node) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.args[0].value, node.lineno))
    return out


def known_names(mods: dict) -> set[str]:
    """The module names, plus ``<package>.__init__`` for each package."""
    return set(mods) | {f"{m}.__init__" for m, p in mods.items() if p.name == "__init__.py"}


def graph(mods: dict) -> dict[str, dict[str, int]]:
    """{module: {imported module of ``mods``: first line}}: the edges between the modules."""
    known = known_names(mods)
    out = {}
    for m, path in mods.items():
        edges: dict[str, int] = {}
        for target, line in imports_of(path, m, known):
            while target not in mods and "." in target:  # ``pkg.mod.name`` -> ``pkg.mod``
                target = target.rsplit(".", 1)[0]
            if target in mods and target != m:
                edges.setdefault(target, line)
        out[m] = edges
    return out


def cycles(g: dict[str, dict]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(g) + 100))
    try:
        for v in sorted(g):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return sorted(out)


def layer_of(module: str) -> int | None:
    """The index of ``module``'s layer in :data:`LAYERS` (``pidio_jax.data.*`` are ``data``;
    ``experiments.*`` come after every layer), or None for a module no layer names."""
    if module.startswith("experiments"):
        return len(LAYERS)
    if module == "pidio_jax":
        short = "pidio_jax"
    else:
        short = module.removeprefix("pidio_jax.").split(".")[0]
    for i, names in enumerate(LAYERS):
        if short in names:
            return i
    return None


def _rel(path: pathlib.Path, module: str) -> str:
    """``path`` from the folder holding the module's top package (``pidio_jax/lie.py``)."""
    depth = module.count(".") + (1 if path.name == "__init__.py" else 0)
    return "/".join(path.parts[-(depth + 1):])


def layer_violations(g: dict[str, dict[str, int]], mods: dict) -> list[str]:
    """One line per module no layer names and per import of a later layer."""
    out = []
    for m in sorted(g):
        lm = layer_of(m)
        if lm is None:
            out.append(f"{m}: in no layer of experiments.modules.LAYERS")
            continue
        for target, line in sorted(g[m].items()):
            lt = layer_of(target)
            if lt is not None and lt > lm:
                out.append(f"{_rel(mods[m], m)}:{line}: {m} imports {target}, a later layer")
    return out


def _short(module: str) -> str:
    return "`pidio_jax`" if module == "pidio_jax" else f"`{module.removeprefix('pidio_jax.')}`"


def imports_cell(module: str, g: dict[str, dict[str, int]]) -> str:
    """The "Imports from" cell of ``module``: the ``pidio_jax`` modules it imports (the data
    modules as ``data`` for a module outside the data package), or "nothing"."""
    inside = module.startswith("pidio_jax.data")
    names = set()
    for t in g.get(module, {}):
        if not t.startswith("pidio_jax"):
            continue
        if t.startswith("pidio_jax.data") and not inside:
            t = "pidio_jax.data"
        names.add(t)
    return ", ".join(_short(t) for t in sorted(names, key=lambda t: (layer_of(t), t))) or "nothing"


def layers_diagram(g: dict[str, dict[str, int]]) -> str:
    """The layers, last first, every module named, as the fenced text block of the docs."""
    data = sorted(m.removeprefix("pidio_jax.data.") for m in g if m.startswith("pidio_jax.data."))
    lines = ["```", "experiments   (command-line mains, configs, studies, benchmarks)"]
    for names in reversed(LAYERS):
        text = ", ".join(f"data ({', '.join(data)})" if n == "data" else n for n in names)
        lines.append("    ^  " + text)
    lines.append("```")
    return "\n".join(lines) + "\n"


_ROW = re.compile(r"^\| `(?P<name>[\w.]+)` \|(?P<owns>.*)\| (?P<imports>[^|]*) \|$", re.M)
_REGION = re.compile(
    r"(<!-- generated:module_layers -->\n)(.*?)(<!-- /generated:module_layers -->)", re.S)


def render(text: str, g: dict[str, dict[str, int]]) -> str:
    """``text`` (docs/modules.md) with its diagram region and "Imports from" cells rewritten."""
    text = _REGION.sub(lambda m: m.group(1) + layers_diagram(g) + m.group(3), text)

    def row(m):
        name = m.group("name")
        full = "pidio_jax" if name == "pidio_jax" else f"pidio_jax.{name}"
        if full not in g:
            return m.group(0)
        return f"| `{name}` |{m.group('owns')}| {imports_cell(full, g)} |"

    return _ROW.sub(row, text)


def problems(text: str, g: dict[str, dict[str, int]], mods: dict) -> list[str]:
    """What is wrong with the graph (cycles, layers) and with ``text`` (a module of
    ``pidio_jax`` missing from the table, a stale cell or diagram)."""
    out = [f"import cycle: {' -> '.join(c)}" for c in cycles(g)]
    out += layer_violations(g, mods)
    listed = {m.group("name") for m in _ROW.finditer(text)}
    for m in sorted(g):
        if m.startswith("pidio_jax"):
            short = "pidio_jax" if m == "pidio_jax" else m.removeprefix("pidio_jax.")
            if short not in listed:
                out.append(f"docs/modules.md: no row for `{short}`")
    if "<!-- generated:module_layers -->" not in text:
        out.append("docs/modules.md: no <!-- generated:module_layers --> region")
    if render(text, g) != text:
        out.append("docs/modules.md is stale: run python -m experiments.modules")
    return out


FLAGS = flags.FLAGS


def _define_flags() -> None:
    """The command's flags (defined when it runs, so that importing this module defines none)."""
    flags.DEFINE_bool("check", False, "Exit 1 naming each problem instead of rewriting the page.")


def main(argv) -> None:
    del argv
    mods = modules()
    g = graph(mods)
    text = DOC.read_text()
    if FLAGS.check:
        bad = problems(text, g, mods)
        for line in bad:
            print(line)
        sys.exit(1 if bad else 0)
    new = render(text, g)
    if new != text:
        tmp = DOC.with_name(f".{DOC.name}.tmp{os.getpid()}")
        tmp.write_text(new)
        os.replace(tmp, DOC)
        print(f"wrote {DOC.relative_to(ROOT)}")
    for line in problems(new, g, mods):
        print(line)


if __name__ == "__main__":
    _define_flags()
    app.run(main)
