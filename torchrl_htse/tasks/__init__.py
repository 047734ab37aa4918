"""Tasks: everything the library knows about one task, in one :class:`Task` object.

A task is an input of the machinery, never a branch in it: recipes, evaluation, metrics, figures and
selection ask the :class:`Task` how to build its environment for an ``(N, E)`` batch, how long an episode
is, which entry trajectories are compared on, and, where it has them, its success test, route classes,
arena and figures.

* :class:`Task` and :meth:`Task.from_env` for any TorchRL ``EnvBase`` factory;
* :func:`GymTask` for any gymnasium id (dict observations flattened, a position entry chosen, success
  read from ``info``); :func:`serial_batch`, the ``(N, E)`` batch of any single-env factory;
* :data:`POINT`, :data:`MAZE`, :data:`INTERSECTION`: the library's own tasks, registered by name;
* :func:`register_task`, :func:`get_task`, :func:`list_tasks`; :func:`resolve_task`, what ``--env`` means.
"""

from __future__ import annotations

import json
from typing import Any

from ._builtin import INTERSECTION, INTERSECTION_SETTINGS, MAZE, POINT, navigation_task
from ._gym import GymTask, InfoFlagReader, make_gym_env, serial_batch
from ._task import (
    ALGORITHMS,
    Task,
    episode_trajectory,
    get_task,
    list_tasks,
    register_task,
    success_from_key,
)


def resolve_task(
    env: str | Task,
    *,
    position_key: str | None = None,
    success_key: str | None = None,
    max_steps: int | None = None,
    gym_kwargs: str | dict[str, Any] | None = None,
) -> Task:
    """The task ``env`` names: a registered task, or ``"gym:<id>"`` with the gymnasium options.

    ``position_key``, ``success_key``, ``max_steps`` and ``gym_kwargs`` (a dict or a JSON object) are the
    recipes' ``--position-key``, ``--success-key``, ``--max-steps`` and ``--gym-kwargs``; they apply to
    ``gym:`` ids only.

    Raises:
        ValueError: naming the argument, for an unknown task, options given to a registered task, or
            ``gym_kwargs`` that is not a JSON object.

    Examples:
        >>> resolve_task("point").name
        'point'
        >>> resolve_task("gym:Pendulum-v1", position_key="observation", max_steps=50).max_steps
        50
        >>> resolve_task("point", max_steps=10)
        Traceback (most recent call last):
        ...
        ValueError: max_steps applies to gym:<id> tasks only; 'point' is a registered task, got 10
    """
    if isinstance(gym_kwargs, str):
        try:
            gym_kwargs = json.loads(gym_kwargs)
        except json.JSONDecodeError as error:
            raise ValueError(f"gym_kwargs must be a JSON object, got {gym_kwargs!r} ({error})") from None
        if not isinstance(gym_kwargs, dict):
            raise ValueError(f"gym_kwargs must be a JSON object, got {type(gym_kwargs).__name__}")
    options = {
        "position_key": position_key,
        "success_key": success_key,
        "max_steps": max_steps,
        "gym_kwargs": gym_kwargs,
    }
    if isinstance(env, str) and env.startswith("gym:"):
        given = {k: v for k, v in options.items() if v is not None}
        if "position_key" not in given:
            raise ValueError(
                f"position_key: a gym:<id> task needs the observation entry its behaviour is compared on "
                f"(e.g. --position-key achieved_goal), got None for {env!r}"
            )
        return GymTask(env[len("gym:") :], **given)
    for name, value in options.items():
        if value is not None:
            raise ValueError(
                f"{name} applies to gym:<id> tasks only; {env!r} is a registered task, got {value!r}"
            )
    return get_task(env)


__all__ = [
    "ALGORITHMS",
    "INTERSECTION",
    "INTERSECTION_SETTINGS",
    "MAZE",
    "POINT",
    "GymTask",
    "InfoFlagReader",
    "Task",
    "episode_trajectory",
    "get_task",
    "list_tasks",
    "make_gym_env",
    "navigation_task",
    "register_task",
    "resolve_task",
    "serial_batch",
    "success_from_key",
]
