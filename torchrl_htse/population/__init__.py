"""The population as a whole: how N agents learn together.

* :class:`PopulationPPO`: one vectorised clipped-PPO update (TorchRL's ``ClipPPOLoss`` + ``GAE``)
  for N independent agents, with per-agent advantage normalisation, gradient clipping,
  resettable optimiser state and learning statistics.
* :class:`PopulationAdam` and :func:`clip_grad_norm_per_agent`: the per-agent optimiser pieces.
* :func:`episode_returns`: per-agent mean return of the episodes in a collected batch;
  :func:`rollout_returns`: the return of each trajectory of an evaluation rollout.
* :class:`MetaController`: HTSE's initialisation from sampled z, DPP selection and mutation
  (paper Sec. III-B), with :func:`trajectory_embedding` and :func:`evaluation_states`.
* Baselines. DvD-PPO: :class:`DvDBandit` (adaptive weight of
  :class:`~torchrl_htse.objectives.DvDLoss`, given to :class:`PopulationPPO` as ``extra_loss``).
  QD-PPO: :class:`SharedCritic` (critics shared by groups of agents), :class:`OutcomeArchive`,
  :func:`knn_novelty`, :func:`episode_outcomes`, :func:`rollout_outcomes`,
  :func:`outcome_novelty_reward`, and Pareto
  selection over all agents seen (:class:`AgentPool`, :func:`replacement_slots`,
  :func:`non_dominated_sort`, :func:`crowding_distance`, :func:`pareto_order`).
"""

from __future__ import annotations

from ._agent_pool import AgentPool, replacement_slots
from ._dvd_bandit import DvDBandit
from ._meta_controller import MetaController, SelectionEvent, evaluation_states, trajectory_embedding
from ._optim import PopulationAdam, clip_grad_norm_per_agent
from ._outcome_archive import (
    OutcomeArchive,
    episode_outcomes,
    knn_novelty,
    outcome_novelty_reward,
    rollout_outcomes,
)
from ._pareto import crowding_distance, non_dominated_sort, pareto_order
from ._ppo import PopulationPPO
from ._shared_critic import SharedCritic
from ._stats import episode_returns, rollout_returns

__all__ = [
    "AgentPool",
    "DvDBandit",
    "MetaController",
    "OutcomeArchive",
    "PopulationAdam",
    "PopulationPPO",
    "SelectionEvent",
    "SharedCritic",
    "clip_grad_norm_per_agent",
    "crowding_distance",
    "episode_outcomes",
    "episode_returns",
    "evaluation_states",
    "knn_novelty",
    "non_dominated_sort",
    "outcome_novelty_reward",
    "pareto_order",
    "replacement_slots",
    "rollout_outcomes",
    "rollout_returns",
    "trajectory_embedding",
]
