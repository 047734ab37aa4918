"""TensorDict modules: the trajectory embedding model (paper Fig. 1) and the stacked population.

* :class:`TrajectoryEncoder` q_phi(z | tau), :class:`TrajectoryDecoder` p_theta(tau | z) and the
  :class:`TrajectoryVAE` that ties them;
* :class:`ZConditionedActor` pi_psi(s, z), the z-aligned policy, whose
  :meth:`~ZConditionedActor.clone_with_fixed_z` gives a population member;
* :class:`ReplayScoredActor`, the sampling actor of every PPO learner here: its log-probabilities are
  the ones the PPO loss recomputes from the stored actions; :func:`tanh_normal_kwargs`, the bounded
  TanhNormal every policy here samples from; :func:`normal_param_extractor` (a
  :class:`CappedNormalParamExtractor` where the action noise has a ceiling), their ``(loc, scale)`` head;
* :class:`PopulationModule`: N stacked copies of a deterministic TensorDict module (the network that
  outputs ``loc``/``scale``, or a critic), vmapped over the leading agent dimension;
  :func:`make_population_actor`, a sampling actor for the whole population around those networks;
  :func:`find_population_module`, the stacked agents inside an actor or critic.
"""

from __future__ import annotations

from torchrl_htse.modules._population import PopulationModule, find_population_module, make_population_actor
from torchrl_htse.modules._replay_scored_actor import LOC_BOUND, ReplayScoredActor, tanh_normal_kwargs
from torchrl_htse.modules._scale import CappedNormalParamExtractor, capped_scale, normal_param_extractor
from torchrl_htse.modules._trajectory_vae import TrajectoryDecoder, TrajectoryEncoder, TrajectoryVAE
from torchrl_htse.modules._z_actor import ZConditionedActor

__all__ = [
    "LOC_BOUND",
    "CappedNormalParamExtractor",
    "PopulationModule",
    "ReplayScoredActor",
    "TrajectoryDecoder",
    "TrajectoryEncoder",
    "TrajectoryVAE",
    "ZConditionedActor",
    "capped_scale",
    "find_population_module",
    "make_population_actor",
    "normal_param_extractor",
    "tanh_normal_kwargs",
]
