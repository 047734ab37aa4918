"""QD-PPO's trainer pieces: its config, its population (quality and diversity critics) and its Pareto selection.

QD-PPO adapts QD-RL (Cideron et al., 2020, "QD-RL: Efficient mixing of quality and diversity in
reinforcement learning") to PPO: half the population optimises the task return with a shared quality
critic, half optimises a novelty reward (the mean distance of the episode's outcome, its final
position, to its k nearest neighbours in an archive of past outcomes) with a shared diversity critic;
after every iteration, the N agents first on the Pareto fronts of (return, novelty) among all agents
seen so far form the next population, whose halves are drawn afresh.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import DONE, NEXT, REWARD
from torchrl_htse._validation import check_default_device
from torchrl_htse.experiment import (
    Evaluation,
    Population,
    PopulationConfig,
    make_critics,
    make_population,
    require_positive_ints,
)
from torchrl_htse.population import SharedCritic

from ._agent_pool import AgentPool, replacement_slots
from ._archive import OutcomeArchive, outcome_novelty_reward, rollout_outcomes

#: What "selection" means for QD-PPO, written to its ``summary.json``.
QD_SELECTION = (
    "Pareto selection after every iteration: among all agents seen so far (each agent evaluated after each "
    "iteration), the N first in the Pareto order of (evaluation return, novelty of its final position against "
    "the outcome archive) form the next population; 'kept' are the slots whose just-trained agent was selected, "
    "'mutated' the slots that received an earlier agent from the pool (with a fresh optimiser state)"
)

QUALITY, DIVERSITY = 0, 1  #: the groups of QD-PPO's :class:`~torchrl_htse.population.SharedCritic`


@dataclass
class QDConfig(PopulationConfig):
    """QD-PPO on top of the population settings."""

    algorithm: ClassVar[str] = "qd"

    novelty_k: int = 10
    """k, nearest neighbours of the novelty score (novelty search: 10)"""
    archive_capacity: int | None = None
    """most outcomes kept in the archive (oldest dropped first); None keeps all"""
    pool_capacity: int | None = 500
    """most agents kept for the Pareto selection (those last in the Pareto order dropped); None keeps all"""

    def validate(self) -> None:
        super().validate()
        require_positive_ints(self, "novelty_k")
        require_positive_ints(self, "archive_capacity", "pool_capacity", allow_none=True)
        if self.pool_capacity is not None and self.pool_capacity < 2 * self.num_agents:
            raise ValueError(
                f"pool_capacity must be >= 2 * num_agents = {2 * self.num_agents} (the population and its "
                f"successors), got {self.pool_capacity}"
            )
        frames = self.num_agents * self.envs_per_agent
        if self.archive_capacity is not None and self.archive_capacity < frames:
            raise ValueError(
                f"archive_capacity must be >= num_agents * envs_per_agent = {frames} (the most episodes "
                f"that end in one step), got {self.archive_capacity}"
            )


def draw_halves(num_agents: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """A random split of ``num_agents`` slots into the quality (0) and diversity (1) halves.

    The quality half gets the extra agent when ``num_agents`` is odd.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.qd import draw_halves
        >>> groups = draw_halves(5, torch.Generator().manual_seed(0))
        >>> groups.shape, int((groups == 1).sum())
        (torch.Size([5]), 2)
    """
    if isinstance(num_agents, bool) or not isinstance(num_agents, int) or num_agents < 2:
        raise ValueError(f"num_agents must be an int >= 2, got {num_agents!r}")
    groups = torch.full((num_agents,), QUALITY, dtype=torch.long)
    groups[torch.randperm(num_agents, generator=generator)[: num_agents // 2]] = DIVERSITY
    return groups


def make_qd_population(cfg: QDConfig) -> Population:
    """N fresh PPO agents valued by two shared critics: a quality critic and a diversity critic.

    ``population.ppo.shared_critic`` is a :class:`~torchrl_htse.population.SharedCritic` of two value
    networks of :func:`~torchrl_htse.experiment.make_critics`'s architecture; its groups, a random half
    each (:func:`draw_halves`, seeded from ``cfg.seed``), are :data:`QUALITY` (0) and :data:`DIVERSITY` (1).

    Examples:
        >>> from torchrl_htse.baselines.qd import QDConfig, make_qd_population
        >>> population = make_qd_population(QDConfig(num_agents=4, envs_per_agent=2, steps_per_iteration=8))
        >>> critic = population.ppo.shared_critic
        >>> critic.num_groups, sorted(critic.groups.tolist())
        (2, [0, 0, 1, 1])
        >>> population.collector.shutdown()
    """
    check_default_device()  # before the critics' first tensor
    critics = make_critics(2, cfg.task.dims()["observation"])
    groups = draw_halves(cfg.num_agents, torch.Generator().manual_seed(cfg.seed + 6))
    critic = SharedCritic([critics.agent_module(QUALITY), critics.agent_module(DIVERSITY)], groups)
    return make_population(cfg, critic=critic)


@dataclass
class ParetoSelectionEvent:
    """One QD-PPO selection: which pool agents now fill which slots."""

    iteration: int
    selected: list[int]  #: pool ids of the next population, in Pareto order
    kept: list[int]  #: slots whose just-trained agent was selected
    mutated: list[int]  #: slots that received an earlier agent from the pool
    replacements: list[tuple[int, int]]  #: ``(slot, pool id)`` for the mutated slots
    returns: list[float]  #: evaluation return of each selected agent (Pareto order)
    novelty: list[float]  #: novelty of each selected agent's outcome (Pareto order)
    pool_size: int
    quality: list[int] = field(default_factory=list)  #: slots on the quality critic for the next iteration
    diversity: list[int] = field(default_factory=list)  #: slots on the diversity critic

    def to_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict(self)``, built field by field: the report writes every event so far after each
        selection, and ``asdict``'s deep copy of each list was most of that time.

        Examples:
            >>> from dataclasses import asdict
            >>> from torchrl_htse.baselines.qd import ParetoSelectionEvent
            >>> event = ParetoSelectionEvent(3, [5, 1], [0], [1], [(1, 5)], [2.0, 1.0], [0.5, 0.7], 6, [0], [1])
            >>> event.to_dict() == asdict(event)
            True
        """
        # the lists hold numbers and (slot, id) pairs: a copy one level down is a deep one
        return {f.name: _copy_list(getattr(self, f.name)) for f in fields(self)}

    @property
    def scalars(self) -> dict[str, float]:
        """The ``select/`` columns of ``selections.csv``."""
        return {
            "select/pool_size": float(self.pool_size),
            "select/best_return": max(self.returns),
            "select/mean_novelty": sum(self.novelty) / len(self.novelty),
        }


