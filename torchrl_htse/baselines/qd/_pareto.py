"""Pareto selection (QD-RL): non-dominated sorting and crowding distance, to keep N of all agents seen."""

from __future__ import annotations

import bisect

import torch

__all__ = ["crowding_distance", "non_dominated_sort", "pareto_order"]


def _check_objectives(objectives: object) -> torch.Tensor:
    if not isinstance(objectives, torch.Tensor) or objectives.ndim != 2 or objectives.shape[1] < 1:
        shape = tuple(objectives.shape) if isinstance(objectives, torch.Tensor) else type(objectives).__name__
        raise ValueError(f"objectives must have shape [M, K] (M candidates, K >= 1 objectives), got {shape}")
    if not torch.isfinite(objectives).all():
        raise ValueError(
            "objectives must be finite (no NaN or inf); e.g. evaluate returns on finished episodes"
        )
    return objectives


def non_dominated_sort(objectives: torch.Tensor) -> torch.Tensor:
    """The Pareto front of each candidate, all objectives maximised (Deb et al., 2002, NSGA-II).

    Candidate ``a`` dominates ``b`` when it is at least as good in every objective and better in at
    least one. Front 0 holds the candidates no one dominates; front ``f`` those dominated only by
    candidates of fronts ``< f``. Equal candidates do not dominate each other (same front).

    Args:
        objectives: ``[M, K]``, higher is better (for QD-PPO: ``(return, novelty)``).

    Returns:
        ``[M]`` int64 front indices.

    Raises:
        ValueError: if ``objectives`` is not a finite ``[M, K]`` tensor.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import non_dominated_sort
        >>> points = torch.tensor([[3.0, 1.0], [1.0, 3.0], [2.0, 2.0], [1.0, 1.0], [0.0, 0.0]])
        >>> non_dominated_sort(points).tolist()
        [0, 0, 0, 1, 2]
    """
    objectives = _check_objectives(objectives)
    if objectives.shape[1] == 1:  # one objective is the two-objective case on the diagonal
        objectives = objectives.expand(-1, 2)
    if objectives.shape[1] == 2:
        return _fronts_2d(objectives)
    return _fronts_by_matrix(objectives)


def _fronts_2d(objectives: torch.Tensor) -> torch.Tensor:
    """Fronts of ``[M, 2]`` candidates in ``O(M log M)``: one pass in order of decreasing ``(x, y)``.

    In that order every candidate comes after all that dominate it. Each front is summed up by its last
    member's ``(y, x)``: a front holds a dominator of ``p`` iff that key is lexicographically above
    ``(p.y, p.x)`` (all its members have ``x >= p.x``), and the fronts holding one are a prefix (a
    dominator in front ``f`` has dominators in every front before), so ``p``'s front is a bisection.
    """
    m = objectives.shape[0]
    x, y = objectives[:, 0], objectives[:, 1]
    order = torch.sort(y, descending=True, stable=True).indices
    order = order[torch.sort(x[order], descending=True, stable=True).indices]
    keys: list[tuple[float, float]] = []  # per front, (-y, -x) of its last member: ascending
    front = [0] * m
    for i, xi, yi in zip(order.tolist(), x[order].tolist(), y[order].tolist(), strict=True):
        key = (-yi, -xi)
        rank = bisect.bisect_left(keys, key)  # the fronts whose key is above (y, x): they hold a dominator
        if rank == len(keys):
            keys.append(key)
        else:
            keys[rank] = key
        front[i] = rank
    return torch.tensor(front, dtype=torch.long)


def _fronts_by_matrix(objectives: torch.Tensor) -> torch.Tensor:
    """Fronts of ``[M, K]`` candidates from the ``[M, M]`` dominance matrix, one front at a time."""
    m = objectives.shape[0]
    a, b = objectives.unsqueeze(1), objectives.unsqueeze(0)
    dominates = (a >= b).all(-1) & (a > b).any(-1)  # [i, j]: i dominates j
    remaining = dominates.sum(0)  # how many not-yet-ranked candidates dominate j
    front = torch.full((m,), -1, dtype=torch.long)
    rank = 0
    while (front < 0).any():
        current = (remaining == 0) & (front < 0)
        front[current] = rank
        remaining = remaining - dominates[current].sum(0)
        rank += 1
    return front


