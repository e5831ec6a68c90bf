"""The shape of the readers, measured on their source: ``read_recording`` at most 60 lines, no
function of ``pidio_jax/data/`` or ``pidio_jax/predictor.py`` over 100 (``ast``:
``end_lineno - lineno + 1``, docstring included), and no module of ``pidio_jax/data/`` that
changes a module-level value from a function (a ``global`` statement, an item or attribute
assigned or deleted, or a mutating method called on it): what a load read and said belongs to
the load."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "pidio_jax"
DATA = sorted((ROOT / "data").glob("*.py"))
#: Methods that change a list, dict or set in place.
MUTATING = {"append", "extend", "insert", "remove", "pop", "popitem", "clear", "update",
            "setdefault", "add", "discard", "sort", "reverse", "__setitem__", "__delitem__"}


def functions(path):
    tree = ast.parse(path.read_text())
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def lines(node) -> int:
    return node.end_lineno - node.lineno + 1


def test_read_recording_is_at_most_60_lines():
    (f,) = [n for n in functions(ROOT / "data" / "recordings.py") if n.name == "read_recording"]
    assert lines(f) <= 60, lines(f)


@pytest.mark.parametrize("path", [*DATA, ROOT / "predictor.py"], ids=lambda p: p.name)
def test_no_function_over_100_lines(path):
    long = {f.name: lines(f) for f in functions(path) if lines(f) > 100}
    assert not long, long


def module_state_changes(source: str) -> list[str]:
    """Where a function of the module changes a module-level name's value in place."""
    tree = ast.parse(source)
    names = {t.id for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
             for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
             if isinstance(t, ast.Name)}
    out = []
    for f in ast.walk(tree):
        if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        local = {a.arg for a in f.args.args + f.args.kwonlyargs}
        for node in ast.walk(f):
            if isinstance(node, ast.Global):
                out += [f"{f.name}: global {n}" for n in node.names]
            elif isinstance(node, (ast.Subscript, ast.Attribute)) and isinstance(
                    node.ctx, (ast.Store, ast.Del)) and isinstance(node.value, ast.Name):
                if node.value.id in names - local:
                    out.append(f"{f.name}: {node.value.id} changed")
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                  and node.func.attr in MUTATING and isinstance(node.func.value, ast.Name)
                  and node.func.value.id in names - local):
                out.append(f"{f.name}: {node.func.value.id}.{node.func.attr}()")
    return out


@pytest.mark.parametrize("path", DATA, ids=lambda p: p.name)
def test_no_module_level_state_changed_by_a_function(path):
    assert module_state_changes(path.read_text()) == []


def test_the_state_check_finds_what_it_looks_for():
    """The check itself, on the kinds of module state it must find."""
    source = ("_SEEN = set()\n_READ = {}\nN = 0\nOK = {'a': 1}\n"
              "def f(k, v):\n    _SEEN.add(k)\n    _READ[k] = v\n    return OK['a']\n"
              "def g():\n    global N\n    N += 1\n"
              "def h(OK):\n    OK['b'] = 2\n")
    assert module_state_changes(source) == ["f: _SEEN.add()", "f: _READ changed",
                                            "g: global N"]
