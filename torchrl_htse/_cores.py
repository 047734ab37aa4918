"""How many CPU cores this process may use (no torch import: the study driver reads it too)."""

from __future__ import annotations

import os

__all__ = ["usable_cores"]


def usable_cores() -> int:
    """The CPU cores this process may use: ``OMP_NUM_THREADS`` where it is set, else its affinity mask.

    Ray sets ``OMP_NUM_THREADS`` to the CPUs a task reserved (``--num-cpus`` of a study), so a run on a
    shared node keeps to its share.
    """
    limit = os.environ.get("OMP_NUM_THREADS", "")
    if limit.isdigit() and int(limit) > 0:
        return int(limit)
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1
