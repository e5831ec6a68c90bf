"""The import graph of ``pidio_jax`` and ``experiments`` (:mod:`experiments.modules`).

Every module is parsed with :mod:`ast` (nothing is imported); every import counts: top-level
and inside functions, absolute and relative, and ``importlib.import_module`` with a literal
name. The graph has no cycle, every import goes to the module's own layer or an earlier one
(:data:`experiments.modules.LAYERS`), the :data:`CONTRACTS` below hold, and docs/modules.md
shows the graph as it is.
"""

import ast
import fnmatch
import pathlib

import pytest

from experiments import modules as mg

ROOT = pathlib.Path(__file__).resolve().parents[1]

PHYSICS = ("pidio_jax.lie", "pidio_jax.preintegration", "pidio_jax.covariance",
           "pidio_jax.constants")

#: (name, importing modules, forbidden modules): the rules the layers alone do not say. A
#: pattern names a module and everything under it (``pidio_jax.data`` covers
#: ``pidio_jax.data.kitti``); ``*`` is a shell wildcard.
CONTRACTS = (
    ("physics imports no Flax, data, model, training, evaluation, workdir or layer code",
     PHYSICS, ("flax", "pidio_jax.data", "pidio_jax.models", "pidio_jax.training",
               "pidio_jax.evaluation*", "pidio_jax.workdir", "pidio_jax.layers")),
    ("data imports no model, training, layer, workdir or evaluation code", ("pidio_jax.data",),
     ("pidio_jax.models", "pidio_jax.training", "pidio_jax.layers", "pidio_jax.workdir",
      "pidio_jax.evaluation*", "pidio_jax.steps", "pidio_jax.checkpoint")),
    ("the library imports nothing of the experiments or the tests", ("pidio_jax",),
     ("experiments", "tests")),
)


