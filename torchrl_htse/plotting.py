"""Figures of the navigation tasks: layouts (walls, start region, goal) and trajectories over them.

Uses matplotlib's object API with the non-interactive Agg backend, so figures render without a screen.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from .envs._layout import NavigationLayout  # noqa: E402


def draw_layout(ax: Axes, layout: NavigationLayout) -> Axes:
    """Draw the arena, walls, start region (orange) and goal (red) of ``layout`` on ``ax``.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> fig, ax = plt.subplots()
        >>> _ = draw_layout(ax, POINT_LAYOUT)
        >>> len(ax.patches) == len(POINT_LAYOUT.walls) + 3
        True
        >>> plt.close(fig)
    """
    x0, x1, y0, y1 = layout.arena
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="black", linewidth=2))
    for box in layout.walls:
        (bx, by), _ = box.corners()
        ax.add_patch(Rectangle((bx, by), 2 * box.hx, 2 * box.hy, color="black"))
    (sx0, sy0), (sx1, sy1) = layout.start_low, layout.start_high
    ax.add_patch(Rectangle((sx0, sy0), sx1 - sx0, sy1 - sy0, color="tab:orange", alpha=0.5, label="start"))
    ax.add_patch(Circle(layout.goal, layout.goal_radius, color="tab:red", alpha=0.7, label="goal"))
    margin = 0.05 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - margin, x1 + margin)
    ax.set_ylim(y0 - margin, y1 + margin)
    ax.set_aspect("equal")
    return ax


def plot_trajectories(
    layout: NavigationLayout,
    positions: torch.Tensor,
    *,
    labels: Sequence[str] | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Trajectories ``[B, T, 2]`` over the layout, start points in orange, end points in purple.

    Args:
        layout: the task layout.
        positions: xy positions, ``[B, T, 2]``.

    Keyword Args:
        labels: one legend label per trajectory.
        title: axes title.
        ax: axes to draw on (a new figure when omitted).

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> fig = plot_trajectories(POINT_LAYOUT, torch.zeros(3, 10, 2), labels=["a", "b", "c"])
        >>> len(fig.axes[0].lines)
        3
        >>> plt.close(fig)
    """
    positions = torch.as_tensor(positions).detach().cpu()
    if positions.ndim != 3 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [B, T, 2], got {tuple(positions.shape)}")
    if labels is not None and len(labels) != positions.shape[0]:
        raise ValueError(f"labels must have one entry per trajectory ({positions.shape[0]}), got {len(labels)}")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    draw_layout(ax, layout)
    for i, traj in enumerate(positions):
        ax.plot(traj[:, 0], traj[:, 1], linewidth=1.2, label=None if labels is None else labels[i])
    ax.scatter(positions[:, 0, 0], positions[:, 0, 1], color="tab:orange", s=12, zorder=3)
    ax.scatter(positions[:, -1, 0], positions[:, -1, 1], color="tab:purple", s=12, zorder=3)
    if labels is not None:
        ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title)
    return ax.figure


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` atomically (a temporary file renamed into place) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    tmp.replace(path)
    plt.close(fig)
    return path
