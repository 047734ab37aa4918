"""Figures of the intersection task: speed over time (paper Fig. 3c) and a picture of a driving style (Fig. 5).

matplotlib is imported when a figure is drawn, not with :mod:`torchrl_htse.envs`. Figures are built
with matplotlib's object API (no pyplot state, no screen needed); save them with
:func:`torchrl_htse.plotting.save_figure` or ``fig.savefig``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from tensordict import TensorDictBase

from .. import _keys as K
from ._intersection_styles import (
    INTERSECTION_STYLES,
    LANE_HALF_WIDTH,
    ROAD_HALF_WIDTH,
    VEHICLE_LENGTH,
    style_class,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def _episode(trajectories: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
    """The reset state followed by the ``next`` states, and a mask of the steps up to the first done."""
    if K.NEXT not in trajectories.keys():
        raise ValueError("trajectories must be a rollout of IntersectionEnv (with its 'next' entries)")
    keys = (K.POSITION, K.SPEED, K.TRAFFIC_POSITION, K.TRAFFIC_MASK, K.COLLISION, K.DONE)
    states = torch.cat([trajectories[..., :1].select(*keys), trajectories[K.NEXT].select(*keys)], dim=-1)
    done = trajectories[K.NEXT, K.DONE][..., 0].long()
    alive = (done.cumsum(-1) - done) == 0
    return states, torch.cat([torch.ones_like(alive[..., :1]), alive], dim=-1)


def plot_intersection_speeds(
    trajectories: TensorDictBase,
    *,
    dt: float = 0.1,
    labels: Sequence[str] | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Ego speed against time for each trajectory of a rollout ``[B, T]`` (paper Fig. 3c).

    Each curve starts at the reset state and ends at the trajectory's first ``done``; its label says
    its driving style unless ``labels`` are given.

    Args:
        trajectories: a rollout ``[B, T]`` of :class:`~torchrl_htse.envs.IntersectionEnv`.

    Keyword Args:
        dt: seconds per env step (the env's :attr:`~torchrl_htse.envs.IntersectionEnv.dt`).
        labels: one legend label per trajectory (default: its style).
        title: axes title.
        ax: axes to draw on (a new figure when omitted).

    Examples:
        >>> from torchrl_htse.envs._intersection_plots import _example_rollout
        >>> fig = plot_intersection_speeds(_example_rollout())
        >>> len(fig.axes[0].lines), fig.axes[0].get_xlabel()
        (2, 'time (s)')
    """
    if trajectories.ndim != 2:
        raise ValueError(
            f"trajectories must be a rollout of shape [B, T], got batch shape {tuple(trajectories.shape)}"
        )
    states, alive = _episode(trajectories)
    styles = style_class(trajectories).tolist()
    if labels is not None and len(labels) != len(styles):
        raise ValueError(f"labels must have one entry per trajectory ({len(styles)}), got {len(labels)}")
    ax = _axes(ax, (6, 4))
    speed = states[K.SPEED][..., 0]
    time = torch.arange(speed.shape[-1]) * dt
    for i in range(speed.shape[0]):
        label = labels[i] if labels is not None else INTERSECTION_STYLES[styles[i]]
        ax.plot(time[alive[i]], speed[i][alive[i]], linewidth=1.4, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("ego speed (m/s)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title)
    return ax.figure


def plot_intersection_style(
    trajectory: TensorDictBase,
    *,
    dt: float = 0.1,
    every: int = 5,
    goal_x: float = 40.0,
    title: str | None = None,
) -> Figure:
    """A picture of one episode's driving style (paper Fig. 5): who crossed first, and how.

    Left: the junction seen from above, with the ego (squares) and the crossing cars (circles) every
    ``every`` steps, coloured by time. Right: the distance of each vehicle before the crossing point
    of the two paths against time (0 is the crossing point, the shaded band the crossing); the ego's
    curve reaches 0 before the cars' when it rushed, after them when it waited.

    Args:
        trajectory: a rollout ``[T]`` of one copy (e.g. ``rollout[k]``).

    Keyword Args:
        dt: seconds per env step (the env's :attr:`~torchrl_htse.envs.IntersectionEnv.dt`).
        every: draw every ``every``-th step in the top view.
        goal_x: x of the goal line (the env's ``goal_x``).
        title: figure title (default: the style of the episode).

    Examples:
        >>> from torchrl_htse.envs._intersection_plots import _example_rollout
        >>> fig = plot_intersection_style(_example_rollout()[1])
        >>> len(fig.axes), fig._suptitle.get_text()
        (3, 'wait')
    """
    if trajectory.ndim != 1:
        raise ValueError(
            f"trajectory must be the rollout of one copy, shape [T], got {tuple(trajectory.shape)}"
        )
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every must be an int >= 1, got {every!r}")
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    states, alive = _episode(trajectory)
    states = states[alive]
    style = INTERSECTION_STYLES[int(style_class(trajectory[None]).item())]
    ego, cars, mask = states[K.POSITION], states[K.TRAFFIC_POSITION], states[K.TRAFFIC_MASK]
    time = torch.arange(ego.shape[0]) * dt
    norm = Normalize(0.0, float(time[-1]) if len(time) > 1 else 1.0)
    lane_y = float(ego[0, 1])

    fig = Figure(figsize=(11, 4.5))
    top, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    reach = 55.0
    top.add_patch(
        Rectangle((-reach, -2 * LANE_HALF_WIDTH), 2 * reach, 4 * LANE_HALF_WIDTH, color="0.85", zorder=0)
    )
    top.add_patch(
        Rectangle((-ROAD_HALF_WIDTH, -reach), 2 * ROAD_HALF_WIDTH, 2 * reach, color="0.85", zorder=0)
    )
    top.axvline(goal_x, color="tab:red", linewidth=1, label="goal")
    picks = torch.arange(0, ego.shape[0], every)
    points = top.scatter(
        ego[picks, 0], ego[picks, 1], c=time[picks], cmap="viridis", norm=norm, marker="s", s=28, label="ego"
    )
    shown = mask[picks]
    if cars.shape[-2]:
        car_t = time[picks, None].expand(-1, cars.shape[-2])[shown]
        top.scatter(
            cars[picks][shown][:, 0],
            cars[picks][shown][:, 1],
            c=car_t,
            cmap="viridis",
            norm=norm,
            marker="o",
            s=18,
            edgecolors="k",
            linewidths=0.3,
            label="crossing cars",
        )
    top.set_xlim(-reach, goal_x + 10)
    top.set_ylim(-reach, reach)
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(fontsize=7, loc="upper left")
    fig.colorbar(points, ax=top, label="time (s)")

    zone = ROAD_HALF_WIDTH + VEHICLE_LENGTH / 2
    right.axhspan(-zone, zone, color="0.9", label="crossing")
    right.plot(time, -ego[:, 0], color="tab:orange", linewidth=2, label="ego")
    for j in range(cars.shape[-2]):
        southbound = bool(cars[0, j, 0] < 0)
        before = cars[:, j, 1] - lane_y if southbound else lane_y - cars[:, j, 1]
        right.plot(
            time[mask[:, j]],
            before[mask[:, j]],
            color="tab:blue",
            linewidth=1,
            label="crossing cars" if j == 0 else None,
        )
    right.set_ylim(-reach, reach)
    right.set_xlabel("time (s)")
    right.set_ylabel("distance before the crossing point (m)")
    right.legend(fontsize=7, loc="upper right")
    fig.suptitle(title or style)
    fig.tight_layout()
    return fig


def intersection_frames(
    trajectories: TensorDictBase,
    steps: Sequence[int],
    size: int = 200,
    *,
    dt: float = 0.3,
    goal_x: float = 40.0,
    reach: float = 45.0,
) -> np.ndarray:
    """Video frames ``[N, F, size, size, 3]`` of the junction seen from above: the ego and the crossing cars.

    The ego (orange; red once it has collided) drives west to east, the crossing cars (blue) north-south;
    each frame shows step ``steps[f]`` of the episode (the vehicles stay where they were after its end).

    Args:
        trajectories: rollouts ``[N, T]`` of one copy each (e.g. ``rollout[:, 0]``).
        steps: the steps drawn, one frame each.
        size: frame width and height in pixels.

    Keyword Args:
        dt: seconds per env step, for the clock in the corner.
        goal_x: x of the goal line.
        reach: metres of road shown either side of the junction.

    Examples:
        >>> from torchrl_htse.envs._intersection_plots import _example_rollout
        >>> intersection_frames(_example_rollout(), [0, 30, 59], size=64).shape
        (2, 3, 64, 64, 3)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    if trajectories.ndim != 2:
        raise ValueError(f"trajectories must be rollouts [N, T], got batch size {tuple(trajectories.shape)}")
    states, alive = _episode(trajectories)
    last = alive.long().sum(-1) - 1  # the last state of each episode (the reset state is state 0)
    index = torch.minimum(torch.as_tensor(list(steps)) + 1, last[:, None].expand(-1, len(steps)))
    ego, cars = states[K.POSITION], states[K.TRAFFIC_POSITION]
    present, collided = states[K.TRAFFIC_MASK], states[K.COLLISION].squeeze(-1).cummax(-1).values
    frames = np.empty((ego.shape[0], len(steps), size, size, 3), dtype=np.uint8)
    width = 2 * LANE_HALF_WIDTH * 0.8
    dpi = 100
    for i in range(ego.shape[0]):
        fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.add_patch(Rectangle((-reach, -2 * LANE_HALF_WIDTH), 2 * reach, 4 * LANE_HALF_WIDTH, color="0.8"))
        ax.add_patch(Rectangle((-ROAD_HALF_WIDTH, -reach), 2 * ROAD_HALF_WIDTH, 2 * reach, color="0.8"))
        ax.axvline(goal_x, color="tab:red", linewidth=1)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ego_box = ax.add_patch(Rectangle((0, 0), VEHICLE_LENGTH, width, color="tab:orange", zorder=3))
        car_boxes = [
            ax.add_patch(Rectangle((0, 0), width, VEHICLE_LENGTH, color="tab:blue", zorder=2))
            for _ in range(cars.shape[-2])
        ]
        clock = ax.text(-reach + 2, -reach + 2, "", fontsize=7)
        for f, t in enumerate(index[i].tolist()):
            x, y = ego[i, t].tolist()
            ego_box.set_xy((x - VEHICLE_LENGTH / 2, y - width / 2))
            ego_box.set_color("tab:red" if collided[i, t] else "tab:orange")
            for j, box in enumerate(car_boxes):
                cx, cy = cars[i, t, j].tolist()
                box.set_xy((cx - width / 2, cy - VEHICLE_LENGTH / 2))
                box.set_visible(bool(present[i, t, j]))
            clock.set_text(f"{t * dt:.1f} s")
            canvas.draw()
            frames[i, f] = np.asarray(canvas.buffer_rgba())[:size, :size, :3]
    return frames


def _axes(ax: Axes | None, size: tuple[float, float]) -> Axes:
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    return Figure(figsize=size).add_subplot(1, 1, 1)


def _example_rollout(steps: int = 60) -> TensorDictBase:
    """A hand-made rollout ``[2, steps]`` (a rush and a wait past one southbound car), for examples."""
    from tensordict import TensorDict

    t = torch.arange(steps, dtype=torch.float32)
    car_y = 60.0 - 1.4 * t
    stop = t < 47

    def one(ego_x, speed):
        states = TensorDict(
            position=torch.stack([ego_x, torch.full((steps,), -1.6)], -1),
            speed=speed[:, None],
            traffic_position=torch.stack([torch.full((steps,), -1.6), car_y], -1)[:, None],
            traffic_mask=torch.ones(steps, 1, dtype=torch.bool),
            collision=torch.zeros(steps, 1, dtype=torch.bool),
            done=torch.zeros(steps, 1, dtype=torch.bool),
            batch_size=[steps],
        )
        td = states.clone()
        td.set(K.NEXT, states)
        return td

    rush = one(-50 + 1.4 * t, torch.full((steps,), 14.0))
    wait = one(torch.where(stop, -20.0, -20 + 1.4 * (t - 47)), torch.where(stop, 0.0, 14.0))
    return torch.stack([rush, wait])
