"""How a batch of trajectories is laid out in a tensordict.

Two layouts are accepted everywhere a module or loss reads trajectories:

* **time as the last batch dimension** (what ``env.rollout`` and a replay buffer of ``[N, T]`` samples give):
  ``td.batch_size == [*B, T]`` and ``td[key].shape == [*B, T, F]``;
* **time inside the entry**: ``td.batch_size == [*B]`` and ``td[key].shape == [*B, T, F]``.

The layout is read from the rank of the entry against the batch rank, so there is nothing to configure.
Per-trajectory outputs (``z_loc``, ``z`` ...) are written as ``[*B, d]`` in the second layout and, in the
first, broadcast (expanded, no copy) along time to ``[*B, T, d]``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey


class TrajectoryView(NamedTuple):
    """A trajectory entry read from a tensordict.

    Attributes:
        value: the entry as ``[*B, T, F]``.
        time_in_batch: ``True`` if time is the tensordict's last batch dimension.
    """

    value: torch.Tensor
    time_in_batch: bool


def read_trajectories(
    tensordict: TensorDictBase,
    key: NestedKey,
    *,
    feature_dim: int | None = None,
    min_steps: int = 1,
) -> TrajectoryView:
    """Reads ``tensordict[key]`` as a ``[*B, T, F]`` trajectory tensor and says which layout it had.

    Raises:
        KeyError: if ``key`` is missing.
        ValueError: if the entry's rank fits neither layout, its last dimension is not ``feature_dim`` or it
            has fewer than ``min_steps`` time steps.
    """
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"the tensordict has no entry {key!r} (keys: {list(tensordict.keys(True, True))})")
    extra = value.ndim - tensordict.batch_dims
    if extra == 1 and tensordict.batch_dims >= 1:
        time_in_batch = True
    elif extra == 2:
        time_in_batch = False
    else:
        raise ValueError(
            f"entry {key!r} of shape {tuple(value.shape)} in a tensordict of batch size "
            f"{tuple(tensordict.batch_size)} is not a trajectory batch: expected batch size [*B, T] with the "
            f"entry [*B, T, F], or batch size [*B] with the entry [*B, T, F]"
        )
    if feature_dim is not None and value.shape[-1] != feature_dim:
        raise ValueError(
            f"entry {key!r} has {value.shape[-1]} features in its last dimension, expected {feature_dim}"
        )
    if value.shape[-2] < min_steps:
        raise ValueError(f"entry {key!r} has {value.shape[-2]} time steps, at least {min_steps} are needed")
    return TrajectoryView(value, time_in_batch)


def write_per_trajectory(
    tensordict: TensorDictBase, key: NestedKey, value: torch.Tensor, *, time_in_batch: bool
) -> None:
    """Writes a ``[*B, d]`` per-trajectory tensor, broadcast along time if time is a batch dimension."""
    if time_in_batch:
        steps = tensordict.batch_size[-1]
        value = value.unsqueeze(-2).expand(*value.shape[:-1], steps, value.shape[-1])
    tensordict.set(key, value)


def read_per_trajectory(tensordict: TensorDictBase, key: NestedKey, *, time_in_batch: bool) -> torch.Tensor:
    """Reads a per-trajectory entry as ``[*B, d]`` (its first time step if time is a batch dimension)."""
    value = tensordict.get(key)
    if time_in_batch:
        if value.ndim != tensordict.batch_dims + 1:
            raise ValueError(
                f"entry {key!r} of shape {tuple(value.shape)} should be [*B, T, d] in a tensordict of batch size "
                f"{tuple(tensordict.batch_size)}"
            )
        return value[..., 0, :]
    if value.ndim != tensordict.batch_dims + 1:
        raise ValueError(
            f"entry {key!r} of shape {tuple(value.shape)} should be [*B, d] in a tensordict of batch size "
            f"{tuple(tensordict.batch_size)}"
        )
    return value
