"""MAZE: three walls to pass in sequence, each with several gaps."""

from __future__ import annotations

import itertools

import torch

from ._layout import NavigationLayout, horizontal_wall_with_gaps
from ._navigation import NavigationEnv
from ._point import _check_positions
from ._routes import first_crossing_index

_T = 0.05  # half-thickness of the walls
_GAP_WIDTH = 0.4
_ARENA = (-2.0, 2.0, 0.0, 4.0)

#: ``(y, gap centres)`` of the three walls, bottom to top. The first wall has a gap under the goal,
#: the second has none there, so straight-line greed passes the first wall and stalls at the second.
MAZE_WALLS: tuple[tuple[float, tuple[float, ...]], ...] = (
    (1.0, (-1.2, 0.0, 1.2)),
    (2.0, (-1.5, 1.5)),
    (3.0, (-0.6, 0.6)),
)

MAZE_LAYOUT = NavigationLayout(
    name="maze",
    arena=_ARENA,
    walls=tuple(
        box
        for y, gaps in MAZE_WALLS
        for box in horizontal_wall_with_gaps(y, _ARENA[0], _ARENA[1], gaps, _GAP_WIDTH, _T)
    ),
    start_low=(-0.3, 0.2),
    start_high=(0.3, 0.5),
    goal=(0.0, 3.6),
    goal_radius=0.15,
    max_steps=400,
    extras={"walls": MAZE_WALLS, "gap_width": _GAP_WIDTH},
)

_RADICES = tuple(len(gaps) + 1 for _, gaps in MAZE_WALLS)


def maze_gaps(positions: torch.Tensor) -> torch.Tensor:
    """Which gap of each wall every trajectory went through first: ``[..., 3]``, -1 where not passed.

    A wall counts as passed at the first step above it; the gap is the one nearest to x at that step.

    Examples:
        >>> route = torch.tensor([[0.0, 0.3], [0.0, 1.5], [1.5, 1.5], [1.5, 2.5], [0.6, 2.5], [0.6, 3.5]])
        >>> maze_gaps(route).tolist()  # centre gap of wall 1, right gaps of walls 2 and 3
        [1, 1, 1]
        >>> maze_gaps(route[:3]).tolist()
        [1, -1, -1]
    """
    positions = _check_positions(positions)
    x, y = positions[..., 0], positions[..., 1]
    gaps = []
    for wall_y, centres in MAZE_WALLS:
        idx, passed = first_crossing_index(y > wall_y + _T)
        x_at = x.gather(-1, idx.unsqueeze(-1))
        nearest = (x_at - torch.tensor(centres, dtype=x.dtype, device=x.device)).abs().argmin(-1)
        gaps.append(torch.where(passed, nearest, -1))
    return torch.stack(gaps, -1)


def maze_route_class(positions: torch.Tensor) -> torch.Tensor:
    """One integer per trajectory for the gaps it took in the three walls (index into :data:`MAZE_ROUTES`).

    The code is mixed-radix over the walls, digit ``gap + 1`` (0 = not passed), so trajectories share
    a class exactly when :func:`maze_gaps` agrees on every wall.

    Examples:
        >>> route = torch.tensor([[0.0, 0.3], [0.0, 1.5], [1.5, 1.5]])
        >>> MAZE_ROUTES[maze_route_class(route)]
        'wall 1: gap 2 of 3 | wall 2: not passed | wall 3: not passed'
    """
    digits = maze_gaps(positions) + 1
    code = torch.zeros(digits.shape[:-1], dtype=torch.long, device=digits.device)
    scale = 1
    for w, radix in enumerate(_RADICES):
        code = code + digits[..., w] * scale
        scale *= radix
    return code


def _route_names() -> tuple[str, ...]:
    names: dict[int, str] = {}
    for digits in itertools.product(*(range(r) for r in _RADICES)):
        code, scale, parts = 0, 1, []
        for w, (d, radix) in enumerate(zip(digits, _RADICES)):
            code += d * scale
            scale *= radix
            parts.append(f"wall {w + 1}: " + ("not passed" if d == 0 else f"gap {d} of {radix - 1}"))
        names[code] = " | ".join(parts)
    return tuple(names[c] for c in range(len(names)))


#: Names of MAZE's route classes, indexed by :func:`maze_route_class`.
MAZE_ROUTES: tuple[str, ...] = _route_names()


class MazeEnv(NavigationEnv):
    """MAZE (paper Sec. IV-A): pass three walls in sequence to reach the goal at the top.

    Each wall has two or three gaps, so agents can pass the corridors in different ways; the second
    wall has no gap under the goal, so straight-line greed gets stuck there. 400 steps per episode.

    Args:
        num_envs: number of copies, an int or a batch shape.

    Keyword Args:
        see :class:`NavigationEnv`.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = MazeEnv(4, seed=0)
        >>> check_env_specs(env)
        >>> env.max_steps
        400
    """

    routes = MAZE_ROUTES

    def __init__(self, num_envs: int | tuple[int, ...] = 1, **kwargs) -> None:
        super().__init__(MAZE_LAYOUT, num_envs, **kwargs)

    @staticmethod
    def route_class(positions: torch.Tensor) -> torch.Tensor:
        """See :func:`maze_route_class`."""
        return maze_route_class(positions)
