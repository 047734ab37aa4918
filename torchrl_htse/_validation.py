"""The argument checks every layer shares: fail at once, name the argument and what is allowed."""

from __future__ import annotations

import math


def check_positive_int(name: str, value: int | None, *, allow_none: bool = False) -> int | None:
    """``value`` if it is an int >= 1 (or None, with ``allow_none``); else a ``ValueError`` naming ``name``.

    Examples:
        >>> check_positive_int("iterations", 0)
        Traceback (most recent call last):
        ...
        ValueError: iterations must be a positive int, got 0
        >>> check_positive_int("capacity", None, allow_none=True) is None
        True
    """
    if allow_none and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int{' or None' if allow_none else ''}, got {value!r}")
    return value


def check_probability(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a float in [0, 1], got {value!r}")
    return float(value)


def check_non_negative(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value < 0
    ):
        raise ValueError(f"{name} must be a finite float >= 0, got {value!r}")
    return float(value)


def check_positive(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a finite float > 0, got {value!r}")
    return float(value)
