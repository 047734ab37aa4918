"""The tasks known by name: what ``--env`` means (registered tasks and ``gym:<id>``)."""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

from ._gym import GymTask
from ._task import Task

_REGISTRY: dict[str, Task] = {}


def register_task(task: Task, name: str | None = None, *, overwrite: bool = False) -> Task:
    """Make ``task`` known by ``name`` (default ``task.name``) to :func:`get_task` and the recipes' ``--env``.

    Raises:
        ValueError: if the name is taken (unless ``overwrite``) or starts with ``gym:`` (gymnasium ids).

    Examples:
        >>> from torchrl_htse.envs import PointEnv
        >>> from torchrl_htse.tasks import Task
        >>> task = Task.from_env(lambda shape, seed=None: PointEnv(shape, seed=seed), max_steps=200, name="doc_point")
        >>> register_task(task).name, "doc_point" in list_tasks()
        ('doc_point', True)
    """
    if not isinstance(task, Task):
        raise ValueError(f"task must be a Task, got {type(task).__name__}")
    name = task.name if name is None else name
    if not isinstance(name, str) or not name or name.startswith("gym:"):
        raise ValueError(f"name must be a non-empty string not starting with 'gym:', got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"a task named {name!r} is registered already (pass overwrite=True to replace it)")
    if task.name != name:
        task = replace(task, name=name)
    _REGISTRY[name] = task
    return task


def get_task(name: str | Task) -> Task:
    """The registered task ``name``, or a :func:`~torchrl_htse.tasks.GymTask` for ``"gym:<id>"``.

    Raises:
        ValueError: naming the registered tasks when ``name`` is none of them.

    Examples:
        >>> get_task("maze").max_steps
        400
    """
    if isinstance(name, Task):
        return name
    if isinstance(name, str) and name.startswith("gym:"):
        return GymTask(name[len("gym:") :])
    if name not in _REGISTRY:
        raise ValueError(
            f"env must be a registered task ({', '.join(list_tasks())}) or 'gym:<gymnasium id>', got {name!r}"
        )
    return _REGISTRY[name]


def list_tasks() -> list[str]:
    """The names of the registered tasks."""
    return sorted(_REGISTRY)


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
