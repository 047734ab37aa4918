"""Deterministic evaluation of a population, graded the same way for every algorithm."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import COLLISION, NEXT, POSITION, TERMINATED, TRAFFIC_POSITION
from torchrl_htse.envs import INTERSECTION_STYLES, NavigationEnv, intersection_style_class
from torchrl_htse.metrics import (
    distinct_routes,
    median_agent_return,
    population_metrics,
    signed_log,
    success_rate,
    trajectory_distance_stats,
    vendi_score,
)
from torchrl_htse.population import rollout_returns

_MASK = ("collector", "mask")

#: Metrics of :func:`torchrl_htse.metrics.population_metrics` that need a navigation arena (a grid over
#: final positions); the intersection has none, so its evaluations leave them out.
ARENA_METRICS: tuple[str, ...] = ("coverage", "qd_score", "normalized_qd_score")


@dataclass
class Evaluation:
    """One deterministic rollout of every agent and its grades."""

    returns: torch.Tensor  #: ``[N]``
    positions: torch.Tensor  #: ``[N, T, 2]`` (after the episode's end: repeats of its last position)
    lengths: torch.Tensor  #: ``[N]`` valid steps
    reached_goal: torch.Tensor  #: ``[N]`` bool (intersection: reached the goal without collision)
    route_classes: torch.Tensor  #: ``[N]`` (intersection: driving styles)
    metrics: dict[str, float]
    rollout: TensorDictBase  #: the raw evaluation rollout ``[N, E, T]``
    task: str = "navigation"  #: ``"navigation"`` (POINT, MAZE) or ``"intersection"``
    route_names: tuple[
        str, ...
    ] = ()  #: name of each route class (the env's ``routes`` or the driving styles)


def grade_rollout(rollout: TensorDictBase, env) -> Evaluation:
    """Grade an evaluation rollout ``[N, E, T]`` of :meth:`PopulationCollector.evaluate` (first env per agent).

    * POINT/MAZE (``env`` a :class:`~torchrl_htse.envs.NavigationEnv`): returns, success (goal reached),
      route classes from ``env.route_class`` and every metric of
      :func:`torchrl_htse.metrics.population_metrics`.
    * the intersection (a rollout holding the :class:`~torchrl_htse.envs.IntersectionEnv`'s outputs; ``env``
      may then be any wrapper, e.g. one running in a worker process): see :func:`grade_intersection_rollout`.

    Raises:
        ValueError: if ``env`` is not a navigation env and the rollout is not the intersection's.
    """
    if isinstance(env, NavigationEnv):
        return _grade_navigation(rollout, env)
    if (NEXT, TRAFFIC_POSITION) in rollout.keys(include_nested=True):
        return grade_intersection_rollout(rollout)
    raise ValueError(
        f"env must be a NavigationEnv, or the rollout must be the intersection env's (with "
        f"('next', {TRAFFIC_POSITION!r})); got {type(env).__name__} and keys {list(rollout.keys(True, True))[:8]}"
    )


def _valid_positions(first: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    mask = first.get(_MASK)
    lengths = mask.sum(-1)
    positions = first.get((NEXT, POSITION))
    last = positions[torch.arange(len(lengths)), lengths - 1]
    after = torch.arange(positions.shape[1])[None] >= lengths[:, None]
    positions = torch.where(after[..., None], last[:, None], positions)
    return mask, lengths, positions


def _grade_navigation(rollout: TensorDictBase, env: NavigationEnv) -> Evaluation:
    returns = rollout_returns(rollout)[:, 0]
    first = rollout[:, 0]
    mask, lengths, positions = _valid_positions(first)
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
    return Evaluation(
        returns, positions, lengths, reached, routes, metrics, rollout, "navigation", tuple(env.routes)
    )


def grade_intersection_rollout(rollout: TensorDictBase) -> Evaluation:
    """Grade an intersection evaluation rollout ``[N, E, T]`` (first env per agent): styles, success, collisions.

    * route classes are the driving styles of :func:`~torchrl_htse.envs.intersection_style_class`
      (indices into :data:`~torchrl_htse.envs.INTERSECTION_STYLES`);
    * success: the episode ended at the goal without a collision; ``collision_rate``: share of agents
      that collided;
    * ``routes`` / ``routes_successful``: distinct styles among all / successful agents, and
      ``style_<name>``: how many agents drove each style;
    * returns (mean, median, max), pairwise trajectory distances and the Vendi score over the ego's
      positions against time over the whole rollout (padded with the last position, so that when the ego
      got where counts: a rush and a wait take the same path at different times);
    * no grid coverage or QD-score (:data:`ARENA_METRICS`): they archive final positions in an arena,
      and every successful ego ends on the same goal line.

    Examples:
        >>> from torchrl_htse.envs._intersection_plots import _example_rollout
        >>> td = _example_rollout()  # [2, 60]: a rush and a wait past one crossing car, no goal yet
        >>> td["next", "reward"] = -torch.ones(2, 60, 1)
        >>> td["next", "terminated"] = torch.zeros(2, 60, 1, dtype=torch.bool)
        >>> td["collector", "mask"] = torch.ones(2, 60, dtype=torch.bool)
        >>> ev = grade_intersection_rollout(td[:, None])  # [N, E = 1, T]
        >>> [ev.route_names[c] for c in ev.route_classes.tolist()], ev.metrics["routes"], ev.metrics["collision_rate"]
        (['rush', 'wait'], 2, 0.0)
    """
    returns = rollout_returns(rollout)[:, 0]
    first = rollout[:, 0]
    mask, lengths, positions = _valid_positions(first)
    collided = (first.get((NEXT, COLLISION)).squeeze(-1) & mask).any(-1)
    reached = (first.get((NEXT, TERMINATED)).squeeze(-1) & mask).any(-1) & ~collided
    styles = intersection_style_class(first)
    median = median_agent_return(returns)
    metrics: dict[str, float] = {
        "mean_return": returns.mean().item(),
        "median_return": median.item(),
        "max_return": returns.max().item(),
        "median_return_signed_log": signed_log(median).item(),
        "success_rate": success_rate(reached),
        "collision_rate": collided.float().mean().item(),
        "routes": distinct_routes(styles),
        "routes_successful": distinct_routes(styles, mask=reached),
    }
    metrics.update({f"style_{name}": int((styles == i).sum()) for i, name in enumerate(INTERSECTION_STYLES)})
    if len(returns) >= 2:
        metrics.update(trajectory_distance_stats(positions))
        metrics["vendi_score"] = vendi_score(positions)
    return Evaluation(
        returns, positions, lengths, reached, styles, metrics, rollout, "intersection", INTERSECTION_STYLES
    )


def evaluate_population(collector, seed: int) -> Evaluation:
    """Deterministic rollout of every agent of ``collector`` (one episode each), graded by :func:`grade_rollout`."""
    rollout = collector.evaluate(seed=seed)
    return grade_rollout(rollout, collector.eval_env)
