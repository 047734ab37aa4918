"""Deterministic evaluation of a population, graded the same way for every algorithm."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import NEXT, POSITION, TERMINATED
from torchrl_htse.envs import NavigationEnv
from torchrl_htse.metrics import population_metrics
from torchrl_htse.population import rollout_returns

_MASK = ("collector", "mask")


@dataclass
class Evaluation:
    """One deterministic rollout of every agent and its grades."""

    returns: torch.Tensor  #: ``[N]``
    positions: torch.Tensor  #: ``[N, T, 2]`` (after the episode's end: repeats of its last position)
    lengths: torch.Tensor  #: ``[N]`` valid steps
    reached_goal: torch.Tensor  #: ``[N]`` bool
    route_classes: torch.Tensor  #: ``[N]``
    metrics: dict[str, float]
    rollout: TensorDictBase  #: the raw evaluation rollout ``[N, E, T]``


def grade_rollout(rollout: TensorDictBase, env: NavigationEnv) -> Evaluation:
    """Grade an evaluation rollout ``[N, E, T]`` of :meth:`PopulationCollector.evaluate` (first env per agent).

    Returns, success, route classes and every metric of :func:`torchrl_htse.metrics.population_metrics`.
    """
    returns = rollout_returns(rollout)[:, 0]
    first = rollout[:, 0]
    mask = first.get(_MASK)
    lengths = mask.sum(-1)
    positions = first.get((NEXT, POSITION))
    last = positions[torch.arange(len(lengths)), lengths - 1]
    after = torch.arange(positions.shape[1])[None] >= lengths[:, None]
    positions = torch.where(after[..., None], last[:, None], positions)
    reached = (first.get((NEXT, TERMINATED)).squeeze(-1) & mask).any(-1)
    routes = env.route_class(positions)
    metrics = population_metrics(
        returns=returns,
        positions=positions,
        reached_goal=reached,
        route_classes=routes,
        layout=env.layout,
        lengths=lengths,
    )
    return Evaluation(returns, positions, lengths, reached, routes, metrics, rollout)


def evaluate_population(collector, seed: int) -> Evaluation:
    """Deterministic rollout of every agent of ``collector`` (one episode each), graded by :func:`grade_rollout`."""
    rollout = collector.evaluate(seed=seed)
    return grade_rollout(rollout, collector.eval_env)
