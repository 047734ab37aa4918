"""Pareto selection (QD-RL): non-dominated sorting and crowding distance, to keep N of all agents seen."""

from __future__ import annotations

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
    for f in fronts.unique().tolist():
        members = (fronts == f).nonzero().flatten()
        values = objectives[members]
        for j in range(values.shape[1]):
            order = torch.sort(values[:, j], stable=True).indices
            sorted_values = values[order, j]
            span = sorted_values[-1] - sorted_values[0]
            d = torch.zeros(len(order), dtype=torch.float64)
            if len(order) > 2 and span > 0:
                d[1:-1] = (sorted_values[2:] - sorted_values[:-2]) / span
            d[0] = d[-1] = float("inf")
            distance[members[order]] += d
    return distance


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
