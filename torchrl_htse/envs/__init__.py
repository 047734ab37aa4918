"""Batched TorchRL environments of the HTSE tasks.

* :class:`PointEnv` and :class:`MazeEnv`: MuJoCo point-mass navigation, one native
  ``mujoco.rollout`` call per step for the whole batch; they differ only in their
  :class:`NavigationLayout`.
* :class:`IntersectionEnv`: the intersection driving task on SUMO (libsumo), many intersections in
  one simulation; :func:`intersection_style_class` tells its driving styles apart,
  :func:`scripted_rollout` drives it with a blind rush or a :class:`WaitDriver`, and
  :func:`plot_intersection_speeds` / :func:`plot_intersection_style` draw it (paper Fig. 3c, Fig. 5).
* :class:`LocomotionEnv`: gymnasium's MuJoCo Ant, Walker2d and HalfCheetah, batched the same way, as the
  QD field's tasks (:data:`LOCOMOTION_SPECS`: ``ant_omni``, ``walker2d_uni``, ``halfcheetah_uni``, and
  ``antmaze``, an ant in gymnasium-robotics' U-maze).
* gymnasium ids ``torchrl_htse/Point-v0`` and ``torchrl_htse/Maze-v0`` for a single copy, registered
  on import of this module.
"""

from __future__ import annotations

from ._antmaze import ANTMAZE_LAYOUT, ANTMAZE_ROUTES, antmaze_route_class
from ._gym import NavigationGymEnv, register_gymnasium_envs
from ._intersection import IntersectionEnv
from ._intersection_plots import intersection_frames, plot_intersection_speeds, plot_intersection_style
from ._intersection_scripted import WaitDriver, scripted_rollout
from ._intersection_styles import INTERSECTION_STYLES
from ._intersection_styles import style_class as intersection_style_class
from ._intersection_traffic import CrossingTraffic
from ._layout import Box, NavigationLayout, horizontal_wall_with_gaps
from ._locomotion import ANT, HALFCHEETAH, ROBOTS, WALKER2D, LocomotionSimulator, Robot, robot_model
from ._locomotion_env import (
    ANT_OMNI,
    ANTMAZE,
    HALFCHEETAH_UNI,
    LOCOMOTION_SPECS,
    WALKER2D_UNI,
    LocomotionEnv,
    LocomotionSpec,
)
from ._maze import MAZE_LAYOUT, MAZE_ROUTES, MAZE_WALLS, MazeEnv, maze_gaps, maze_route_class
from ._navigation import OBSERVATION_FIELDS, NavigationEnv
from ._point import POINT_LAYOUT, POINT_ROUTES, PointEnv, point_route_class
from ._rollout import BatchedRollout
from ._scripted import waypoint_rollout
from ._simulator import PointMassSimulator, navigation_reward
from ._sumo_session import SumoSimulationError

register_gymnasium_envs()

__all__ = [
    "ANT",
    "ANTMAZE",
    "ANTMAZE_LAYOUT",
    "ANTMAZE_ROUTES",
    "ANT_OMNI",
    "HALFCHEETAH",
    "HALFCHEETAH_UNI",
    "INTERSECTION_STYLES",
    "LOCOMOTION_SPECS",
    "MAZE_LAYOUT",
    "MAZE_ROUTES",
    "MAZE_WALLS",
    "OBSERVATION_FIELDS",
    "POINT_LAYOUT",
    "POINT_ROUTES",
    "ROBOTS",
    "WALKER2D",
    "WALKER2D_UNI",
    "BatchedRollout",
    "Box",
    "CrossingTraffic",
    "IntersectionEnv",
    "LocomotionEnv",
    "LocomotionSimulator",
    "LocomotionSpec",
    "MazeEnv",
    "NavigationEnv",
    "NavigationGymEnv",
    "NavigationLayout",
    "PointEnv",
    "PointMassSimulator",
    "Robot",
    "SumoSimulationError",
    "WaitDriver",
    "antmaze_route_class",
    "horizontal_wall_with_gaps",
    "intersection_frames",
    "intersection_style_class",
    "maze_gaps",
    "maze_route_class",
    "navigation_reward",
    "plot_intersection_speeds",
    "plot_intersection_style",
    "point_route_class",
    "register_gymnasium_envs",
    "robot_model",
    "scripted_rollout",
    "waypoint_rollout",
]
