"""Torch's thread count per phase of a run: one thread beside the physics, more for gradient steps.

Collection steps small networks between native physics calls: there one torch thread is fastest
(more only wake idle threads). Gradient steps (the PPO update, the embedding model's fit) run alone
and their batched matrix products and elementwise operations split across cores, so they get more
(docs/performance.md#threads-and-a-busy-machine).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

from torchrl_htse._cores import usable_cores
from torchrl_htse._validation import check_positive_int

__all__ = ["MAX_DEFAULT_TRAIN_THREADS", "torch_threads", "usable_cores"]

#: The default gradient-step thread count is at most this: these networks are too small for more.
MAX_DEFAULT_TRAIN_THREADS = 4


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Runs the block with ``torch.set_num_threads(threads)``, then restores the previous count.

    Examples:
        >>> import torch
        >>> torch.set_num_threads(1)
        >>> with torch_threads(2):
        ...     torch.get_num_threads()
        2
        >>> torch.get_num_threads()
        1
    """
    check_positive_int("threads", threads)
    before = torch.get_num_threads()
    if threads == before:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
