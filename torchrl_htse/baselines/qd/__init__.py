"""QD-PPO: QD-RL's mix of quality and diversity (Cideron et al., 2020), with PPO as the learner.

Half the population optimises the task return with a shared quality critic, half a novelty reward with a
shared diversity critic; after every iteration, the N agents first on the Pareto fronts of (return, novelty)
among all agents seen so far form the next population.

* :class:`OutcomeArchive`, :func:`knn_novelty`, :func:`episode_outcomes`, :func:`rollout_outcomes`,
  :func:`outcome_novelty_reward`: outcomes (final positions) and their novelty;
* :func:`non_dominated_sort`, :func:`crowding_distance`, :func:`pareto_order`: the Pareto order;
* :class:`AgentPool`, :func:`replacement_slots`: every agent seen, and which slots receive which;
* :class:`QDConfig`, :func:`make_qd_population`, :func:`draw_halves`, :class:`ParetoSelection` (a
  :class:`~torchrl_htse.experiment.Selector`) and its :class:`ParetoSelectionEvent`; :data:`QD_SELECTION`.
"""

from __future__ import annotations

from ._agent_pool import AgentPool, replacement_slots
from ._archive import OutcomeArchive, episode_outcomes, knn_novelty, outcome_novelty_reward, rollout_outcomes
from ._pareto import crowding_distance, non_dominated_sort, pareto_order
from ._trainer import (
    DIVERSITY,
    QD_SELECTION,
    QUALITY,
    ParetoSelection,
    ParetoSelectionEvent,
    QDConfig,
    draw_halves,
    make_qd_population,
)

__all__ = [
    "DIVERSITY",
    "QD_SELECTION",
    "QUALITY",
    "AgentPool",
    "OutcomeArchive",
    "ParetoSelection",
    "ParetoSelectionEvent",
    "QDConfig",
    "crowding_distance",
    "draw_halves",
    "episode_outcomes",
    "knn_novelty",
    "make_qd_population",
    "non_dominated_sort",
    "outcome_novelty_reward",
    "pareto_order",
    "replacement_slots",
    "rollout_outcomes",
]
