"""Quality and diversity metrics of a population, computed the same way for every algorithm.

Every function takes plain tensors (per-agent returns, trajectories ``[N, T, 2]``, final positions),
so HTSE, DvD-PPO and QD-PPO are graded by one implementation. The diversity measures that grade a
method never use that method's own embedding model: route classes come from the task, and the Vendi
score uses an RBF kernel over resampled xy trajectories.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from .objectives import trajectory_distance


def signed_log(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) * log(1 + |x|)``: the paper's ``sign(r) log|r|`` reward scale, finite at 0.

    For ``|x| >> 1`` (the returns of POINT and MAZE are in the tens to thousands) it equals the
    paper's transform to within ``1 / |x|``; unlike it, it is monotone and finite near 0.

    Examples:
        >>> signed_log(torch.tensor([-99.0, 0.0, 99.0]))
        tensor([-4.6052,  0.0000,  4.6052])
    """
    return torch.sign(x) * torch.log1p(x.abs())


def median_agent_return(returns: torch.Tensor) -> torch.Tensor:
    """Return of the median-performance agent (``returns [N]``; the lower median for even N).

    Examples:
        >>> median_agent_return(torch.tensor([-5.0, -1.0, -3.0, -2.0]))
        tensor(-3.)
    """
    return _check_vector(returns, "returns").median()


def success_rate(reached_goal: torch.Tensor) -> float:
    """Share of agents that reached the goal (``reached_goal [N]`` bool).

    Examples:
        >>> success_rate(torch.tensor([True, False, True, True]))
        0.75
    """
    return _check_vector(reached_goal, "reached_goal").float().mean().item()


def distinct_routes(route_classes: torch.Tensor, mask: torch.Tensor | None = None) -> int:
    """Number of distinct route classes among all agents, or among those selected by ``mask``.

    Examples:
        >>> classes = torch.tensor([1, 2, 1, 0])
        >>> distinct_routes(classes), distinct_routes(classes, mask=torch.tensor([True, False, True, False]))
        (3, 1)
    """
    route_classes = _check_vector(route_classes, "route_classes")
    if mask is not None:
        route_classes = route_classes[_check_vector(mask, "mask")]
    return int(route_classes.unique().numel())


#: Added before the division in :func:`grid_cells`, as pyribs' ``GridArchive(epsilon=1e-6)`` adds it, so that
#: both put a position on a cell border into the same cell.
GRID_EPSILON = 1e-6


def grid_cells(
    positions: torch.Tensor, arena: Sequence[float], cells: tuple[int, int] = (10, 10)
) -> torch.Tensor:
    """Index of the grid cell of each position ``[..., 2]`` on a ``cells`` grid over ``arena``.

    ``arena = (x_min, x_max, y_min, y_max)``; positions on or outside the border fall in the border
    cells. Cells are numbered row-major, ``iy * cells[0] + ix``. The cell along each axis is
    ``floor((n * (x - x_min) + GRID_EPSILON) / (x_max - x_min))`` in float64, pyribs' own formula
    (``GridArchive.index_of``, which numbers the same cell ``ix * cells[1] + iy``), so that the archive of
    :mod:`torchrl_htse.archive` holds every agent where this grid does.

    Examples:
        >>> grid_cells(torch.tensor([[0.05, 0.05], [0.95, 0.15]]), (0.0, 1.0, 0.0, 1.0), (10, 10)).tolist()
        [0, 19]
    """
    x0, x1, y0, y1 = (float(v) for v in arena)
    nx, ny = cells
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"arena must be (x_min, x_max, y_min, y_max) with max > min, got {tuple(arena)}")
    if nx < 1 or ny < 1:
        raise ValueError(f"cells must be two positive ints, got {cells}")
    p = positions.to(torch.float64)
    ix = ((nx * (p[..., 0] - x0) + GRID_EPSILON) / (x1 - x0)).floor().long().clamp(0, nx - 1)
    iy = ((ny * (p[..., 1] - y0) + GRID_EPSILON) / (y1 - y0)).floor().long().clamp(0, ny - 1)
    return iy * nx + ix


