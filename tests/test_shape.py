"""The shape of the code: short functions, a short training module and README, and no
module-level mutable state in ``pidio_jax/data/``.

Every module is parsed with :mod:`ast` (nothing is imported). The limits:

- every function of ``pidio_jax/`` (methods and nested functions too, ``def`` and
  ``async def``) is at most :data:`FUNCTION_LINES` lines, from its ``def`` line (decorators
  not counted) to its last line, docstring included;
- ``pidio_jax/data/recordings.py``'s ``read_recording`` is at most :data:`READ_RECORDING_LINES`;
- ``pidio_jax/training.py`` has fewer than :data:`TRAINING_MODULE_LINES` lines;
- ``README.md`` has at most :data:`README_LINES` lines;
- no module of ``pidio_jax/data/`` keeps mutable state at module level (:func:`module_state`):

  * a name bound at module level (``=``, an annotated ``=``, ``+=``, also inside a module-level
    ``if`` / ``try`` / ``with`` / ``for``) to a mutable container is state: a list, dict or set
    display or comprehension, or a call of ``list``, ``dict``, ``set``, ``bytearray``, a
    :mod:`collections` container (``collections.X``, or ``defaultdict``, ``OrderedDict``,
    ``Counter``, ``deque``, ``ChainMap`` by name), a :mod:`weakref` container or
    ``threading.local``. Upper-case names are no exception: a constant is a tuple, a
    ``frozenset`` or a ``types.MappingProxyType`` (an immutable mapping), so that no import
    or load can change what another sees. Only ``__all__`` (the export list the import system
    reads) may be a list;
  * an item or attribute assigned at module level (``TABLE["k"] = ...``, ``mod.x = ...``)
    changes an object every importer shares;
  * a ``global`` statement in a function rebinds a module name from a call.

  A ``functools.cache`` on a pure function whose arguments name everything its result depends
  on (a file's path, modification time and size) is not state in this sense: no caller can see
  what another did through it, only get the same answer sooner.

  What a load reads and what it has said belong to an object passed through the load.

:func:`check_shape` applies all of them to a package folder and a README; the tests below run it
on hand-built modules with known violations, then on the project.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: Lines of the longest function allowed in the package.
FUNCTION_LINES = 100
#: Lines of ``data/recordings.py``'s ``read_recording`` allowed.
READ_RECORDING_LINES = 60
#: ``training.py`` has fewer lines than this.
TRAINING_MODULE_LINES = 500
#: Lines of the README allowed.
README_LINES = 250

_MUTABLE_CALLS = frozenset({"list", "dict", "set", "bytearray", "defaultdict", "OrderedDict",
                            "Counter", "deque", "ChainMap", "WeakKeyDictionary",
                            "WeakValueDictionary", "WeakSet"})
_MUTABLE_MODULES = frozenset({"collections", "weakref"})
_DISPLAYS = (ast.List, ast.Dict, ast.Set, ast.ListComp, ast.DictComp, ast.SetComp)
_BLOCKS = (ast.If, ast.Try, ast.With, ast.For, ast.While)


def _functions(tree: ast.AST, prefix: str = ""):
    """(qualified name, node) of every function under ``tree``, nested ones too."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = f"{prefix}{node.name}"
            yield name, node
            yield from _functions(node, f"{name}.<locals>.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def _lines(node: ast.AST) -> int:
    return node.end_lineno - node.lineno + 1


def _modules(folder: pathlib.Path):
    return sorted(folder.rglob("*.py"))


def _name(path: pathlib.Path, base: pathlib.Path) -> str:
    """``path`` relative to ``base`` where it is under it."""
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def _parse(path: pathlib.Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def long_functions(package: pathlib.Path, limit: int = FUNCTION_LINES) -> list[str]:
    """``"path:line name: N lines (at most limit)"`` of each function under ``package`` longer
    than ``limit`` lines."""
    out = []
    for path in _modules(package):
        for name, node in _functions(_parse(path)):
            if _lines(node) > limit:
                out.append(f"{_name(path, package.parent)}:{node.lineno} {name}: "
                           f"{_lines(node)} lines (at most {limit})")
    return out


def long_function(path: pathlib.Path, name: str, limit: int, base: pathlib.Path) -> list[str]:
    """The violation of the module-level function ``name`` of ``path`` (named relative to
    ``base``) when it is longer than ``limit`` lines (one also when there is no such
    function)."""
    found = [n for n in _parse(path).body
             if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == name]
    if not found:
        return [f"{_name(path, base)}: no function {name}"]
    return [f"{_name(path, base)}:{n.lineno} {name}: {_lines(n)} lines (at most {limit})"
            for n in found if _lines(n) > limit]


def long_file(path: pathlib.Path, limit: int, base: pathlib.Path) -> list[str]:
    """The violation of ``path`` (named relative to ``base``) when it has more than ``limit``
    lines."""
    n = len(path.read_text(encoding="utf-8").splitlines())
    return [f"{_name(path, base)}: {n} lines (at most {limit})"] if n > limit else []


def _mutable(value: ast.AST | None) -> bool:
    if isinstance(value, _DISPLAYS):
        return True
    if isinstance(value, ast.Call):
        f = value.func
        if isinstance(f, ast.Name):
            return f.id in _MUTABLE_CALLS
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
            return (f.value.id in _MUTABLE_MODULES
                    or (f.value.id == "threading" and f.attr == "local"))
    return False


def _kind(value: ast.AST) -> str:
    """What a mutable value is: ``"dict display"``, ``"list comprehension"``, ``"set()"``..."""
    if isinstance(value, ast.Call):
        return f"{ast.unparse(value.func)}()"
    kind = type(value).__name__
    return (f"{kind[:-4].lower()} comprehension" if kind.endswith("Comp")
            else f"{kind.lower()} display")


def _bindings(target: ast.AST, value: ast.AST | None):
    """(target, value) pairs of an assignment, tuple targets paired with tuple values."""
    if isinstance(target, (ast.Tuple, ast.List)):
        values = (value.elts if isinstance(value, (ast.Tuple, ast.List))
                  and len(value.elts) == len(target.elts) else [value] * len(target.elts))
        for t, v in zip(target.elts, values, strict=True):
            yield from _bindings(t, v)
    else:
        yield target, value


def _module_statements(body):
    """The statements run at import: the module's, and those of its module-level blocks."""
    for node in body:
        yield node
        if isinstance(node, _BLOCKS):
            for field in ("body", "orelse", "finalbody"):
                yield from _module_statements(getattr(node, field, []))
            for handler in getattr(node, "handlers", []):
                yield from _module_statements(handler.body)


def module_state(folder: pathlib.Path) -> list[str]:
    """``"path:line name: why"`` of each piece of module-level mutable state in the modules under
    ``folder`` (the rule of the module docstring)."""
    out = []
    for path in _modules(folder):
        tree = _parse(path)
        where = _name(path, folder.parent.parent)
        for node in _module_statements(tree.body):
            if isinstance(node, ast.Assign):
                pairs = [p for t in node.targets for p in _bindings(t, node.value)]
            elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
                pairs = list(_bindings(node.target, node.value))
            else:
                continue
            for target, value in pairs:
                if isinstance(target, ast.Name):
                    if target.id != "__all__" and _mutable(value):
                        out.append(f"{where}:{node.lineno} {target.id}: bound at module level "
                                   f"to a mutable {_kind(value)}")
                elif isinstance(target, (ast.Subscript, ast.Attribute)):
                    out.append(f"{where}:{node.lineno} {ast.unparse(target)}: assigned at "
                               "module level")
        for name, fn in _functions(tree):
            for node in ast.walk(fn):
                if isinstance(node, ast.Global):
                    out.append(f"{where}:{node.lineno} {name}: rebinds the module's "
                               f"{', '.join(node.names)} (global)")
    return out


#: The checks of :func:`check_shape`: {name: (package folder, README) -> violations}.
CHECKS = {
    "functions": lambda package, readme: long_functions(package),
    "read_recording": lambda package, readme: long_function(
        package / "data" / "recordings.py", "read_recording", READ_RECORDING_LINES,
        package.parent),
    "training_module": lambda package, readme: long_file(
        package / "training.py", TRAINING_MODULE_LINES - 1, package.parent),
    "readme": lambda package, readme: long_file(readme, README_LINES, package.parent),
    "data_state": lambda package, readme: module_state(package / "data"),
}


def check_shape(package: pathlib.Path, readme: pathlib.Path) -> list[str]:
    """Every violation of the limits of the module docstring by the package folder ``package``
    and the README ``readme``, one line each (none: the shape holds)."""
    return [v for check in CHECKS.values() for v in check(package, readme)]


# ------------------------------------------------------------------ the checker on known files


def _function(name: str, lines: int, indent: str = "", keyword: str = "def") -> str:
    """The source of a function of exactly ``lines`` lines (its ``def`` line included)."""
    body = "".join(f"{indent}    x{k} = {k}\n" for k in range(lines - 2))
    return f"{indent}{keyword} {name}():\n{indent}    \"\"\"Doc.\"\"\"\n{body}"


def _tree(tmp_path, *, function=100, read_recording=60, training=499, readme=250,
          state="") -> tuple[pathlib.Path, pathlib.Path]:
    """A package ``pkg`` and a README whose sizes are the arguments; ``state`` is the source of
    ``pkg/data/state.py``."""
    pkg = tmp_path / "pkg"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("import os\n\n\n" + _function("f", function) + "\n\n"
                              + _function("g", 3))
    (pkg / "data" / "__init__.py").write_text('__all__ = ["read_recording"]\n')
    (pkg / "data" / "recordings.py").write_text(_function("read_recording", read_recording))
    (pkg / "data" / "state.py").write_text(state)
    (pkg / "training.py").write_text("x = 1\n" * training)
    readme_path = tmp_path / "README.md"
    readme_path.write_text("line\n" * readme)
    return pkg, readme_path


def test_a_tree_at_every_limit_passes(tmp_path):
    assert check_shape(*_tree(tmp_path)) == []


def test_a_function_one_line_over_is_named_with_its_file_line_and_length(tmp_path):
    pkg, readme = _tree(tmp_path, function=101)
    assert check_shape(pkg, readme) == ["pkg/a.py:4 f: 101 lines (at most 100)"]


def test_methods_nested_and_async_functions_count(tmp_path):
    pkg, readme = _tree(tmp_path)
    source = ("class C:\n" + _function("method", 101, "    ") + "\n\n"
              + "def outer():\n" + _function("inner", 101, "    ") + "\n\n"
              + _function("waits", 101, keyword="async def")
              + "\n\nif True:\n" + _function("conditional", 101, "    "))
    (pkg / "b.py").write_text(source)
    got = long_functions(pkg)
    assert [v.split(" ", 1)[1] for v in got] == [
        "C.method: 101 lines (at most 100)", "outer: 102 lines (at most 100)",
        "outer.<locals>.inner: 101 lines (at most 100)", "waits: 101 lines (at most 100)",
        "conditional: 101 lines (at most 100)"]


@pytest.mark.parametrize("sizes, check", [
    ({"read_recording": 61}, "pkg/data/recordings.py:1 read_recording: 61 lines (at most 60)"),
    ({"training": 500}, "pkg/training.py: 500 lines (at most 499)"),
    ({"readme": 251}, "README.md: 251 lines (at most 250)"),
])
def test_each_file_limit_is_its_own_violation(tmp_path, sizes, check):
    assert check_shape(*_tree(tmp_path, **sizes)) == [check]


def test_a_missing_read_recording_is_a_violation(tmp_path):
    pkg, readme = _tree(tmp_path)
    (pkg / "data" / "recordings.py").write_text(_function("read_file", 3))
    assert check_shape(pkg, readme) == ["pkg/data/recordings.py: no function read_recording"]


_STATE = '''\
import collections
import functools
import threading
import types
import weakref
from collections import OrderedDict

_READ: dict = {}
_SAID = set()
SEEN = []
TABLE = {"a": 1}
NAMES = [n for n in "ab"]
_MEMO = collections.defaultdict(list)
_ORDER = OrderedDict()
_REFS = weakref.WeakValueDictionary()
_LOCAL = threading.local()
first, COUNTS = 0, dict(a=1)
try:
    _FALLBACK = list()
except ImportError:
    pass
TABLE["b"] = 2
types.x = 1


def remember(x):
    global _LAST
    _LAST = x


@functools.lru_cache(maxsize=8)
def read(path):
    return open(path).read()
'''

_FINE = '''\
import logging
import re
import types

log = logging.getLogger(__name__)
__all__ = ["NAMES"]
NAMES = ("a", "b")
KINDS = frozenset({"x", "y"})
TABLE = types.MappingProxyType({"a": (1, 2)})
_PATTERN = re.compile("a+")
Splits = dict[str, list[int]]
LIMIT: float = 3.0
first, second = 0, ("a",)


def local_state():
    cache = {}
    seen = []
    cache["k"] = seen
    return cache


class Reader:
    fields = ("a",)

    @staticmethod
    def kinds():
        return ("a",)

    def __init__(self):
        self.read = {}
'''


def test_module_level_mutable_state_is_named_and_constants_pass(tmp_path):
    pkg, readme = _tree(tmp_path, state=_STATE)
    got = [v.split(" ", 1)[0].rsplit(":", 1)[1] + " " + v.split(" ", 2)[1]
           for v in check_shape(pkg, readme)]
    assert got == ["8 _READ:", "9 _SAID:", "10 SEEN:", "11 TABLE:", "12 NAMES:", "13 _MEMO:",
                   "14 _ORDER:", "15 _REFS:", "16 _LOCAL:", "17 COUNTS:", "19 _FALLBACK:",
                   "22 TABLE['b']:", "23 types.x:", "27 remember:"], got
    whole = check_shape(pkg, readme)
    assert whole[1] == "pkg/data/state.py:9 _SAID: bound at module level to a mutable set()"
    assert whole[4] == ("pkg/data/state.py:12 NAMES: bound at module level to a mutable list "
                        "comprehension")
    assert whole[-1] == "pkg/data/state.py:27 remember: rebinds the module's _LAST (global)"
    (pkg / "data" / "state.py").write_text(_FINE)
    assert check_shape(pkg, readme) == []


# ----------------------------------------------------------------------------- the project


@pytest.mark.parametrize("check", sorted(CHECKS))
def test_the_project_keeps_its_shape(check):
    assert CHECKS[check](ROOT / "pidio_jax", ROOT / "README.md") == []
