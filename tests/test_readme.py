"""The python snippets of README.md and of the pages under docs/ run as pasted.

Every fenced block opened with ```python is extracted, unless the line before it (blank lines
aside) is ``<!-- skip-test -->``. The blocks of one file run in order, in one namespace (as a
reader pastes them one after the other into one session), in a fresh Python process started in
the repository root, with JAX's float32 default.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SKIP_MARK = "<!-- skip-test -->"
_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)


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


def _pages() -> list[pathlib.Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    return [p for p in pages if p.is_file() and python_blocks(p.read_text(encoding="utf-8"))]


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


def run_page(path: pathlib.Path) -> subprocess.CompletedProcess:
    """Runs the python blocks of one markdown file in a fresh process; returns its result."""
    blocks = python_blocks(path.read_text(encoding="utf-8"))
    page = path.relative_to(ROOT).as_posix()
    script = f"BLOCKS = {blocks!r}\nPAGE = {page!r}\n" + _RUNNER
    env = dict(os.environ, JAX_ENABLE_X64="0", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def test_python_blocks_extraction():
    """Fences, line numbers and the skip mark, on a hand-built page with known blocks."""
    text = ("# t\n\n```python\nx = 1\n```\n\n<!-- skip-test -->\n\n```python\nundefined\n```\n"
            "```bash\nls\n```\n```python\ny = x + 1\n```\n")
    assert python_blocks(text) == [(3, "x = 1\n"), (15, "y = x + 1\n")]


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
