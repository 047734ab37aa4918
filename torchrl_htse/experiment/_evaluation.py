"""Deterministic evaluation of a population, graded the same way for every algorithm and every task."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase

from torchrl_htse.metrics import population_metrics
from torchrl_htse.population import rollout_returns
from torchrl_htse.tasks import Task, episode_trajectory


@dataclass
class Evaluation:
    """One deterministic rollout of every agent and its grades."""

    returns: torch.Tensor  #: ``[N]``
    positions: torch.Tensor  #: ``[N, T, D]`` behaviour (after the episode's end: repeats of its last value)
    lengths: torch.Tensor  #: ``[N]`` valid steps
    reached_goal: torch.Tensor | None  #: ``[N]`` bool, where the task has a success test
    route_classes: (
        torch.Tensor | None
    )  #: ``[N]``, where the task has route classes (the intersection: styles)
    metrics: dict[str, float]
    rollout: TensorDictBase  #: the raw evaluation rollout ``[N, E, T]``
    task: str = ""  #: the task's name
    route_names: tuple[str, ...] = ()  #: name of each route class
    task_metrics: tuple[str, ...] = field(
        default=()
    )  #: the keys of ``metrics`` that the task's own hook gave

    def route_name_of(self, agent: int) -> str | None:
        """The name of ``agent``'s route class, or None where the task has none."""
        if self.route_classes is None:
            return None
        return self.route_names[int(self.route_classes[agent])]


def grade_rollout(rollout: TensorDictBase, task: Task) -> Evaluation:
    """Grade an evaluation rollout ``[N, E, T]`` of :meth:`PopulationCollector.evaluate` (first env per agent).

    Every task gets returns and the metrics of :func:`torchrl_htse.metrics.population_metrics` on its behaviour
    key (trajectory distances and Vendi score; coverage and QD-score where :attr:`Task.archive_metrics`, on
    the task's arena or one derived from the positions); success, route classes and the task's own
    metrics (:attr:`Task.episode_metrics`) where the task has them.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.tasks import get_task
        >>> td = TensorDict({("next", "reward"): -torch.ones(2, 1, 3, 1),
        ...     ("next", "position"): torch.tensor([[0.0, 0.5], [0.0, -0.5]]).view(2, 1, 1, 2).expand(2, 1, 3, 2),
        ...     ("next", "terminated"): torch.zeros(2, 1, 3, 1, dtype=torch.bool),
        ...     ("collector", "mask"): torch.ones(2, 1, 3, dtype=torch.bool)}, [2, 1, 3])
        >>> ev = grade_rollout(td, get_task("point"))
        >>> ev.returns.tolist(), ev.metrics["success_rate"], [ev.route_name_of(i) for i in range(2)]
        ([-3.0, -3.0], 0.0, ['did not pass', 'did not pass'])
    """
    if not isinstance(task, Task):
        raise ValueError(f"task must be a Task, got {type(task).__name__}")
    returns = rollout_returns(rollout)[:, 0]
    episode = rollout[:, 0]
    positions, lengths = episode_trajectory(episode, task.behaviour_key)
    reached = None if task.success is None else task.success(episode)
    routes = None if task.route_class is None else task.route_class(episode)
    metrics = population_metrics(
        returns=returns,
        positions=positions,
        reached_goal=reached,
        route_classes=routes,
        lengths=None if task.time_aligned else lengths,
        arena=task.arena,
        qd_offset=task.qd_offset,
        archive=task.archive_metrics,
    )
    extra = {} if task.episode_metrics is None else task.episode_metrics(episode)
    metrics.update(extra)
    return Evaluation(
        returns=returns,
        positions=positions,
        lengths=lengths,
        reached_goal=reached,
        route_classes=routes,
        metrics=metrics,
        rollout=rollout,
        task=task.name,
        route_names=task.route_names,
        task_metrics=tuple(extra),
    )


def evaluate_population(collector, task: Task, seed: int) -> Evaluation:
    """Deterministic rollout of every agent of ``collector`` (one episode each), graded by :func:`grade_rollout`."""
    return grade_rollout(collector.evaluate(seed=seed), task)