def nearest_cells(points: torch.Tensor, centroids: torch.Tensor) -> torch.Tensor:
    """Index of the nearest centroid ``[C, D]`` (Euclidean, float64) of each point ``[N, D]``: the cells of a CVT
    archive (pyribs' ``CVTArchive`` with ``nearest_neighbors="brute_force"``).

    Examples:
        >>> nearest_cells(torch.tensor([[0.1, 0.0, 0.0], [0.9, 1.0, 1.0]]), torch.tensor([[0.0] * 3, [1.0] * 3])).tolist()
        [0, 1]
    """
    if points.ndim != 2 or centroids.ndim != 2 or points.shape[1] != centroids.shape[1]:
        raise ValueError(
            f"points [N, D] and centroids [C, D] must share D, got {tuple(points.shape)} and {tuple(centroids.shape)}"
        )
    return torch.cdist(points.to(torch.float64), centroids.to(torch.float64)).argmin(-1)


def cell_archive_scores(
    cells: torch.Tensor, returns: torch.Tensor, num_cells: int, *, offset: float
) -> dict[str, float]:
    """Coverage and QD-score of an elitist archive of ``num_cells`` cells, agent ``i`` in cell ``cells[i]``.

    A cell keeps its best return (pyribs/QDax definitions):

    * ``coverage`` = occupied cells / all cells (in [0, 1]);
    * ``qd_score`` = sum over occupied cells of ``best_return - offset``; ``offset`` must be a lower
      bound on the return (the task's worst possible return) so that every term is non-negative,
      and fixed per task so that methods can be compared (see :func:`worst_return`);
    * ``normalized_qd_score`` = ``qd_score`` / number of cells.

    Examples:
        >>> s = cell_archive_scores(torch.tensor([0, 0, 3]), torch.tensor([-3.0, -1.0, -2.0]), 4, offset=-10.0)
        >>> s["coverage"], s["qd_score"]  # cells {0: best -1, 3: -2} -> (10 - 1) + (10 - 2)
        (0.5, 17.0)
    """
    returns = _check_vector(returns, "returns").to(torch.float64)
    if cells.shape != returns.shape:
        raise ValueError(
            f"cells must have one entry per return {tuple(returns.shape)}, got {tuple(cells.shape)}"
        )
    if (returns < offset).any():
        raise ValueError(f"offset ({offset}) must not exceed any return (min {returns.min().item()})")
    best = torch.full((num_cells,), -math.inf, dtype=torch.float64).scatter_reduce(
        0, cells, returns, reduce="amax"
    )
    occupied = torch.isfinite(best)
    qd = (best[occupied] - offset).sum().item()
    return {
        "coverage": occupied.sum().item() / num_cells,
        "qd_score": qd,
        "normalized_qd_score": qd / num_cells,
    }


def grid_archive_scores(
    final_positions: torch.Tensor,
    returns: torch.Tensor,
    arena: Sequence[float],
    *,
    cells: tuple[int, int] = (10, 10),
    offset: float,
) -> dict[str, float]:
    """Coverage and QD-score (:func:`cell_archive_scores`) of an elitist grid archive over final positions.

    Each agent is inserted into the cell of its final position (:func:`grid_cells`); a cell keeps its best
    return. :func:`torchrl_htse.archive.grid_archive` is this archive as a pyribs ``GridArchive``.

    Examples:
        >>> final = torch.tensor([[0.1, 0.1], [0.15, 0.12], [0.9, 0.9]])
        >>> s = grid_archive_scores(final, torch.tensor([-3.0, -1.0, -2.0]), (0, 1, 0, 1), cells=(2, 2), offset=-10.0)
        >>> s["coverage"], s["qd_score"]  # cells {0: best -1, 3: -2} -> (10 - 1) + (10 - 2)
        (0.5, 17.0)
    """
    returns = _check_vector(returns, "returns")
    if final_positions.shape != (returns.shape[0], 2):
        raise ValueError(
            f"final_positions must have shape [N, 2] = {(returns.shape[0], 2)}, got {tuple(final_positions.shape)}"
        )
    cell = grid_cells(final_positions, arena, cells)
    return cell_archive_scores(cell, returns, cells[0] * cells[1], offset=offset)


