"""Cut rollouts into fixed-length windows that lie inside one episode."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_htse._keys import DONE, NEXT
from torchrl_htse._validation import check_positive_int

__all__ = ["trajectory_windows"]


def trajectory_windows(
    rollout: TensorDictBase,
    window: int,
    *,
    stride: int | None = None,
    keys: Sequence[NestedKey] | None = None,
    done_key: NestedKey = (NEXT, DONE),
) -> TensorDictBase:
    """Cuts rollouts into windows of ``window + 1`` consecutive states ``s_0..s_T`` of one episode.

    Windows start at offsets ``0, stride, 2 stride, ...`` from the start of each episode and are kept only
    if they end inside the same episode and inside the rollout; an episode shorter than ``window + 1``
    steps gives none. Episode boundaries are read from ``done_key`` (the step whose ``("next", "done")`` is
    set is the episode's last one; the next step starts a new episode, as after a collector's or
    ``env.rollout(..., break_when_any_done=False)``'s automatic reset).

    Args:
        rollout: a tensordict of batch size ``[*B, L]`` (time last), e.g. from ``env.rollout`` or a collector.
        window: ``T``, the number of steps of a window (paper: 50 for POINT and MAZE, 30 for HIWAY).

    Keyword Args:
        stride: steps between window starts within an episode (default: ``window``, non-overlapping).
        keys: the entries to keep (default: all but ``"next"``).
        done_key: key of the end-of-episode flag, ``[*B, L]`` or ``[*B, L, 1]``.

    Returns:
        A tensordict of batch size ``[K, window + 1]``, the ``K`` windows ordered by row then time.

    Raises:
        ValueError: if ``rollout`` has no time dimension, ``window`` or ``stride`` is not a positive int,
            or ``done_key`` is missing or of the wrong shape.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.data import trajectory_windows
        >>> done = torch.zeros(2, 12, 1, dtype=torch.bool)
        >>> done[0, 6] = True  # row 0: episodes of 7 and 5 steps; row 1: one episode of 12
        >>> rollout = TensorDict(
        ...     {"observation": torch.arange(24.0).reshape(2, 12, 1), ("next", "done"): done}, [2, 12])
        >>> windows = trajectory_windows(rollout, window=4, stride=2)
        >>> windows.batch_size
        torch.Size([7, 5])
        >>> windows["observation"][:, 0, 0].tolist()  # starts: 0, 2 | 7 (second episode) | row 1: 0, 2, 4, 6
        [0.0, 2.0, 7.0, 12.0, 14.0, 16.0, 18.0]
    """
    check_positive_int("window", window)
    stride = window if stride is None else check_positive_int("stride", stride)
    if rollout.batch_dims < 1:
        raise ValueError(
            f"rollout must have a time dimension (batch size [*B, L]), got {tuple(rollout.batch_size)}"
        )
    length = rollout.batch_size[-1]
    done = rollout.get(done_key, None)
    if done is None:
        raise ValueError(f"rollout has no entry done_key={done_key!r}")
    if done.shape[-1:] == (1,) and done.ndim == rollout.batch_dims + 1:
        done = done.squeeze(-1)
    if done.shape != rollout.batch_size:
        raise ValueError(
            f"entry done_key={done_key!r} must have shape {tuple(rollout.batch_size)} (or with a trailing 1), "
            f"got {tuple(rollout.get(done_key).shape)}"
        )
    if keys is not None:
        rollout = rollout.select(*keys)
    else:
        rollout = rollout.exclude(NEXT)
    rollout = rollout.reshape(-1, length)
    rows, starts = window_starts(done.reshape(-1, length), window, stride)
    time_index = starts[:, None] + torch.arange(window + 1, device=starts.device)
    return rollout[rows[:, None].expand_as(time_index), time_index]


def window_starts(done: torch.Tensor, window: int, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows and start steps of the windows of ``window + 1`` steps inside one episode, for ``done [N, L]``."""
    done = done.bool()
    length = done.shape[-1]
    steps = torch.arange(length, device=done.device).expand_as(done)
    starts_episode = torch.zeros_like(done)
    starts_episode[:, 0] = True
    starts_episode[:, 1:] = done[:, :-1]
    episode = starts_episode.long().cumsum(1)
    episode_start = torch.where(starts_episode, steps, 0).cummax(1).values
    usable = max(length - window, 0)  # a window starting at t needs t + window < length
    start_ok = ((steps - episode_start) % stride == 0)[:, :usable]
    start_ok &= episode[:, :usable] == episode[:, window : window + usable]  # same episode at both ends
    rows, starts = start_ok.nonzero(as_tuple=True)
    return rows, starts
