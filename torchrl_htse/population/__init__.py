"""What every population algorithm here shares: how N agents learn together.

* :class:`PopulationPPO`: one vectorised clipped-PPO update (TorchRL's ``ClipPPOLoss`` + ``GAE``)
  for N independent agents, with per-agent advantage normalisation, gradient clipping,
  resettable optimiser state and learning statistics.
* :data:`PPO_DEFAULTS`: the one place PPO's defaults are set (the recipes' config takes them too).
* :class:`PopulationAdam` and :func:`clip_grad_norm_per_agent`: the per-agent optimiser pieces.
* :class:`SharedCritic`: value networks shared by groups of agents (grouped critics).
* :class:`TrajectoryHold`: behaviour cloning of each agent toward its own anchored trajectory, fading with
  time (a :class:`PopulationPPO` regularizer).
* :func:`episode_returns`: per-agent mean return of the episodes in a collected batch;
  :func:`rollout_returns`: the return of each trajectory of an evaluation rollout.

The algorithms built on it: :mod:`torchrl_htse.htse`, :mod:`torchrl_htse.baselines.dvd`,
:mod:`torchrl_htse.baselines.qd`.
"""

from __future__ import annotations

from ._hold import TrajectoryHold
from ._optim import PopulationAdam, clip_grad_norm_per_agent
from ._ppo import PPO_DEFAULTS, NonFiniteError, PopulationPPO, PPODefaults
from ._shared_critic import SharedCritic
from ._stats import episode_returns, rollout_returns

__all__ = [
    "PPO_DEFAULTS",
    "NonFiniteError",
    "PPODefaults",
    "PopulationAdam",
    "PopulationPPO",
    "SharedCritic",
    "TrajectoryHold",
    "clip_grad_norm_per_agent",
    "episode_returns",
    "rollout_returns",
]
