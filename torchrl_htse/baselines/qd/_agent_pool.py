"""QD-PPO's pool of every agent seen so far, and the Pareto selection of the next population."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_htse._validation import check_positive_int

from ._archive import OutcomeArchive, _check_points, merge_nearest, nearest_distances
from ._pareto import pareto_order

__all__ = ["AgentPool", "replacement_slots"]


def _layout(params: TensorDictBase) -> dict:
    """Each parameter's name and per-agent shape: what two batches of agents must share to be stored together."""
    return {key: tuple(value.shape[1:]) for key, value in params.items(True, True)}


class AgentPool:
    """Every agent seen so far (its actor parameters, return and outcome), for QD-RL's Pareto selection.

    After each iteration the current agents are evaluated and added (:meth:`add`); :meth:`select`
    then ranks the whole pool on the objectives ``(return, novelty)`` with :func:`pareto_order` and
    returns the ids of the best ``num``. An agent's return is fixed when it is added; its novelty is
    recomputed at every selection, as the :func:`~torchrl_htse.baselines.qd.knn_novelty` of its outcome
    against the outcome archive as it is then (novelty falls as the archive fills the agent's
    neighbourhood). Each agent keeps the id it was given when added.

    Rather than measured afresh, the novelty is kept up to date: the pool remembers each agent's
    nearest archive distances, and a later call measures the stored agents against the outcomes added
    to the archive since (the agents added since against the whole archive), which gives the same
    values bit for bit at a fraction of the cost (a full measurement where the archive dropped rows).
    The parameters are stored as one tensor per parameter, a row per agent (rows of dropped agents
    are reused), so that :meth:`get_many` gathers the agents swapped into a population in one copy.

    Keyword Args:
        capacity: the most agents kept; when a selection finds more, the pool keeps the first
            ``capacity`` of its Pareto order (an approximation of "all agents seen": dropped agents
            were far from every front at that time). ``None`` keeps all.

    Raises:
        ValueError: for a bad argument or inputs of mismatched sizes.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.baselines.qd import AgentPool, OutcomeArchive
        >>> archive = OutcomeArchive(2, k=1)
        >>> archive.add(torch.tensor([[0.0, 0.0], [0.0, 1.0]]))
        >>> pool = AgentPool()
        >>> params = TensorDict(weight=torch.arange(3.0).unsqueeze(-1), batch_size=[3])  # 3 agents
        >>> pool.add(params, returns=torch.tensor([1.0, 2.0, 0.0]),
        ...          outcomes=torch.tensor([[0.0, 0.0], [0.0, 1.0], [5.0, 0.0]])).tolist()
        [0, 1, 2]
        >>> pool.select(2, archive).tolist()  # best return (1) and most novel (2)
        [1, 2]
        >>> pool.get(2)["weight"]
        tensor([2.])
        >>> pool.get_many([2, 0])["weight"]
        tensor([[2.],
                [0.]])
    """

    def __init__(self, *, capacity: int | None = None) -> None:
        check_positive_int("capacity", capacity, allow_none=True)
        self.capacity = capacity
        self._store: TensorDictBase | None = None  # the agents' parameters, one row each (and free rows)
        self._rows = torch.zeros(0, dtype=torch.long)  # the store row of each agent, in pool order
        self._free: list[int] = []  # store rows that hold no agent, ascending
        self._ids = torch.zeros(0, dtype=torch.long)
        self._returns = torch.zeros(0)
        self._outcomes: torch.Tensor | None = None
        self._next_id = 0
        self._forget_nearest()

    def _forget_nearest(self) -> None:
        #: the first rows' nearest archive distances ([R, min(k, archive size)], ascending), and the
        #: archive's mark and k they were measured at
        self._nearest: torch.Tensor | None = None
        self._nearest_at: tuple[tuple[object, int], int] | None = None

    def __len__(self) -> int:
        return self._rows.numel()

    @property
    def ids(self) -> torch.Tensor:
        """The ids of the stored agents, ``[M]``, in the order they were added."""
        return self._ids.clone()

    @property
    def returns(self) -> torch.Tensor:
        """The stored agents' returns, ``[M]``."""
        return self._returns.clone()

    @property
    def outcomes(self) -> torch.Tensor:
        """The stored agents' outcomes, ``[M, D]``."""
        if self._outcomes is None:
            raise ValueError("the pool is empty: add agents first")
        return self._outcomes.clone()

    def add(self, params: TensorDictBase, returns: torch.Tensor, outcomes: torch.Tensor) -> torch.Tensor:
        """Stores ``B`` agents and returns their new ids, ``[B]``.

        Args:
            params: the agents' actor parameters, a tensordict of batch size ``[B]`` (e.g.
                ``population.params.data[agents]`` or a stack of
                :meth:`~torchrl_htse.modules.PopulationModule.get_agent`); copied.
            returns: ``[B]`` finite returns (e.g. of a deterministic evaluation rollout).
            outcomes: ``[B, D]`` their outcomes (e.g. the rollout's final positions).

        Raises:
            ValueError: if the sizes do not match, or a return or outcome is not finite.
        """
        if not isinstance(params, TensorDictBase) or params.batch_dims != 1:
            raise ValueError(f"params: expected a tensordict of batch size [B], got {type(params).__name__}")
        b = params.batch_size[0]
        returns = torch.as_tensor(returns, dtype=torch.float32).detach().cpu().reshape(-1)
        if returns.numel() != b or not torch.isfinite(returns).all():
            raise ValueError(f"returns: expected {b} finite values (one per agent), got {returns.tolist()}")
        dim = None if self._outcomes is None else self._outcomes.shape[1]
        outcomes = _check_points("outcomes", outcomes, dim).detach().to("cpu", torch.float32)
        if outcomes.shape[0] != b:
            raise ValueError(f"outcomes: expected {b} rows (one per agent), got {outcomes.shape[0]}")
        self._claim_rows(params.detach().to("cpu"))
        new_ids = torch.arange(self._next_id, self._next_id + b)
        self._next_id += b
        self._ids = torch.cat([self._ids, new_ids])
        self._returns = torch.cat([self._returns, returns])
        self._outcomes = outcomes.clone() if self._outcomes is None else torch.cat([self._outcomes, outcomes])
        return new_ids

    def _claim_rows(self, params: TensorDictBase) -> torch.Tensor:
        """Writes ``params`` ``[B]`` into free store rows (growing the store if needed); returns the rows."""
        b = params.batch_size[0]
        if self._store is None:
            self._store = params[:0].clone()
        elif _layout(params) != _layout(self._store):
            raise ValueError(
                f"params: expected the parameters of the stored agents {_layout(self._store)}, got {_layout(params)}"
            )
        if len(self._free) < b:  # grow by at least the current size: amortised O(1) copies per agent
            size = self._store.batch_size[0]
            grow = max(b - len(self._free), size)
            self._store = torch.cat([self._store, params[:1].expand(grow).clone()])
            self._free.extend(range(size, size + grow))
        rows = torch.tensor(self._free[:b], dtype=torch.long)
        del self._free[:b]
        self._store[rows] = params
        self._rows = torch.cat([self._rows, rows])
        return rows

    def _position(self, agent_id: int) -> int:
        where = (self._ids == int(agent_id)).nonzero().flatten()
        if where.numel() != 1:
            raise ValueError(f"agent_id: no stored agent has id {agent_id!r}")
        return int(where.item())

    def get(self, agent_id: int) -> TensorDictBase:
        """A copy of the parameters of the agent with id ``agent_id`` (for ``PopulationModule.set_agent``).

        Raises:
            ValueError: if no stored agent has that id.
        """
        return self._store[int(self._rows[self._position(agent_id)])].clone()

    def get_many(self, agent_ids: Sequence[int]) -> TensorDictBase:
        """The parameters of the agents with ids ``agent_ids``, stacked ``[R]`` (a copy, one gather per parameter).

        Raises:
            ValueError: if no stored agent has one of the ids.
        """
        positions = [self._position(agent_id) for agent_id in agent_ids]
        return self._store[self._rows[torch.tensor(positions, dtype=torch.long)]]

    def objectives(self, archive: OutcomeArchive) -> torch.Tensor:
        """``[M, 2]``: each stored agent's return and the novelty of its outcome against ``archive``."""
        if not isinstance(archive, OutcomeArchive):
            raise ValueError(f"archive: expected an OutcomeArchive, got {type(archive).__name__}")
        if self._outcomes is None:
            raise ValueError("the pool is empty: add agents first")
        nearest = self._nearest_distances(archive)
        novelty = nearest.mean(1) if nearest.shape[1] else torch.zeros(len(self))
        return torch.stack([self._returns, novelty], dim=1)

    def _nearest_distances(self, archive: OutcomeArchive) -> torch.Tensor:
        """``[M, min(k, len(archive))]``: every stored agent's nearest archive distances, kept up to date."""
        k, mark = archive.k, archive.mark()
        new_rows = None
        if self._nearest is not None and self._nearest_at[1] == k:
            new_rows = archive.added_since(self._nearest_at[0])
        if new_rows is None:  # nothing usable remembered: every agent against the whole archive
            nearest = nearest_distances(self._outcomes, archive.outcomes, k)
        else:
            seen = self._nearest.shape[0]
            old = self._nearest
            if new_rows.shape[0]:
                old = merge_nearest(old, nearest_distances(self._outcomes[:seen], new_rows, k), k)
            nearest = torch.cat([old, nearest_distances(self._outcomes[seen:], archive.outcomes, k)])
        self._nearest, self._nearest_at = nearest, (mark, k)
        return nearest

    def select(self, num: int, archive: OutcomeArchive) -> torch.Tensor:
        """The ids of the ``num`` agents first in :func:`pareto_order` of ``(return, novelty)``, in that order.

        Raises:
            ValueError: if ``num`` is not in ``[1, len(pool)]``.
        """
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= len(self):
            raise ValueError(f"num: expected an integer in [1, {len(self)}] (the pool's size), got {num!r}")
        order = pareto_order(self.objectives(archive))
        if self.capacity is not None and len(self) > self.capacity:
            self._keep(order[: max(self.capacity, num)])
            order = torch.arange(len(self))  # _keep stored them in Pareto order
        return self._ids[order[:num]].clone()

    def _keep(self, positions: torch.Tensor) -> None:
        if self._nearest is not None and self._nearest.shape[0] == len(self):
            self._nearest = self._nearest[positions]
        else:
            self._forget_nearest()
        self._rows = self._rows[positions]
        held = torch.zeros(self._store.batch_size[0], dtype=torch.bool)
        held[self._rows] = True
        self._free = (~held).nonzero().flatten().tolist()
        self._ids = self._ids[positions]
        self._returns = self._returns[positions]
        self._outcomes = self._outcomes[positions]

    def state_dict(self) -> dict[str, Any]:
        return {
            "params": None if self._store is None else self._store[self._rows],  # a copy, in pool order
            "ids": self._ids.clone(),
            "returns": self._returns.clone(),
            "outcomes": None if self._outcomes is None else self._outcomes.clone(),
            "next_id": self._next_id,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        params = state["params"]
        if isinstance(params, list):  # a checkpoint written when agents were stored one by one
            params = torch.stack(params) if params else None
        self._store = None if params is None else params.clone()
        self._rows = torch.arange(len(state["ids"]))
        self._free = []
        self._ids = state["ids"].clone()
        self._returns = state["returns"].clone()
        self._outcomes = None if state["outcomes"] is None else state["outcomes"].clone()
        self._next_id = int(state["next_id"])
        self._forget_nearest()


def replacement_slots(current: Sequence[int], selected: Sequence[int]) -> list[tuple[int, int]]:
    """Which population slots receive which selected agents, moving as few agents as possible.

    A slot whose current agent was selected keeps it (and its optimiser state); the other slots, in
    order, receive the selected agents not already in the population, in selection order.

    Args:
        current: the pool id of the agent in each slot, ``N`` ids.
        selected: the ``N`` ids chosen by :meth:`AgentPool.select`.

    Returns:
        ``(slot, agent_id)`` pairs for the slots to overwrite (``PopulationPPO.reset_agent(slot,
        actor=pool.get(agent_id))``), in slot order.

    Raises:
        ValueError: if the two differ in length or either repeats an id.

    Examples:
        >>> from torchrl_htse.baselines.qd import replacement_slots
        >>> replacement_slots(current=[10, 11, 12, 13], selected=[12, 3, 10, 7])
        [(1, 3), (3, 7)]
    """
    current, selected = [int(c) for c in current], [int(s) for s in selected]
    if len(current) != len(selected):
        raise ValueError(f"selected: expected {len(current)} ids (one per slot), got {len(selected)}")
    if len(set(selected)) != len(selected):
        raise ValueError(f"selected: ids must be distinct, got {selected}")
    if len(set(current)) != len(current):
        raise ValueError(f"current: ids must be distinct, got {current}")
    keep = set(selected)
    incoming = [s for s in selected if s not in set(current)]
    free = [slot for slot, agent in enumerate(current) if agent not in keep]
    return list(zip(free, incoming))