def archive_settings(
    positions: torch.Tensor,
    returns: torch.Tensor,
    *,
    arena: Sequence[float] | None = None,
    qd_offset: float | None = None,
    layout=None,
) -> tuple[tuple[float, float, float, float], float]:
    """The ``(arena, offset)`` of the grid archive of one evaluation, as :func:`population_metrics` picks them.

    ``arena``, else the layout's, else :func:`derived_arena` of every position ``[N, T, 2]``; ``qd_offset``,
    else the layout's :func:`worst_return`, else the lowest of ``returns``.

    Examples:
        >>> archive_settings(torch.tensor([[[0.0, 0.0], [1.0, 2.0]]]), torch.tensor([-5.0]))
        ((-0.05, 1.05, -0.1, 2.1), -5.0)
    """
    if layout is not None:
        arena = layout.arena if arena is None else arena
        qd_offset = worst_return(layout) if qd_offset is None else qd_offset
    arena = derived_arena(positions) if arena is None else tuple(float(v) for v in arena)
    offset = _check_vector(returns, "returns").min().item() if qd_offset is None else float(qd_offset)
    return arena, offset


def worst_return(layout) -> float:
    """A lower bound on the return of a navigation task: the farthest arena corner for every step.

    Used as the QD-score offset, so that it is the same for every method.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> round(worst_return(POINT_LAYOUT), 1)  # 200 steps at squared distance 1.7^2 + 1^2
        -778.0
    """
    x0, x1, y0, y1 = layout.arena
    gx, gy = layout.goal
    far = max((cx - gx) ** 2 + (cy - gy) ** 2 for cx in (x0, x1) for cy in (y0, y1))
    return -far * layout.max_steps


def trajectory_distance_stats(positions: torch.Tensor) -> dict[str, float]:
    """Mean and minimum pairwise trajectory distance (sum over time of xy distances) over agents ``[N, T, 2]``.

    Examples:
        >>> a = torch.zeros(3, 4, 2)
        >>> a[1] += 1.0; a[2] += 3.0      # offsets along both axes
        >>> {k: round(v, 3) for k, v in trajectory_distance_stats(a).items()}
        {'mean_pairwise_distance': 11.314, 'min_pairwise_distance': 5.657}
    """
    positions = _check_trajectories(positions)
    n = positions.shape[0]
    if n < 2:
        raise ValueError(f"positions must hold at least 2 trajectories, got {n}")
    d = trajectory_distance(positions, positions, pairwise=True)
    upper = d[torch.triu_indices(n, n, 1).unbind()]
    return {"mean_pairwise_distance": upper.mean().item(), "min_pairwise_distance": upper.min().item()}


def resample_trajectories(
    positions: torch.Tensor, num_points: int = 32, lengths: torch.Tensor | None = None
) -> torch.Tensor:
    """Resample each trajectory ``[N, T, 2]`` (its first ``lengths[i]`` steps) to ``num_points`` steps.

    Linear interpolation in time, so trajectories that end early (at the goal) and full-length ones
    become comparable.

    Examples:
        >>> traj = torch.stack([torch.arange(5.0), torch.zeros(5)], -1)[None]  # x = 0..4
        >>> resample_trajectories(traj, 3, lengths=torch.tensor([3]))[0, :, 0]  # first 3 steps: 0, 1, 2
        tensor([0., 1., 2.])
    """
    positions = _check_trajectories(positions)
    n, t, _ = positions.shape
    if num_points < 2:
        raise ValueError(f"num_points must be >= 2, got {num_points}")
    if lengths is None:
        lengths = torch.full((n,), t)
    lengths = _check_vector(torch.as_tensor(lengths), "lengths")
    if lengths.shape[0] != n or (lengths < 1).any() or (lengths > t).any():
        raise ValueError(f"lengths must be {n} ints in [1, {t}], got {lengths.tolist()}")
    frac = torch.linspace(0, 1, num_points, dtype=positions.dtype)
    times = frac[None] * (lengths[:, None] - 1).to(positions.dtype)  # [N, P] fractional step index
    lo = times.floor().long().clamp(max=t - 1)
    hi = (lo + 1).clamp(max=t - 1)
    w = (times - lo.to(times.dtype)).unsqueeze(-1)
    gather = lambda idx: positions.gather(1, idx.unsqueeze(-1).expand(n, num_points, positions.shape[-1]))  # noqa: E731
    return gather(lo) * (1 - w) + gather(hi) * w


