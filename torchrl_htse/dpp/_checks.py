"""Argument checks shared by the DPP functions: each failure is a ``ValueError`` naming the argument."""

from __future__ import annotations

import math
import operator

import torch

#: Relative tolerance of the symmetry check, per compute dtype (relative to the largest diagonal entry).
SYMMETRY_RTOL = {torch.float32: 1e-4, torch.float64: 1e-8}

#: Default stopping threshold of :func:`~torchrl_htse.dpp.select` on the diversity gain, per compute dtype.
#: The gain of a duplicate is zero up to rounding, which is ~1e-7 in float32 and ~1e-16 in float64.
SELECT_EPS = {torch.float32: 1e-5, torch.float64: 1e-10}


def check_int(fn: str, name: str, value: object, low: int, high: int | None = None) -> int:
    """Returns ``value`` as an int if it is an integer in ``[low, high]``; raises ``ValueError`` otherwise."""
    if type(value) is int and low <= value and (high is None or value <= high):
        return value  # the common case, without the conversions below
    if isinstance(value, bool) or isinstance(value, float):
        raise _not_int(fn, name, value, low, high)
    try:
        ivalue = operator.index(value)
    except TypeError:
        raise _not_int(fn, name, value, low, high) from None
    if ivalue < low or (high is not None and ivalue > high):
        raise _not_int(fn, name, ivalue, low, high)
    return ivalue


def _not_int(fn: str, name: str, value: object, low: int, high: int | None) -> ValueError:
    allowed = f"[{low}, {high}]" if high is not None else f"[{low}, inf)"
    return ValueError(f"{fn}: {name} must be an integer in {allowed}, got {value!r}")


def check_theta(fn: str, theta: object) -> float:
    """Returns ``theta`` as a float if it lies in ``[0, 1)``; raises ``ValueError`` otherwise."""
    if isinstance(theta, bool) or not isinstance(theta, (int, float)):
        raise ValueError(f"{fn}: theta must be a float in [0, 1), got {theta!r}")
    theta = float(theta)
    if not (0.0 <= theta < 1.0):
        raise ValueError(f"{fn}: theta must be a float in [0, 1), got {theta}")
    return theta


def check_eps(fn: str, eps: object) -> float:
    """Returns ``eps`` as a float if it is finite and ``>= 0``; raises ``ValueError`` otherwise."""
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not math.isfinite(eps) or eps < 0:
        raise ValueError(f"{fn}: eps must be a finite float in [0, inf), got {eps!r}")
    return float(eps)


def check_tensor(fn: str, name: str, value: object, min_ndim: int, finite: bool = True) -> torch.Tensor:
    """Checks that ``value`` is a real tensor with at least ``min_ndim`` dims (and, if ``finite``, finite)."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{fn}: {name} must be a torch.Tensor, got {type(value).__name__}")
    if value.dtype == torch.bool or value.is_complex():
        raise ValueError(f"{fn}: {name} must be a real tensor (floating or integer), got dtype {value.dtype}")
    if value.ndim < min_ndim:
        raise ValueError(f"{fn}: {name} must have at least {min_ndim} dims, got shape {tuple(value.shape)}")
    if finite and value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{fn}: {name} must be finite (no NaN or inf)")
    return value


def compute_dtype(value: torch.Tensor) -> torch.dtype:
    """float64 stays float64; every other dtype is computed in float32."""
    return torch.float64 if value.dtype == torch.float64 else torch.float32
