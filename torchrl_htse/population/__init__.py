"""The population as a whole: how N agents learn together.

* :class:`PopulationPPO`: one vectorised clipped-PPO update (TorchRL's ``ClipPPOLoss`` + ``GAE``)
  for N independent agents, with per-agent advantage normalisation, gradient clipping,
  resettable optimiser state and learning statistics.
* :class:`PopulationAdam` and :func:`clip_grad_norm_per_agent`: the per-agent optimiser pieces.
* :func:`episode_returns`: per-agent mean return of the episodes in a collected batch;
  :func:`rollout_returns`: the return of each trajectory of an evaluation rollout.
* :class:`MetaController`: HTSE's initialisation from sampled z, DPP selection and mutation
  (paper Sec. III-B), with :func:`trajectory_embedding` and :func:`evaluation_states`.
"""

from __future__ import annotations

from ._meta_controller import MetaController, SelectionEvent, evaluation_states, trajectory_embedding
from ._optim import PopulationAdam, clip_grad_norm_per_agent
from ._ppo import PopulationPPO
from ._stats import episode_returns, rollout_returns

__all__ = [
    "MetaController",
    "SelectionEvent",
    "evaluation_states",
    "trajectory_embedding",
    "PopulationAdam",
    "PopulationPPO",
    "clip_grad_norm_per_agent",
    "episode_returns",
    "rollout_returns",
]
