"""Layout data of a point-mass navigation task: arena, walls, start region and goal.

POINT and MAZE differ only in an instance of :class:`NavigationLayout`; the physics, the TorchRL
environment and the gymnasium environment are shared (see :mod:`torchrl_htse.envs._simulator`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Box:
    """An axis-aligned wall: centre ``(x, y)`` and half-extents ``(hx, hy)``, in metres.

    Examples:
        >>> Box(0.0, 1.0, 2.0, 0.05).corners()
        ((-2.0, 0.95), (2.0, 1.05))
    """

    x: float
    y: float
    hx: float
    hy: float

    def corners(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Lower-left and upper-right corners."""
        return (self.x - self.hx, self.y - self.hy), (self.x + self.hx, self.y + self.hy)

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points ``[..., 2]`` lie inside the box grown by ``margin``."""
        xy = np.asarray(xy)
        return (np.abs(xy[..., 0] - self.x) <= self.hx + margin) & (
            np.abs(xy[..., 1] - self.y) <= self.hy + margin
        )


def horizontal_wall_with_gaps(
    y: float,
    x_min: float,
    x_max: float,
    gap_centres: tuple[float, ...],
    gap_width: float,
    half_thickness: float,
) -> tuple[Box, ...]:
    """Split the segment ``[x_min, x_max]`` at height ``y`` into wall boxes that leave the given gaps open.

    Examples:
        >>> len(horizontal_wall_with_gaps(1.0, -2.0, 2.0, (0.0,), 0.4, 0.05))
        2
    """
    edges = [x_min]
    for c in sorted(gap_centres):
        edges += [c - gap_width / 2, c + gap_width / 2]
    edges.append(x_max)
    boxes = []
    for left, right in zip(edges[0::2], edges[1::2]):
        if right - left > 1e-9:
            boxes.append(Box((left + right) / 2, y, (right - left) / 2, half_thickness))
    return tuple(boxes)


@dataclass(frozen=True)
class NavigationLayout:
    """Everything that makes one navigation task different from another.

    Args:
        name: task name, used in the MJCF model and in gymnasium ids.
        arena: ``(x_min, x_max, y_min, y_max)`` of the walled arena.
        walls: interior walls (invisible to the agent: not in the observation).
        start_low: lower corner ``(x, y)`` of the start region (uniformly sampled at reset).
        start_high: upper corner of the start region.
        goal: goal position ``(x, y)``.
        goal_radius: the episode terminates when the agent is closer than this to the goal.
        max_steps: episode length; the episode is truncated after this many steps.
    """

    name: str
    arena: tuple[float, float, float, float]
    walls: tuple[Box, ...]
    start_low: tuple[float, float]
    start_high: tuple[float, float]
    goal: tuple[float, float]
    goal_radius: float
    max_steps: int
    extras: dict = field(default_factory=dict, compare=False, hash=False)

    def boundary_walls(self, half_thickness: float = 0.05) -> tuple[Box, ...]:
        """The four walls around the arena, just outside it."""
        x0, x1, y0, y1 = self.arena
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2 + 2 * half_thickness, (y1 - y0) / 2 + 2 * half_thickness
        t = half_thickness
        return (
            Box(x0 - t, cy, t, hy),
            Box(x1 + t, cy, t, hy),
            Box(cx, y0 - t, hx, t),
            Box(cx, y1 + t, hx, t),
        )
