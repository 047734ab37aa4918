"""The library's own tasks: POINT and MAZE (MuJoCo point mass) and the intersection (SUMO)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import COLLISION, MASK, NEXT, TERMINATED
from torchrl_htse.envs import (
    INTERSECTION_STYLES,
    MAZE_LAYOUT,
    MAZE_ROUTES,
    POINT_LAYOUT,
    POINT_ROUTES,
    IntersectionEnv,
    MazeEnv,
    NavigationEnv,
    PointEnv,
    intersection_frames,
    intersection_style_class,
    maze_route_class,
    plot_intersection_speeds,
    plot_intersection_style,
    point_route_class,
)
from torchrl_htse.envs._layout import NavigationLayout
from torchrl_htse.metrics import worst_return
from torchrl_htse.plotting import draw_layout, save_figure
from torchrl_htse.video import mujoco_navigation_frames

from ._registry import register_task
from ._task import Task, episode_trajectory, success_from_key

#: How the intersection runs: env steps of 0.3 s (3 SUMO steps of 0.1 s, each checked for collisions), so
#: that the embedding model's T = 30 steps cover the approach and the crossing, and episodes of at most 80
#: steps (24 s: time to wait for the last crossing car and still reach the goal).
INTERSECTION_SETTINGS: dict[str, int | float] = {"step_length": 0.1, "frame_skip": 3, "max_steps": 80}

#: The population budget on POINT, every method's default (the comparisons run every method at it):
#: half-episode iterations, 700 of them, evaluated and checkpointed every 25.
POINT_BUDGET: dict[str, Any] = {
    "steps_per_iteration": 100,
    "iterations": 700,
    "eval_interval": 25,
    "checkpoint_interval": 25,
}

#: HTSE's defaults on POINT: POINT's budget, GAE lambda 1 (half the agents get a fresh, untrained critic at
#: every selection, and lambda 1 keeps their advantages off it), and one interval without selection at the
#: end, so the final population is trained, not half fresh: benchmarks/results/htse_point_default/
POINT_HTSE_DEFAULTS: dict[str, Any] = {
    "selection_interval": 50,
    **POINT_BUDGET,
    "final_iterations": None,
    "gae_lambda": 1.0,
    "exploration_scale": 1.0,
}


def _make_navigation_env(
    env_class: type[NavigationEnv], batch_shape, seed: int | None = None
) -> NavigationEnv:
    return env_class(batch_shape, seed=seed)


def _route_class(classify: Callable[[torch.Tensor], torch.Tensor], episode: TensorDictBase) -> torch.Tensor:
    return classify(episode_trajectory(episode)[0])


def _render_navigation(
    layout: NavigationLayout, episode: TensorDictBase, steps: Sequence[int], size: int
) -> Any:
    positions, lengths = episode_trajectory(episode)
    return mujoco_navigation_frames(layout, positions, lengths, steps, size=size)


def navigation_task(
    name: str,
    env_class: type[NavigationEnv],
    layout: NavigationLayout,
    route_class: Callable[[torch.Tensor], torch.Tensor],
    route_names: tuple[str, ...],
    **fields: Any,
) -> Task:
    """A point-mass navigation task: success is the goal reached, route classes from the positions, the layout drawn.

    Examples:
        >>> from torchrl_htse.envs import POINT_LAYOUT, POINT_ROUTES, PointEnv, point_route_class
        >>> task = navigation_task("my_point", PointEnv, POINT_LAYOUT, point_route_class, POINT_ROUTES)
        >>> task.max_steps, task.arena == POINT_LAYOUT.arena, task.route_names[1:]
        (200, True, ('above', 'below'))
    """
    return Task(
        name=name,
        make_env=partial(_make_navigation_env, env_class),
        max_steps=layout.max_steps,
        success=success_from_key(TERMINATED),
        route_class=partial(_route_class, route_class),
        route_names=route_names,
        arena=layout.arena,
        qd_offset=worst_return(layout),
        draw=partial(draw_layout, layout=layout),
        render=partial(_render_navigation, layout),
        **fields,
    )


POINT = navigation_task(
    "point",
    PointEnv,
    POINT_LAYOUT,
    point_route_class,
    POINT_ROUTES,
    defaults={
        "population": POINT_BUDGET,
        # the hold on kept agents (benchmarks/results/tuning_hold_point/) and selections that mutate no agent at
        # the goal (benchmarks/results/tuning_keep_point/), picked on the tuning seeds
        "htse": {**POINT_HTSE_DEFAULTS, "hold_coef": 10.0, "keep_successful": True},
        # picked by equal tuning: benchmarks/results/tuning_point/
        "dvd": {"gae_lambda": 1.0},
        "qd": {"gae_lambda": 1.0},
    },
    description="a point mass goes round a wall to a goal, above or below (200 steps)",
)

MAZE = navigation_task(
    "maze",
    MazeEnv,
    MAZE_LAYOUT,
    maze_route_class,
    MAZE_ROUTES,
    defaults={
        # every method: a ceiling on the action scale, so that the sampled rollouts PPO learns from still
        # follow the policy's route: benchmarks/results/htse_maze_experiments/
        "population": {"max_action_scale": 1.5, **POINT_BUDGET, "iterations": 1200},
        "htse": {
            **POINT_HTSE_DEFAULTS,
            "selection_interval": 100,  # paper: M = 100 on MAZE
            "iterations": 1200,
            "gae_lambda": 1.0,  # picked by equal tuning: benchmarks/results/tuning_maze/
            "final_iterations": 0,  # selections up to the end, as in MAZE's comparison
            "elitist": True,  # a found route that training loses comes back at the next selection
            # ... and after the last iteration, which no selection follows
            "final_recall": True,
            # the hold on agents at the goal only, picked on the tuning seeds: benchmarks/results/tuning_hold_maze/
            "hold_coef": 10.0,
            "hold_kept": False,
            # selections that mutate no agent at the goal: benchmarks/results/tuning_keep_maze/
            "keep_successful": True,
        },
        # picked by equal tuning (benchmarks/results/tuning_maze/); QD-PPO's 0.95 is PPO's default, written
        # out so that the recipe keeps running the pick
        "dvd": {"gae_lambda": 1.0},
        "qd": {"gae_lambda": 0.95},
    },
    description="a point mass passes three walls, each with several gaps, to a goal (400 steps)",
)


def _make_intersection_env(batch_shape, seed: int | None = None) -> IntersectionEnv:
    return IntersectionEnv(batch_shape, seed=seed, **INTERSECTION_SETTINGS)


def _collided(episode: TensorDictBase) -> torch.Tensor:
    return (episode.get((NEXT, COLLISION)).squeeze(-1) & episode.get(MASK)).any(-1)


def intersection_success(episode: TensorDictBase) -> torch.Tensor:
    """The ego reached the goal without a collision."""
    return success_from_key(TERMINATED)(episode) & ~_collided(episode)


def intersection_metrics(episode: TensorDictBase) -> dict[str, float]:
    """``collision_rate`` (share of agents that collided) and ``style_<name>`` (agents driving each style)."""
    styles = intersection_style_class(episode)
    metrics = {"collision_rate": _collided(episode).float().mean().item()}
    metrics.update({f"style_{name}": int((styles == i).sum()) for i, name in enumerate(INTERSECTION_STYLES)})
    return metrics


def intersection_figures(final: Any, snapshots: dict, figure_path: Callable[[str], Any]) -> None:
    """``speeds.png``: speed against time of the best 5 agents (paper Fig. 3c); ``style_<name>.png``: the best
    agent of each driving style found (Fig. 5)."""
    dt = INTERSECTION_SETTINGS["step_length"] * INTERSECTION_SETTINGS["frame_skip"]
    first = final.rollout[:, 0]
    best = final.returns.argsort(descending=True)[:5].tolist()
    labels = [
        f"agent {i}: {final.route_names[final.route_classes[i]]} ({final.returns[i]:.0f})" for i in best
    ]
    save_figure(
        plot_intersection_speeds(first[torch.tensor(best)], dt=dt, labels=labels, title="best agents"),
        figure_path("speeds.png"),
    )
    for style in final.route_classes.unique().tolist():
        agents = (final.route_classes == style).nonzero().squeeze(-1)
        agent = int(agents[final.returns[agents].argmax()])
        name = final.route_names[style]
        save_figure(
            plot_intersection_style(
                first[agent], dt=dt, title=f"{name}: agent {agent}, return {final.returns[agent]:.0f}"
            ),
            figure_path(f"style_{name}.png"),
        )


INTERSECTION = Task(
    name="intersection",
    make_env=_make_intersection_env,
    max_steps=int(INTERSECTION_SETTINGS["max_steps"]),
    one_simulation_per_process=True,
    success=intersection_success,
    route_class=intersection_style_class,
    route_names=INTERSECTION_STYLES,
    archive_metrics=False,  # every successful ego ends on the same goal line: a grid of final positions says nothing
    time_aligned=True,  # a rush and a wait take the same path at different times
    figures=intersection_figures,
    render=partial(
        intersection_frames, dt=INTERSECTION_SETTINGS["step_length"] * INTERSECTION_SETTINGS["frame_skip"]
    ),
    episode_metrics=intersection_metrics,
    defaults={
        "population": {"steps_per_iteration": 160},  # two 80-step episodes
        "htse": {
            "window": 30,  # paper: T = 30 on HIWAY (9 s here)
            "selection_interval": 50,
            "data_frames": 160_000,
            "iterations": 300,
            "eval_interval": 10,
            "checkpoint_interval": 10,
            "exploration_scale": 0.3,
            "gae_lambda": 0.95,
            "final_iterations": 0,
            # the hold on agents at the goal only, picked on the tuning seeds: a waiting agent stays a waiting
            # agent (benchmarks/results/tuning_hold_intersection/)
            "hold_coef": 10.0,
            "hold_kept": False,
        },
        # picked by equal tuning (benchmarks/results/tuning_intersection/); QD-PPO's 0.95 is PPO's default,
        # written out so that the recipe keeps running the pick
        "dvd": {"gae_lambda": 1.0},
        "qd": {"gae_lambda": 0.95},
    },
    description="an ego car crosses an intersection with crossing traffic on SUMO (80 steps of 0.3 s)",
)

for _task in (POINT, MAZE, INTERSECTION):
    register_task(_task)