def _matches(module: str, pattern: str) -> bool:
    return any(fnmatch.fnmatchcase(m, pattern)
               for m in [".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 2)])


def violations(mods) -> list[str]:
    """One line per import that breaks a contract: file, line, module, import and contract."""
    known = mg.known_names(mods)
    out = []
    for module, path in mods.items():
        for name, sources, forbidden in CONTRACTS:
            if not any(_matches(module, s) for s in sources):
                continue
            for target, line in mg.imports_of(path, module, known):
                if any(_matches(target, f) for f in forbidden):
                    out.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {target}, "
                               f"against the contract '{name}'")
    return out


def test_the_import_graph_has_no_cycle():
    g = mg.graph(mg.modules())
    assert mg.cycles(g) == [], "import cycles:\n" + "\n".join(" -> ".join(c) for c in
                                                               mg.cycles(g))


def test_every_import_goes_to_the_same_or_an_earlier_layer():
    mods = mg.modules()
    bad = mg.layer_violations(mg.graph(mods), mods)
    assert not bad, "layer order broken:\n" + "\n".join(bad)


def test_import_contracts_hold():
    bad = violations(mg.modules())
    assert not bad, "import contracts broken:\n" + "\n".join(bad)


@pytest.mark.parametrize("name,sources", [(c[0], c[1]) for c in CONTRACTS])
def test_every_contract_names_existing_modules(name, sources):
    """A renamed module must not leave a contract silently empty."""
    mods = mg.modules()
    for s in sources:
        assert any(_matches(m, s) for m in mods), f"{s!r} of contract '{name}' matches nothing"


def test_the_module_map_is_generated_from_the_code():
    mods = mg.modules()
    g = mg.graph(mods)
    text = mg.DOC.read_text()
    assert mg.problems(text, g, mods) == []
    # the page names every module of the package, in its table and in the diagram
    diagram = mg.layers_diagram(g)
    for m in g:
        if m.startswith("pidio_jax"):
            assert m.rsplit(".", 1)[-1] in diagram, m


def _package(tmp_path, files: dict) -> dict:
    pkg = tmp_path / "pidio_jax"
    for name, text in files.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return mg.modules(tmp_path, ("pidio_jax",))


def test_a_planted_cycle_is_found_through_function_level_and_importlib_imports(tmp_path):
    mods = _package(tmp_path, {
        "__init__.py": "",
        "lie.py": "def f():\n    from pidio_jax import losses\n",  # function level
        "losses.py": "from pidio_jax import lie\n",
        "models.py": "import importlib\n\n\ndef g():\n"
                     "    return importlib.import_module('pidio_jax.layers')\n",
        "layers.py": "from . import models\n",
        "metrics.py": "from pidio_jax import lie\n",
    })
    g = mg.graph(mods)
    assert mg.cycles(g) == [["pidio_jax.layers", "pidio_jax.models"],
                            ["pidio_jax.lie", "pidio_jax.losses"]]
    # each of them is an import of a later layer too, named with its file and line
    bad = mg.layer_violations(g, mods)
    assert [b.split(": ", 1)[1] for b in bad] == [
        "pidio_jax.layers imports pidio_jax.models, a later layer",
        "pidio_jax.lie imports pidio_jax.losses, a later layer"]
    assert bad[1].startswith("pidio_jax/lie.py:2:")
    # without the two back edges the graph is clean
    mods = _package(tmp_path, {"lie.py": "", "layers.py": ""})
    assert mg.cycles(mg.graph(mods)) == [] and mg.layer_violations(mg.graph(mods), mods) == []


def test_a_module_in_no_layer_is_named(tmp_path):
    mods = _package(tmp_path, {"__init__.py": "", "newthing.py": ""})
    assert mg.layer_violations(mg.graph(mods), mods) == [
        "pidio_jax.newthing: in no layer of experiments.modules.LAYERS"]


def test_a_stale_module_map_is_found():
    mods = mg.modules()
    g = mg.graph(mods)
    text = mg.DOC.read_text()
    stale = text.replace("| `covariance` |", "| `covariance` |", 1).replace(
        "| `lie`, `preintegration` |", "| `lie` |", 1)
    assert stale != text and any("stale" in p for p in mg.problems(stale, g, mods))
    missing = "\n".join(ln for ln in text.splitlines() if not ln.startswith("| `steps` |"))
    assert "docs/modules.md: no row for `steps`" in mg.problems(missing, g, mods)


def test_the_parser_counts_relative_and_function_level_imports(tmp_path):
    """A hand-built package: relative imports resolved from the package or the module, and an
    import inside a function, each reported with its line."""
    pkg = tmp_path / "pidio_jax"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "models.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("from .kitti import x\n")
    (pkg / "data" / "kitti.py").write_text(
        "import numpy\nfrom .. import models\n\n\ndef f():\n    from ..training import g\n")
    (pkg / "training.py").write_text("from pidio_jax import calibration\nfrom numpy import pi\n")
    known = {"pidio_jax", "pidio_jax.__init__", "pidio_jax.models", "pidio_jax.training",
             "pidio_jax.data", "pidio_jax.data.__init__", "pidio_jax.data.kitti"}
    got = mg.imports_of(pkg / "data" / "kitti.py", "pidio_jax.data.kitti", known)
    assert got == [("numpy", 1), ("pidio_jax.models", 2), ("pidio_jax.training", 6)]
    # a module of a package that does not exist (yet) still counts; outside packages, the base
    got = mg.imports_of(pkg / "training.py", "pidio_jax.training", known)
    assert got == [("pidio_jax.calibration", 1), ("numpy", 2)]
    got = mg.imports_of(pkg / "data" / "__init__.py", "pidio_jax.data", known)
    assert got == [("pidio_jax.data.kitti", 1)]
    assert _matches("pidio_jax.evaluation_io", "pidio_jax.evaluation*")
    assert _matches("pidio_jax.data.kitti", "pidio_jax.data")
    assert not _matches("pidio_jax.database", "pidio_jax.data")


def test_no_test_module_imports_another():
    """Each ``tests/test_*.py`` imports no other ``test_*`` module (by ``import test_x``,
    ``from test_x import``, or ``tests.test_x``): shared helpers live in ``tests/helpers.py``,
    ``tests/conftest.py``, ``tests/reference/`` and ``tests/real_data_fixtures.py``."""
    bad = []
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names
                                               if node.module in ("tests", None)]
            else:
                continue
            for name in names:
                if any(part.startswith("test_") for part in name.split(".")):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: imports {name}")
    assert not bad, "test modules import other test modules:\n" + "\n".join(bad)