def vendi_score(
    positions: torch.Tensor,
    *,
    lengths: torch.Tensor | None = None,
    num_points: int = 32,
    bandwidth: float | None = None,
) -> float:
    """Vendi score (Friedman & Dieng, 2023) of trajectories under an RBF kernel over resampled xy paths.

    ``VS = exp(-sum_i l_i log l_i)`` with ``l_i`` the eigenvalues of ``K / N``, ``K_ij =
    exp(-||p_i - p_j||^2 / (2 h^2))`` over the flattened resampled paths divided by ``sqrt(num_points)``
    (so ``||p_i - p_j||`` is an RMS distance between the paths, in metres). It is the effective number of distinct
    trajectories: 1 for N identical ones, N for N far-apart ones.

    Args:
        positions: ``[N, T, 2]``.

    Keyword Args:
        lengths: valid steps per trajectory (see :func:`resample_trajectories`).
        num_points: resampled length.
        bandwidth: kernel width ``h`` in metres; default 0.1 of the trajectories' overall spatial extent
            (max over x and y of the span of all points), so that the score is scale free.

    Examples:
        >>> same = torch.zeros(4, 10, 2)
        >>> round(vendi_score(same), 3)
        1.0
        >>> far = torch.zeros(4, 10, 2) + torch.arange(4.0)[:, None, None] * 10
        >>> round(vendi_score(far, bandwidth=1.0), 3)
        4.0
    """
    paths = resample_trajectories(positions, num_points, lengths).to(torch.float64)
    n = paths.shape[0]
    if bandwidth is None:
        flat = paths.reshape(-1, paths.shape[-1])
        extent = (flat.max(0).values - flat.min(0).values).max().item()
        bandwidth = 0.1 * extent if extent > 0 else 1.0
    if not bandwidth > 0:
        raise ValueError(f"bandwidth must be > 0, got {bandwidth}")
    flat = paths.reshape(n, -1) / math.sqrt(num_points)
    sq = torch.cdist(flat, flat).square()
    kernel = torch.exp(-sq / (2 * bandwidth**2))
    eig = torch.linalg.eigvalsh(kernel / n).clamp(min=0)
    eig = eig[eig > 1e-12]
    return math.exp(-(eig * eig.log()).sum().item())


def derived_ranges(positions: torch.Tensor, margin: float = 0.05) -> list[tuple[float, float]]:
    """``[(low, high)]`` per behaviour dimension around every position ``[..., D]``, widened by ``margin`` of its
    span (a span of zero widens to 1): the measure ranges of an archive for a task that gives none.

    Examples:
        >>> derived_ranges(torch.tensor([[0.0, 0.0, 3.0], [1.0, 2.0, 3.0]]), margin=0.0)
        [(0.0, 1.0), (0.0, 2.0), (2.5, 3.5)]
    """
    flat = positions.reshape(-1, positions.shape[-1]).to(torch.float64)
    low, high = flat.min(0).values, flat.max(0).values
    span = (high - low).clamp(min=0)
    pad = torch.where(span > 0, margin * span, torch.full_like(span, 0.5))
    return list(zip((low - pad).tolist(), (high + pad).tolist()))


def derived_arena(positions: torch.Tensor, margin: float = 0.05) -> tuple[float, float, float, float]:
    """``(x_min, x_max, y_min, y_max)`` around every position ``[..., 2]``, widened by ``margin`` of its span.

    The arena of the grid archive for a task that gives none (:func:`derived_ranges` of the first two
    dimensions). A span of zero widens to 1.

    Examples:
        >>> derived_arena(torch.tensor([[0.0, 0.0], [1.0, 2.0]]), margin=0.0)
        (0.0, 1.0, 0.0, 2.0)
    """
    (x0, x1), (y0, y1) = derived_ranges(positions[..., :2], margin)
    return (x0, x1, y0, y1)


