"""The QD field's locomotion tasks: ant_omni, walker2d_uni, halfcheetah_uni and antmaze.

Definitions follow QDax's (``qdax.environments``) so that descriptors, rewards and QD-score offsets mean
the same thing: the descriptor is the last value of the ``position`` entry (the torso's final x and y, or
the share of steps each foot touched the ground), in QDax's descriptor box; the QD-score adds QDax's
``reward_offset`` per step to every return (here ``qd_offset = -reward_offset * max_steps``, which the
QD-score subtracts). The physics is gymnasium's v5 models, batched (:class:`~torchrl_htse.envs.LocomotionEnv`).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_htse.envs import (
    ANT_OMNI,
    ANTMAZE,
    ANTMAZE_LAYOUT,
    ANTMAZE_ROUTES,
    HALFCHEETAH_UNI,
    WALKER2D_UNI,
    LocomotionEnv,
    LocomotionSpec,
    antmaze_route_class,
)
from torchrl_htse.plotting import draw_layout

from ._registry import register_task
from ._task import Task, episode_trajectory

#: QDax's ``reward_offset`` of each task (per step; "experimentally determined ... to have only positive
#: rewards"), and its descriptor box ``(x_min, x_max, y_min, y_max)``.
QDAX_REWARD_OFFSET: dict[str, float] = {"ant_omni": 3.0, "walker2d_uni": 1.413, "halfcheetah_uni": 9.231}
QDAX_DESCRIPTOR_BOX: dict[str, tuple[float, float, float, float]] = {
    "ant_omni": (-30.0, 30.0, -30.0, 30.0),
    "walker2d_uni": (0.0, 1.0, 0.0, 1.0),
    "halfcheetah_uni": (0.0, 1.0, 0.0, 1.0),
}
#: An agent whose final position is closer than this (metres) to the origin is ``near start`` on ant_omni.
OMNI_NEAR_START = 1.0
#: The directions of ant_omni's route classes, counter-clockwise from +x, each a 45-degree sector.
OMNI_DIRECTIONS: tuple[str, ...] = (
    "east",
    "north-east",
    "north",
    "north-west",
    "west",
    "south-west",
    "south",
    "south-east",
)
#: Route classes of ant_omni: where the torso ended, seen from the start (:func:`omni_route_class`).
OMNI_ROUTES: tuple[str, ...] = ("near start", *OMNI_DIRECTIONS)
#: The three levels of a foot's contact share in the gait classes of the ``_uni`` tasks.
CONTACT_LEVELS: tuple[str, ...] = ("rarely", "half the time", "mostly")

#: The population budget of the locomotion tasks, every method's default: 8 copies per agent, half-episode
#: iterations (125 of 250 steps), 600 iterations, evaluated and checkpointed every 25.
LOCOMOTION_BUDGET: dict[str, Any] = {
    "envs_per_agent": 8,
    "steps_per_iteration": 125,
    "iterations": 600,
    "eval_interval": 25,
    "checkpoint_interval": 25,
}


def omni_route_class(positions: torch.Tensor) -> torch.Tensor:
    """Where each trajectory ``[..., T, 2]`` ended, seen from the origin: 0 near the start (within
    :data:`OMNI_NEAR_START`), else 1 + its 45-degree sector counter-clockwise from +x (:data:`OMNI_ROUTES`).

    Examples:
        >>> [OMNI_ROUTES[i] for i in omni_route_class(torch.tensor([[[0.0, 0.0], [3.0, 0.1]], [[0.0, 0.0], [0.2, 0.3]],
        ...                                                          [[0.0, 0.0], [-2.0, -2.0]]])).tolist()]
        ['east', 'near start', 'south-west']
    """
    final = positions[..., -1, :]
    angle = torch.atan2(final[..., 1], final[..., 0])
    sector = torch.round(angle / (math.pi / 4)).long() % len(OMNI_DIRECTIONS)
    near = torch.linalg.vector_norm(final, dim=-1) < OMNI_NEAR_START
    return torch.where(near, 0, 1 + sector)


def gait_routes(feet: tuple[str, str]) -> tuple[str, ...]:
    """Names of the nine gait classes of two feet: each foot's contact share in thirds (:data:`CONTACT_LEVELS`).

    Examples:
        >>> gait_routes(("right", "left"))[:2]
        ('right rarely, left rarely', 'right rarely, left half the time')
    """
    return tuple(f"{feet[0]} {a}, {feet[1]} {b}" for a in CONTACT_LEVELS for b in CONTACT_LEVELS)


def gait_route_class(shares: torch.Tensor) -> torch.Tensor:
    """The gait class of trajectories of contact shares ``[..., T, 2]``: ``3 * level(first) + level(second)``
    of their final shares, a level being the third of ``[0, 1]`` the share lies in (see :func:`gait_routes`).

    Examples:
        >>> gait_route_class(torch.tensor([[[0.0, 0.0], [0.1, 0.9]], [[0.0, 0.0], [0.5, 0.5]]])).tolist()
        [2, 4]
    """
    level = torch.clamp((shares[..., -1, :2] * len(CONTACT_LEVELS)).long(), 0, len(CONTACT_LEVELS) - 1)
    return level[..., 0] * len(CONTACT_LEVELS) + level[..., 1]


def _make_locomotion_env(spec: LocomotionSpec, batch_shape, seed: int | None = None) -> LocomotionEnv:
    return LocomotionEnv(spec, batch_shape, seed=seed)


def _route_class(classify, episode: TensorDictBase) -> torch.Tensor:
    return classify(episode_trajectory(episode)[0])


def antmaze_success(episode: TensorDictBase) -> torch.Tensor:
    """The torso came within the goal radius of ANTMAZE's goal at a valid step of the episode."""
    positions, _ = episode_trajectory(episode)
    goal = torch.tensor(ANTMAZE_LAYOUT.goal, dtype=positions.dtype)
    return (torch.linalg.vector_norm(positions - goal, dim=-1) < ANTMAZE_LAYOUT.goal_radius).any(-1)


