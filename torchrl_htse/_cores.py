"""How many CPU cores this process may use, and how many of them are free (no torch import: the study driver reads it too)."""

from __future__ import annotations

import os
import time

__all__ = ["THREADS_ENV", "CoreShare", "affinity_cores", "usable_cores"]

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


def _busy_seconds() -> float | None:
    """CPU seconds every core of the machine has been busy since boot (``/proc/stat``), or None off Linux."""
    try:
        with open("/proc/stat") as stat:
            fields = [int(v) for v in stat.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + fields[4]  # idle, iowait
    return (sum(fields) - idle) / os.sysconf("SC_CLK_TCK")


def _own_seconds() -> float:
    """CPU seconds this process (all its threads) has used."""
    times = os.times()
    return times.user + times.system


class CoreShare:
    """How many threads a gradient step should take now: its cores, less those other processes kept busy lately.

    Each :meth:`threads` call compares the machine's busy CPU time (``/proc/stat``) with this process's own
    since the previous call: what other processes used, in cores, is taken off ``cores``. Alone on the
    machine a run gets all its cores; beside another CPU-bound run it steps down to what is left (at least
    one thread), so two runs share the machine instead of stalling each other's parallel loops. Decisions
    hold for ``min_interval`` seconds; where ``/proc/stat`` does not exist the wanted count is returned.

    Args:
        min_interval: the shortest window the other processes' load is measured over.

    Examples:
        >>> share = CoreShare()
        >>> 1 <= share.threads(2) <= 2
        True
        >>> share.threads(1)
        1
    """

    def __init__(self, min_interval: float = 0.25) -> None:
        self.min_interval = min_interval
        self._last = (time.monotonic(), _busy_seconds(), _own_seconds())
        self._others: float | None = None  #: cores other processes kept busy in the last window

    @property
    def others(self) -> float | None:
        """Cores other processes kept busy in the last measured window (None before the first)."""
        return self._others

    def threads(self, wanted: int) -> int:
        """At most ``wanted`` threads, fewer when other processes hold some of this run's cores.

        The first call waits out the rest of the first window (at most ``min_interval``), so that no
        parallel step starts on cores another process holds.
        """
        if wanted <= 1 or self._last[1] is None:
            return wanted
        then, busy_then, own_then = self._last
        if self._others is None and time.monotonic() - then < self.min_interval:
            time.sleep(max(0.0, self.min_interval - (time.monotonic() - then)))
        now, busy, own = time.monotonic(), _busy_seconds(), _own_seconds()
        if busy is None:
            return wanted
        if now - then >= self.min_interval:
            self._others = max(0.0, (busy - busy_then) - (own - own_then)) / (now - then)
            self._last = (now, busy, own)
        free = usable_cores() - (self._others or 0.0)
        return max(1, min(wanted, int(free + 0.5)))
