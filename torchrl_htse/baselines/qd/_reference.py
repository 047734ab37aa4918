"""Slow, obviously correct references for QD-PPO's selection, used by the tests and the benchmark.

The Pareto order, the agent pool and the selection as first written: dominance as an ``[M, M]``
matrix, crowding one front at a time, every agent's novelty against the whole archive at every call,
one tensordict per stored agent, copied into the population one by one. The fast versions
(:func:`~torchrl_htse.baselines.qd.pareto_order`, :class:`~torchrl_htse.baselines.qd.AgentPool`,
:class:`~torchrl_htse.baselines.qd.ParetoSelection`) must return exactly what these return. Not part of the public API: they exist to be compared against.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_htse.experiment import Population

from ._archive import OutcomeArchive, _check_points
from ._pareto import _check_objectives, _fronts_by_matrix
from ._trainer import ParetoSelection, QDConfig

__all__ = [
    "ReferenceAgentPool",
    "ReferenceParetoSelection",
    "reference_crowding_distance",
    "reference_non_dominated_sort",
    "reference_pareto_order",
]


def reference_non_dominated_sort(objectives: torch.Tensor) -> torch.Tensor:
    """:func:`~torchrl_htse.baselines.qd.non_dominated_sort` from the full ``[M, M]`` dominance matrix.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd._reference import reference_non_dominated_sort
        >>> points = torch.tensor([[3.0, 1.0], [1.0, 3.0], [2.0, 2.0], [1.0, 1.0], [0.0, 0.0]])
        >>> reference_non_dominated_sort(points).tolist()
        [0, 0, 0, 1, 2]
    """
    return _fronts_by_matrix(_check_objectives(objectives))


def reference_crowding_distance(objectives: torch.Tensor, fronts: torch.Tensor) -> torch.Tensor:
    """:func:`~torchrl_htse.baselines.qd.crowding_distance`, one front and one objective at a time.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd._reference import reference_crowding_distance
        >>> points = torch.tensor([[0.0, 4.0], [1.0, 3.0], [3.0, 1.0], [4.0, 0.0]])
        >>> reference_crowding_distance(points, torch.zeros(4, dtype=torch.long)).tolist()
        [inf, 1.5, 1.5, inf]
    """
    objectives = _check_objectives(objectives).to(torch.float64)
    distance = torch.zeros(objectives.shape[0], dtype=torch.float64)
    for f in fronts.unique().tolist():
        members = (fronts == f).nonzero().flatten()
        values = objectives[members]
        for j in range(values.shape[1]):
            order = torch.sort(values[:, j], stable=True).indices
            sorted_values = values[order, j]
            span = sorted_values[-1] - sorted_values[0]
            d = torch.zeros(len(order), dtype=torch.float64)
            if len(order) > 2 and span > 0:
                d[1:-1] = (sorted_values[2:] - sorted_values[:-2]) / span
            d[0] = d[-1] = float("inf")
            distance[members[order]] += d
    return distance


def reference_pareto_order(objectives: torch.Tensor) -> torch.Tensor:
    """:func:`~torchrl_htse.baselines.qd.pareto_order` from the two references above.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd._reference import reference_pareto_order
        >>> points = torch.tensor([[1.0, 1.0], [3.0, 1.0], [2.0, 2.0], [1.0, 3.0], [0.0, 0.0]])
        >>> reference_pareto_order(points).tolist()
        [1, 3, 2, 0, 4]
    """
    fronts = reference_non_dominated_sort(objectives)
    crowding = reference_crowding_distance(objectives, fronts)
    index = torch.arange(objectives.shape[0])
    order = torch.sort(index, stable=True).indices
    order = order[torch.sort(-crowding[order], stable=True).indices]
    order = order[torch.sort(fronts[order], stable=True).indices]
    return order


class ReferenceAgentPool:
    """:class:`~torchrl_htse.baselines.qd.AgentPool` as first written: one tensordict per agent, every
    agent's novelty against the whole archive at every :meth:`objectives`, :func:`reference_pareto_order`.

    Same interface (``add``, ``get``, ``objectives``, ``select``, ``ids``, ``state_dict``), so that a
    :class:`~torchrl_htse.baselines.qd.ParetoSelection` can run on it (``selection.pool = ...``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.baselines.qd import OutcomeArchive
        >>> from torchrl_htse.baselines.qd._reference import ReferenceAgentPool
        >>> archive = OutcomeArchive(2, k=1)
        >>> archive.add(torch.tensor([[0.0, 0.0], [0.0, 1.0]]))
        >>> pool = ReferenceAgentPool()
        >>> pool.add(TensorDict(weight=torch.arange(3.0).unsqueeze(-1), batch_size=[3]),
        ...          torch.tensor([1.0, 2.0, 0.0]), torch.tensor([[0.0, 0.0], [0.0, 1.0], [5.0, 0.0]])).tolist()
        [0, 1, 2]
        >>> pool.select(2, archive).tolist()
        [1, 2]
    """

    def __init__(self, *, capacity: int | None = None) -> None:
        self.capacity = capacity
        self._params: list[TensorDictBase] = []
        self._ids = torch.zeros(0, dtype=torch.long)
        self._returns = torch.zeros(0)
        self._outcomes: torch.Tensor | None = None
        self._next_id = 0

    def __len__(self) -> int:
        return len(self._params)

    @property
    def ids(self) -> torch.Tensor:
        return self._ids.clone()

    @property
    def outcomes(self) -> torch.Tensor:
        return self._outcomes.clone()

    def add(self, params: TensorDictBase, returns: torch.Tensor, outcomes: torch.Tensor) -> torch.Tensor:
        b = params.batch_size[0]
        returns = torch.as_tensor(returns, dtype=torch.float32).detach().cpu().reshape(-1)
        dim = None if self._outcomes is None else self._outcomes.shape[1]
        outcomes = _check_points("outcomes", outcomes, dim).detach().to("cpu", torch.float32)
        stored = params.detach().to("cpu").clone()
        self._params.extend(stored[i] for i in range(b))
        new_ids = torch.arange(self._next_id, self._next_id + b)
        self._next_id += b
        self._ids = torch.cat([self._ids, new_ids])
        self._returns = torch.cat([self._returns, returns])
        self._outcomes = outcomes.clone() if self._outcomes is None else torch.cat([self._outcomes, outcomes])
        return new_ids

    def get(self, agent_id: int) -> TensorDictBase:
        where = (self._ids == int(agent_id)).nonzero().flatten()
        return self._params[int(where.item())].clone()

    def objectives(self, archive: OutcomeArchive) -> torch.Tensor:
        novelty = archive.novelty(self.outcomes)
        return torch.stack([self._returns, novelty], dim=1)

    def select(self, num: int, archive: OutcomeArchive) -> torch.Tensor:
        order = reference_pareto_order(self.objectives(archive))
        if self.capacity is not None and len(self) > self.capacity:
            self._keep(order[: max(self.capacity, num)])
            order = torch.arange(len(self))
        return self._ids[order[:num]].clone()

    def _keep(self, positions: torch.Tensor) -> None:
        self._params = [self._params[i] for i in positions.tolist()]
        self._ids = self._ids[positions]
        self._returns = self._returns[positions]
        self._outcomes = self._outcomes[positions]

    def state_dict(self) -> dict[str, Any]:
        return {
            "params": list(self._params),
            "ids": self._ids.clone(),
            "returns": self._returns.clone(),
            "outcomes": None if self._outcomes is None else self._outcomes.clone(),
            "next_id": self._next_id,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._params = [p.clone() for p in state["params"]]
        self._ids = state["ids"].clone()
        self._returns = state["returns"].clone()
        self._outcomes = None if state["outcomes"] is None else state["outcomes"].clone()
        self._next_id = int(state["next_id"])


class ReferenceParetoSelection(ParetoSelection):
    """:class:`~torchrl_htse.baselines.qd.ParetoSelection` as first written, on a :class:`ReferenceAgentPool`:
    each selected earlier agent copied into its slot on its own (``PopulationPPO.reset_agent(slot, actor=...)``).

    Examples:
        >>> from torchrl_htse.baselines.qd import QDConfig, make_qd_population
        >>> from torchrl_htse.baselines.qd._reference import ReferenceParetoSelection
        >>> from torchrl_htse.experiment import evaluate_population
        >>> cfg = QDConfig(num_agents=4, envs_per_agent=2, steps_per_iteration=8)
        >>> population = make_qd_population(cfg)
        >>> selection = ReferenceParetoSelection(cfg, population)
        >>> event = selection.select(1, evaluate_population(population.collector, cfg.task, seed=1))
        >>> sorted(event.selected), event.kept, event.mutated
        ([0, 1, 2, 3], [0, 1, 2, 3], [])
        >>> population.collector.shutdown()
    """

    def __init__(self, cfg: QDConfig, population: Population) -> None:
        super().__init__(cfg, population)
        self.pool = ReferenceAgentPool(capacity=cfg.pool_capacity)

    def _swap_in(self, replacements: list[tuple[int, int]]) -> None:
        """Copies each replacing pool agent into its slot on its own, with a fresh optimiser state."""
        for slot, agent_id in replacements:
            self.population.ppo.reset_agent(slot, actor=self.pool.get(agent_id))

    def state_dict(self) -> dict[str, Any]:
        # the pool's agents are views of the batch they were added with: clone each
        pool = self.pool.state_dict()
        return {
            "archive": self.archive.state_dict(),
            "pool": {**pool, "params": [p.clone() for p in pool["params"]]},
            "generator": self.generator.get_state(),
            "events": [e.to_dict() for e in self.events],
        }
