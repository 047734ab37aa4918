"""A population as a pyribs archive: the grid (or CVT) archive of :mod:`torchrl_htse.metrics`, in the field's format.

:mod:`torchrl_htse.metrics` computes coverage and QD-score on its own grid; this module builds the same archive
as a ``ribs.archives.GridArchive`` (or a ``CVTArchive`` for a behaviour of other than two dimensions), so that
a pyribs or QDax user reads what a run found with the tools they know, and draws it with ``ribs.visualize``.
It is a view: every agent goes into the cell the metrics put it in (checked as it is built), with its return as
the objective and the metrics' offset as ``qd_score_offset``, so :func:`archive_scores` gives the metrics'
coverage, QD-score and best return.

pyribs (``ribs[visualize]``, with numba, pandas and scikit-learn) is the optional extra ``[qd]``:
``pip install torchrl_htse[qd]``. Without it the library, its metrics and its recipes work; only the functions
here that build or draw an archive raise an ``ImportError`` naming the extra.

Examples:
    >>> import torch
    >>> from torchrl_htse.metrics import grid_archive_scores
    >>> final = torch.tensor([[0.1, 0.1], [0.15, 0.12], [0.9, 0.9]])
    >>> returns = torch.tensor([-3.0, -1.0, -2.0])
    >>> archive = grid_archive(final, returns, (0, 1, 0, 1), cells=(2, 2), offset=-10.0)
    >>> archive_scores(archive)
    {'coverage': 0.5, 'qd_score': 17.0, 'normalized_qd_score': 4.25, 'max_return': -1.0}
    >>> grid_archive_scores(final, returns, (0, 1, 0, 1), cells=(2, 2), offset=-10.0)["qd_score"]
    17.0
    >>> sorted(archive.data("agent").tolist())  # the best agent of each cell
    [1, 2]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

import numpy as np
import torch

from torchrl_htse.metrics import grid_cells, nearest_cells

__all__ = [
    "QD_EXTRA",
    "archive_heatmap",
    "archive_scores",
    "cvt_archive",
    "grid_archive",
    "require_ribs",
]

#: How to install what this module needs.
QD_EXTRA = "pip install torchrl_htse[qd] (in a checkout: pip install -e '.[qd]')"


def require_ribs(feature: str = "this") -> ModuleType:
    """``ribs`` (with ``ribs.archives`` and ``ribs.visualize`` imported), or an ``ImportError`` naming the extra.

    Examples:
        >>> require_ribs().archives.GridArchive.__name__
        'GridArchive'
    """
    try:
        import ribs
        import ribs.archives
        import ribs.visualize
    except ImportError as error:
        raise ImportError(
            f"{feature} needs pyribs (ribs[visualize]), which is not installed: {QD_EXTRA}"
        ) from error
    return ribs


def _inputs(behaviours, returns, solutions, agents) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if not isinstance(returns, torch.Tensor) or returns.ndim != 1 or returns.numel() == 0:
        raise ValueError(
            f"returns must be a non-empty 1-D tensor [N], got {getattr(returns, 'shape', returns)}"
        )
    n = returns.shape[0]
    if not isinstance(behaviours, torch.Tensor) or behaviours.ndim != 2 or behaviours.shape[0] != n:
        raise ValueError(
            f"the final behaviours must be a tensor [N, D] with N = {n}, got {getattr(behaviours, 'shape', behaviours)}"
        )
    solutions = torch.arange(n, dtype=torch.float64)[:, None] if solutions is None else solutions
    if solutions.ndim != 2 or solutions.shape[0] != n:
        raise ValueError(f"solutions must be [N, S] with N = {n}, got {tuple(solutions.shape)}")
    agents = torch.arange(n) if agents is None else torch.as_tensor(agents)
    if agents.shape != (n,):
        raise ValueError(f"agents must be [N] with N = {n}, got {tuple(agents.shape)}")
    as_np = lambda t: t.detach().cpu().to(torch.float64).numpy()  # noqa: E731
    return as_np(behaviours), as_np(returns), as_np(solutions), agents.cpu().numpy().astype(np.int32)


def grid_archive(
    final_positions: torch.Tensor,
    returns: torch.Tensor,
    arena: Sequence[float],
    *,
    cells: tuple[int, int] = (10, 10),
    offset: float,
    solutions: torch.Tensor | None = None,
    agents: torch.Tensor | Sequence[int] | None = None,
) -> Any:
    """The grid archive of :func:`torchrl_htse.metrics.grid_archive_scores` as a pyribs ``GridArchive``.

    Args:
        final_positions: each agent's final behaviour ``[N, 2]`` (the measures).
        returns: each agent's return ``[N]`` (the objective).
        arena: ``(x_min, x_max, y_min, y_max)``: the measure ranges.

    Keyword Args:
        cells: cells along x and y (the archive's ``dims``).
        offset: the QD-score offset (a lower bound on the return), the archive's ``qd_score_offset``.
        solutions: each agent's solution ``[N, S]`` (e.g. its flattened policy parameters; default: its index).
        agents: each agent's index, kept in the archive's extra field ``agent`` (default ``0..N-1``).

    Raises:
        ImportError: without pyribs (:data:`QD_EXTRA`).
        RuntimeError: if pyribs puts an agent into another cell than :func:`~torchrl_htse.metrics.grid_cells`.
    """
    ribs = require_ribs("grid_archive")
    measures, objectives, solutions_np, agents_np = _inputs(final_positions, returns, solutions, agents)
    if measures.shape[1] != 2:
        raise ValueError(f"final_positions must be [N, 2] for a grid archive, got {measures.shape}")
    x0, x1, y0, y1 = (float(v) for v in arena)
    ours = grid_cells(torch.from_numpy(measures), (x0, x1, y0, y1), cells)  # validates arena and cells
    archive = ribs.archives.GridArchive(
        solution_dim=solutions_np.shape[1],
        dims=tuple(int(c) for c in cells),
        ranges=[(x0, x1), (y0, y1)],
        qd_score_offset=float(offset),
        extra_fields={"agent": ((), np.int32)},
    )
    theirs = archive.index_of(measures)
    nx, ny = cells
    as_ribs = (ours % nx) * ny + ours // nx  # ours: iy * nx + ix; pyribs: ix * ny + iy
    if not np.array_equal(theirs, as_ribs.numpy()):
        raise RuntimeError(f"pyribs' cells {theirs.tolist()} differ from the metrics' {as_ribs.tolist()}")
    _add(archive, solutions_np, objectives, measures, agents_np, offset)
    return archive


def cvt_archive(
    final_behaviours: torch.Tensor,
    returns: torch.Tensor,
    ranges: Sequence[tuple[float, float]],
    *,
    cells: int = 50,
    offset: float,
    seed: int = 0,
    solutions: torch.Tensor | None = None,
    agents: torch.Tensor | Sequence[int] | None = None,
) -> Any:
    """A pyribs ``CVTArchive`` of ``cells`` centroids over ``ranges``, for a behaviour of any dimension ``D``.

    The centroids come from ``ribs.archives.k_means_centroids`` (seeded by ``seed``, 10,000 samples); each
    agent goes into its nearest centroid (:func:`torchrl_htse.metrics.nearest_cells`, checked against pyribs),
    and :func:`~torchrl_htse.metrics.cell_archive_scores` of those cells is what :func:`archive_scores` gives.

    Args:
        final_behaviours: each agent's final behaviour ``[N, D]``.
        returns: ``[N]``.
        ranges: ``[(low, high)]`` per dimension (e.g. :func:`torchrl_htse.metrics.derived_ranges`).

    Keyword Args:
        cells: the number of centroids.
        offset, solutions, agents: as for :func:`grid_archive`.

    Examples:
        >>> behaviours = torch.tensor([[0.1, 0.1, 0.1], [0.9, 0.9, 0.9], [0.12, 0.1, 0.1]])
        >>> archive = cvt_archive(behaviours, torch.tensor([-1.0, -2.0, -3.0]), [(0, 1)] * 3, cells=8, offset=-5.0)
        >>> archive_scores(archive)["coverage"], archive_scores(archive)["qd_score"]  # 2 of 8 cells: 4 + 3
        (0.25, 7.0)
    """
    ribs = require_ribs("cvt_archive")
    measures, objectives, solutions_np, agents_np = _inputs(final_behaviours, returns, solutions, agents)
    ranges = [(float(lo), float(hi)) for lo, hi in ranges]
    if len(ranges) != measures.shape[1] or any(not hi > lo for lo, hi in ranges):
        raise ValueError(
            f"ranges must be {measures.shape[1]} (low, high) pairs with high > low, got {ranges}"
        )
    centroids, _ = ribs.archives.k_means_centroids(
        centroids=int(cells), ranges=ranges, samples=10_000, seed=seed
    )
    archive = ribs.archives.CVTArchive(
        solution_dim=solutions_np.shape[1],
        centroids=centroids,
        ranges=ranges,
        qd_score_offset=float(offset),
        nearest_neighbors="brute_force",
        extra_fields={"agent": ((), np.int32)},
    )
    ours = nearest_cells(torch.from_numpy(measures), torch.from_numpy(centroids)).numpy()
    theirs = archive.index_of(measures)
    if not np.array_equal(theirs, ours):
        raise RuntimeError(f"pyribs' cells {theirs.tolist()} differ from the metrics' {ours.tolist()}")
    _add(archive, solutions_np, objectives, measures, agents_np, offset)
    return archive


def _add(archive, solutions, objectives, measures, agents, offset) -> None:
    if (objectives < offset).any():
        raise ValueError(f"offset ({offset}) must not exceed any return (min {objectives.min()})")
    archive.add(solutions, objectives, measures, agent=agents)


def archive_scores(archive: Any) -> dict[str, float]:
    """Coverage, QD-score (with the archive's offset), normalised QD-score and best return of a pyribs archive,
    under the names :func:`torchrl_htse.metrics.population_metrics` logs them (``eval/coverage``, ...).

    The numbers are pyribs' own (``archive.stats``); for an archive of this module they equal
    :func:`torchrl_htse.metrics.cell_archive_scores` of the same cells and the population's ``max_return``.
    """
    stats = archive.stats
    return {
        "coverage": float(stats.coverage),
        "qd_score": float(stats.qd_score),
        "normalized_qd_score": float(stats.norm_qd_score),
        "max_return": float("nan") if stats.obj_max is None else float(stats.obj_max),
    }


def archive_heatmap(
    archive: Any,
    ax=None,
    *,
    background: Callable[[Any], object] | None = None,
    title: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool = True,
    cmap: str = "viridis",
):
    """Draw a 2-D pyribs archive with ``ribs.visualize`` (``grid_archive_heatmap`` or ``cvt_archive_heatmap``):
    each occupied cell coloured by its best return (``cmap`` from ``vmin`` to ``vmax``, default the archive's
    own range), ``background(ax)`` (a task's walls, start and goal) drawn on top; the x label gives its coverage
    and QD-score.

    Returns the axes. A CVT archive of more than two dimensions has no heatmap (``ValueError``).

    Examples:
        >>> archive = grid_archive(torch.tensor([[0.1, 0.1]]), torch.tensor([-1.0]), (0, 1, 0, 1), offset=-5.0)
        >>> ax = archive_heatmap(archive, title="one agent")
        >>> ax.get_title(), [float(x) for x in ax.get_xlim()]
        ('one agent', [0.0, 1.0])
        >>> import matplotlib.pyplot as plt; plt.close(ax.figure)
    """
    ribs = require_ribs("archive_heatmap")
    import matplotlib.pyplot as plt

    if archive.measure_dim != 2:
        raise ValueError(f"archive_heatmap draws 2-D archives; this one has {archive.measure_dim} dimensions")
    if ax is None:
        _, ax = plt.subplots(figsize=(4.6, 3.6))
    kwargs = {"vmin": vmin, "vmax": vmax, "cmap": cmap, "cbar": "auto" if colorbar else None}
    if colorbar:
        kwargs["cbar_kwargs"] = {"label": "best return"}
    if isinstance(archive, ribs.archives.GridArchive):
        ribs.visualize.grid_archive_heatmap(archive, ax, aspect="equal", **kwargs)
    else:
        ribs.visualize.cvt_archive_heatmap(archive, ax, aspect="equal", lw=0.3, **kwargs)
    xlim, ylim = ax.get_xlim(), ax.get_ylim()
    if background is not None:
        background(ax)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
    scores = archive_scores(archive)
    ax.set_xlabel(f"coverage {scores['coverage']:.2f}, QD-score {scores['qd_score']:.0f}")
    if title is not None:
        ax.set_title(title)
    return ax
