"""How many CPU cores this process may use, and OpenMP's waiting policy (no torch import: read before torch)."""

from __future__ import annotations

import os

__all__ = ["THREADS_ENV", "passive_openmp_waits", "usable_cores"]

#: The environment variable that caps the cores every run of this process (and its workers) uses.
THREADS_ENV = "TORCHRL_HTSE_THREADS"


def _positive(value: str | None) -> int | None:
    return int(value) if value is not None and value.isdigit() and int(value) > 0 else None


def affinity_cores() -> int:
    """The cores the operating system lets this process run on (its affinity mask)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def usable_cores() -> int:
    """The CPU cores this process may use: ``TORCHRL_HTSE_THREADS``, else ``OMP_NUM_THREADS``, else the affinity mask.

    Never more than the affinity mask. Ray sets ``OMP_NUM_THREADS`` to the CPUs a task reserved
    (``--num-cpus`` of a study), and a study gives each of its ``--jobs`` its share the same way, so a
    run on a shared node keeps to its share; ``--threads`` of a recipe sets ``TORCHRL_HTSE_THREADS``.

    Examples:
        >>> import os
        >>> os.environ["TORCHRL_HTSE_THREADS"] = "1"
        >>> usable_cores()
        1
        >>> del os.environ["TORCHRL_HTSE_THREADS"]
    """
    limit = _positive(os.environ.get(THREADS_ENV)) or _positive(os.environ.get("OMP_NUM_THREADS"))
    cores = affinity_cores()
    return cores if limit is None else min(limit, cores)


def passive_openmp_waits() -> bool:
    """Makes OpenMP's idle threads sleep instead of spinning, unless the user chose a policy; before torch loads.

    torch's OpenMP runtime reads ``OMP_WAIT_POLICY`` once, when it loads. Its default lets a thread that
    finished its share of a parallel loop spin, which starves the other processes of a busy machine (the
    figures are in ``docs/performance.md``). :mod:`torchrl_htse` calls this when imported, so it takes
    effect where that import comes before torch's, as in the recipes. Returns whether the passive policy
    is the one in force.
    """
    import sys

    if "OMP_WAIT_POLICY" in os.environ:
        return os.environ["OMP_WAIT_POLICY"].upper() == "PASSIVE"
    if "torch" in sys.modules:  # too late: its OpenMP runtime has read the environment already
        return False
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return True
