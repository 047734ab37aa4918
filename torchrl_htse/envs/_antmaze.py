"""ANTMAZE's layout: gymnasium-robotics' ``AntMaze_UMaze`` with a fixed start and goal.

The maze is gymnasium-robotics' U-maze map (5 x 5 cells of 4 m, the outer ring and the middle of the
second row walls), written as a :class:`NavigationLayout` so that the drawing, the archive's arena and the
return bound are those of the point-mass tasks. The ant starts in the top-left cell and the goal is the
bottom-left one, straight below behind the wall: minus the distance to the goal pulls the ant into the
wall, and the only way is round, through the right arm.
"""

from __future__ import annotations

import torch

from ._layout import Box, NavigationLayout

#: Side of one maze cell (gymnasium-robotics' ``maze_size_scaling`` of its ant mazes).
ANTMAZE_CELL = 4.0
#: gymnasium-robotics' U-maze map: 1 a wall cell, 0 a free one; row 0 is the top (largest y).
ANTMAZE_MAP: tuple[tuple[int, ...], ...] = (
    (1, 1, 1, 1, 1),
    (1, 0, 0, 0, 1),
    (1, 1, 1, 0, 1),
    (1, 0, 0, 0, 1),
    (1, 1, 1, 1, 1),
)
#: The free cells ``(row, col)`` in order along the corridor from the start cell to the goal cell.
ANTMAZE_PATH: tuple[tuple[int, int], ...] = ((1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1))
#: Route classes of ANTMAZE: how far along the corridor the ant got (:func:`antmaze_route_class`).
ANTMAZE_ROUTES: tuple[str, ...] = (
    "start cell",
    "top middle",
    "top right",
    "right middle",
    "bottom right",
    "bottom middle",
    "goal cell",
)


def cell_centre(row: int, col: int) -> tuple[float, float]:
    """Centre ``(x, y)`` of a maze cell (the maze is centred on the origin).

    Examples:
        >>> cell_centre(1, 1), cell_centre(3, 1)
        ((-4.0, 4.0), (-4.0, -4.0))
    """
    rows, cols = len(ANTMAZE_MAP), len(ANTMAZE_MAP[0])
    return (col - (cols - 1) / 2) * ANTMAZE_CELL, ((rows - 1) / 2 - row) * ANTMAZE_CELL


_HALF = ANTMAZE_CELL / 2
_START = cell_centre(*ANTMAZE_PATH[0])

ANTMAZE_LAYOUT = NavigationLayout(
    name="antmaze",
    arena=(-6.0, 6.0, -6.0, 6.0),  # the three free columns and rows, inside the outer ring of wall cells
    # the wall cells of row 2 left of the corridor, as one block; boundary_walls(ANTMAZE_CELL / 2) is the ring
    walls=(Box(-2.0, 0.0, 2 * _HALF, _HALF),),
    start_low=_START,
    start_high=_START,
    goal=cell_centre(*ANTMAZE_PATH[-1]),
    goal_radius=0.45,  # gymnasium-robotics' success distance
    max_steps=700,  # gymnasium-robotics' AntMaze_UMaze episode length
)


def antmaze_route_class(positions: torch.Tensor) -> torch.Tensor:
    """How far along the corridor each trajectory ``[..., T, 2]`` got: the index in :data:`ANTMAZE_PATH` of
    the farthest cell it entered (see :data:`ANTMAZE_ROUTES`).

    Examples:
        >>> antmaze_route_class(torch.tensor([[[-4.0, 4.0], [4.0, 4.0], [4.0, 0.0]], [[-4.0, 4.0]] * 3])).tolist()
        [3, 0]
    """
    rows, cols = len(ANTMAZE_MAP), len(ANTMAZE_MAP[0])
    index = torch.full((rows, cols), -1, dtype=torch.long)
    for i, (row, col) in enumerate(ANTMAZE_PATH):
        index[row, col] = i
    col = torch.floor(positions[..., 0] / ANTMAZE_CELL + cols / 2).long().clamp(0, cols - 1)
    row = torch.floor(rows / 2 - positions[..., 1] / ANTMAZE_CELL).long().clamp(0, rows - 1)
    return index[row, col].amax(-1).clamp_min(0)
