"""The python snippets of README.md and of the pages under docs/ run as pasted.

Every fenced block opened with ```python is extracted, unless the line before it (blank lines
aside) is ``<!-- skip-test -->``. The blocks of one file run in order, in one namespace (as a
reader pastes them one after the other into one session), in a fresh Python process started in
the repository root, with JAX's float32 default.

The pages of :data:`WORKDIR_PAGES` use a trained model: they run in a folder holding a tiny
workdir trained by the test at ``runs/quick``, the recording ``my_drive.csv`` (a synthetic
driving test sequence) and what the page's own ``python -m experiments...`` commands write
there, run first as the page gives them.
"""

from __future__ import annotations

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SKIP_MARK = "<!-- skip-test -->"
_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
_BASH = re.compile(r"^```bash[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)
#: Pages whose snippets use the workdir ``runs/quick`` (see the module docstring).
WORKDIR_PAGES = ("docs/using_a_model.md",)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """The runnable python blocks of a markdown text.

    Args:
      text: markdown source.

    Returns:
      (line, code) per block, in order: the 1-based line of the opening fence and the block's
      code. Blocks whose preceding non-blank line is ``<!-- skip-test -->`` are left out.
    """
    blocks = []
    for m in _FENCE.finditer(text):
        before = text[: m.start()].rstrip().splitlines()
        if before and before[-1].strip() == SKIP_MARK:
            continue
        blocks.append((text.count("\n", 0, m.start()) + 1, m.group(1)))
    return blocks


def commands(text: str) -> list[str]:
    """The ``python -m experiments.<main> ...`` commands of a markdown text's bash blocks, in
    order, continuation lines (a trailing backslash) joined."""
    out = []
    for m in _BASH.finditer(text):
        for line in m.group(1).replace("\\\n", " ").splitlines():
            if line.strip().startswith("python -m experiments."):
                out.append(line.split("#", 1)[0].strip())
    return out


def _pages() -> list[pathlib.Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    return [p for p in pages if p.is_file() and python_blocks(p.read_text(encoding="utf-8"))
            and p.relative_to(ROOT).as_posix() not in WORKDIR_PAGES]


_RUNNER = """
import sys
namespace = {"__name__": "__main__"}
for line, code in BLOCKS:
    try:
        exec(compile(code, f"{PAGE}:{line}", "exec"), namespace)
    except BaseException:
        print(f"the python block at {PAGE}:{line} failed", file=sys.stderr)
        raise
"""


def _env() -> dict:
    """The environment of a page's process: this checkout first on the path (the page may run
    in another folder), float32, no display."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, JAX_ENABLE_X64="0", MPLBACKEND="Agg", PYTHONPATH=path)


def run_page(path: pathlib.Path, cwd: pathlib.Path = ROOT) -> subprocess.CompletedProcess:
    """Runs the python blocks of one markdown file in a fresh process started in ``cwd``;
    returns its result. On a page other than README.md a block that is, character for
    character, one of README.md's is left out: README.md's own run runs it (a page that
    repeats the README's snippet must hold it as its own block, its other lines apart)."""
    blocks = python_blocks(path.read_text(encoding="utf-8"))
    if path != ROOT / "README.md":
        readme = {code for _, code in python_blocks((ROOT / "README.md").read_text("utf-8"))}
        blocks = [(line, code) for line, code in blocks if code not in readme]
    page = path.relative_to(ROOT).as_posix()
    script = f"BLOCKS = {blocks!r}\nPAGE = {page!r}\n" + _RUNNER
    return subprocess.run([sys.executable, "-c", script], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=600)


def test_python_blocks_extraction():
    """Fences, line numbers and the skip mark, on a hand-built page with known blocks."""
    text = ("# t\n\n```python\nx = 1\n```\n\n<!-- skip-test -->\n\n```python\nundefined\n```\n"
            "```bash\nls\n```\n```python\ny = x + 1\n```\n")
    assert python_blocks(text) == [(3, "x = 1\n"), (15, "y = x + 1\n")]


def test_a_page_repeating_a_readme_block_runs_only_its_own(tmp_path, monkeypatch):
    """A docs page's block equal to one of README.md's is run by README.md's test only; the
    page's other blocks still run (here: the one that fails)."""
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "README.md").write_text("```python\nraise SystemExit(3)\n```\n")
    page = tmp_path / "page.md"
    page.write_text("```python\nraise SystemExit(3)\n```\n\n```python\nraise SystemExit(4)\n"
                    "```\n")
    assert run_page(page, cwd=tmp_path).returncode == 4


def test_readme_has_runnable_blocks():
    """The README's API and layer snippets are among the blocks run."""
    codes = [c for _, c in python_blocks((ROOT / "README.md").read_text(encoding="utf-8"))]
    assert any("pj.pi_features" in c for c in codes)
    assert any("PIFeatures" in c and "nnx.Optimizer" in c for c in codes)


@pytest.mark.slow
@pytest.mark.parametrize("path", _pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_snippets_run_as_pasted(path):
    """Each page's python blocks run in order without an error."""
    result = run_page(path)
    assert result.returncode == 0, result.stderr[-4000:]


def test_commands_extraction():
    text = ("```bash\npython -m experiments.predict --a=1 \\\n    --b=2   # note\nls\n```\n"
            "```python\npython -m experiments.no\n```\n"
            "```bash\npython -m experiments.export\n```\n")
    assert commands(text) == ["python -m experiments.predict --a=1      --b=2",
                              "python -m experiments.export"]


@pytest.mark.slow
@pytest.mark.parametrize("page", WORKDIR_PAGES)
def test_workdir_pages_run_as_pasted(page, tmp_path, data_cache, trained_accurate):
    """The page's commands, then its python blocks (none skipped), against a tiny trained
    workdir at ``runs/quick`` (a copy of the session's) and a driving recording
    ``my_drive.csv``."""
    from helpers import tiny_train_config
    from trained import copy_workdir

    from pidio_jax import data
    from pidio_jax.data.plain_csv import write_plain_csv

    path = ROOT / page
    text = path.read_text(encoding="utf-8")
    assert SKIP_MARK not in text and len(python_blocks(text)) >= 2
    config = tiny_train_config(cache_dir=data_cache)
    copy_workdir(trained_accurate[0], tmp_path / "runs" / "quick")
    seq = data.load_splits(config.data)["test"][0]
    write_plain_csv(tmp_path / "my_drive.csv", seq.t, seq.gyro, seq.acc)
    cmds = commands(text)
    assert any("experiments.predict" in c for c in cmds)
    assert any("experiments.export" in c for c in cmds)
    for cmd in cmds:
        argv = shlex.split(cmd)
        res = subprocess.run([sys.executable, *argv[1:]], cwd=tmp_path, env=_env(),
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f"{cmd}: {res.stderr[-3000:]}"
    result = run_page(path, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-4000:]
    # the same domain as the training data: no mismatch warning; loading logs no orbax noise
    assert "unlike the data the model was trained on" not in result.stderr, result.stderr
    assert "Metadata file" not in result.stderr, result.stderr


def test_export_commands_write_the_file_the_loader_snippet_opens():
    """README and the docs export to ``*.jaxexport``, the name using_a_model's loader opens."""
    outs = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for cmd in commands(page.read_text(encoding="utf-8")):
            if cmd.startswith("python -m experiments.export"):
                outs += [a.split("=", 1)[1] for a in shlex.split(cmd) if a.startswith("--out=")]
    assert len(outs) >= 2 and all(o == "model.jaxexport" for o in outs), outs
    snippet = "\n".join(c for _, c in python_blocks(
        (ROOT / "docs" / "using_a_model.md").read_text(encoding="utf-8")))
    assert 'load_exported("model.jaxexport")' in snippet