def population_metrics(
    *,
    returns: torch.Tensor,
    positions: torch.Tensor,
    reached_goal: torch.Tensor | None = None,
    route_classes: torch.Tensor | None = None,
    layout=None,
    lengths: torch.Tensor | None = None,
    arena: Sequence[float] | None = None,
    qd_offset: float | None = None,
    archive: bool = True,
    cells: tuple[int, int] = (10, 10),
) -> dict[str, float]:
    """Every quality and diversity metric of one evaluation of a population of N agents, for any task.

    What needs only returns and the behaviour works everywhere: returns, pairwise trajectory distances and
    the Vendi score. Success and route classes come in where they are given, and so do coverage and QD-score
    of a grid archive over final positions (2-D behaviours, with ``archive``): on ``arena`` (or the layout's)
    when given, else on bounds derived from these positions (:func:`derived_arena`), and with ``qd_offset``
    (or the layout's :func:`worst_return`) as the lower bound on the return, else this evaluation's lowest
    return (then the QD-scores of two evaluations are not on one scale: give the offset to compare runs).

    Args (keyword only):
        returns: episode return per agent ``[N]``.
        positions: evaluation trajectory per agent ``[N, T, D]`` (padded after its end with its last value).
        reached_goal: ``[N]`` bool, or None where the task has no success test.
        route_classes: ``[N]`` route class per agent, or None.
        layout: a :class:`~torchrl_htse.envs.NavigationLayout` whose arena and worst return to use.
        lengths: valid steps per trajectory: the Vendi score then compares the valid parts resampled to one
            length (None: step by step in time); the final position is the last valid one.
        arena: ``(x_min, x_max, y_min, y_max)`` of the grid archive.
        qd_offset: lower bound on the return, subtracted in the QD-score.
        archive: compute coverage and QD-score.
        cells: grid of the archive over final positions.

    Returns:
        A flat dict of floats, keys as logged under ``eval/``.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> m = population_metrics(returns=torch.tensor([-60.0, -50.0, -70.0]), positions=torch.rand(3, 20, 2),
        ...     reached_goal=torch.tensor([False, True, False]), route_classes=torch.tensor([0, 1, 0]),
        ...     layout=POINT_LAYOUT)
        >>> m["median_return"], m["success_rate"], m["routes"], m["routes_successful"]
        (-60.0, 0.3333333432674408, 2, 1)
        >>> m = population_metrics(returns=torch.tensor([-1.0, -2.0]), positions=torch.rand(2, 5, 3))
        >>> sorted(m)[:3], "success_rate" in m, "coverage" in m  # no success test, a 3-d behaviour: no archive
        (['max_return', 'mean_pairwise_distance', 'mean_return'], False, False)
    """
    returns = _check_vector(returns, "returns").float()
    positions = _check_trajectories(positions)
    n, t, d = positions.shape
    if returns.shape[0] != n:
        raise ValueError(f"returns must have one entry per trajectory ({n}), got {returns.shape[0]}")
    last = (torch.full((n,), t) if lengths is None else torch.as_tensor(lengths)) - 1
    final = positions[torch.arange(n), last]
    median = median_agent_return(returns)
    metrics: dict[str, float] = {
        "mean_return": returns.mean().item(),
        "median_return": median.item(),
        "max_return": returns.max().item(),
        "median_return_signed_log": signed_log(median).item(),
    }
    if reached_goal is not None:
        metrics["success_rate"] = success_rate(reached_goal)
    if route_classes is not None:
        metrics["routes"] = distinct_routes(route_classes)
        if reached_goal is not None:
            metrics["routes_successful"] = distinct_routes(route_classes, mask=reached_goal.bool())
    if archive and d == 2:
        arena, offset = archive_settings(positions, returns, arena=arena, qd_offset=qd_offset, layout=layout)
        metrics.update(grid_archive_scores(final, returns, arena, cells=cells, offset=offset))
    if n >= 2:
        metrics.update(trajectory_distance_stats(positions))
        metrics["vendi_score"] = vendi_score(positions, lengths=lengths)
    return metrics


def _check_vector(x: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor) or x.ndim != 1 or x.numel() == 0:
        shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{name} must be a non-empty 1-D tensor [N], got {shape}")
    return x


def _check_trajectories(positions: torch.Tensor) -> torch.Tensor:
    if not isinstance(positions, torch.Tensor) or positions.ndim != 3 or positions.shape[-1] < 1:
        shape = tuple(positions.shape) if isinstance(positions, torch.Tensor) else type(positions).__name__
        raise ValueError(f"positions must have shape [N, T, D], got {shape}")
    return positions
