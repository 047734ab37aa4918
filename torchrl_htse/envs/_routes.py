"""Helpers shared by the route classifiers of the navigation tasks."""

from __future__ import annotations

import torch


def first_crossing_index(condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """First time index where a boolean ``condition [..., T]`` holds, and whether it ever does.

    Where it never holds the index is 0 (check the second output).

    Examples:
        >>> first_crossing_index(torch.tensor([[False, True, True], [False, False, False]]))
        (tensor([1, 0]), tensor([ True, False]))
    """
    ever = condition.any(-1)
    idx = condition.to(torch.uint8).argmax(-1)
    return idx, ever
