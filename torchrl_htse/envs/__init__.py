"""Batched TorchRL environments of the HTSE tasks.

* :class:`PointEnv` and :class:`MazeEnv`: MuJoCo point-mass navigation, one native
  ``mujoco.rollout`` call per step for the whole batch; they differ only in their
  :class:`NavigationLayout`.
* :class:`IntersectionEnv`: the intersection driving task on SUMO (libsumo), many intersections in
  one simulation; :func:`intersection_style_class` tells its driving styles apart.
* gymnasium ids ``torchrl_htse/Point-v0`` and ``torchrl_htse/Maze-v0`` for a single copy, registered
  on import of this module.
"""

from __future__ import annotations

from ._gym import NavigationGymEnv, register_gymnasium_envs
from ._intersection import IntersectionEnv
from ._intersection_styles import INTERSECTION_STYLES
from ._intersection_styles import style_class as intersection_style_class
from ._intersection_traffic import CrossingTraffic
from ._layout import Box, NavigationLayout, horizontal_wall_with_gaps
from ._maze import MAZE_LAYOUT, MAZE_ROUTES, MAZE_WALLS, MazeEnv, maze_gaps, maze_route_class
from ._navigation import OBSERVATION_FIELDS, NavigationEnv
from ._point import POINT_LAYOUT, POINT_ROUTES, PointEnv, point_route_class
from ._scripted import waypoint_rollout
from ._simulator import PointMassSimulator, navigation_reward
from ._sumo_session import SumoSimulationError

register_gymnasium_envs()

__all__ = [
    "INTERSECTION_STYLES",
    "MAZE_LAYOUT",
    "MAZE_ROUTES",
    "MAZE_WALLS",
    "OBSERVATION_FIELDS",
    "POINT_LAYOUT",
    "POINT_ROUTES",
    "Box",
    "CrossingTraffic",
    "IntersectionEnv",
    "MazeEnv",
    "NavigationEnv",
    "NavigationGymEnv",
    "NavigationLayout",
    "PointEnv",
    "PointMassSimulator",
    "SumoSimulationError",
    "horizontal_wall_with_gaps",
    "intersection_style_class",
    "maze_gaps",
    "maze_route_class",
    "navigation_reward",
    "point_route_class",
    "register_gymnasium_envs",
    "waypoint_rollout",
]
