"""The selector protocol that HTSE's meta controller and QD-PPO's Pareto selection both follow."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class SelectionRecord(Protocol):
    """What one selection leaves in the run directory (``selections.json`` and ``selections.csv``).

    A record may also have ``restored`` (slots that received an agent kept at an earlier selection, as
    HTSE's elitist selection gives back) and ``recall`` (True for a final recall); the run's timeline reads
    them where they exist (:mod:`torchrl_htse.experiment._timeline`).
    """

    iteration: int
    kept: list[int]  #: slots whose agent stays
    mutated: list[int]  #: slots that receive a new agent

    def to_dict(self) -> dict[str, Any]: ...

    @property
    def scalars(self) -> dict[str, float]:
        """The ``select/`` columns of ``selections.csv`` this kind of selection adds."""
        ...


@runtime_checkable
class Selector(Protocol):
    """Keeps some agents of a population and replaces the others, from an evaluation of all of them.

    ``select(iteration, evaluation) -> SelectionRecord`` acts on the population in place (weights,
    critics, optimiser state) and records the event in ``events``; ``state_dict`` / ``load_state_dict``
    checkpoint it. :class:`~torchrl_htse.htse.MetaController` (DPP over return and trajectory embedding)
    and :class:`~torchrl_htse.baselines.qd.ParetoSelection` (Pareto fronts over all agents seen) are two.
    """

    events: list

    def select(self, iteration: int, evaluation: Any) -> SelectionRecord: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