def crowding_distance(objectives: torch.Tensor, fronts: torch.Tensor) -> torch.Tensor:
    """NSGA-II's crowding distance of each candidate within its front (Deb et al., 2002).

    For every objective, a front's candidates are sorted by it; the two extremes get ``inf``, every
    other candidate adds the gap between its two neighbours divided by the front's range in that
    objective (0 when the range is 0). Larger is more isolated. A front of one or two candidates is
    all extremes.

    Args:
        objectives: ``[M, K]``.
        fronts: ``[M]`` front indices (from :func:`non_dominated_sort`).

    Returns:
        ``[M]`` float, ``inf`` at the extremes.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import crowding_distance
        >>> points = torch.tensor([[0.0, 4.0], [1.0, 3.0], [3.0, 1.0], [4.0, 0.0]])  # one front
        >>> crowding_distance(points, torch.zeros(4, dtype=torch.long)).tolist()  # (3-0)/4 + (4-1)/4 ...
        [inf, 1.5, 1.5, inf]
    """
    objectives = _check_objectives(objectives).to(torch.float64)
    if not isinstance(fronts, torch.Tensor) or fronts.shape != objectives.shape[:1]:
        raise ValueError(
            f"fronts must have shape [M] = [{objectives.shape[0]}], got {getattr(fronts, 'shape', fronts)}"
        )
    distance = torch.zeros(objectives.shape[0], dtype=torch.float64)
    for j in range(objectives.shape[1]):
        distance += _crowding_along(objectives[:, j], fronts)
    return distance


def _crowding_along(values: torch.Tensor, fronts: torch.Tensor) -> torch.Tensor:
    """One objective's share of the crowding distance, all fronts at once (``values`` float64, ``[M]``)."""
    m = values.shape[0]
    # sorted by front, then value, then index: each front's members in the order of a stable sort
    order = torch.sort(values, stable=True).indices
    order = order[torch.sort(fronts[order], stable=True).indices]
    sorted_values, groups = values[order], fronts[order]
    first, last = torch.ones(m, dtype=torch.bool), torch.ones(m, dtype=torch.bool)
    first[1:] = last[:-1] = groups[1:] != groups[:-1]
    group = first.cumsum(0) - 1  # each sorted position's front, 0, 1, ...
    span = (sorted_values[last] - sorted_values[first])[group]
    d = torch.zeros(m, dtype=torch.float64)
    if m > 2:
        gap = (sorted_values[2:] - sorted_values[:-2]) / span[1:-1]
        d[1:-1] = torch.where(span[1:-1] > 0, gap, 0.0)  # 0 where a front has no range
    d[first | last] = float("inf")  # the extremes of every front (all of a front of one or two)
    out = torch.empty(m, dtype=torch.float64)
    out[order] = d
    return out


def pareto_order(objectives: torch.Tensor) -> torch.Tensor:
    """Candidates ranked for Pareto selection: by front, then by crowding distance (larger first), then index.

    QD-RL keeps the N best of all agents seen so far "on the Pareto fronts" of (quality, novelty):
    ``pareto_order(objectives)[:N]`` takes whole fronts in order and, from the front that does not
    fit whole, its most isolated members (NSGA-II's crowded comparison), so the extremes of every
    front (the best return, the most novel) are kept first.

    Args:
        objectives: ``[M, K]``, higher is better.

    Returns:
        ``[M]`` int64, a permutation of ``range(M)``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import pareto_order
        >>> points = torch.tensor([[1.0, 1.0], [3.0, 1.0], [2.0, 2.0], [1.0, 3.0], [0.0, 0.0]])
        >>> pareto_order(points).tolist()  # front 0: extremes 1 and 3, then 2; then 0; then 4
        [1, 3, 2, 0, 4]
    """
    fronts = non_dominated_sort(objectives)
    crowding = crowding_distance(objectives, fronts)
    index = torch.arange(objectives.shape[0])
    # lexicographic sort: stable sorts from the last key to the first
    order = torch.sort(index, stable=True).indices
    order = order[torch.sort(-crowding[order], stable=True).indices]
    order = order[torch.sort(fronts[order], stable=True).indices]
    return order
