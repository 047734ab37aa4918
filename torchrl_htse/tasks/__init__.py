"""Tasks: everything the library knows about one task, in one :class:`Task` object.

A task is an input of the machinery, never a branch in it: recipes, evaluation, metrics, figures and
selection ask the :class:`Task` how to build its environment for an ``(N, E)`` batch, how long an episode
is, which entry trajectories are compared on, and, where it has them, its success test, route classes,
arena and figures.

* :class:`Task` and :meth:`Task.from_env` for any TorchRL ``EnvBase`` factory;
* :func:`GymTask` for any gymnasium id (dict observations flattened, a position entry chosen, success
  read from ``info``); :func:`serial_batch`, the ``(N, E)`` batch of any single-env factory;
* :data:`POINT`, :data:`MAZE`, :data:`INTERSECTION`: the library's own tasks, registered by name;
* :data:`ANT_OMNI_TASK`, :data:`WALKER2D_UNI_TASK`, :data:`HALFCHEETAH_UNI_TASK`, :data:`ANTMAZE_TASK`: the QD
  field's locomotion tasks as QDax defines them (``--env ant_omni`` ...), registered by name;
* :func:`register_task`, :func:`get_task`, :func:`list_tasks`; :func:`resolve_task`, what ``--env`` means.
"""

from __future__ import annotations

from ._builtin import INTERSECTION, INTERSECTION_SETTINGS, MAZE, POINT, navigation_task
from ._gym import GymTask, InfoFlagReader, make_gym_env, serial_batch
from ._locomotion import (
    ANT_OMNI_TASK,
    ANTMAZE_TASK,
    HALFCHEETAH_UNI_TASK,
    LOCOMOTION_TASKS,
    WALKER2D_UNI_TASK,
    qd_locomotion_task,
)
from ._registry import get_task, list_tasks, register_task, resolve_task
from ._task import ALGORITHMS, Task, episode_trajectory, success_from_key

__all__ = [
    "ALGORITHMS",
    "ANTMAZE_TASK",
    "ANT_OMNI_TASK",
    "HALFCHEETAH_UNI_TASK",
    "INTERSECTION",
    "INTERSECTION_SETTINGS",
    "LOCOMOTION_TASKS",
    "MAZE",
    "POINT",
    "WALKER2D_UNI_TASK",
    "GymTask",
    "InfoFlagReader",
    "Task",
    "episode_trajectory",
    "get_task",
    "list_tasks",
    "make_gym_env",
    "navigation_task",
    "qd_locomotion_task",
    "register_task",
    "resolve_task",
    "serial_batch",
    "success_from_key",
]
