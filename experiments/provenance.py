"""Where a result came from: the commit of the code that made it and whether the tracked files
were unchanged (a module without flags, shared by the commands that record it)."""

from __future__ import annotations

import os
import subprocess

#: The repository root (the checkout the experiments run from).
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def git(*args: str) -> str:
    """``git ARGS`` in :data:`REPO`, its stripped standard output ('' when git fails or is
    missing)."""
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def provenance() -> dict:
    """``{"commit": the HEAD commit or "unknown", "tree_clean": no tracked file changed}``."""
    return {"commit": git("rev-parse", "HEAD") or "unknown",
            "tree_clean": git("status", "--porcelain", "--untracked-files=no") == ""}
