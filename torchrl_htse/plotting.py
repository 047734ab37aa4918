"""Figures of the navigation tasks: layouts (walls, start region, goal) and trajectories over them.

Uses matplotlib's object API with the non-interactive Agg backend, so figures render without a screen.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from .envs._layout import NavigationLayout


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


#: What a trajectory figure is drawn over: a navigation layout, a task's ``draw(ax)``, or nothing.
Background = NavigationLayout | Callable[[Axes], object] | None


def draw_background(ax: Axes, background: Background) -> Axes:
    """Draw ``background`` on ``ax``: a :class:`NavigationLayout` (:func:`draw_layout`), a ``draw(ax)``
    callable (a task's :attr:`~torchrl_htse.tasks.Task.draw`), or, for None, equal axes that fit the data.

    Examples:
        >>> fig, ax = plt.subplots()
        >>> draw_background(ax, None).get_aspect()
        1.0
        >>> plt.close(fig)
    """
    if isinstance(background, NavigationLayout):
        return draw_layout(ax, background)
    if background is not None:
        background(ax)
        return ax
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    return ax


def as_plane(positions: torch.Tensor) -> torch.Tensor:
    """Behaviour trajectories ``[N, T, D]`` as points in a plane: the first two entries, or (step, value) for D = 1.

    Examples:
        >>> as_plane(torch.zeros(2, 3, 1))[0, :, 0].tolist(), as_plane(torch.zeros(2, 3, 4)).shape
        ([0.0, 1.0, 2.0], torch.Size([2, 3, 2]))
    """
    positions = torch.as_tensor(positions).detach().cpu().float()
    if positions.ndim != 3:
        raise ValueError(f"positions must have shape [N, T, D], got {tuple(positions.shape)}")
    if positions.shape[-1] >= 2:
        return positions[..., :2]
    steps = torch.arange(positions.shape[1], dtype=positions.dtype).expand(positions.shape[0], -1)
    return torch.stack([steps, positions[..., 0]], -1)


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
        raise ValueError(
            f"labels must have one entry per trajectory ({positions.shape[0]}), got {len(labels)}"
        )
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


def plot_best_trajectories(
    layout: Background,
    positions: torch.Tensor,
    returns: torch.Tensor,
    *,
    k: int = 5,
    lengths: torch.Tensor | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> Figure:
    """The trajectories of the ``k`` best agents over the layout (paper Fig. 3b).

    Args:
        layout: what to draw under them (:data:`Background`: a layout, a task's ``draw``, or None).
        positions: one evaluation trajectory per agent, ``[N, T, D]`` (see :func:`as_plane`).
        returns: their returns ``[N]``; the ``k`` highest are drawn, labelled with agent index and return.

    Keyword Args:
        k: number of agents drawn (at most N).
        lengths: valid steps per trajectory; steps after the end (e.g. after the goal) are not drawn.
        title: axes title.
        ax: axes to draw on.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> fig = plot_best_trajectories(POINT_LAYOUT, torch.zeros(8, 10, 2), torch.arange(8.0), k=3)
        >>> [line.get_label() for line in fig.axes[0].lines]
        ['agent 7 (7.0)', 'agent 6 (6.0)', 'agent 5 (5.0)']
        >>> plt.close(fig)
    """
    positions = as_plane(positions)
    returns = torch.as_tensor(returns).detach().cpu()
    if returns.shape != positions.shape[:1]:
        raise ValueError(
            f"returns must have one entry per trajectory ({positions.shape[0]}), got {tuple(returns.shape)}"
        )
    best = returns.argsort(descending=True)[: min(k, len(returns))]
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    draw_background(ax, layout)
    for i in best.tolist():
        end = positions.shape[1] if lengths is None else int(lengths[i])
        traj = positions[i, :end]
        ax.plot(traj[:, 0], traj[:, 1], linewidth=1.4, label=f"agent {i} ({returns[i].item():.1f})")
        ax.scatter(traj[0, 0], traj[0, 1], color="tab:orange", s=14, zorder=3)
        ax.scatter(traj[-1, 0], traj[-1, 1], color="tab:purple", s=14, zorder=3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or f"best {len(best)} agents")
    return ax.figure


def plot_reward_curves(
    iterations: torch.Tensor,
    returns: torch.Tensor,
    *,
    mutations: Sequence[tuple[int, Sequence[int]]] = (),
    signed_log_scale: bool = False,
    title: str | None = None,
    ax: Axes | None = None,
    label: str = "median",
    color: str = "C0",
    agent_lines: bool = True,
) -> Figure:
    """The population's return over training: the median agent, the spread, and the selections (paper Fig. 6a).

    The median is the thick line, the interquartile range the dark band and the range of all agents the light
    one; each agent's own curve is a thin line, and a dashed line marks each selection with a cross on every
    mutated agent's curve. With few evaluations (up to 25) every point gets a marker, so a run of one
    evaluation still shows its point. Several runs can share one axes (``ax``, ``label``, ``color``).

    Args:
        iterations: ``[I]`` iteration of each evaluation.
        returns: ``[I, N]`` return of every agent at each evaluation.

    Keyword Args:
        mutations: ``(iteration, [mutated agents])`` per selection event.
        signed_log_scale: plot ``sign(r) log(1 + |r|)`` as the paper does.
        title: axes title.
        ax: axes to draw on (a new figure when omitted).
        label: legend label of the median line.
        color: colour of the median, the bands and the agents' lines.
        agent_lines: draw each agent's own thin line.

    Examples:
        >>> fig = plot_reward_curves(torch.arange(4), -torch.rand(4, 3), mutations=[(2, [0, 2])])
        >>> len(fig.axes[0].lines)  # the median, 3 agents, 1 selection
        5
        >>> plt.close(fig)
        >>> fig = plot_reward_curves(torch.tensor([10]), -torch.rand(1, 3))  # one evaluation: a marked point
        >>> fig.axes[0].lines[0].get_marker()
        'o'
        >>> plt.close(fig)
    """
    iterations = torch.as_tensor(iterations).detach().cpu()
    returns = torch.as_tensor(returns, dtype=torch.float32).detach().cpu()
    if returns.ndim != 2 or returns.shape[0] != iterations.shape[0] or returns.shape[0] == 0:
        raise ValueError(
            f"returns must have shape [I={iterations.shape[0]} >= 1, N], got {tuple(returns.shape)}"
        )
    if signed_log_scale:
        returns = torch.sign(returns) * torch.log1p(returns.abs())
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    marker = "o" if len(iterations) <= 25 else None
    quartiles = returns.quantile(torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0]), dim=1)
    ax.plot(iterations, quartiles[2], color=color, linewidth=2.2, marker=marker, markersize=4, label=label)
    ax.fill_between(iterations, quartiles[1], quartiles[3], color=color, alpha=0.3, linewidth=0)
    ax.fill_between(iterations, quartiles[0], quartiles[4], color=color, alpha=0.12, linewidth=0)
    if agent_lines:
        for agent in range(returns.shape[1]):
            ax.plot(
                iterations,
                returns[:, agent],
                color=color,
                linewidth=0.5,
                alpha=0.45,
                marker=marker,
                markersize=1.5,
            )
    for n, (iteration, agents) in enumerate(mutations):
        ax.axvline(
            iteration, color="gray", linestyle="--", linewidth=0.7, label="selection" if n == 0 else None
        )
        row = int(torch.searchsorted(iterations, torch.tensor(iteration)).clamp(max=len(iterations) - 1))
        agents = list(agents)
        if agents:
            ax.scatter(
                [iterations[row]] * len(agents),
                returns[row, agents],
                marker="x",
                color="black",
                s=18,
                zorder=3,
            )
    ax.set_xlabel("iteration")
    ax.set_ylabel("sign(r) log(1+|r|)" if signed_log_scale else "return")
    handles, labels = ax.get_legend_handles_labels()
    if not any(text == "interquartile range" for text in labels):
        from matplotlib.patches import Patch

        handles += [Patch(color="gray", alpha=0.35), Patch(color="gray", alpha=0.12)]
        labels += ["interquartile range", "all agents"]
    ax.legend(handles, labels, fontsize=7, loc="lower right")
    if title:
        ax.set_title(title)
    return ax.figure


def plot_population_snapshots(
    layout: Background,
    snapshots: dict[str, torch.Tensor],
    *,
    highlight: int | None = None,
    lengths: dict[str, torch.Tensor] | None = None,
) -> Figure:
    """Every agent's trajectory at several moments side by side, e.g. before and after a selection (Fig. 6b/c).

    Args:
        layout: what to draw under them (:data:`Background`).
        snapshots: title -> trajectories ``[N, T, D]`` (agent ``i`` keeps its colour in every panel).

    Keyword Args:
        highlight: an agent index drawn thicker, with an arrow to its end point.
        lengths: title -> valid steps per trajectory.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT
        >>> fig = plot_population_snapshots(POINT_LAYOUT, {"it 350": torch.zeros(4, 5, 2), "it 500": torch.ones(4, 5, 2)})
        >>> len(fig.axes)
        2
        >>> plt.close(fig)
    """
    if not snapshots:
        raise ValueError("snapshots must hold at least one entry")
    fig, axes = plt.subplots(1, len(snapshots), figsize=(4.5 * len(snapshots), 4.5), squeeze=False)
    for ax, (name, positions) in zip(axes[0], snapshots.items()):
        positions = as_plane(positions)
        draw_background(ax, layout)
        for i, traj in enumerate(positions):
            end = traj.shape[0] if lengths is None or name not in lengths else int(lengths[name][i])
            traj = traj[:end]
            width = 2.6 if i == highlight else 1.0
            ax.plot(traj[:, 0], traj[:, 1], color=f"C{i % 10}", linewidth=width, label=f"agent {i}")
            if i == highlight:
                ax.annotate(
                    "",
                    xy=tuple(traj[-1].tolist()),
                    xytext=(traj[-1, 0].item() - 0.3, traj[-1, 1].item() + 0.3),
                    arrowprops={"arrowstyle": "->", "color": "black"},
                )
        ax.set_title(name)
    axes[0][-1].legend(fontsize=6, loc="best")
    return fig


def _interval_edges(ends: Sequence[int]) -> list[float]:
    """Edges of the cells ending at the sorted iterations ``ends``: each from the one before (the first from 0).

    Examples:
        >>> _interval_edges([10, 20, 25]), _interval_edges([0])
        ([0, 10, 20, 25], [-1, 0])
    """
    first = 0 if ends[0] > 0 else ends[0] - 1
    return [first, *ends]


def plot_timeline(
    rows: Sequence[Mapping[str, Any]],
    *,
    selections: Sequence[int] = (),
    title: str | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Every agent slot over training: a cell per evaluation coloured by route class, success as a dot.

    The cells are the trained population (``eval`` rows), each from the evaluation before to its own, so a
    selection (a dashed vertical line) follows the cell that it saw. The population right after a selection
    (``post`` and ``recall`` rows) is a diamond just after the line (a star where the agent reaches the goal).
    Rows without a route class are grey.

    Args:
        rows: the rows of a run's ``timeline.csv`` (``iteration``, ``phase``, ``agent``, ``success``,
            ``route``), e.g. as :func:`torchrl_htse.experiment._timeline.read_timeline` reads them.

    Keyword Args:
        selections: the iterations of the selections.
        title: axes title.
        ax: axes to draw on (a new figure when omitted).

    Examples:
        >>> rows = [{"iteration": i, "phase": "eval", "agent": a, "success": i == 20 and a == 0,
        ...          "route": "above" if a == 0 else "below"} for i in (10, 20) for a in (0, 1)]
        >>> rows.append({"iteration": 20, "phase": "post", "agent": 1, "success": False, "route": None})
        >>> fig = plot_timeline(rows, selections=[20])
        >>> [t.get_text() for t in fig.axes[0].get_legend().get_texts()][:3]
        ['above', 'below', 'no route class']
        >>> plt.close(fig)
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    trained = [r for r in rows if r["phase"] == "eval"]
    if not trained:
        raise ValueError("rows must hold at least one row of phase 'eval' (the trained population)")
    after = [r for r in rows if r["phase"] != "eval"]
    iterations = sorted({int(r["iteration"]) for r in trained})
    agents = sorted({int(r["agent"]) for r in rows})
    present = dict.fromkeys(r["route"] for r in rows)  # in order of appearance
    routes = [n for n in present if n is not None] + ([None] if None in present else [])
    names = ["no route class" if n is None else n for n in routes]
    colors = [
        plt.get_cmap("tab20")(k % 20) if n is not None else (0.75, 0.75, 0.75, 1.0)
        for k, n in enumerate(routes)
    ]
    colour_of = {n: k for k, n in enumerate(routes)}
    cells = torch.full((len(agents), len(iterations)), -1.0)  # -1: not evaluated (transparent)
    for r in trained:
        cells[agents.index(int(r["agent"])), iterations.index(int(r["iteration"]))] = colour_of[r["route"]]
    if ax is None:
        _, ax = plt.subplots(figsize=(min(16.0, 5.0 + 0.06 * len(iterations)), 1.2 + 0.35 * len(agents)))
    edges = _interval_edges(iterations)
    ax.pcolormesh(
        edges,
        [a - 0.5 for a in range(len(agents) + 1)],
        cells.numpy(),
        cmap=ListedColormap([(1.0, 1.0, 1.0, 0.0), *colors]),
        norm=BoundaryNorm([k - 0.5 for k in range(-1, len(names) + 1)], len(names) + 1),
    )
    goal = [r for r in trained if r["success"]]
    centres = {end: (start + end) / 2 for start, end in itertools.pairwise(edges)}
    ax.scatter(
        [centres[r["iteration"]] for r in goal],
        [agents.index(int(r["agent"])) for r in goal],
        s=8,
        color="black",
    )
    offset = 0.2 * min(end - start for start, end in itertools.pairwise(edges))
    for r in after:
        ax.scatter(
            r["iteration"] + offset,
            agents.index(int(r["agent"])),
            marker="*" if r["success"] else "D",
            s=40 if r["success"] else 16,
            color=colors[colour_of[r["route"]]],
            edgecolors="black",
            linewidths=0.5,
            zorder=3,
        )
    for iteration in selections:
        ax.axvline(iteration, color="black", linestyle="--", linewidth=0.6, alpha=0.5)
    right = max([edges[-1], *(r["iteration"] + 2 * offset for r in after)])
    ax.set_xlim(edges[0], right)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_yticks(range(len(agents)), [f"agent {a}" for a in agents], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("iteration")
    handles = [Patch(color=c) for c in colors] + [
        Line2D([], [], marker="o", color="black", linestyle="", markersize=3),
        Line2D([], [], marker="D", color="white", markeredgecolor="black", linestyle="", markersize=4),
        Line2D([], [], color="black", linestyle="--", linewidth=0.6),
    ]
    labels = [*names, "at the goal", "after a selection (star: at the goal)", "selection"]
    ax.legend(handles, labels, fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(title or "agents over training (colour: route class)")
    return ax.figure
