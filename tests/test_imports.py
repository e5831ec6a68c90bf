"""Import direction between the modules of ``pidio_jax`` and ``experiments``.

Every module is parsed with :mod:`ast` (nothing is imported), and every import counts: top-level
and inside functions, absolute and relative. :data:`CONTRACTS` is the table of what may not
import what; ``docs/modules.md`` describes the same layering in words.
"""

import ast
import fnmatch
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("pidio_jax", "experiments")

PHYSICS = ("pidio_jax.lie", "pidio_jax.preintegration", "pidio_jax.covariance",
           "pidio_jax.constants")

#: (name, importing modules, forbidden modules). A pattern names a module and everything under
#: it (``pidio_jax.data`` covers ``pidio_jax.data.readers``); ``*`` is a shell wildcard
#: (``pidio_jax.evaluation*`` covers ``evaluation`` and ``evaluation_io``).
CONTRACTS = (
    ("physics imports no data, model, training, evaluation, workdir or layer code", PHYSICS,
     ("pidio_jax.data", "pidio_jax.models", "pidio_jax.training", "pidio_jax.evaluation*",
      "pidio_jax.workdir", "pidio_jax.layers")),
    ("data imports no model, training, layer, workdir or evaluation code", ("pidio_jax.data",),
     ("pidio_jax.models", "pidio_jax.training", "pidio_jax.layers", "pidio_jax.workdir",
      "pidio_jax.evaluation*")),
    ("the training loop does not import the calibration extension", ("pidio_jax.training",),
     ("pidio_jax.calibration",)),
    ("evaluation does not import training", ("pidio_jax.evaluation*",), ("pidio_jax.training",)),
    ("the library imports nothing of the experiments or the tests", ("pidio_jax",),
     ("experiments", "tests")),
)


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _known(modules: dict[str, pathlib.Path]) -> set[str]:
    """The module names, plus ``<package>.__init__`` for each package."""
    return set(modules) | {f"{m}.__init__" for m, p in modules.items() if p.name == "__init__.py"}


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute name of the module a ``from ... import`` reads from."""
    if not node.level:
        return node.module
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(path: pathlib.Path, module: str, known: set[str]) -> list[tuple[str, int]]:
    """(imported module, line) for every import statement anywhere in the file.

    ``from a import b`` counts as importing ``a.b`` when that is a module or ``a`` is a package
    of ``known`` (so a module that does not exist yet still counts), else ``a``.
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
    return out


def _matches(module: str, pattern: str) -> bool:
    return any(fnmatch.fnmatchcase(m, pattern)
               for m in [".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 2)])


def violations(modules: dict[str, pathlib.Path]) -> list[str]:
    """One line per import that breaks a contract: file, line, module, import and contract."""
    known = _known(modules)
    out = []
    for module, path in modules.items():
        for name, sources, forbidden in CONTRACTS:
            if not any(_matches(module, s) for s in sources):
                continue
            for target, line in imports_of(path, module, known):
                if any(_matches(target, f) for f in forbidden):
                    out.append(f"{path.relative_to(ROOT)}:{line}: {module} imports {target}, "
                               f"against the contract '{name}'")
    return out


def test_import_contracts_hold():
    bad = violations(_modules())
    assert not bad, "import contracts broken:\n" + "\n".join(bad)


@pytest.mark.parametrize("name,sources", [(c[0], c[1]) for c in CONTRACTS])
def test_every_contract_names_existing_modules(name, sources):
    """A renamed module must not leave a contract silently empty."""
    modules = _modules()
    for s in sources:
        assert any(_matches(m, s) for m in modules), f"{s!r} of contract '{name}' matches nothing"


def test_the_parser_counts_relative_and_function_level_imports(tmp_path):
    """A hand-built package: relative imports resolved from the package or the module, and an
    import inside a function, each reported with its line."""
    pkg = tmp_path / "pidio_jax"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "models.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("from .readers import x\n")
    (pkg / "data" / "readers.py").write_text(
        "import numpy\nfrom .. import models\n\n\ndef f():\n    from ..training import g\n")
    (pkg / "training.py").write_text("from pidio_jax import calibration\nfrom numpy import pi\n")
    known = {"pidio_jax", "pidio_jax.__init__", "pidio_jax.models", "pidio_jax.training",
             "pidio_jax.data", "pidio_jax.data.__init__", "pidio_jax.data.readers"}
    got = imports_of(pkg / "data" / "readers.py", "pidio_jax.data.readers", known)
    assert got == [("numpy", 1), ("pidio_jax.models", 2), ("pidio_jax.training", 6)]
    # a module of a package that does not exist (yet) still counts; outside packages, the base
    got = imports_of(pkg / "training.py", "pidio_jax.training", known)
    assert got == [("pidio_jax.calibration", 1), ("numpy", 2)]
    got = imports_of(pkg / "data" / "__init__.py", "pidio_jax.data", known)
    assert got == [("pidio_jax.data.readers", 1)]
    assert _matches("pidio_jax.evaluation_io", "pidio_jax.evaluation*")
    assert _matches("pidio_jax.data.readers", "pidio_jax.data")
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