def _copy_list(value: Any) -> Any:
    """A copy of a list of numbers, tuples of numbers or lists of numbers (tuples are immutable: shared)."""
    if not isinstance(value, list):
        return value
    return [list(v) if isinstance(v, list) else v for v in value]


class ParetoSelection:
    """QD-PPO's novelty reward and Pareto selection over all agents seen, for a :func:`make_qd_population`.

    * :meth:`novelty_reward`, before each PPO update: the diversity half's reward becomes the novelty of
      its episodes' final positions (all agents' outcomes join the archive first, see
      :func:`~torchrl_htse.baselines.qd.outcome_novelty_reward`);
    * :meth:`select`, after it: every agent, evaluated, joins the :class:`~torchrl_htse.baselines.qd.AgentPool`;
      the N first in the Pareto order of (return, novelty) become the population (the slots whose agent
      was not selected receive the selected earlier ones, with a fresh optimiser state); the halves are
      drawn afresh.

    Args:
        cfg: the QD-PPO settings.
        population: the population of :func:`make_qd_population`.

    Raises:
        ValueError: if the population's critic is not a two-group :class:`~torchrl_htse.population.SharedCritic`.

    Examples:
        >>> from torchrl_htse.baselines.qd import ParetoSelection, QDConfig, make_qd_population
        >>> from torchrl_htse.experiment import evaluate_population
        >>> cfg = QDConfig(num_agents=4, envs_per_agent=2, steps_per_iteration=8)
        >>> population = make_qd_population(cfg)
        >>> selection = ParetoSelection(cfg, population)
        >>> event = selection.select(1, evaluate_population(population.collector, cfg.task, seed=1))
        >>> sorted(event.selected), event.kept, event.mutated  # nothing seen before: the trained agents stay
        ([0, 1, 2, 3], [0, 1, 2, 3], [])
        >>> event = selection.select(2, evaluate_population(population.collector, cfg.task, seed=1))
        >>> len(event.kept) + len(event.mutated), event.pool_size
        (4, 8)
        >>> population.collector.shutdown()
    """

    def __init__(self, cfg: QDConfig, population: Population) -> None:
        critic = population.ppo.shared_critic
        if critic is None or critic.num_groups != 2:
            raise ValueError("population: expected the two shared critics of make_qd_population")
        task = cfg.task
        outcome_dim = task.dims()["behaviour"]
        self.outcome_key = (NEXT, task.behaviour_key)
        self.population = population
        self.critic = critic
        self.num_agents = cfg.num_agents
        self.archive = OutcomeArchive(outcome_dim, k=cfg.novelty_k, capacity=cfg.archive_capacity)
        self.pool = AgentPool(capacity=cfg.pool_capacity)
        self.generator = torch.Generator().manual_seed(cfg.seed + 7)
        self.events: list[ParetoSelectionEvent] = []

    def novelty_reward(self, batch: TensorDictBase) -> dict[str, float]:
        """Gives the diversity half the novelty reward (in place); returns ``train/`` statistics of the novelty."""
        novelty = outcome_novelty_reward(batch, self.archive, position_key=self.outcome_key)
        diverse = (self.critic.groups == DIVERSITY).view(-1, *[1] * (novelty.dim() - 1))
        batch.set((NEXT, REWARD), torch.where(diverse, novelty, batch.get((NEXT, REWARD))))
        ended = batch.get((NEXT, DONE)).reshape(novelty.shape).bool()
        return {
            "train/episodes_ended": float(ended.sum()),
            "train/novelty_mean": novelty[ended].mean().item() if ended.any() else float("nan"),
            "train/archive_size": float(len(self.archive)),
        }

    def select(self, iteration: int, evaluation: Evaluation) -> ParetoSelectionEvent:
        """Adds the evaluated agents to the pool and makes the N first on its Pareto fronts the population."""
        ppo, collector = self.population.ppo, self.population.collector
        current = self.pool.add(
            ppo.actor_population.params.data,
            evaluation.returns,
            rollout_outcomes(evaluation.rollout, position_key=self.outcome_key)[:, 0],
        ).tolist()
        selected = self.pool.select(self.num_agents, self.archive).tolist()
        replacements = replacement_slots(current, selected)
        self._swap_in(replacements)
        collector.update_policy_weights_()
        self.critic.set_groups(draw_halves(self.num_agents, self.generator))
        objectives = self.pool.objectives(self.archive)
        position = {int(i): p for p, i in enumerate(self.pool.ids.tolist())}
        rows = objectives[[position[i] for i in selected]]
        mutated = [slot for slot, _ in replacements]
        event = ParetoSelectionEvent(
            iteration=iteration,
            selected=selected,
            kept=[slot for slot in range(self.num_agents) if slot not in mutated],
            mutated=mutated,
            replacements=[(int(s), int(a)) for s, a in replacements],
            returns=rows[:, 0].tolist(),
            novelty=rows[:, 1].tolist(),
            pool_size=len(self.pool),
            quality=self.critic.agents_of(QUALITY),
            diversity=self.critic.agents_of(DIVERSITY),
        )
        self.events.append(event)
        return event

    def _swap_in(self, replacements: list[tuple[int, int]]) -> None:
        """Writes the pool agents of ``replacements`` into their slots, with a fresh optimiser state each."""
        if not replacements:
            return
        slots = torch.tensor([slot for slot, _ in replacements], dtype=torch.long)
        params = self.population.ppo.actor_population.params.data  # the population's own storage
        incoming = self.pool.get_many([agent_id for _, agent_id in replacements])
        params[slots] = incoming.to(params.device)  # every parameter's rows at once, in place
        for slot in slots.tolist():
            self.population.ppo.reset_agent(slot)  # the optimiser's moments; the shared critics stay

    def state_dict(self) -> dict[str, Any]:
        return {
            "archive": self.archive.state_dict(),
            "pool": self.pool.state_dict(),  # the kept agents' parameters, stacked (a copy)
            "generator": self.generator.get_state(),
            "events": [e.to_dict() for e in self.events],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.archive.load_state_dict(state["archive"])
        self.pool.load_state_dict(state["pool"])
        self.generator.set_state(state["generator"])
        self.events = [ParetoSelectionEvent(**e) for e in state["events"]]
