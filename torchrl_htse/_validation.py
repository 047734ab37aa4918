"""The argument checks every layer shares: fail at once, name the argument and what is allowed."""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import torch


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


class NonFiniteError(ValueError):
    """A NaN or inf where learning needs finite numbers: in a batch, a loss, the agents' parameters or a
    module's input.

    Attributes:
        agents: the agents it concerns (empty where it concerns no agent in particular).
    """

    def __init__(self, message: str, agents: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.agents = list(agents)


def check_finite(name: str, value: torch.Tensor) -> torch.Tensor:
    """``value`` if it holds no NaN or inf; else a :class:`NonFiniteError` naming ``name``.

    One reduction (``torch.isfinite(value).all()``) when it is finite: cheap enough for a module's forward.

    Examples:
        >>> import torch
        >>> check_finite("observation", torch.tensor([0.0, float("nan"), 1.0]))
        Traceback (most recent call last):
        ...
        torchrl_htse._validation.NonFiniteError: observation holds NaN or inf (1 of 3 entries): nothing was computed
    """
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        bad = int((~torch.isfinite(value)).sum())
        raise NonFiniteError(
            f"{name} holds NaN or inf ({bad} of {value.numel()} entries): nothing was computed", []
        )
    return value


def check_float_tensor(name: str, value: object, *, finite: bool = True) -> torch.Tensor:
    """``value`` if it is a floating-point tensor (and, with ``finite``, holds no NaN or inf).

    Raises:
        TypeError: if it is not a tensor.
        ValueError: naming ``name``, if its dtype is not floating point (cast it, e.g. ``value.float()``).
        NonFiniteError: if ``finite`` and it holds NaN or inf.

    Examples:
        >>> import torch
        >>> check_float_tensor("observation", torch.ones(2, dtype=torch.long))
        Traceback (most recent call last):
        ...
        ValueError: observation must be a floating-point tensor (e.g. torch.float32), got dtype torch.int64: cast it with .float()
    """
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    if not value.is_floating_point():
        raise ValueError(
            f"{name} must be a floating-point tensor (e.g. torch.float32), got dtype {value.dtype}: "
            "cast it with .float()"
        )
    return check_finite(name, value) if finite else value


def check_device(name: str, device: object) -> torch.device:
    """``device`` as a ``torch.device`` if this machine has it; else a ``ValueError`` naming ``name``.

    Examples:
        >>> check_device("device", "cpu")
        device(type='cpu')
        >>> check_device("device", "gpu")
        Traceback (most recent call last):
        ...
        ValueError: device must be a torch device such as 'cpu' or 'cuda', got 'gpu'
    """
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"{name} must be a torch device such as 'cpu' or 'cuda', got {device!r}") from None
    if resolved.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"{name} is '{resolved}', but torch.cuda.is_available() is False on this machine (no GPU, or a "
                "CPU-only torch build): use 'cpu'"
            )
        count = torch.cuda.device_count()
        if resolved.index is not None and resolved.index >= count:
            raise ValueError(
                f"{name} is '{resolved}', but this machine has {count} CUDA device(s): use 'cuda:0' to "
                f"'cuda:{count - 1}'"
            )
    elif resolved.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{name} is '{resolved}', but MPS is not available on this machine: use 'cpu'")
    return resolved


DEFAULT_DEVICE = "torch's default device (torch.set_default_device, or a `with torch.device(...)` block)"


def check_default_device() -> torch.device:
    """torch's default device, if this machine has it; else a ``ValueError`` that says so.

    What makes tensors (a population, its critics) calls it first: a default device this machine lacks
    otherwise fails at the first tensor, in torch's own words (a bare ``AssertionError`` for CUDA).
    """
    try:
        device = torch.get_default_device()
    except (AssertionError, RuntimeError) as error:  # torch asks the device for its index: no CUDA here
        raise ValueError(
            f"{DEFAULT_DEVICE} cannot be used on this machine ({error}): use 'cpu' (torch.set_default_device('cpu'))"
        ) from None
    return check_device(DEFAULT_DEVICE, device)


def check_seed(name: str, value: object, *, allow_none: bool = True) -> int | None:
    """``value`` if it is an int >= 0 (or None, with ``allow_none``); else a ``ValueError`` naming ``name``.

    Examples:
        >>> check_seed("seed", -1)
        Traceback (most recent call last):
        ...
        ValueError: seed must be None or an int >= 0, got -1
    """
    if allow_none and value is None:
        return None
    try:
        seed = None if isinstance(value, bool) else operator.index(value)  # numpy ints too
    except TypeError:
        seed = None
    if seed is None or seed < 0:
        raise ValueError(f"{name} must be {'None or ' if allow_none else ''}an int >= 0, got {value!r}")
    return seed


def check_batch_shape(name: str, value: object) -> torch.Size:
    """``value`` (an int or a sequence of ints, each >= 1) as a ``torch.Size``; else a ``ValueError`` naming
    ``name``.

    Examples:
        >>> check_batch_shape("num_envs", (2, 3))
        torch.Size([2, 3])
        >>> check_batch_shape("num_envs", 2.5)
        Traceback (most recent call last):
        ...
        ValueError: num_envs must be a positive int or a tuple of positive ints, got 2.5
    """
    if isinstance(value, int) and not isinstance(value, bool):
        shape: tuple = (value,)
    elif isinstance(value, Sequence) and not isinstance(value, str):
        shape = tuple(value)
    else:
        shape = ()
    if not shape or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in shape):
        raise ValueError(f"{name} must be a positive int or a tuple of positive ints, got {value!r}")
    return torch.Size(shape)
