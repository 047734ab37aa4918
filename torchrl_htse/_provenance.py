"""Which code made a result: the git commit of this package's source, recorded in every run's summary."""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["source_commit"]

_SOURCE = Path(__file__).resolve().parent


def source_commit(path: str | Path = _SOURCE) -> str:
    """The short commit of the git checkout holding ``path`` (this package by default), ``<hash>-dirty``
    with uncommitted changes to tracked files, or ``"unknown"`` outside a checkout (an installed wheel).

    Examples:
        >>> import tempfile
        >>> source_commit(tempfile.mkdtemp())
        'unknown'
    """
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=path, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=path,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit}-dirty" if dirty else commit