def worst_distance_return(layout) -> float:
    """A lower bound on the return of minus the distance to the goal: the farthest arena corner for every step.

    Examples:
        >>> round(worst_distance_return(ANTMAZE_LAYOUT), 1)  # 700 steps at the corner (6, 6), 14.1 m from the goal
        -9899.5
    """
    x0, x1, y0, y1 = layout.arena
    gx, gy = layout.goal
    far = max(math.hypot(cx - gx, cy - gy) for cx in (x0, x1) for cy in (y0, y1))
    return -far * layout.max_steps


def qd_locomotion_task(
    spec: LocomotionSpec, route_class, route_names: tuple[str, ...], description: str
) -> Task:
    """A QDax locomotion task: QDax's descriptor box as the archive's arena and its reward offset in the QD-score.

    Examples:
        >>> task = qd_locomotion_task(WALKER2D_UNI, gait_route_class, gait_routes(("right", "left")), "")
        >>> task.arena, task.qd_offset, task.success is None
        ((0.0, 1.0, 0.0, 1.0), -353.25, True)
    """
    return Task(
        name=spec.name,
        make_env=partial(_make_locomotion_env, spec),
        max_steps=spec.max_steps,
        route_class=partial(_route_class, route_class),
        route_names=route_names,
        arena=QDAX_DESCRIPTOR_BOX[spec.name],
        qd_offset=-QDAX_REWARD_OFFSET[spec.name] * spec.max_steps,
        time_aligned=spec.behaviour == "feet",  # contact shares are compared step by step, not along a path
        defaults={"population": dict(LOCOMOTION_BUDGET)},
        description=description,
    )


ANT_OMNI_TASK = qd_locomotion_task(
    ANT_OMNI,
    omni_route_class,
    OMNI_ROUTES,
    "Ant on an open floor; descriptor its final (x, y), reward survival minus control cost (QDax ant_omni, 250 steps)",
)
WALKER2D_UNI_TASK = qd_locomotion_task(
    WALKER2D_UNI,
    gait_route_class,
    gait_routes(("right foot", "left foot")),
    "Walker2d runs forward; descriptor the share of steps each foot touches the ground (QDax walker2d_uni, 250 steps)",
)
HALFCHEETAH_UNI_TASK = qd_locomotion_task(
    HALFCHEETAH_UNI,
    gait_route_class,
    gait_routes(("back foot", "front foot")),
    "HalfCheetah runs forward; descriptor the share of steps each foot touches the ground (QDax halfcheetah_uni, 250 steps)",
)
ANTMAZE_TASK = Task(
    name=ANTMAZE.name,
    make_env=partial(_make_locomotion_env, ANTMAZE),
    max_steps=ANTMAZE.max_steps,
    success=antmaze_success,
    route_class=partial(_route_class, antmaze_route_class),
    route_names=ANTMAZE_ROUTES,
    arena=ANTMAZE_LAYOUT.arena,
    qd_offset=worst_distance_return(ANTMAZE_LAYOUT),
    draw=partial(draw_layout, layout=ANTMAZE_LAYOUT),
    defaults={
        "population": {**LOCOMOTION_BUDGET, "steps_per_iteration": 175}
    },  # quarter episodes of 700 steps
    description="Ant in gymnasium-robotics' U-maze, fixed start and goal behind a wall, minus the distance as reward (700 steps)",
)

#: The locomotion tasks, registered by name.
LOCOMOTION_TASKS: dict[str, Task] = {
    task.name: task for task in (ANT_OMNI_TASK, WALKER2D_UNI_TASK, HALFCHEETAH_UNI_TASK, ANTMAZE_TASK)
}

for _task in LOCOMOTION_TASKS.values():
    register_task(_task)
