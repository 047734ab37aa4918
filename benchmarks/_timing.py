"""Timing for the benchmarks: the best of several rounds, the compared variants taking turns in each."""

from __future__ import annotations

import time
from collections.abc import Callable


def interleaved_best_seconds(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Best time of each callable over ``repeats`` rounds after a warm-up call, taking turns in every round.

    On a shared machine, turns spread outside load over all the variants alike, so their ratios hold
    even when the absolute times move.

    Examples:
        >>> sorted(interleaved_best_seconds({"a": lambda: None, "b": lambda: sum(range(100))}, 3))
        ['a', 'b']
    """
    for fn in fns.values():
        fn()  # warm-up
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return best
