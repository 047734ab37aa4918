"""The baselines HTSE is measured against, each whole in one place.

* :mod:`torchrl_htse.baselines.dvd`: DvD-PPO (Parker-Holder et al., 2020): its log-det loss, its
  Thompson-sampling bandit over lambda, config and population factory.
* :mod:`torchrl_htse.baselines.qd`: QD-PPO (QD-RL, Cideron et al., 2020, with PPO): its outcome archive and
  novelty reward, Pareto sorting, pool of agents, Pareto selection, config and population factory.
* :mod:`torchrl_htse.baselines.map_elites`: MAP-Elites (Mouret and Clune, 2015) from pyribs over the same
  policy networks, every generation evaluated at once on the task's batched environment.
"""

from __future__ import annotations
