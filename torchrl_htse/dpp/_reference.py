"""Slow, obviously correct references for the DPP functions, used by the tests and the benchmark.

Not part of the public API: they exist to be compared against, not to be used.
"""

from __future__ import annotations

import itertools

import torch

__all__ = ["exact_map", "naive_greedy_map"]


def naive_greedy_map(kernel: torch.Tensor, k: int, eps: float = 1e-10) -> tuple[list[int], float]:
    """Greedy MAP by brute force: every step recomputes ``det(L_{Y+j})`` for every candidate ``j``.

    Same rule as :func:`~torchrl_htse.dpp.greedy_map` (largest gain ``det(L_{Y+j}) / det(L_Y)``,
    ties to the lowest index, stop once the best gain is not above ``eps``), computed the way the
    definition reads: ``O(N k^4)`` time, in the kernel's own dtype.

    Args:
        kernel: one PSD kernel ``[N, N]``.
        k: the largest number of picks.
        eps: stopping threshold on the gain.

    Returns:
        The picks in order and ``log det(L_Y)`` of the picked set.

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp._reference import naive_greedy_map
        >>> naive_greedy_map(torch.diag(torch.tensor([1.0, 3.0, 2.0])), k=2)[0]
        [1, 2]
    """
    n = kernel.shape[-1]
    chosen: list[int] = []
    log_det = 0.0
    for _ in range(k):
        rest = [j for j in range(n) if j not in chosen]
        if not rest:
            break
        subsets = torch.tensor([[*chosen, j] for j in rest], device=kernel.device)  # [M, t + 1]
        sign, log_abs_det = torch.linalg.slogdet(kernel[subsets[:, :, None], subsets[:, None, :]])
        gain = sign * torch.exp(log_abs_det - log_det)  # det(L_{Y+j}) / det(L_Y)
        best = int(torch.argmax(gain))  # the first maximum: the lowest index
        if not float(gain[best]) > eps:
            break
        chosen.append(rest[best])
        log_det = float(log_abs_det[best])
    return chosen, log_det


def exact_map(kernel: torch.Tensor, k: int) -> tuple[list[int], float]:
    """The exact ``argmax_{|Y| = k} log det(L_Y)`` by enumerating all subsets of size ``k``.

    Args:
        kernel: one PSD kernel ``[N, N]`` (small ``N``: there are ``C(N, k)`` subsets).
        k: the subset size.

    Returns:
        The best subset (sorted) and its log-det (``-inf`` if every subset is singular).

    Examples:
        >>> import torch
        >>> from torchrl_htse.dpp._reference import exact_map
        >>> exact_map(torch.diag(torch.tensor([1.0, 3.0, 2.0])), k=2)[0]
        [1, 2]
    """
    n = kernel.shape[-1]
    subsets = torch.tensor(list(itertools.combinations(range(n), k)), device=kernel.device)
    sign, log_abs_det = torch.linalg.slogdet(kernel[subsets[:, :, None], subsets[:, None, :]])
    log_det = torch.where(sign > 0, log_abs_det, torch.full_like(log_abs_det, float("-inf")))
    best = int(torch.argmax(log_det))
    return subsets[best].tolist(), float(log_det[best])
