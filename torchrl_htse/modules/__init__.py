"""TensorDict modules of the trajectory embedding model (paper Fig. 1).

* :class:`TrajectoryEncoder` q_phi(z | tau), :class:`TrajectoryDecoder` p_theta(tau | z) and the
  :class:`TrajectoryVAE` that ties them;
* :class:`ZConditionedActor` pi_psi(s, z), the z-aligned policy, whose
  :meth:`~ZConditionedActor.clone_with_fixed_z` gives a population member;
* :class:`ReplayScoredActor`, the sampling actor of every PPO learner here: its log-probabilities are
  the ones the PPO loss recomputes from the stored actions; :func:`tanh_normal_kwargs`, the bounded
  TanhNormal every policy here samples from.
"""

from __future__ import annotations

from torchrl_htse.modules._replay_scored_actor import LOC_BOUND, ReplayScoredActor, tanh_normal_kwargs
from torchrl_htse.modules._trajectory_vae import TrajectoryDecoder, TrajectoryEncoder, TrajectoryVAE
from torchrl_htse.modules._z_actor import ZConditionedActor

__all__ = [
    "LOC_BOUND",
    "ReplayScoredActor",
    "TrajectoryDecoder",
    "TrajectoryEncoder",
    "TrajectoryVAE",
    "ZConditionedActor",
    "tanh_normal_kwargs",
]
